"""Smoke run of `vlp bench provision`: 12 LEDs on 3 emulated controllers, with and without 5 % loss."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from app.cli import app


def test_provision_bench_smoke(tmp_path: Path) -> None:
    out = tmp_path / "provision.json"
    result = CliRunner().invoke(app, ["bench", "provision", "--smoke", "--out", str(out)])
    assert result.exit_code == 0, result.output
    scenarios = json.loads(out.read_text())["scenarios"]
    assert [s["loss"] for s in scenarios] == [0.0, 0.05]
    for scenario in scenarios:
        # checked against what each emulated controller holds, not against the job's record
        assert scenario["done_min"] == scenario["leds"] == 12
        assert scenario["done_not_held_total"] == 0 and scenario["held_not_done_total"] == 0
        assert all(run["rerun_already_held"] == 12 for run in scenario["runs"])
    assert scenarios[0]["retries_median"] == 0
