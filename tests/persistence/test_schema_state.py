"""Whether a server may start on a database (schema_state), and the migration lock between replicas."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
from sqlalchemy import create_engine, text
from typer.testing import CliRunner

from app.cli import app
from app.persistence import migrate
from app.persistence.session import make_engine
from tests.helpers.database import Database


def test_schema_state_tells_empty_behind_current_and_ahead(database: Database) -> None:
    engine = database.engine
    head = migrate.schema_state(engine).head
    assert migrate.schema_state(engine).status == "current"
    migrate.downgrade(engine, "0006")
    state = migrate.schema_state(engine)
    assert (state.status, state.revision, state.may_serve) == ("behind", "0006", False)
    assert "run `vlp db upgrade`" in state.explain()
    migrate.downgrade(engine, "base")
    assert migrate.schema_state(engine).status == "empty"
    migrate.upgrade(engine)
    with engine.begin() as connection:  # a newer release's revision, unknown to this code
        connection.execute(text("UPDATE alembic_version SET version_num = '9999'"))
    state = migrate.schema_state(engine)
    assert (state.status, state.may_serve) == ("ahead", True)
    with engine.begin() as connection:
        connection.execute(text("UPDATE alembic_version SET version_num = :head"), {"head": head})


def test_serve_refuses_an_unmigrated_database_and_says_what_to_run(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'empty.sqlite3'}"
    result = CliRunner().invoke(app, ["serve", "--port", "1", "--database-url", url])
    assert result.exit_code == 2
    assert "not serving" in result.output and "vlp db upgrade" in result.output
    upgraded = CliRunner().invoke(app, ["db", "upgrade", "--database-url", url])
    assert upgraded.exit_code == 0 and "database at revision" in upgraded.output


@pytest.mark.postgres
def test_concurrent_upgrades_take_turns_under_the_advisory_lock(database: Database) -> None:
    """Three replicas migrating one empty schema at once: every one succeeds, the schema ends at head."""
    if database.backend != "postgresql":
        pytest.skip("the advisory lock is PostgreSQL's")
    migrate.downgrade(database.engine, "base")
    engines = [make_engine(database.url) for _ in range(3)]
    errors: list[BaseException] = []

    def replica(engine) -> None:  # type: ignore[no-untyped-def]
        try:
            migrate.upgrade(engine)
        except BaseException as error:  # noqa: BLE001 -- collected and asserted below
            errors.append(error)

    threads = [threading.Thread(target=replica, args=(engine,)) for engine in engines]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=120)
    for engine in engines:
        engine.dispose()
    assert errors == []
    assert migrate.schema_state(database.engine).status == "current"


@pytest.mark.postgres
def test_an_upgrade_waits_for_the_lock_and_gives_up_after_its_wait(database: Database) -> None:
    if database.backend != "postgresql":
        pytest.skip("the advisory lock is PostgreSQL's")
    holder = create_engine(database.url)
    with holder.begin() as connection:
        connection.execute(text("SELECT pg_advisory_xact_lock(:id)"), {"id": migrate.MIGRATION_LOCK_ID})
        with pytest.raises(TimeoutError, match="migration lock"):
            migrate.upgrade(database.engine, lock_wait_s=0.5)
    holder.dispose()
    migrate.upgrade(database.engine, lock_wait_s=0.5)  # released: goes through (a no-op at head)
