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
