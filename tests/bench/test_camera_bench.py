"""Smoke run of `vlp bench camera`: every section runs and writes its JSON (figures are not asserted here)."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from app.cli import app


def test_camera_bench_smoke(tmp_path: Path) -> None:
    out = tmp_path / "camera.json"
    result = CliRunner().invoke(app, ["bench", "camera", "--smoke", "--out", str(out)])
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text())
    assert {"decode_rate", "positioning", "timing", "http"} <= set(data)
    assert len(data["decode_rate"]["rows"]) == 10
    assert all(row["requests"] >= 1 for row in data["http"]["rows"])
    assert "a. Decode rate" in result.output and "HTTP POST" in result.output
