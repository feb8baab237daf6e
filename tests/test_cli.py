"""The `vlp` command line, run in-process on a temporary SQLite file."""

from __future__ import annotations

import re
from pathlib import Path

from alembic.script import ScriptDirectory
from typer.testing import CliRunner

from app.cli import app
from app.persistence.migrate import alembic_config

runner = CliRunner()


def test_demo_keys_and_db_commands(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'cli.sqlite3'}"
    demo = runner.invoke(app, ["demo", "--database-url", url])
    assert demo.exit_code == 0, demo.output
    assert "created demo venue: Paper A room" in demo.output
    assert re.search(r"viewer\s+vlp_", demo.output)

    created = runner.invoke(
        app, ["keys", "create", "--name", "robot 7", "--role", "device", "--database-url", url]
    )
    assert created.exit_code == 0, created.output
    key = created.output.strip().splitlines()[-1]
    assert key.startswith("vlp_")
    listed = runner.invoke(app, ["keys", "list", "--database-url", url])
    assert "robot 7" in listed.output and key not in listed.output and key[:12] in listed.output

    revoked = runner.invoke(app, ["keys", "revoke", key[:12], "--database-url", url])
    assert revoked.exit_code == 0 and "revoked" in revoked.output
    assert "revoked" in runner.invoke(app, ["keys", "list", "--database-url", url]).output

    bad_role = runner.invoke(app, ["keys", "create", "--name", "x", "--role", "root", "--database-url", url])
    assert bad_role.exit_code == 2 and "role must be one of" in bad_role.output

    down = runner.invoke(app, ["db", "downgrade", "base", "--database-url", url])
    assert down.exit_code == 0 and "base" in down.output
    up = runner.invoke(app, ["db", "upgrade", "--database-url", url])
    head = ScriptDirectory.from_config(alembic_config(url)).get_current_head()
    assert up.exit_code == 0 and f"database at revision {head}" in up.output


def test_openapi_command_writes_a_file(tmp_path: Path) -> None:
    out = tmp_path / "spec.json"
    result = runner.invoke(app, ["openapi", "--output", str(out)])
    assert result.exit_code == 0 and out.read_text().startswith("{")


def test_controller_sim_and_provision_commands(tmp_path: Path) -> None:
    """`vlp controller-sim` as a real process, then `vlp provision` pushing a venue to it over TCP."""
    import os
    import subprocess
    import sys

    from app.persistence import migrate
    from app.persistence.models import Controller, Led, Venue
    from app.persistence.session import make_engine, make_session_factory, session_scope

    sim = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "controller-sim", "--tcp", "127.0.0.1:0", "--channels", "4",
         "--faults", "drop_reply=0.1", "--seed", "3"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert sim.stdout is not None
        address = sim.stdout.readline().split(": ", 1)[1].strip()
        assert re.fullmatch(r"socket://127\.0\.0\.1:\d+", address)
        url = f"sqlite:///{tmp_path / 'cli.sqlite3'}"
        engine = make_engine(url)
        migrate.upgrade(engine)
        with session_scope(make_session_factory(engine)) as session:
            venue = Venue(name="v", description="", size_x_m=5, size_y_m=5, size_z_m=3, y_axis_azimuth_deg=0,
                          default_beacon_scheme="manchester", map_version=1)  # fmt: skip
            box = Controller(name="box", address=address, settings={})
            session.add_all([venue, box])
            session.flush()
            for channel in range(4):
                session.add(Led(venue_id=venue.id, x_m=1 + channel, y_m=1, z_m=3, diameter_m=0.1,
                                beacon_scheme="manchester", beacon_value=channel + 1, controller_id=box.id,
                                channel=channel if channel < 3 else 9))  # fmt: skip
            session.commit()
            venue_id = venue.id
        engine.dispose()
        env = {**os.environ, "VLP_CONTROLLER_TCP_ALLOW": '["127.0.0.1:1024-65535"]', "VLP_LOG_JSON": "false"}
        result = runner.invoke(app, ["provision", str(venue_id), "--database-url", url], env=env)
        # three LEDs verified; the fourth names channel 9 of a 4-channel box: exit 1, with the reason
        assert result.exit_code == 1, result.output
        assert "failed (1 of 4 LED(s) failed)" in result.output
        assert "channel 9 does not exist (VLP-EMU has 4)" in result.output
        again = runner.invoke(app, ["provision", str(venue_id), "--led", "1", "--database-url", url], env=env)
        assert again.exit_code == 0 and "succeeded" in again.output, again.output
    finally:
        sim.terminate()
        sim.wait(timeout=10)
