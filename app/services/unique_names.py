"""Named records (venues, controllers, camera profiles, stereo rigs): one name, one record."""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.errors import Conflict


def ensure_name_free(session: Session, model: type, name: str, what: str) -> None:
    """Raise Conflict (409) if a ``model`` row already has ``name``."""
    if session.scalar(select(model.id).where(model.name == name)) is not None:  # type: ignore[attr-defined]
        raise Conflict(f"a {what} named {name!r} already exists")


def commit_named(session: Session, what: str, name: str) -> None:
    """Commit; a unique-name race lost to a concurrent writer becomes the same 409, nothing half-stored."""
    try:
        session.commit()
    except IntegrityError as error:
        session.rollback()
        raise Conflict(f"a {what} named {name!r} already exists") from error
