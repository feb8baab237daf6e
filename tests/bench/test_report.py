"""`vlp bench report`: the README's benchmark tables are exactly what the committed benchmark JSON renders."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from app.cli import app

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "docs" / "benchmarks"
REGIONS = [
    "machine",
    "camera",
    "camera-decode-large",
    "pd",
    "stereo",
    "stream",
    "http",
    "provision",
    "navigation",
]


def test_readme_tables_match_the_committed_benchmark_json() -> None:
    result = CliRunner().invoke(
        app, ["bench", "report", "--results", str(RESULTS), "--readme", str(ROOT / "README.md"), "--check"]
    )
    # stale: run `vlp bench report` (or commit the benchmark JSON the README quotes)
    assert result.exit_code == 0, result.output
    assert f"(regions: {', '.join(REGIONS)})" in result.output


def test_committed_results_are_default_seed_runs() -> None:
    """The README quotes full runs with the default seeds, never a smoke run."""
    camera = json.loads((RESULTS / "camera.json").read_text())
    assert camera["config"]["seed"] == 20221019 and camera["config"]["frames_per_distance"] == 50
    assert camera["config"]["poses"] == 300
    pd = json.loads((RESULTS / "pd.json").read_text())
    assert (
        pd["config"]["seed"] == 20181006
        and pd["config"]["points_per_height"] == 25
        and pd["config"]["heights"] == 8
    )
    assert json.loads((RESULTS / "navigation.json").read_text())["routes"] == 500


def test_report_renders_a_fresh_run_into_a_readme_and_check_finds_stale_text(tmp_path: Path) -> None:
    runner = CliRunner()
    result = runner.invoke(app, ["bench", "navigation", "--smoke", "--out", str(tmp_path / "nav.json")])
    assert result.exit_code == 0, result.output
    readme = tmp_path / "README.md"
    readme.write_text(
        "intro\n\n<!-- bench:navigation nav.json -->\nold table\n<!-- /bench:navigation -->\n\nend\n"
    )

    check = runner.invoke(
        app, ["bench", "report", "--results", str(tmp_path), "--readme", str(readme), "--check"]
    )
    assert check.exit_code == 1  # "old table" is not what the JSON renders

    render = runner.invoke(app, ["bench", "report", "--results", str(tmp_path), "--readme", str(readme)])
    assert render.exit_code == 0, render.output
    text = readme.read_text()
    assert text.startswith("intro\n\n<!-- bench:navigation nav.json -->\n") and text.endswith("end\n")
    assert "#### Route planning time per route, ms (5 routes each" in text and "old table" not in text
    again = runner.invoke(
        app, ["bench", "report", "--results", str(tmp_path), "--readme", str(readme), "--check"]
    )
    assert again.exit_code == 0, again.output
