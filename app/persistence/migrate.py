"""Run Alembic migrations programmatically (``vlp db upgrade``, the deploy step; ``vlp serve --migrate``).

Migrations run without the engine's statement timeouts (a migration may rewrite a big table), but with
its lock timeout: a migration that cannot get a table's lock fails after ``lock_timeout`` instead of
queueing every request of a running service behind it. Run it again when the table is quieter.

On PostgreSQL an upgrade first takes a transaction-level advisory lock (:data:`MIGRATION_LOCK_ID`), so
replicas or jobs that migrate at once run one after the other: the first migrates, the others find the
schema at head and do nothing. SQLite serialises writers by itself.

:func:`schema_state` tells a server whether it may start: ``vlp serve`` refuses a database that is
empty or behind the code's head revision (run ``vlp db upgrade``), and starts with a warning on one
that is *ahead* (a newer release migrated it: migrations are additive, so the previous release keeps
working during a rolling deploy).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from alembic import command
from alembic.config import Config
from alembic.script import ScriptDirectory
from sqlalchemy import Connection, Engine, text

from app.persistence.session import unbounded_statements

#: the migrations folder: ``VLP_MIGRATIONS_DIR``, else the repository's (or the image's) ``migrations/``
MIGRATIONS_DIR = Path(
    os.environ.get("VLP_MIGRATIONS_DIR") or Path(__file__).resolve().parents[2] / "migrations"
)
#: PostgreSQL advisory-lock key of schema migrations (any fixed 64-bit number; "vlp-migr" in ASCII)
MIGRATION_LOCK_ID = 0x766C702D6D696772
#: how long an upgrade waits for another one holding the migration lock
DEFAULT_LOCK_WAIT_S = 600.0


def alembic_config(database_url: str) -> Config:
    """An Alembic config pointing at our ``migrations/`` folder and the given database."""
    if not MIGRATIONS_DIR.is_dir():
        raise RuntimeError(f"migrations folder not found at {MIGRATIONS_DIR}")
    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS_DIR))
    # '%' is Alembic's interpolation character; escape it so passwords with '%' survive.
    config.set_main_option("sqlalchemy.url", database_url.replace("%", "%%"))
    return config


def upgrade(engine: Engine, revision: str = "head", *, lock_wait_s: float = DEFAULT_LOCK_WAIT_S) -> None:
    """Migrate to ``revision`` under the migration lock (PostgreSQL; module docstring).

    Raises
    ------
    TimeoutError
        Another migration held the lock for longer than ``lock_wait_s``.
    """
    config = alembic_config(engine.url.render_as_string(hide_password=False))
    with engine.begin() as connection, unbounded_statements(connection):
        _take_migration_lock(connection, lock_wait_s)
        config.attributes["connection"] = connection
        command.upgrade(config, revision)


def _take_migration_lock(connection: Connection, wait_s: float) -> None:
    """The transaction-level advisory lock of migrations (released at commit or rollback); PostgreSQL only.

    Polled with ``pg_try_advisory_xact_lock`` rather than waited for with ``pg_advisory_xact_lock``: a
    blocking wait would be cut by the session's ``lock_timeout``, which the migration's own DDL keeps.
    """
    if connection.dialect.name != "postgresql":
        return
    deadline = time.monotonic() + wait_s
    while not connection.execute(
        text("SELECT pg_try_advisory_xact_lock(:id)"), {"id": MIGRATION_LOCK_ID}
    ).scalar():
        if time.monotonic() >= deadline:
            raise TimeoutError(f"another migration held the migration lock for over {wait_s:g} s")
        time.sleep(0.2)


SchemaStatus = Literal["current", "behind", "ahead", "empty"]


@dataclass(frozen=True)
class SchemaState:
    """Where a database's schema stands against this code's migrations."""

    status: SchemaStatus
    revision: str | None
    head: str

    @property
    def may_serve(self) -> bool:
        return self.status in ("current", "ahead")

    def explain(self) -> str:
        if self.status == "empty":
            return f"the database has no schema; run `vlp db upgrade` (this code needs revision {self.head})"
        if self.status == "behind":
            return (
                f"the database schema is at revision {self.revision}, this code needs {self.head}: "
                "run `vlp db upgrade` first"
            )
        if self.status == "ahead":
            return (
                f"the database schema is at revision {self.revision}, newer than this code's {self.head} "
                "(a newer release migrated it)"
            )
        return f"the database schema is at this code's revision {self.head}"


def schema_state(engine: Engine) -> SchemaState:
    """Compare the database's revision with the head of ``migrations/``."""
    script = ScriptDirectory.from_config(alembic_config(engine.url.render_as_string(hide_password=False)))
    head = script.get_current_head()
    assert head is not None, "the migrations folder has no head revision"
    revision = current_revision(engine)
    if revision is None:
        return SchemaState("empty", None, head)
    if revision == head:
        return SchemaState("current", revision, head)
    known = {rev.revision for rev in script.walk_revisions()}
    return SchemaState("behind" if revision in known else "ahead", revision, head)


def downgrade(engine: Engine, revision: str) -> None:
    config = alembic_config(engine.url.render_as_string(hide_password=False))
    with engine.begin() as connection, unbounded_statements(connection):
        config.attributes["connection"] = connection
        command.downgrade(config, revision)


def current_revision(bind: Engine | Connection) -> str | None:
    """The schema's Alembic revision (None: not migrated), read on ``bind`` (a new connection for an engine)."""
    from alembic.runtime.migration import MigrationContext

    if isinstance(bind, Connection):
        return MigrationContext.configure(bind).get_current_revision()
    with bind.connect() as connection:
        return MigrationContext.configure(connection).get_current_revision()
