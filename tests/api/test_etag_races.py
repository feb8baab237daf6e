"""ETags under real concurrency: client threads against a live uvicorn server, on each database backend.

Every client has its own HTTP connection; the server runs each request in its thread pool with its own
database session, so reads and writes really interleave in the database. Ground truth is the stored
state read back at the end: a counter of read-modify-write increments must equal the number of
increments the server acknowledged, whatever interleaving happened.
"""

from __future__ import annotations

import csv
import io
import threading
from collections import Counter
from collections.abc import Callable, Iterator
from functools import partial
from typing import Any

import httpx
import pytest
from sqlalchemy import func, select

from app.config import Settings
from app.persistence.models import Led, PathGraph, Venue
from tests.helpers.api import PIXEL_FRONT, led
from tests.helpers.database import Database, Keys
from tests.helpers.live_server import live_server

CLIENTS = 20
INCREMENTS_PER_CLIENT = 2
#: a client that needs more tries than this for one increment is starved: a bug, not bad luck
MAX_TRIES_PER_INCREMENT = 200


@pytest.fixture
def server(settings: Settings) -> Iterator[str]:
    with live_server(settings) as base:
        yield base


def _run_together(count: int, work: Callable[[int], Any]) -> list[Any]:
    """Run ``work(i)`` for i in 0..count-1 on threads released together; re-raises the first failure."""
    barrier = threading.Barrier(count)
    results: list[Any] = [None] * count
    failures: list[BaseException] = []

    def run(i: int) -> None:
        try:
            barrier.wait(timeout=30)
            results[i] = work(i)
        except BaseException as error:  # noqa: BLE001 -- re-raised below, in the test's thread
            failures.append(error)

    threads = [threading.Thread(target=run, args=(i,)) for i in range(count)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=120)
    assert not any(thread.is_alive() for thread in threads), "a client thread hung"
    if failures:
        raise failures[0]
    return results


def _new_venue(http: httpx.Client, name: str, leds: list[dict[str, Any]]) -> dict[str, Any]:
    venue = http.post("/v1/venues", json={"name": name, "size_x_m": 3, "size_y_m": 3, "size_z_m": 3})
    assert venue.status_code == 201, venue.text
    put = http.put(f"/v1/venues/{venue.json()['id']}/leds", json=leds, headers={"If-Match": "*"})
    assert put.status_code == 200, put.text
    return {**venue.json(), "leds": put.json()["leds"], "map_version": put.json()["map_version"]}


# --- read-modify-write -------------------------------------------------------------------------------


def _read_count(http: httpx.Client, venue_id: int, led_id: int, how: str) -> tuple[int, str]:
    """The counter (the LED's label) and an ETag to send back, read one of three ways."""
    url = f"/v1/venues/{venue_id}/leds"
    if how == "led":
        response = http.get(f"{url}/{led_id}")
        label = response.json()["label"]
    elif how == "map-json":
        response = http.get(url)
        label = next(l["label"] for l in response.json()["leds"] if l["id"] == led_id)
    else:  # the CSV export: its own ETag, which a write takes just as well
        response = http.get(url, params={"format": "csv"})
        label = next(row["label"] for row in csv.DictReader(io.StringIO(response.text)))
    assert response.status_code == 200, response.text
    return int(label), response.headers["etag"]


def test_read_modify_write_increments_are_never_lost(server: str, keys: Keys) -> None:
    """20 clients × 2 increments of one LED field (GET with ETag → PATCH with If-Match, retry on 412).

    Before the precondition was evaluated ahead of the no-op short-cut, a client whose "increment"
    equalled a value another client had just written got 200 for a PATCH that changed nothing: most
    increments were acknowledged and lost.
    """
    with httpx.Client(base_url=server, headers=keys.admin) as http:
        venue = _new_venue(http, "counter", [led(1.5, 1.5, 1, label="0")])
    venue_id, led_id, start_version = venue["id"], venue["leds"][0]["id"], venue["map_version"]
    ways = ("led", "map-json", "map-csv")

    def client(i: int) -> tuple[int, Counter[int]]:
        acknowledged, statuses = 0, Counter[int]()
        with httpx.Client(base_url=server, headers=keys.admin, timeout=60) as http:
            while acknowledged < INCREMENTS_PER_CLIENT:
                for _ in range(MAX_TRIES_PER_INCREMENT):
                    count, etag = _read_count(http, venue_id, led_id, ways[i % len(ways)])
                    patch = http.patch(
                        f"/v1/venues/{venue_id}/leds/{led_id}", json={"label": str(count + 1)},
                        headers={"If-Match": etag},
                    )  # fmt: skip
                    statuses[patch.status_code] += 1
                    if patch.status_code == 200:
                        acknowledged += 1
                        break
                    assert patch.status_code == 412, patch.text  # anything else ends the test
                else:
                    pytest.fail(f"client {i} made no increment in {MAX_TRIES_PER_INCREMENT} tries")
        return acknowledged, statuses

    results = _run_together(CLIENTS, client)
    acknowledged = sum(done for done, _ in results)
    statuses = sum((seen for _, seen in results), Counter[int]())
    with httpx.Client(base_url=server, headers=keys.admin) as http:
        final = http.get(f"/v1/venues/{venue_id}/leds/{led_id}")
        version = http.get(f"/v1/venues/{venue_id}").json()["map_version"]
    assert acknowledged == CLIENTS * INCREMENTS_PER_CLIENT
    assert int(final.json()["label"]) == acknowledged, statuses  # no acknowledged increment was lost
    assert version == start_version + acknowledged  # each bumped the map once; the 412s wrote nothing
    assert set(statuses) <= {200, 412} and statuses[412] > 0, statuses  # contention really happened


