"""Engine-level database faults: every wait is bounded, each fault is recognised, bugs are not faults.

PostgreSQL tests run when ``VLP_TEST_POSTGRES_URL`` is set (via the ``database`` fixture); the
unreachable-server tests need no server at all. Times are wall-clock seconds around one call.
"""

from __future__ import annotations

import sqlite3
import time
from collections.abc import Iterator
from contextlib import contextmanager

import pytest
from sqlalchemy import Engine, exc, text

from app.persistence import migrate
from app.persistence.faults import classify_database_error
from app.persistence.session import (
    DEADLINE_ATTRIBUTE,
    DatabaseTimeouts,
    engine_timeouts,
    make_engine,
    unbounded_statements,
)
from tests.helpers.database import Database
from tests.helpers.network_faults import FreezableProxy, SilentListener

#: small bounds so the faults show quickly
FAST = DatabaseTimeouts(connect_s=2.0, statement_s=0.5, lock_s=0.3, pool_s=0.4, sqlite_busy_s=0.3)
#: scheduling slack allowed on top of a bound
MARGIN_S = 0.75


def _only(database: Database, backend: str) -> None:
    if database.backend != backend:
        pytest.skip(f"a {backend} test")


def _timed_error(engine: Engine, sql: str) -> tuple[exc.SQLAlchemyError, float]:
    started = time.perf_counter()
    with pytest.raises(exc.SQLAlchemyError) as caught, engine.connect() as connection:
        connection.execute(text(sql))
    return caught.value, time.perf_counter() - started


@contextmanager
def _postgres_lock(database: Database, tables: str) -> Iterator[None]:
    """Another session holds ACCESS EXCLUSIVE locks on ``tables`` until the block ends."""
    with database.engine.connect() as locker:
        locker.execute(text(f"LOCK TABLE {tables} IN ACCESS EXCLUSIVE MODE"))
        try:
            yield
        finally:
            locker.rollback()


@pytest.fixture
def fast_engine(database: Database) -> Iterator[Engine]:
    engine = make_engine(database.url, timeouts=FAST)
    yield engine
    engine.dispose()


def _proxied_url(database: Database, port: int) -> str:
    url = database.engine.url.set(host="127.0.0.1", port=port)
    return url.render_as_string(hide_password=False)


# --- PostgreSQL -----------------------------------------------------------------------------------


def test_postgres_sessions_carry_the_timeouts_and_keep_the_urls_options(
    database: Database, fast_engine: Engine
) -> None:
    _only(database, "postgresql")
    with fast_engine.connect() as connection:
        assert connection.execute(text("SHOW statement_timeout")).scalar() == "500ms"
        assert connection.execute(text("SHOW lock_timeout")).scalar() == "300ms"
        # the test URL's own options (search_path = the test schema) still apply
        assert connection.execute(text("SELECT count(*) FROM venue")).scalar() == 0
    assert engine_timeouts(fast_engine) == FAST


def test_a_locked_table_fails_after_lock_timeout_as_a_lock_fault(
    database: Database, fast_engine: Engine
) -> None:
    _only(database, "postgresql")
    with _postgres_lock(database, "led"):
        error, elapsed_s = _timed_error(fast_engine, "SELECT count(*) FROM led")
    print(f"locked table: failed after {elapsed_s:.3f} s (lock_timeout {FAST.lock_s} s)")
    assert FAST.lock_s * 0.9 <= elapsed_s <= FAST.lock_s + MARGIN_S
    fault = classify_database_error(error)
    assert fault is not None and fault.reason == "database-locked"
    with fast_engine.connect() as connection:  # the same engine serves again once the lock is gone
        assert connection.execute(text("SELECT count(*) FROM led")).scalar() == 0


def test_a_slow_statement_is_cancelled_after_statement_timeout(
    database: Database, fast_engine: Engine
) -> None:
    _only(database, "postgresql")
    error, elapsed_s = _timed_error(fast_engine, "SELECT pg_sleep(10)")
    print(f"slow statement: cancelled after {elapsed_s:.3f} s (statement_timeout {FAST.statement_s} s)")
    assert FAST.statement_s * 0.9 <= elapsed_s <= FAST.statement_s + MARGIN_S
    fault = classify_database_error(error)
    assert fault is not None and fault.reason == "database-timeout"
    assert getattr(error, "orig", None) is not None and error.orig.sqlstate == "57014"  # type: ignore[attr-defined]


