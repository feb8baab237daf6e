"""Engine and session factories. Engines are made by the app's lifespan or the CLI, never at import.

Every engine bounds how long a caller can wait on the database (:class:`DatabaseTimeouts`):

- **PostgreSQL**: libpq ``connect_timeout``; the server-side ``statement_timeout`` and ``lock_timeout``
  (sent as startup ``options``, so they hold from the first statement of every connection); a client-side
  deadline on every statement, commit, rollback and ping (:class:`_ClientDeadlines`) for the case the
  server cannot cancel anything itself — a frozen link or a stopped server never answers, and TCP alone
  would wait for minutes; ``pool_pre_ping`` so a connection that died while pooled is replaced, not handed
  out (the service recovers from a database restart without a restart of its own).
- **SQLite**: the busy timeout (another connection's write lock is waited for that long, then "database is
  locked").
- **Both**: ``pool_timeout``, the longest wait for a free pooled connection.

Errors these bounds produce are recognised by :mod:`app.persistence.faults`.
"""

from __future__ import annotations

import itertools
import math
import os
import socket
import threading
import time
import weakref
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from sqlalchemy import Connection, Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from app.config import Settings

if TYPE_CHECKING:
    from sqlalchemy.engine.interfaces import Dialect

#: extra time the client-side deadline grants beyond ``statement_timeout``, so a server that is merely
#: slow cancels the statement itself (a clean "canceling statement due to statement timeout") first
CLIENT_DEADLINE_GRACE_S = 1.0
#: ``Connection.info`` key that lifts the client-side deadline (migrations run as long as they need)
NO_CLIENT_DEADLINE = "vlp_no_client_deadline"
#: attribute set on a driver error raised because the client-side deadline cut the connection
DEADLINE_ATTRIBUTE = "vlp_client_deadline_s"

#: libpq (and psycopg) wait at least 2 s for a connection, in whole seconds
LIBPQ_MIN_CONNECT_TIMEOUT_S = 2


def _setting_default(name: str) -> float:
    default = Settings.model_fields[name].default
    assert isinstance(default, int | float)
    return float(default)


@dataclass(frozen=True)
class DatabaseTimeouts:
    """How long one caller may wait on the database, in seconds; defaults are :class:`Settings`' defaults.

    Attributes
    ----------
    connect_s
        PostgreSQL: give up opening a connection after this long (libpq rounds up to whole seconds and
        never waits less than 2 s).
    statement_s
        PostgreSQL ``statement_timeout``: the server aborts one statement after this long; the client
        cuts the connection if no answer came ``CLIENT_DEADLINE_GRACE_S`` later.
    lock_s
        PostgreSQL ``lock_timeout``: stop waiting for a table or row lock after this long.
    pool_s
        Wait at most this long for a free pooled connection.
    sqlite_busy_s
        SQLite busy timeout: wait this long for another connection's write lock.
    """

    connect_s: float = _setting_default("database_connect_timeout_s")
    statement_s: float = _setting_default("database_statement_timeout_s")
    lock_s: float = _setting_default("database_lock_timeout_s")
    pool_s: float = _setting_default("database_pool_timeout_s")
    sqlite_busy_s: float = _setting_default("sqlite_busy_timeout_s")

    @classmethod
    def from_settings(cls, settings: Settings) -> DatabaseTimeouts:
        """The timeouts configured in ``settings`` (``VLP_DATABASE_*_TIMEOUT_S``, ``VLP_SQLITE_BUSY_TIMEOUT_S``)."""
        return cls(
            connect_s=settings.database_connect_timeout_s,
            statement_s=settings.database_statement_timeout_s,
            lock_s=settings.database_lock_timeout_s,
            pool_s=settings.database_pool_timeout_s,
            sqlite_busy_s=settings.sqlite_busy_timeout_s,
        )

    @property
    def libpq_connect_timeout_s(self) -> int:
        """``connect_timeout`` as libpq applies it: whole seconds, at least 2."""
        return max(LIBPQ_MIN_CONNECT_TIMEOUT_S, math.ceil(self.connect_s))

    @property
    def client_deadline_s(self) -> float:
        """How long a statement, commit or rollback may go unanswered before the client cuts the link."""
        return self.statement_s + CLIENT_DEADLINE_GRACE_S

    @property
    def ping_deadline_s(self) -> float:
        """How long the pre-ping of a pooled connection may go unanswered (a ping is one round trip).

        A failed ping is followed by a reconnect (up to ``libpq_connect_timeout_s``): with the defaults
        a checkout facing a silent server fails after 2 + 2 s.
        """
        return min(float(self.libpq_connect_timeout_s), self.client_deadline_s)


_TIMEOUTS_BY_ENGINE: weakref.WeakKeyDictionary[Engine, DatabaseTimeouts] = weakref.WeakKeyDictionary()


def engine_timeouts(engine: Engine) -> DatabaseTimeouts | None:
    """The timeouts an engine of :func:`make_engine` applies (None for an engine made elsewhere)."""
    return _TIMEOUTS_BY_ENGINE.get(engine)


