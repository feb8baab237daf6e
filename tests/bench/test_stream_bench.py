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
    rows = data["load"]["rows"]
    # one worker on the embedded broker, and two sharing Redis when this machine runs one
    assert [row["broker"] for row in rows][:1] == ["memory"]
    for load in rows:
        # every fix was answered and reached the healthy dashboard (3 devices × 5 Hz × 1 s, one in flight each)
        assert load["fixes"] == load["sent"] >= 10, load
        assert load["updates_per_dashboard"]["median"] >= load["fixes"] and load["drops"] == 0
        assert load["server_cpu_ms_per_fix"] > 0 and load["stalled_watcher_drops"] >= 0
    assert data["tracking"]["epochs"] == 300 and data["tracking"]["raw_error_m"]["n"] > 0
