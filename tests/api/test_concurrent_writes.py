"""RFC 9110 under real concurrency: unconditional writers are serialised, never 412; stale If-Match is.

Writers are threads sharing one ``TestClient``: each request runs its endpoint in the app's thread
pool with its own database session, so the writes really overlap in the database (SQLite's write
lock, PostgreSQL's row lock on the venue). A barrier releases every thread at once.
"""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.config import Settings
from app.persistence.session import make_session_factory, session_scope
from app.services.demo import load_demo
from app.simulation.photodiode import paper_c_leds, paper_c_receiver, simulate_powers
from tests.helpers.api import led
from tests.helpers.database import Database, Keys

WRITERS = 8
ROUNDS = 4


@pytest.fixture
def settings(settings: Settings) -> Settings:
    """Lock waits of 15 s instead of 2: these tests are about serialisation, not about the wait's bound
    (tests/api/test_db_faults.py checks that), and 8 writers on a machine also running other tests may
    queue behind SQLite's one write lock for more than 2 s."""
    waits = {
        "sqlite_busy_timeout_s": 15.0,
        "database_lock_timeout_s": 15.0,
        "database_statement_timeout_s": 20.0,
    }
    return settings.model_copy(update=waits)


def _run_together(count: int, work: Callable[[int], list[int]]) -> list[int]:
    """Run ``work(i)`` for i in 0..count-1 on threads started together; returns every status seen."""
    barrier = threading.Barrier(count)
    statuses: list[int] = []
    failures: list[BaseException] = []
    lock = threading.Lock()

    def worker(i: int) -> None:
        try:
            barrier.wait(timeout=30)
            seen = work(i)
        except BaseException as error:  # noqa: BLE001 -- surfaced by the assertion below
            with lock:
                failures.append(error)
            return
        with lock:
            statuses.extend(seen)

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(count)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=120)
    assert not failures, failures
    return statuses


def _map(client: TestClient, keys: Keys, venue_id: int) -> dict[str, Any]:
    return client.get(f"/v1/venues/{venue_id}/leds", headers=keys.viewer).json()


def test_unconditional_writers_are_serialised_never_412_and_lose_nothing(
    client: TestClient, keys: Keys, venue: dict
) -> None:
    """8 writers × (4 POST + 4 PATCH + 1 DELETE + 1 PUT paths), none with If-Match, all at once."""
    url = f"/v1/venues/{venue['id']}/leds"
    start_version = _map(client, keys, venue["id"])["map_version"]

    def writer(i: int) -> list[int]:
        statuses, created_ids = [], []
        for r in range(ROUNDS):
            beacon = 100 + i * ROUNDS + r
            created = client.post(
                url, json=led(0.1 + 0.35 * i, 0.1 + 0.7 * r, beacon, label=f"w{i}r{r}"), headers=keys.admin
            )
            statuses.append(created.status_code)
            if created.status_code != 201:
                continue
            created_ids.append(created.json()["id"])
            patched = client.patch(
                f"{url}/{created_ids[-1]}", json={"label": f"w{i}r{r} patched"}, headers=keys.admin
            )
            statuses.append(patched.status_code)
        if created_ids:
            statuses.append(client.delete(f"{url}/{created_ids[0]}", headers=keys.admin).status_code)
        graph = {"nodes": [{"key": "a", "x_m": 0.5, "y_m": 0.5}, {"key": f"w{i}", "x_m": 2.5, "y_m": 0.5}],
                 "edges": [{"from_key": "a", "to_key": f"w{i}"}]}  # fmt: skip
        statuses.append(
            client.put(f"/v1/venues/{venue['id']}/paths", json=graph, headers=keys.admin).status_code
        )
        return statuses

    counts = Counter(_run_together(WRITERS, writer))
    assert counts[412] == 0, counts
    assert counts == {201: WRITERS * ROUNDS, 200: WRITERS * (ROUNDS + 1), 204: WRITERS}, counts

    final = _map(client, keys, venue["id"])
    writes = WRITERS * (2 * ROUNDS + 2)
    assert final["map_version"] == start_version + writes  # every write bumped the version exactly once
    labels = {l["label"] for l in final["leds"]}
    kept = {f"w{i}r{r} patched" for i in range(WRITERS) for r in range(1, ROUNDS)}
    assert labels == {"LED 1", "LED 5"} | kept  # every create, patch and delete took effect: none lost
    paths = client.get(f"/v1/venues/{venue['id']}/paths", headers=keys.viewer).json()
    assert paths["map_version"] == final["map_version"] and len(paths["nodes"]) == 2