#: connections a pool keeps open, and how many more it opens (and closes again) under bursts. Five (the
#: SQLAlchemy default) is below a worker's request concurrency: with 8 clients every request beyond the
#: fifth opened and closed a connection of its own (for SQLite re-running its PRAGMAs).
DEFAULT_POOL_SIZE = 10
DEFAULT_MAX_OVERFLOW = 20


def make_engine(
    database_url: str,
    *,
    echo: bool = False,
    timeouts: DatabaseTimeouts | None = None,
    pool_size: int = DEFAULT_POOL_SIZE,
    max_overflow: int = DEFAULT_MAX_OVERFLOW,
) -> Engine:
    """Create an engine whose every wait on the database is bounded by ``timeouts``.

    On SQLite also turn on foreign keys (for cascades) and WAL journaling (readers never wait for a
    writer). Server settings already in a PostgreSQL URL win over ``timeouts``: a ``connect_timeout``
    query parameter, or ``-c statement_timeout=…`` in its ``options`` (the client-side deadline still
    follows ``timeouts``).
    """
    if timeouts is None:
        timeouts = DatabaseTimeouts()
    url = make_url(database_url)
    kwargs: dict[str, Any] = {"echo": echo}
    is_sqlite = url.get_backend_name() == "sqlite"
    in_memory = url.database in (None, "", ":memory:")
    if is_sqlite:
        kwargs["connect_args"] = {"check_same_thread": False, "timeout": timeouts.sqlite_busy_s}
        if not in_memory:  # in-memory databases use a single-connection pool that has no timeout
            kwargs.update(pool_timeout=timeouts.pool_s, pool_size=pool_size, max_overflow=max_overflow)
    else:
        connect_args: dict[str, Any] = {}
        if "connect_timeout" not in url.query:
            connect_args["connect_timeout"] = timeouts.libpq_connect_timeout_s
        server_options = (
            f"-c statement_timeout={_milliseconds(timeouts.statement_s)} "
            f"-c lock_timeout={_milliseconds(timeouts.lock_s)}"
        )
        url_options = url.query.get("options")
        if isinstance(url_options, tuple):
            url_options = " ".join(url_options)
        # connect_args override the URL's query (which ``engine.url`` keeps as given); later -c settings
        # win, so the URL's own options come last
        connect_args["options"] = f"{server_options} {url_options}" if url_options else server_options
        kwargs.update(
            connect_args=connect_args, pool_pre_ping=True, pool_timeout=timeouts.pool_s, pool_size=pool_size,
            max_overflow=max_overflow,
        )  # fmt: skip
    engine = create_engine(url, **kwargs)
    _TIMEOUTS_BY_ENGINE[engine] = timeouts
    if is_sqlite:

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
            cursor = dbapi_connection.cursor()
            cursor.execute("PRAGMA foreign_keys=ON")
            if not in_memory:
                cursor.execute("PRAGMA journal_mode=WAL")
            cursor.close()

    else:
        _ClientDeadlines.install(engine.dialect, timeouts)
    return engine


def _milliseconds(seconds: float) -> int:
    return max(1, round(seconds * 1000))


@contextmanager
def unbounded_statements(connection: Connection) -> Iterator[None]:
    """Lift the statement bounds on one connection for a block (migrations): locks stay bounded.

    On PostgreSQL the block runs with ``statement_timeout = 0`` (``SET LOCAL``: it ends with the
    transaction, which must be open) and without the client-side deadline. On SQLite it does nothing.
    """
    if connection.dialect.name != "postgresql":
        yield
        return
    from sqlalchemy import text

    connection.info[NO_CLIENT_DEADLINE] = True
    try:
        connection.execute(text("SET LOCAL statement_timeout = 0"))
        yield
    finally:
        connection.info.pop(NO_CLIENT_DEADLINE, None)


