"""The two queries every CRUD service repeats: one row by id (or NotFound), one page of rows (+ total)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from app.errors import NotFound
from app.persistence.base import Base

M = TypeVar("M", bound=Base)


def _what(model: type[Base]) -> str:
    """How messages name a model: its table name in words ("camera profile")."""
    return str(model.__tablename__).replace("_", " ")


def get_or_404(
    session: Session,
    model: type[M],
    row_id: int,
    *,
    what: str | None = None,
    populate_existing: bool = False,
    **scope: int,
) -> M:
    """The ``model`` row with primary key ``row_id``, or :class:`~app.errors.NotFound`.

    Parameters
    ----------
    what
        How the message names the record (default: the table name in words, e.g. "camera profile").
    populate_existing
        Read the row from the database even if the session holds it already (a copy read earlier in
        the request may be older than the lock the caller now holds).
    **scope
        Foreign keys the row must carry, e.g. ``venue_id=3`` for an LED that must belong to venue 3;
        a row of another venue is "not found" too.

    Raises
    ------
    NotFound
        "<what> <id> does not exist[ in venue 3]", carrying ``<table>_id`` and the scope as extra fields
        of the problem (``venue_id``, ``led_id`` …).
    """
    row = session.get(model, row_id, populate_existing=populate_existing)
    if row is not None and all(getattr(row, key) == value for key, value in scope.items()):
        return row
    raise not_found(model, row_id, what=what, **scope)


def not_found(model: type[Base], row_id: int, *, what: str | None = None, **scope: int) -> NotFound:
    """The :class:`~app.errors.NotFound` that :func:`get_or_404` raises, for callers that looked otherwise."""
    where = "".join(
        f" in {key.removesuffix('_id').replace('_', ' ')} {value}" for key, value in scope.items()
    )
    return NotFound(
        f"{what or _what(model)} {row_id} does not exist{where}",
        **scope,
        **{f"{model.__tablename__}_id": row_id},
    )


def lock_row(session: Session, model: type[Base], row_id: int) -> bool:
    """Lock one row until the transaction ends: against its writers, and against rows that would refer to it.

    For a delete that must first check that nothing refers to the row (a controller no LED uses): after
    the lock, a count of the referring rows is exact until the commit. PostgreSQL: ``SELECT … FOR
    UPDATE``, which waits for (and then blocks) transactions that insert or update rows referring to it
    (their foreign-key checks lock it ``FOR KEY SHARE``). SQLite: an ``UPDATE`` that rewrites the row
    unchanged, which takes the database's write lock. Returns False when the row does not exist.
    """
    pk = model.id  # type: ignore[attr-defined]
    session.execute(select(pk).where(pk == row_id).with_for_update())
    # columns that would change on any UPDATE (``updated_at``) are set to themselves, so nothing changes
    unchanged = {c.key: c for c in model.__table__.columns if c.onupdate is not None} or {pk.key: pk}
    statement = update(model).where(pk == row_id).values(unchanged).returning(pk)
    return (
        session.execute(statement.execution_options(synchronize_session=False)).scalar_one_or_none()
        is not None
    )


@dataclass(frozen=True)
class ResultPage(Generic[M]):
    """One page of rows and the number of rows over all pages."""

    items: list[M]
    total: int
    limit: int
    offset: int


def paginate(session: Session, model: type[M], *, limit: int, offset: int, **where: Any) -> ResultPage[M]:
    """Rows of ``model`` ordered by id, ``limit`` of them from ``offset``; ``where``: equality filters."""
    pk = model.id  # type: ignore[attr-defined]
    conditions = [getattr(model, key) == value for key, value in where.items()]
    total = session.scalar(select(func.count(pk)).where(*conditions)) or 0
    rows = list(session.scalars(select(model).where(*conditions).order_by(pk).limit(limit).offset(offset)))
    return ResultPage(rows, total, limit, offset)
