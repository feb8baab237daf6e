"""Database faults seen through the API: 503 problem+json with Retry-After, within the configured bounds.

Each test provokes a real fault — another session's table lock, another connection's SQLite write lock,
a refused port, a server that never answers, a link frozen mid-service — and times the answers with
the wall clock. PostgreSQL tests run when ``VLP_TEST_POSTGRES_URL`` is set.
"""

from __future__ import annotations

import sqlite3
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text

from app.config import Settings
from app.main import create_app
from app.persistence.session import DatabaseTimeouts, engine_timeouts
from tests.helpers.api import assert_problem, led
from tests.helpers.database import Database, Keys
from tests.helpers.network_faults import FreezableProxy, SilentListener

FAST_BOUNDS: dict[str, Any] = {
    "database_connect_timeout_s": 2.0,  # libpq's floor
    "database_statement_timeout_s": 0.6,
    "database_lock_timeout_s": 0.4,
    "database_pool_timeout_s": 0.5,
    "sqlite_busy_timeout_s": 0.4,
    "readyz_timeout_s": 0.5,
    "database_retry_after_s": 3,
}
#: scheduling slack allowed on top of a bound
MARGIN_S = 0.75


def _only(database: Database, backend: str) -> None:
    if database.backend != backend:
        pytest.skip(f"a {backend} test")


@contextmanager
def serving(settings: Settings) -> Iterator[TestClient]:
    """A client of an app built with ``settings`` (its engine applies their database bounds)."""
    app = create_app(settings)
    with TestClient(app, raise_server_exceptions=False) as client:
        assert engine_timeouts(app.state.engine) == DatabaseTimeouts.from_settings(settings)
        yield client


def _timed(call: Any, *args: Any, **kwargs: Any) -> tuple[Any, float]:
    started = time.perf_counter()
    response = call(*args, **kwargs)
    return response, time.perf_counter() - started


def _assert_unavailable(response: Any, reason: str | None = None) -> dict[str, Any]:
    problem = assert_problem(response, 503)
    assert problem["type"].endswith("/service-unavailable")
    assert response.headers["retry-after"] == str(FAST_BOUNDS["database_retry_after_s"])
    if reason is not None:
        assert problem["reason"] == reason, problem
    return problem


def _make_venue(client: TestClient, keys: Keys) -> int:
    created = client.post(
        "/v1/venues",
        json={"name": "lab", "size_x_m": 3.2, "size_y_m": 3.0, "size_z_m": 2.65},
        headers=keys.admin,
    )
    assert created.status_code == 201, created.text
    venue_id: int = created.json()["id"]
    put = client.put(
        f"/v1/venues/{venue_id}/leds",
        json={"leds": [led(0.465, 0.578, 1, label="LED 1")]},
        headers={**keys.admin, "If-Match": "*"},
    )
    assert put.status_code == 200, put.text
    return venue_id


NEW_MAP = {"leds": [led(1.484, 1.578, 5, label="LED 5"), led(2.503, 2.578, 9, label="LED 9")]}


def test_the_apps_engine_applies_the_configured_bounds(settings: Settings) -> None:
    configured = settings.model_copy(update=FAST_BOUNDS)
    app = create_app(configured)
    with TestClient(app):
        assert engine_timeouts(app.state.engine) == DatabaseTimeouts.from_settings(configured)