class _Watchdog:
    """One daemon thread that shuts down the socket of any connection whose call outlives its deadline.

    Shutting the socket down (not closing it: the driver still owns the descriptor) wakes the blocked
    driver call, which fails with "server closed the connection unexpectedly"; SQLAlchemy then sees a
    disconnect and drops the connection from the pool. Arming and disarming cost a lock and a dict entry;
    the thread is woken only when a new deadline comes before the one it sleeps towards.
    """

    _instance: _Watchdog | None = None
    _instance_lock = threading.Lock()

    def __init__(self) -> None:
        self._condition = threading.Condition()
        self._armed: dict[int, tuple[float, int]] = {}  # token -> (monotonic deadline, socket descriptor)
        self._fired: set[int] = set()
        self._tokens = itertools.count()
        self._next_wake = math.inf  # the deadline the thread sleeps towards
        threading.Thread(target=self._run, name="vlp-db-deadlines", daemon=True).start()

    @classmethod
    def get(cls) -> _Watchdog:
        with cls._instance_lock:
            if cls._instance is None:
                cls._instance = cls()
            return cls._instance

    def arm(self, descriptor: int, deadline_s: float) -> int:
        """Cut ``descriptor``'s connection unless :meth:`disarm` is called within ``deadline_s``."""
        token = next(self._tokens)
        deadline = time.monotonic() + deadline_s
        with self._condition:
            self._armed[token] = (deadline, descriptor)
            if deadline < self._next_wake:
                self._condition.notify()
        return token

    def disarm(self, token: int) -> bool:
        """Forget ``token``; True when its deadline had already cut the connection."""
        with self._condition:
            self._armed.pop(token, None)
            if token in self._fired:
                self._fired.discard(token)
                return True
            return False

    def _run(self) -> None:
        with self._condition:
            while True:
                now = time.monotonic()
                for token, (deadline, descriptor) in list(self._armed.items()):
                    if deadline <= now:
                        # under the lock: the caller cannot disarm, return and close the descriptor meanwhile
                        del self._armed[token]
                        self._fired.add(token)
                        _shutdown_socket(descriptor)
                self._next_wake = min((deadline for deadline, _ in self._armed.values()), default=math.inf)
                self._condition.wait(None if self._next_wake == math.inf else self._next_wake - now)


def _shutdown_socket(descriptor: int) -> None:
    try:
        duplicate = socket.socket(fileno=os.dup(descriptor))
    except OSError:
        return
    try:
        duplicate.shutdown(socket.SHUT_RDWR)  # acts on the socket, so the driver's descriptor sees it
    except OSError:
        pass
    finally:
        duplicate.close()  # closes only the duplicate descriptor


class _ClientDeadlines:
    """Wrap a PostgreSQL dialect's blocking driver calls so none outlives its deadline.

    Server-side timeouts need a server that answers; these deadlines hold when it does not (a frozen
    link, a stopped server): the call fails as a lost connection after ``client_deadline_s`` (pings after
    ``ping_deadline_s``), and the error carries :data:`DEADLINE_ATTRIBUTE`.
    """

    @classmethod
    def install(cls, dialect: Dialect, timeouts: DatabaseTimeouts) -> None:
        statement_deadline_s = timeouts.client_deadline_s

        def bound(
            method: Callable[..., Any], deadline_s: float, find: Callable[..., Any]
        ) -> Callable[..., Any]:
            def call(*args: Any, **kwargs: Any) -> Any:
                connection = find(*args, **kwargs)
                if connection is None:
                    return method(*args, **kwargs)
                try:
                    descriptor = connection.fileno()
                except Exception:  # noqa: BLE001 -- a closed connection: let the driver report it
                    return method(*args, **kwargs)
                watchdog = _Watchdog.get()
                token = watchdog.arm(descriptor, deadline_s)
                try:
                    result = method(*args, **kwargs)
                except Exception as error:
                    if watchdog.disarm(token):
                        setattr(error, DEADLINE_ATTRIBUTE, deadline_s)
                    raise
                # a deadline that fired just as the answer arrived leaves a cut connection behind: its
                # next use fails as a lost connection and the pool replaces it
                watchdog.disarm(token)
                return result

            return call

        def of_cursor(cursor: Any, *args: Any, **kwargs: Any) -> Any:
            # do_execute(cursor, statement, parameters, context), do_execute_no_params(cursor, statement,
            # context): the execution context comes last and knows the SQLAlchemy connection
            context = kwargs.get("context", args[-1] if len(args) >= 2 else None)
            root = getattr(context, "root_connection", None)
            if root is not None and _info_of(root).get(NO_CLIENT_DEADLINE):
                return None
            return cursor.connection

        def of_connection(connection: Any, *_args: Any, **_kwargs: Any) -> Any:
            if _info_of(connection).get(NO_CLIENT_DEADLINE):
                return None
            return connection

        for name, deadline_s, find in (
            ("do_execute", statement_deadline_s, of_cursor),
            ("do_executemany", statement_deadline_s, of_cursor),
            ("do_execute_no_params", statement_deadline_s, of_cursor),
            ("do_commit", statement_deadline_s, of_connection),
            ("do_rollback", statement_deadline_s, of_connection),
            ("do_ping", timeouts.ping_deadline_s, of_connection),
        ):
            setattr(dialect, name, bound(getattr(dialect, name), deadline_s, find))


def _info_of(connection: Any) -> dict[Any, Any]:
    """The pool-entry info dict of a SQLAlchemy or pooled connection ({} for the ad-hoc first connect)."""
    try:
        info = connection.info
    except (AttributeError, NotImplementedError):
        return {}
    return info if isinstance(info, dict) else {}


def make_session_factory(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(bind=engine, expire_on_commit=False, autoflush=False)


@contextmanager
def session_scope(factory: sessionmaker[Session]) -> Iterator[Session]:
    """A session for one unit of work outside a request (CLI, startup); rolled back on error."""
    session = factory()
    try:
        yield session
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()
