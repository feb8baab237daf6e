"""Smoke run of `vlp bench pd` (figures are not asserted here; the solver tests check accuracy)."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from app.cli import app


def test_pd_bench_smoke(tmp_path: Path) -> None:
    out = tmp_path / "pd.json"
    result = CliRunner().invoke(app, ["bench", "pd", "--smoke", "--out", str(out)])
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text())
    overall = data["snr"][0]["overall"]
    assert overall["points"] == 4 and {"immune", "lsq", "trilateration", "lsq_known_z"} <= set(overall)