def test_a_frozen_link_is_cut_by_the_client_deadline_and_the_engine_recovers(database: Database) -> None:
    _only(database, "postgresql")
    host_port = (database.engine.url.host or "127.0.0.1", database.engine.url.port or 5432)
    with FreezableProxy(host_port) as proxy:
        engine = make_engine(_proxied_url(database, proxy.port), timeouts=FAST)
        try:
            with engine.connect() as connection:
                assert connection.execute(text("SELECT 1")).scalar() == 1
            proxy.freeze()
            started = time.perf_counter()
            with pytest.raises(exc.DBAPIError) as caught, engine.connect() as connection:
                connection.execute(text("SELECT 2"))
            elapsed_s = time.perf_counter() - started
            print(f"frozen link: request failed after {elapsed_s:.3f} s")
            # the pooled connection's pre-ping is cut after its deadline; the reconnect then times out
            bound_s = FAST.ping_deadline_s + FAST.libpq_connect_timeout_s
            assert elapsed_s <= bound_s + MARGIN_S
            fault = classify_database_error(caught.value)
            assert fault is not None and fault.reason in ("database-timeout", "database-unreachable")
            proxy.thaw()
            with engine.connect() as connection:  # no restart: dead connections were dropped
                assert connection.execute(text("SELECT 3")).scalar() == 3
        finally:
            engine.dispose()


def test_a_statement_on_a_link_that_freezes_mid_query_is_cut_at_its_deadline(database: Database) -> None:
    _only(database, "postgresql")
    host_port = (database.engine.url.host or "127.0.0.1", database.engine.url.port or 5432)
    with FreezableProxy(host_port) as proxy:
        engine = make_engine(_proxied_url(database, proxy.port), timeouts=FAST)
        try:
            with engine.connect() as connection:
                connection.execute(text("SELECT 1"))
                proxy.freeze()  # the statement leaves, its answer never comes back
                started = time.perf_counter()
                with pytest.raises(exc.DBAPIError) as caught:
                    connection.execute(text("SELECT 2"))
                elapsed_s = time.perf_counter() - started
            print(f"frozen mid-query: cut after {elapsed_s:.3f} s (deadline {FAST.client_deadline_s} s)")
            assert FAST.client_deadline_s * 0.9 <= elapsed_s <= FAST.client_deadline_s + MARGIN_S
            assert getattr(caught.value.orig, DEADLINE_ATTRIBUTE) == FAST.client_deadline_s
            assert caught.value.connection_invalidated
            fault = classify_database_error(caught.value)
            assert fault is not None and fault.reason == "database-timeout"
            proxy.thaw()
            with engine.connect() as connection:
                assert connection.execute(text("SELECT 3")).scalar() == 3
        finally:
            engine.dispose()


def test_migrations_run_without_the_statement_bounds(database: Database, fast_engine: Engine) -> None:
    _only(database, "postgresql")
    sleep_s = FAST.client_deadline_s + 0.3  # longer than both the server's and the client's bound
    with fast_engine.begin() as connection, unbounded_statements(connection):
        assert connection.execute(text("SHOW statement_timeout")).scalar() == "0"
        connection.execute(text(f"SELECT pg_sleep({sleep_s})"))
    with fast_engine.connect() as connection:  # the bounds are back for everyone else
        assert connection.execute(text("SHOW statement_timeout")).scalar() == "500ms"
        with pytest.raises(exc.OperationalError):
            connection.execute(text(f"SELECT pg_sleep({sleep_s})"))


def test_a_full_pool_is_a_busy_fault_after_pool_timeout(database: Database) -> None:
    _only(database, "postgresql")
    engine = make_engine(database.url, timeouts=FAST)
    try:
        held = [engine.connect() for _ in range(engine.pool.size() + engine.pool._max_overflow)]  # type: ignore[attr-defined]
        started = time.perf_counter()
        with pytest.raises(exc.TimeoutError) as caught:
            engine.connect()
        elapsed_s = time.perf_counter() - started
        for connection in held:
            connection.close()
    finally:
        engine.dispose()
    assert FAST.pool_s * 0.9 <= elapsed_s <= FAST.pool_s + MARGIN_S
    fault = classify_database_error(caught.value)
    assert fault is not None and fault.reason == "database-busy"


