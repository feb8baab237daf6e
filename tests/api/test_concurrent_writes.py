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

from fastapi.testclient import TestClient

from tests.helpers.api import led
from tests.helpers.database import Keys

WRITERS = 8
ROUNDS = 4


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
    etag = client.get(url, headers=keys.viewer).headers["etag"]

    def writer(i: int) -> list[int]:
        body = [led(0.5, 0.5, 200 + i, label=f"map {i}")]
        return [client.put(url, json=body, headers={**keys.admin, "If-Match": etag}).status_code]

    counts = Counter(_run_together(WRITERS, writer))
    assert counts == {200: 1, 412: WRITERS - 1}, counts
    final = _map(client, keys, venue["id"])
    assert final["map_version"] == int(etag.strip('"')) + 1 and len(final["leds"]) == 1
