"""Named records (venues, controllers, camera profiles, stereo rigs): one name, one record.

Also the create / update / delete skeleton those records share, so each service only states what is
particular to it (a check after the change, a reference that must exist …).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, TypeVar

from sqlalchemy import delete, inspect, select
from sqlalchemy.exc import IntegrityError, InvalidRequestError
from sqlalchemy.orm import Session
from sqlalchemy.orm.exc import StaleDataError

from app.errors import Conflict, NotFound
from app.persistence.base import Base
from app.persistence.faults import constraint_kind
from app.persistence.queries import not_found

R = TypeVar("R")


def ensure_name_free(session: Session, model: type, name: str, what: str) -> None:
    """Raise Conflict (409) if a ``model`` row already has ``name``."""
    if session.scalar(select(model.id).where(model.name == name)) is not None:  # type: ignore[attr-defined]
        raise Conflict(f"a {what} named {name!r} already exists")


def commit_named(session: Session, what: str, name: str) -> None:
    """Commit; a unique-name race lost to a concurrent writer becomes the same 409, nothing half-stored.

    A reference to a record deleted meanwhile is a 409 saying so; any other refused constraint (a NOT NULL
    or CHECK the service should have caught) is a bug and propagates, instead of passing for a name clash.
    """
    try:
        session.commit()
    except IntegrityError as error:
        session.rollback()
        kind = constraint_kind(error)
        if kind == "unique":
            raise Conflict(f"a {what} named {name!r} already exists") from error
        if kind == "foreign_key":
            raise Conflict(f"the {what} {name!r} refers to a record that was deleted meanwhile") from error
        raise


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
    reload_or_404(session, row, what)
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
    row_id = row.id  # type: ignore[attr-defined]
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
    try:
        commit_named(session, what, row.name)  # type: ignore[attr-defined]
    except StaleDataError as error:  # the UPDATE matched no row: deleted by a concurrent request
        session.rollback()
        raise NotFound(f"{what} {row_id} does not exist (it was deleted meanwhile)") from error
    reload_or_404(session, row, what)
    return row


def reload_or_404(session: Session, row: object, what: str) -> None:
    """Re-read a row just committed (computed columns such as ``led_count``); NotFound if deleted since.

    A concurrent request may delete the row between this request's commit and the re-read; the answer
    is then 404 (the record is gone), never an error of the ORM.
    """
    row_id = inspect(row).identity
    try:
        session.refresh(row)
    except InvalidRequestError as error:  # "Could not refresh instance": the row no longer exists
        session.rollback()
        shown = row_id[0] if row_id else "?"
        raise NotFound(f"{what} {shown} does not exist (it was deleted meanwhile)") from error


def delete_row(session: Session, model: type[Base], row_id: int, what: str) -> None:
    """Delete a record by id in one ``DELETE … RETURNING`` and commit; the database cascades.

    NotFound (404) when no row was deleted (a concurrent request deleted it first); Conflict (409) when
    a row still refers to it (a foreign key that restricts deletes, e.g. a stereo rig's camera).
    """
    pk = model.id  # type: ignore[attr-defined]
    try:
        deleted = session.execute(delete(model).where(pk == row_id).returning(pk)).scalar_one_or_none()
        if deleted is not None:
            session.commit()
            return
    except IntegrityError as error:
        session.rollback()
        raise Conflict(f"{what} {row_id} is still referred to by other records: {error.orig}") from error
    session.rollback()
    raise not_found(model, row_id, what=what)