def test_a_write_that_changes_nothing_still_fails_on_a_stale_if_match(server: str, keys: Keys) -> None:
    """Two clients read one ETag and set the same value: the second's PATCH is a no-op, and still 412."""
    with httpx.Client(base_url=server, headers=keys.admin) as http:
        venue = _new_venue(http, "no-op", [led(1, 1, 1, label="0"), led(2, 2, 2, label="other")])
        url = f"/v1/venues/{venue['id']}/leds"
        led_id, other_id = venue["leds"][0]["id"], venue["leds"][1]["id"]
        read = http.get(f"{url}/{led_id}")
        stale = read.headers["etag"]
        first = http.patch(f"{url}/{led_id}", json={"label": "1"}, headers={"If-Match": stale})
        assert first.status_code == 200
        current = first.headers["etag"]
        version = venue["map_version"] + 1

        for method, target, body in (
            ("PATCH", f"{url}/{led_id}", {"label": "1"}),  # what the first client already wrote
            ("PATCH", f"{url}/{led_id}", {}),  # an empty change
            ("PATCH", f"{url}/{other_id}", {"label": "other"}),  # another LED, also unchanged
            ("DELETE", f"{url}/{other_id}", None),
        ):
            response = http.request(method, target, json=body, headers={"If-Match": stale})
            assert response.status_code == 412, (method, target, body, response.text)
            assert response.json()["current_version"] == version
        # the same no-op with the current ETag (JSON or CSV), or with none, succeeds and keeps the ETag
        csv_tag = http.get(url, params={"format": "csv"}).headers["etag"]
        for headers in ({"If-Match": current}, {"If-Match": csv_tag}, {}, {"If-Match": "*"}):
            kept = http.patch(f"{url}/{led_id}", json={"label": "1"}, headers=headers)
            assert kept.status_code == 200 and kept.headers["etag"] == current, (headers, kept.text)
        # If-None-Match naming the current version fails the no-op too
        assert (
            http.patch(f"{url}/{led_id}", json={"label": "1"}, headers={"If-None-Match": current}).status_code
            == 412
        )
        after = http.get(url)
    assert after.json()["map_version"] == version and after.headers["etag"] == current
    assert [l["label"] for l in after.json()["leds"]] == ["1", "other"]


def test_concurrent_identical_patches_with_one_etag_exactly_one_wins(server: str, keys: Keys) -> None:
    """20 clients who read the same ETag all set the same value: one 200, nineteen 412 (not 20 × 200)."""
    with httpx.Client(base_url=server, headers=keys.admin) as http:
        venue = _new_venue(http, "same value", [led(1, 1, 1, label="0")])
        url = f"/v1/venues/{venue['id']}/leds/{venue['leds'][0]['id']}"
        etag = http.get(url).headers["etag"]

    def client(_: int) -> int:
        with httpx.Client(base_url=server, headers=keys.admin, timeout=60) as http:
            return http.patch(url, json={"label": "1"}, headers={"If-Match": etag}).status_code

    assert Counter(_run_together(CLIENTS, client)) == {200: 1, 412: CLIENTS - 1}
    with httpx.Client(base_url=server, headers=keys.admin) as http:
        assert http.get(f"/v1/venues/{venue['id']}").json()["map_version"] == venue["map_version"] + 1


# --- deletes racing writes ---------------------------------------------------------------------------

ROUNDS = 3
WRITERS = 6
#: each writer's rounds of writes; it stops early once the venue is gone
WRITES_PER_WRITER = 12
#: what a write racing the deletion of its venue may answer: done, or "not found" / "conflict", never 5xx
RACE_STATUSES = {200, 201, 204, 404, 409}


class _Tally:
    """Statuses seen by many threads: (what, status) → count."""

    def __init__(self) -> None:
        self.counts: Counter[tuple[str, int]] = Counter()
        self._lock = threading.Lock()

    def add(self, what: str, status: int) -> None:
        with self._lock:
            self.counts[(what, status)] += 1

    def statuses(self) -> set[int]:
        return {status for _, status in self.counts}


