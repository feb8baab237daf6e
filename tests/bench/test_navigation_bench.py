"""Smoke run of `vlp bench navigation` (figures are not asserted; the planners' tests check behaviour)."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from app.cli import app


def test_navigation_bench_smoke(tmp_path: Path) -> None:
    out = tmp_path / "nav.json"
    result = CliRunner().invoke(app, ["bench", "navigation", "--smoke", "--out", str(out)])
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text())
    assert data["corridor_1000"]["nodes"] == 1000 and data["paper_a_grid"]["graph_longer_than_grid"] == 0
