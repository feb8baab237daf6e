"""Named records (venues, controllers, camera profiles, stereo rigs): one name, one record.

Also the create / update / delete skeleton those records share, so each service only states what is
particular to it (a check after the change, a reference that must exist …).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, TypeVar

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.errors import Conflict

R = TypeVar("R")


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


def create_named(
    session: Session,
    model: type[R],
    fields: Mapping[str, Any],
    what: str,
    *,
    check: Callable[[Mapping[str, Any]], None] | None = None,
) -> R:
    """Store a new named record (409 if the name is taken) and return it, refreshed.

    ``check`` sees the fields after the name check and may refuse them by raising.
    """
    ensure_name_free(session, model, fields["name"], what)
    if check is not None:
        check(fields)
    row = model(**fields)
    session.add(row)
    commit_named(session, what, fields["name"])
    session.refresh(row)
    return row


def update_named(
    session: Session,
    row: R,
    changes: Mapping[str, Any],
    what: str,
    *,
    check: Callable[[R], None] | None = None,
) -> R:
    """Apply ``changes`` to a named record and commit (409 if a new name is taken).

    ``check`` sees the changed record before the commit; when it raises, the change is rolled back and
    nothing is stored.
    """
    name = changes.get("name")
    if name is not None and name != row.name:  # type: ignore[attr-defined]
        ensure_name_free(session, type(row), name, what)
    for key, value in changes.items():
        setattr(row, key, value)
    if check is not None:
        try:
            check(row)
        except Exception:
            session.rollback()
            raise
    commit_named(session, what, row.name)  # type: ignore[attr-defined]
    session.refresh(row)
    return row


def delete_row(session: Session, row: object) -> None:
    """Delete a record (cascades follow the model) and commit."""
    session.delete(row)
    session.commit()