def test_programming_errors_on_postgres_are_not_faults(database: Database, fast_engine: Engine) -> None:
    _only(database, "postgresql")
    for sql in ("SELECT * FROM no_such_table", "SELEC 1", "SELECT 1/0"):
        error, _ = _timed_error(fast_engine, sql)
        assert classify_database_error(error) is None, sql


# --- unreachable servers (no database needed) ---------------------------------------------------------


def test_a_refused_connection_is_an_unreachable_fault_at_once() -> None:
    engine = make_engine("postgresql+psycopg://postgres@127.0.0.1:1/none", timeouts=FAST)
    try:
        error, elapsed_s = _timed_error(engine, "SELECT 1")
    finally:
        engine.dispose()
    print(f"refused connection: failed after {elapsed_s:.3f} s")
    assert elapsed_s <= MARGIN_S
    fault = classify_database_error(error)
    assert fault is not None and fault.reason == "database-unreachable"


def test_a_server_that_never_answers_fails_after_connect_timeout() -> None:
    with SilentListener() as listener:
        engine = make_engine(f"postgresql+psycopg://postgres@127.0.0.1:{listener.port}/x", timeouts=FAST)
        try:
            error, elapsed_s = _timed_error(engine, "SELECT 1")
        finally:
            engine.dispose()
    print(f"silent server: connect gave up after {elapsed_s:.3f} s")
    bound_s = FAST.libpq_connect_timeout_s
    assert bound_s * 0.9 <= elapsed_s <= bound_s + MARGIN_S
    fault = classify_database_error(error)
    assert fault is not None and fault.reason == "database-unreachable"


def test_connect_timeout_follows_libpq_rules() -> None:
    assert DatabaseTimeouts(connect_s=0.2).libpq_connect_timeout_s == 2  # never below 2 s
    assert DatabaseTimeouts(connect_s=2.5).libpq_connect_timeout_s == 3  # whole seconds, rounded up
    assert DatabaseTimeouts().connect_s == 2.0 and DatabaseTimeouts().statement_s == 4.0


# --- SQLite ---------------------------------------------------------------------------------------------


def test_sqlite_write_behind_another_writer_fails_after_busy_timeout(
    database: Database, fast_engine: Engine
) -> None:
    _only(database, "sqlite")
    other = sqlite3.connect(database.url.removeprefix("sqlite:///"), isolation_level=None)
    try:
        other.execute("BEGIN IMMEDIATE")  # holds the write lock
        started = time.perf_counter()
        with pytest.raises(exc.OperationalError) as caught, fast_engine.begin() as connection:
            connection.execute(text("UPDATE venue SET name = name"))
        elapsed_s = time.perf_counter() - started
        with fast_engine.connect() as connection:  # WAL: readers do not wait for the writer
            assert connection.execute(text("SELECT count(*) FROM venue")).scalar() == 0
    finally:
        other.rollback()
        other.close()
    print(f"sqlite write lock: failed after {elapsed_s:.3f} s (busy timeout {FAST.sqlite_busy_s} s)")
    assert FAST.sqlite_busy_s * 0.9 <= elapsed_s <= FAST.sqlite_busy_s + MARGIN_S
    assert "database is locked" in str(caught.value)
    fault = classify_database_error(caught.value)
    assert fault is not None and fault.reason == "database-locked"
    with fast_engine.begin() as connection:  # and writes work again once the lock is gone
        connection.execute(text("UPDATE venue SET name = name"))


def test_programming_errors_on_sqlite_are_not_faults(database: Database, fast_engine: Engine) -> None:
    _only(database, "sqlite")
    for sql in ("SELECT * FROM no_such_table", "SELEC 1", "SELECT no_such_column FROM venue"):
        error, _ = _timed_error(fast_engine, sql)
        assert isinstance(error, exc.OperationalError)  # sqlite3 calls these "operational" too
        assert classify_database_error(error) is None, sql


def test_migrations_still_apply_through_a_bounded_engine(tmp_path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'fresh.sqlite3'}", timeouts=FAST)
    try:
        migrate.upgrade(engine)
        assert migrate.current_revision(engine) is not None
    finally:
        engine.dispose()