def _write_until_gone(
    server: str, keys: Keys, venue: dict[str, Any], i: int, tally: _Tally, written: threading.Event
) -> None:
    """Writer ``i``: rounds of every kind of map write (and reads) on ``venue`` until all answer 404."""
    url = f"/v1/venues/{venue['id']}"
    led_id = venue["leds"][i]["id"]
    graph = {"nodes": [{"key": "a", "x_m": 1, "y_m": 1}, {"key": f"w{i}", "x_m": 2, "y_m": 2}],
             "edges": [{"from_key": "a", "to_key": f"w{i}"}]}  # fmt: skip
    with httpx.Client(base_url=server, headers=keys.admin, timeout=60) as http:
        for k in range(WRITES_PER_WRITER):
            created = http.post(f"{url}/leds", json=led(0.3 + 0.4 * i, 2, 20 + WRITES_PER_WRITER * i + k))
            responses = [
                created,
                http.patch(f"{url}/leds/{led_id}", json={"label": f"w{i} {k}"}),
                http.put(f"{url}/paths", json=graph),
                http.patch(url, json={"description": f"w{i} {k}"}),
                http.get(f"{url}/leds"),
                http.get(f"{url}/leds/{led_id}"),
                http.get(f"{url}/paths"),
            ]
            if created.status_code == 201:
                responses.append(http.delete(f"{url}/leds/{created.json()['id']}"))
            for response in responses:
                tally.add(response.request.method, response.status_code)
            if any(r.status_code < 300 for r in responses[:4]):  # a write went through
                written.set()
            if all(r.status_code == 404 for r in responses):
                return  # the venue is gone


def _delete_when_written(server: str, keys: Keys, url: str, tally: _Tally, written: threading.Event) -> None:
    assert written.wait(timeout=30)
    with httpx.Client(base_url=server, headers=keys.admin, timeout=60) as http:
        tally.add("DELETE record", http.delete(url).status_code)


def test_deleting_a_venue_while_its_map_is_written_is_404_never_500(
    server: str, keys: Keys, database: Database
) -> None:
    """Writers hammer a venue's map (POST, PATCH, DELETE LEDs, PUT paths, PATCH the venue, reads) while two
    requests delete it. It used to end in 500s (ObjectDeletedError, "Could not refresh instance",
    StaleDataError) for writes that lost the race."""
    tally, deleted_ids = _Tally(), []
    for round_ in range(ROUNDS):
        with httpx.Client(base_url=server, headers=keys.admin) as http:
            venue = _new_venue(
                http, f"doomed {round_}", [led(0.3 + 0.4 * i, 1, 10 + i) for i in range(WRITERS)]
            )
        deleted_ids.append(venue["id"])
        written = threading.Event()
        url = f"/v1/venues/{venue['id']}"
        writers = [partial(_write_until_gone, server, keys, venue, i, tally, written) for i in range(WRITERS)]
        deleters = [partial(_delete_when_written, server, keys, url, tally, written)] * 2
        _run_together(WRITERS + 2, lambda i, work=writers + deleters: work[i]())
    counts = tally.counts
    assert tally.statuses() <= RACE_STATUSES, counts
    # two deletes per venue: one deletes it, the other finds it gone
    assert counts[("DELETE record", 204)] == counts[("DELETE record", 404)] == ROUNDS, counts
    assert sum(n for (_, status), n in counts.items() if status == 404) > ROUNDS  # writes did race the delete
    with database.engine.connect() as connection:  # the cascades left nothing of the deleted venues behind
        for column in (Venue.id, Led.venue_id, PathGraph.venue_id):
            assert connection.scalar(select(func.count()).where(column.in_(deleted_ids))) == 0, column


def _patch_until_gone(
    server: str, keys: Keys, target: tuple[str, dict[str, Any]], tally: _Tally, patched: threading.Event
) -> None:
    url, change = target
    with httpx.Client(base_url=server, headers=keys.admin, timeout=60) as http:
        for _ in range(4 * WRITES_PER_WRITER):
            status = http.patch(url, json=change).status_code
            tally.add("PATCH", status)
            if status == 200:
                patched.set()
            if status == 404:
                return


def test_deleting_records_while_they_are_patched_is_404_never_500(server: str, keys: Keys) -> None:
    """Controllers and camera profiles: PATCHes racing two DELETEs of the same record."""
    tally = _Tally()
    for round_ in range(ROUNDS):
        with httpx.Client(base_url=server, headers=keys.admin) as http:
            controller = http.post(
                "/v1/controllers", json={"name": f"c{round_}", "address": "loop://"}
            ).json()
            profile = http.post("/v1/camera-profiles", json={**PIXEL_FRONT, "name": f"p{round_}"}).json()
        targets = [(f"/v1/controllers/{controller['id']}", {"address": "loop://"}),
                   (f"/v1/camera-profiles/{profile['id']}", {"row_time_us": 11.0})]  # fmt: skip
        patched = [threading.Event(), threading.Event()]
        work = [
            partial(_patch_until_gone, server, keys, targets[i % 2], tally, patched[i % 2]) for i in range(6)
        ]
        work += [
            partial(_delete_when_written, server, keys, targets[i % 2][0], tally, patched[i % 2])
            for i in range(4)
        ]
        _run_together(len(work), lambda i, work=work: work[i]())
    assert tally.statuses() <= RACE_STATUSES, tally.counts
    assert tally.counts[("DELETE record", 204)] == tally.counts[("DELETE record", 404)] == 2 * ROUNDS, (
        tally.counts
    )
