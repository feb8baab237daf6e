"""Smoke run of `vlp bench stream` (figures are not asserted: the tracking and live API tests check behaviour)."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from app.cli import app


def test_stream_bench_smoke(tmp_path: Path) -> None:
    out = tmp_path / "stream.json"
    result = CliRunner().invoke(app, ["bench", "stream", "--smoke", "--out", str(out)])
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text())
    load = data["load"]
    # every offered fix was served and reached the one dashboard (3 devices × 5 Hz × 1 s)
    assert (
        load["fixes"] >= 15
        and load["updates_per_dashboard"]["median"] >= load["fixes"]
        and load["drops"] == 0
    )
    assert data["tracking"]["epochs"] == 300 and data["tracking"]["raw_error_m"]["n"] > 0
