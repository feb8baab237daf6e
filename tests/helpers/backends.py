"""The database backends the tests run on, for fixtures that build a database of their own.

The same rule as ``tests/conftest.py``: SQLite always, PostgreSQL too when ``VLP_TEST_POSTGRES_URL`` is
set (e.g. ``postgresql+psycopg://postgres@127.0.0.1:5432/test``); a PostgreSQL test database is a schema
of its own, reached through ``search_path``.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from urllib.parse import quote

from sqlalchemy import text

from app.config import Settings
from app.persistence.session import make_engine

POSTGRES_URL = os.environ.get("VLP_TEST_POSTGRES_URL")
BACKENDS = ["sqlite"] + (["postgresql"] if POSTGRES_URL else [])


def postgres_schema_url(base_url: str, schema: str) -> str:
    """``base_url`` with its connections put in ``schema`` (``options=-csearch_path=…``)."""
    separator = "&" if "?" in base_url else "?"
    return f"{base_url}{separator}options={quote(f'-csearch_path={schema}')}"


@contextmanager
def postgres_schema(prefix: str) -> Iterator[str]:
    """A fresh, empty schema on :data:`POSTGRES_URL` for the block: yields its URL, drops it afterwards."""
    assert POSTGRES_URL is not None
    base_url = Settings(database_url=POSTGRES_URL).database_url
    admin_engine = make_engine(base_url)
    schema = f"{prefix}_{uuid.uuid4().hex[:10]}"
    with admin_engine.begin() as connection:
        connection.execute(text(f'CREATE SCHEMA "{schema}"'))
    try:
        yield postgres_schema_url(base_url, schema)
    finally:
        with admin_engine.begin() as connection:
            connection.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
        admin_engine.dispose()
