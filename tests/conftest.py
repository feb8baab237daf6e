"""Test fixtures: a fresh, migrated database per test — SQLite always, PostgreSQL when configured.

Set ``VLP_TEST_POSTGRES_URL`` (e.g. ``postgresql+psycopg://postgres@127.0.0.1:5432/test``) and every
database-backed test runs twice, once per backend. On PostgreSQL the tests live in a schema of their
own (created and dropped by the session), so they never touch other data in that database.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text

from app.config import Settings
from app.main import create_app
from app.persistence import migrate
from app.persistence.base import Base
from app.persistence.session import make_engine, make_session_factory, session_scope
from app.services import api_keys
from tests.helpers.backends import BACKENDS, POSTGRES_URL, postgres_schema
from tests.helpers.database import Database, Keys


@pytest.fixture(scope="session", params=BACKENDS)
def database_template(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Database]:
    """Migrated once per session: a template SQLite file, or a PostgreSQL schema."""
    if request.param == "sqlite":
        path = tmp_path_factory.mktemp("db") / "template.sqlite3"
        url = f"sqlite:///{path}"
        engine = make_engine(url)
        migrate.upgrade(engine)
        engine.dispose()
        yield Database("sqlite", url, engine)
        return
    with postgres_schema("vlp_test") as url:
        engine = make_engine(url)
        migrate.upgrade(engine)
        try:
            yield Database("postgresql", url, engine)
        finally:
            engine.dispose()


@pytest.fixture
def database(database_template: Database, tmp_path: Path) -> Iterator[Database]:
    """A fresh migrated database for one test."""
    if database_template.backend == "sqlite":
        template_path = Path(database_template.url.removeprefix("sqlite:///"))
        path = tmp_path / "test.sqlite3"
        shutil.copyfile(template_path, path)
        url = f"sqlite:///{path}"
        engine = make_engine(url)
        yield Database("sqlite", url, engine)
        engine.dispose()
        return
    engine = database_template.engine
    tables = ", ".join(f'"{t.name}"' for t in Base.metadata.sorted_tables)
    with engine.begin() as connection:
        connection.execute(text(f"TRUNCATE {tables} RESTART IDENTITY CASCADE"))
    yield database_template


@pytest.fixture
def settings(database: Database) -> Settings:
    return Settings(database_url=database.url, log_json=False, bootstrap_admin_key=None, auth_enabled=True)


@pytest.fixture
def client(settings: Settings) -> Iterator[TestClient]:
    with TestClient(create_app(settings)) as test_client:
        yield test_client


@pytest.fixture
def keys(database: Database) -> Keys:
    """One key per role, as ready-to-send headers."""
    factory = make_session_factory(database.engine)
    headers = {}
    with session_scope(factory) as session:
        for role in api_keys.ROLES:
            _, key = api_keys.create_key(session, name=f"test {role}", role=role)
            headers[role] = {"X-API-Key": key}
    return Keys(**headers)


def pytest_report_header(config: pytest.Config) -> list[str]:
    shown = POSTGRES_URL or ""
    return [f"database backends: {', '.join(BACKENDS)}" + (f" (PostgreSQL at {shown})" if shown else "")]