def test_locked_tables_answer_503_within_lock_timeout_and_serve_again_after(
    database: Database, settings: Settings, keys: Keys
) -> None:
    _only(database, "postgresql")
    lock_s = FAST_BOUNDS["database_lock_timeout_s"]
    with serving(settings.model_copy(update=FAST_BOUNDS)) as client:
        venue_id = _make_venue(client, keys)
        leds_url = f"/v1/venues/{venue_id}/leds"
        with database.engine.connect() as locker:
            locker.execute(text("LOCK TABLE led, venue IN ACCESS EXCLUSIVE MODE"))
            try:
                read, read_s = _timed(client.get, leds_url, headers=keys.viewer)
                write, write_s = _timed(
                    client.put, leds_url, json=NEW_MAP, headers={**keys.admin, "If-Match": "*"}
                )
                ready, ready_s = _timed(client.get, "/readyz")
            finally:
                locker.rollback()
        print(f"locked tables: GET {read_s:.3f} s, PUT {write_s:.3f} s, /readyz {ready_s:.3f} s")
        for response, elapsed_s in ((read, read_s), (write, write_s)):
            _assert_unavailable(response, "database-locked")
            assert lock_s * 0.9 <= elapsed_s <= lock_s + MARGIN_S
        # the database answers: ready (a lock on two tables is not an outage), and quickly
        assert ready.status_code == 200 and ready_s <= FAST_BOUNDS["readyz_timeout_s"] + MARGIN_S
        after = client.get(leds_url, headers=keys.viewer)
        assert after.status_code == 200 and [x["label"] for x in after.json()["leds"]] == ["LED 1"]
        rewritten = client.put(leds_url, json=NEW_MAP, headers={**keys.admin, "If-Match": "*"})
        assert rewritten.status_code == 200, rewritten.text
        assert [x["label"] for x in rewritten.json()["leds"]] == ["LED 5", "LED 9"]


def test_sqlite_writes_behind_another_writer_answer_503_within_busy_timeout(
    database: Database, settings: Settings, keys: Keys
) -> None:
    _only(database, "sqlite")
    busy_s = FAST_BOUNDS["sqlite_busy_timeout_s"]
    with serving(settings.model_copy(update=FAST_BOUNDS)) as client:
        venue_id = _make_venue(client, keys)
        leds_url = f"/v1/venues/{venue_id}/leds"
        other = sqlite3.connect(database.url.removeprefix("sqlite:///"), isolation_level=None)
        try:
            other.execute("BEGIN IMMEDIATE")  # another process's write transaction
            write, write_s = _timed(
                client.put, leds_url, json=NEW_MAP, headers={**keys.admin, "If-Match": "*"}
            )
            added, added_s = _timed(client.post, leds_url, json=led(2.5, 2.5, 7), headers=keys.admin)
            read, read_s = _timed(client.get, leds_url, headers=keys.viewer)
        finally:
            other.rollback()
            other.close()
        print(f"sqlite write lock: PUT {write_s:.3f} s, POST {added_s:.3f} s, GET {read_s:.3f} s")
        for response, elapsed_s in ((write, write_s), (added, added_s)):
            _assert_unavailable(response, "database-locked")
            assert busy_s * 0.9 <= elapsed_s <= busy_s + MARGIN_S
        # WAL: readers do not wait for the writer, and the refused writes changed nothing
        assert read.status_code == 200 and [x["label"] for x in read.json()["leds"]] == ["LED 1"]
        rewritten = client.put(leds_url, json=NEW_MAP, headers={**keys.admin, "If-Match": "*"})
        assert rewritten.status_code == 200, rewritten.text


def test_an_exhausted_pool_answers_503_within_pool_timeout(settings: Settings, keys: Keys) -> None:
    pool_s = FAST_BOUNDS["database_pool_timeout_s"]
    with serving(settings.model_copy(update=FAST_BOUNDS)) as client:
        engine = client.app.state.engine  # type: ignore[attr-defined]
        capacity = engine.pool.size() + engine.pool._max_overflow
        held = [engine.connect() for _ in range(capacity)]  # every pooled connection is busy
        try:
            listed, listed_s = _timed(client.get, "/v1/venues", headers=keys.viewer)
        finally:
            for connection in held:
                connection.close()
        print(f"exhausted pool ({capacity} connections): GET {listed_s:.3f} s")
        _assert_unavailable(listed, "database-busy")
        assert pool_s * 0.9 <= listed_s <= pool_s + MARGIN_S
        assert client.get("/v1/venues", headers=keys.viewer).status_code == 200


