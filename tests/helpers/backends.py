"""The database backends the tests run on, for fixtures that build a database of their own.

The same rule as ``tests/conftest.py``: SQLite always, PostgreSQL too when ``VLP_TEST_POSTGRES_URL`` is
set (e.g. ``postgresql+psycopg://postgres@127.0.0.1:5432/test``); a PostgreSQL test database is a schema
of its own, reached through ``search_path``.
"""

from __future__ import annotations

import os
from urllib.parse import quote

POSTGRES_URL = os.environ.get("VLP_TEST_POSTGRES_URL")
BACKENDS = ["sqlite"] + (["postgresql"] if POSTGRES_URL else [])


def postgres_schema_url(base_url: str, schema: str) -> str:
    """``base_url`` with its connections put in ``schema`` (``options=-csearch_path=…``)."""
    separator = "&" if "?" in base_url else "?"
    return f"{base_url}{separator}options={quote(f'-csearch_path={schema}')}"
