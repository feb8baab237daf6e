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
    # --smoke runs the realistic robot runs too (one tiny run per venue), every pipeline in its table
    realistic = data["realistic"]["scenes"]
    assert [s["scene"].split(",")[0] for s in realistic] == ["five-LED hall", "Paper C room"]
    assert all(len(s["rows"]) == 4 and s["rows"][0]["epochs"] == 12 for s in realistic)
    assert "Realistic PD" in result.output


def test_pd_bench_realistic_only(tmp_path: Path) -> None:
    out = tmp_path / "pd.json"
    result = CliRunner().invoke(app, ["bench", "pd", "--smoke", "--scene", "realistic", "--out", str(out)])
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text())
    assert "snr" not in data and "realistic" in data
    bad = CliRunner().invoke(app, ["bench", "pd", "--scene", "nowhere", "--out", str(out)])
    assert bad.exit_code != 0 and "--scene" in bad.output
