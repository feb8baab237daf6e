"""The database and key handles the conftest fixtures hand to tests."""

from __future__ import annotations

import os
from dataclasses import dataclass
from urllib.parse import quote

from sqlalchemy import Engine


@dataclass
class Database:
    """A migrated test database: its backend name ("sqlite" or "postgresql"), URL and engine."""

    backend: str
    url: str
    engine: Engine


@dataclass
class Keys:
    """One API key per role, as ready-to-send headers."""

    admin: dict[str, str]
    device: dict[str, str]
    viewer: dict[str, str]


#: the PostgreSQL server database tests also run on (``.ci/run`` sets it when one answers), or None
POSTGRES_URL = os.environ.get("VLP_TEST_POSTGRES_URL")


def postgres_schema_url(base_url: str, schema: str) -> str:
    """``base_url`` with its connections' search_path set to ``schema`` (one test database per schema)."""
    separator = "&" if "?" in base_url else "?"
    return f"{base_url}{separator}options={quote(f'-csearch_path={schema}')}"
