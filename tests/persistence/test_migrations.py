"""Migrations: head gives exactly the models' schema; downgrade to base removes it all."""

from __future__ import annotations

from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import inspect

from app.persistence import migrate
from app.persistence.base import Base
from tests.helpers.database import Database


def _diff(database: Database) -> list:
    with database.engine.connect() as connection:
        context = MigrationContext.configure(connection, opts={"compare_type": True})
        return compare_metadata(context, Base.metadata)


def test_head_matches_the_models(database: Database) -> None:
    assert migrate.current_revision(database.engine) is not None
    assert _diff(database) == []


def test_downgrade_to_base_and_back(database: Database) -> None:
    migrate.downgrade(database.engine, "base")
    tables = set(inspect(database.engine).get_table_names()) - {"alembic_version"}
    assert tables == set()
    assert migrate.current_revision(database.engine) is None
    migrate.upgrade(database.engine)
    assert set(Base.metadata.tables) <= set(inspect(database.engine).get_table_names())
    assert _diff(database) == []
