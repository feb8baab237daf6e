"""Which database errors are the database's fault (unreachable, locked, too slow) rather than a bug.

:func:`classify_database_error` answers a :class:`DatabaseFault` for errors a client should retry
later — the API turns them into 503 with ``Retry-After`` — and None for everything else (a missing
table, bad SQL, a constraint the code did not expect: bugs, which stay 500).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from sqlalchemy import exc

from app.persistence.session import DEADLINE_ATTRIBUTE

FaultReason = Literal["database-unreachable", "database-locked", "database-timeout", "database-busy"]

#: PostgreSQL SQLSTATEs (or their two-character classes) that mean "try again later", with the reason
_POSTGRES_FAULTS: tuple[tuple[str, FaultReason, str], ...] = (
    ("55P03", "database-locked", "a table or row it needs is locked by another transaction"),
    ("57014", "database-timeout", "a statement ran longer than the statement timeout and was cancelled"),
    ("40001", "database-busy", "a concurrent transaction conflicted with this one"),
    ("40P01", "database-busy", "a concurrent transaction deadlocked with this one"),
    ("25P03", "database-timeout", "the transaction stayed idle too long and was ended"),
    ("57P", "database-unreachable", "the database server is shutting down or starting up"),
    ("08", "database-unreachable", "the connection to the database failed"),
    ("53", "database-busy", "the database server is out of resources (connections, memory or disk)"),
    ("58", "database-unreachable", "the database server had a system error"),
)

#: SQLite result-code names (``sqlite3.Error.sqlite_errorname``, prefix match) that mean "try again later"
_SQLITE_FAULTS: tuple[tuple[str, FaultReason, str], ...] = (
    ("SQLITE_BUSY", "database-locked", "another connection holds the database's write lock"),
    ("SQLITE_LOCKED", "database-locked", "a table it needs is locked"),
    ("SQLITE_CANTOPEN", "database-unreachable", "the database file cannot be opened"),
    ("SQLITE_IOERR", "database-unreachable", "reading or writing the database file failed"),
    ("SQLITE_FULL", "database-busy", "the disk holding the database is full"),
    ("SQLITE_PROTOCOL", "database-locked", "the database's lock protocol failed; another process holds it"),
)


@dataclass(frozen=True)
class DatabaseFault:
    """A database error a client should retry later.

    Attributes
    ----------
    reason
        Machine-readable kind: ``database-unreachable``, ``database-locked``, ``database-timeout`` or
        ``database-busy``.
    detail
        What happened, in words (no SQL, no credentials).
    """

    reason: FaultReason
    detail: str


def classify_database_error(error: BaseException) -> DatabaseFault | None:
    """The fault behind a SQLAlchemy error, or None when the error is not the database's fault (a bug).

    Recognised: a full connection pool (``sqlalchemy.exc.TimeoutError``); a lost or refused connection
    (SQLAlchemy marks it ``connection_invalidated``; psycopg raises ``OperationalError`` without a
    SQLSTATE); the client-side deadline of :mod:`app.persistence.session`; PostgreSQL SQLSTATEs for
    lock and statement timeouts, cancels, shutdowns, connection failures, serialization failures and
    deadlocks, out-of-resource; SQLite busy/locked/cannot-open/I-O errors.
    """
    if isinstance(error, exc.TimeoutError):
        return DatabaseFault("database-busy", "no database connection became free within the pool timeout")
    if not isinstance(error, exc.DBAPIError):
        return None
    original = error.orig
    deadline_s = getattr(original, DEADLINE_ATTRIBUTE, None)
    if deadline_s is not None:
        return DatabaseFault("database-timeout", f"the database did not answer within {deadline_s:g} s")
    sqlite_name = getattr(original, "sqlite_errorname", None)
    if isinstance(sqlite_name, str):
        for prefix, reason, detail in _SQLITE_FAULTS:
            if sqlite_name.startswith(prefix):
                return DatabaseFault(reason, detail)
        return None
    sqlstate = getattr(original, "sqlstate", None)
    if isinstance(sqlstate, str):
        for prefix, reason, detail in _POSTGRES_FAULTS:
            if sqlstate.startswith(prefix):
                return DatabaseFault(reason, detail)
    if error.connection_invalidated:
        return DatabaseFault("database-unreachable", "the connection to the database was lost")
    if isinstance(error, exc.OperationalError) and sqlstate is None and _is_psycopg_error(original):
        # psycopg reports a refused, timed-out or dropped connection without a SQLSTATE
        return DatabaseFault("database-unreachable", "the database cannot be reached")
    return None


#: what an integrity error says: a unique key taken, a foreign key to nothing, or another constraint
ConstraintKind = Literal["unique", "foreign_key", "other"]


def constraint_kind(error: exc.IntegrityError) -> ConstraintKind:
    """Which kind of constraint a database refused (SQLite's extended error name, PostgreSQL's SQLSTATE)."""
    original = error.orig
    code = getattr(original, "sqlite_errorname", None) or getattr(original, "sqlstate", None) or ""
    if code in ("SQLITE_CONSTRAINT_UNIQUE", "SQLITE_CONSTRAINT_PRIMARYKEY", "23505"):
        return "unique"
    if code in ("SQLITE_CONSTRAINT_FOREIGNKEY", "23503"):
        return "foreign_key"
    return "other"


def _is_psycopg_error(error: BaseException | None) -> bool:
    return error is not None and type(error).__module__.split(".")[0] == "psycopg"