def test_concurrent_overwrites_with_if_match_star_all_apply(
    client: TestClient, keys: Keys, venue: dict
) -> None:
    """``If-Match: *`` matches whatever is stored: concurrent whole-map overwrites queue, none gets 412."""
    url = f"/v1/venues/{venue['id']}/leds"
    start_version = _map(client, keys, venue["id"])["map_version"]

    def writer(i: int) -> list[int]:
        body = [led(0.5, 0.5, 50 + i, label=f"map {i}"), led(1.5, 1.5, 150 + i, label=f"map {i}")]
        return [client.put(url, json=body, headers={**keys.admin, "If-Match": "*"}).status_code]

    counts = Counter(_run_together(WRITERS, writer))
    assert counts == {200: WRITERS}, counts
    final = _map(client, keys, venue["id"])
    assert final["map_version"] == start_version + WRITERS
    assert len({l["label"] for l in final["leds"]}) == 1 and len(final["leds"]) == 2  # one whole map won


def test_concurrent_writers_with_the_same_if_match_exactly_one_wins(
    client: TestClient, keys: Keys, venue: dict
) -> None:
    url = f"/v1/venues/{venue['id']}/leds"
    read = client.get(url, headers=keys.viewer)
    etag, version = read.headers["etag"], read.json()["map_version"]

    def writer(i: int) -> list[int]:
        body = [led(0.5, 0.5, 200 + i, label=f"map {i}")]
        return [client.put(url, json=body, headers={**keys.admin, "If-Match": etag}).status_code]

    counts = Counter(_run_together(WRITERS, writer))
    assert counts == {200: 1, 412: WRITERS - 1}, counts
    final = _map(client, keys, venue["id"])
    assert final["map_version"] == version + 1 and len(final["leds"]) == 1


def test_every_kind_of_unconditional_map_write_is_serialised_never_refused(
    client: TestClient, keys: Keys, database: Database
) -> None:
    """CSV and JSON map PUTs (``If-Match: *``), calibrations, path generation and venue PATCHes, all at once
    and none with an ETag: every one is applied, one after another (no 412, no 409), each map write
    bumping the version once."""
    with session_scope(make_session_factory(database.engine)) as session:
        load_demo(session, make_keys=False)
    venue = next(
        v
        for v in client.get("/v1/venues", headers=keys.viewer).json()["items"]
        if v["name"] == "Paper C room"
    )
    url = f"/v1/venues/{venue['id']}/leds"
    start = _map(client, keys, venue["id"])
    csv_text = client.get(url, params={"format": "csv"}, headers=keys.viewer).text
    bookkeeping = {"id", "venue_id", "created_at", "updated_at"}
    json_map = [{k: v for k, v in l.items() if k not in bookkeeping and v is not None} for l in start["leds"]]
    # a survey that names LEDs by beacon, so it fits whichever of the (identical) maps is stored
    positions = np.array([[x, y, z] for x in (0.5, 1.5, 2.5) for y in (0.5, 1.5, 2.5) for z in (0.5, 1.5)])
    powers = simulate_powers(
        positions, paper_c_leds(), paper_c_receiver(), np.random.default_rng(3), snr_db=40.0
    )
    survey = [
        {"x_m": float(p[0]), "y_m": float(p[1]), "z_m": float(p[2]),
         "measurements": [{"beacon": l["beacon"], "power": float(w)} for l, w in zip(start["leds"], row, strict=True)]}
        for p, row in zip(positions, powers.measured, strict=True)
    ]  # fmt: skip
    star = {**keys.admin, "If-Match": "*"}
    writes: list[Callable[[], Any]] = [
        lambda: client.put(url, content=csv_text, headers={**star, "content-type": "text/csv"}),
        lambda: client.put(url, json=json_map, headers=star),
        lambda: client.post(f"{url}/calibrate", json={"survey": survey}, headers=keys.admin),
        lambda: client.post(f"/v1/venues/{venue['id']}/paths/generate", headers=keys.admin),
    ]
    bumping = len(writes)
    writes.append(
        lambda: client.patch(f"/v1/venues/{venue['id']}", json={"description": "busy"}, headers=keys.admin)
    )

    def writer(i: int) -> list[int]:
        responses = [writes[i % len(writes)]() for _ in range(ROUNDS // 2)]
        assert all(r.status_code == 200 for r in responses), [r.text for r in responses]
        return [r.status_code for r in responses]

    threads = 2 * len(writes)
    counts = Counter(_run_together(threads, writer))
    assert counts == {200: threads * (ROUNDS // 2)}, counts
    final = _map(client, keys, venue["id"])
    assert final["map_version"] == start["map_version"] + 2 * bumping * (ROUNDS // 2)
