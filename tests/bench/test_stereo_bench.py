"""Smoke run of `vlp bench stereo` (a 2 × 2 grid; the stereo algorithm and API tests check behaviour)."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from app.cli import app


def test_stereo_bench_smoke(tmp_path: Path) -> None:
    out = tmp_path / "stereo.json"
    result = CliRunner().invoke(app, ["bench", "stereo", "--smoke", "--out", str(out)])
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text())
    dual = data["grid"]["cases"]["dual|compass 3°|ours|plain"]
    assert dual["n"] == 4 and dual["fix_rate"] > 0
    assert len(data["ranging"]["rows"]) == 12 and data["timing"]["ours"]["median_ms"] > 0
