"""The database and key handles the conftest fixtures hand to tests."""

from __future__ import annotations

from dataclasses import dataclass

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