def test_an_unreachable_database_answers_503_at_once_and_readyz_503() -> None:
    settings = Settings(
        database_url="postgresql+psycopg://postgres@127.0.0.1:1/none", log_json=False, **FAST_BOUNDS
    )
    with serving(settings) as client:
        keyed, keyed_s = _timed(client.get, "/v1/venues", headers={"X-API-Key": "vlp_" + "x" * 40})
        ready, ready_s = _timed(client.get, "/readyz")
    print(f"refused port: GET {keyed_s:.3f} s, /readyz {ready_s:.3f} s")
    _assert_unavailable(keyed, "database-unreachable")  # the key cannot even be checked
    assert keyed_s <= MARGIN_S
    assert ready.status_code == 503 and ready.headers["retry-after"] == "3"
    assert ready.json()["status"] == "unavailable" and ready.json()["reason"]
    assert ready_s <= FAST_BOUNDS["readyz_timeout_s"] + MARGIN_S


def test_a_silent_database_answers_503_within_connect_timeout_and_readyz_within_its_own() -> None:
    readyz_s = FAST_BOUNDS["readyz_timeout_s"]
    with SilentListener() as listener:
        url = f"postgresql+psycopg://postgres@127.0.0.1:{listener.port}/none"
        settings = Settings(database_url=url, log_json=False, auth_enabled=False, **FAST_BOUNDS)
        with serving(settings) as client:
            probes = [_timed(client.get, "/readyz") for _ in range(3)]
            probe_threads = [t for t in threading.enumerate() if t.name == "vlp-readyz"]
            listed, listed_s = _timed(client.get, "/v1/venues")
    print("silent server: /readyz " + ", ".join(f"{s:.3f} s" for _, s in probes) + f"; GET {listed_s:.3f} s")
    for response, elapsed_s in probes:
        assert response.status_code == 503 and response.json()["database"] == "timeout"
        assert readyz_s * 0.9 <= elapsed_s <= readyz_s + MARGIN_S
    assert len(probe_threads) == 1  # the probes shared the one hanging check
    _assert_unavailable(listed, "database-unreachable")
    assert listed_s <= FAST_BOUNDS["database_connect_timeout_s"] + MARGIN_S


def test_a_frozen_database_answers_503_and_the_same_app_recovers(
    database: Database, settings: Settings, keys: Keys
) -> None:
    _only(database, "postgresql")
    url = database.engine.url
    timeouts = DatabaseTimeouts.from_settings(settings.model_copy(update=FAST_BOUNDS))
    with FreezableProxy((url.host or "127.0.0.1", url.port or 5432)) as proxy:
        proxied = url.set(host="127.0.0.1", port=proxy.port).render_as_string(hide_password=False)
        configured = settings.model_copy(update={**FAST_BOUNDS, "database_url": proxied})
        with serving(configured) as client:
            venue_id = _make_venue(client, keys)
            leds_url = f"/v1/venues/{venue_id}/leds"
            proxy.freeze()
            try:
                read, read_s = _timed(client.get, leds_url, headers=keys.viewer)
                ready, ready_s = _timed(client.get, "/readyz")
            finally:
                proxy.thaw()
            print(f"frozen link: GET {read_s:.3f} s, /readyz {ready_s:.3f} s")
            _assert_unavailable(read)
            # a pooled connection: its ping is cut at the deadline, the reconnect times out
            assert read_s <= timeouts.ping_deadline_s + timeouts.libpq_connect_timeout_s + MARGIN_S
            assert ready.status_code == 503 and ready_s <= FAST_BOUNDS["readyz_timeout_s"] + MARGIN_S
            deadline = time.monotonic() + 10
            while (after := client.get(leds_url, headers=keys.viewer)).status_code != 200:
                assert time.monotonic() < deadline, after.text  # no restart needed
            assert [x["label"] for x in after.json()["leds"]] == ["LED 1"]
            assert client.get("/readyz").status_code == 200


def test_database_bugs_are_still_500_not_503(database: Database, settings: Settings, keys: Keys) -> None:
    _only(database, "sqlite")
    with serving(settings.model_copy(update=FAST_BOUNDS)) as client:
        venue_id = _make_venue(client, keys)
        with database.engine.begin() as connection:
            connection.execute(text("DROP TABLE led"))  # sqlite3 reports "no such table" as operational
        broken = client.get(f"/v1/venues/{venue_id}/leds", headers=keys.viewer)
    problem = assert_problem(broken, 500)
    assert problem["type"].endswith("/internal-error") and "retry-after" not in broken.headers
