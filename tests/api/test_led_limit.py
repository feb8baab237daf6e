"""``VLP_MAX_LEDS_PER_VENUE``: a map longer than the limit is 422, adding to a full venue is 409."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient

from app.config import Settings
from app.main import create_app
from tests.helpers.api import assert_problem, led, snapshot
from tests.helpers.database import Keys

LIMIT = 3


@pytest.fixture
def small(settings: Settings) -> Iterator[TestClient]:
    """A service whose venues may hold at most three LEDs."""
    with TestClient(create_app(settings.model_copy(update={"max_leds_per_venue": LIMIT}))) as client:
        yield client


@pytest.fixture
def lab(small: TestClient, keys: Keys) -> dict:
    venue = small.post(
        "/v1/venues", json={"name": "lab", "size_x_m": 3, "size_y_m": 3, "size_z_m": 3}, headers=keys.admin
    )
    assert venue.status_code == 201, venue.text
    return venue.json()


def _leds(count: int) -> list[dict]:
    return [led(0.1 + 0.2 * i, 1.0, i, z_m=2.5) for i in range(count)]


def test_whole_map_up_to_the_limit_is_stored_one_more_is_422(
    small: TestClient, keys: Keys, lab: dict
) -> None:
    url = f"/v1/venues/{lab['id']}/leds"
    full = small.put(url, json=_leds(LIMIT), headers={**keys.admin, "If-Match": "*"})
    assert full.status_code == 200 and len(full.json()["leds"]) == LIMIT
    before = snapshot(small, keys, lab["id"])
    for body in (_leds(LIMIT + 1), {"leds": _leds(LIMIT + 5)}):
        problem = assert_problem(
            small.put(url, json=body, headers={**keys.admin, "If-Match": "*"}), 422, "VLP_MAX_LEDS_PER_VENUE"
        )
        assert f"more than {LIMIT} LEDs" in problem["detail"] and problem["max_leds_per_venue"] == LIMIT
    assert snapshot(small, keys, lab["id"]) == before


def test_csv_over_the_limit_is_422(small: TestClient, keys: Keys, lab: dict) -> None:
    url = f"/v1/venues/{lab['id']}/leds"
    before = snapshot(small, keys, lab["id"])
    rows = "".join(f"{0.1 + 0.2 * i},1,2.5,0.2,{i}\n" for i in range(LIMIT + 2))
    body = "x_m,y_m,z_m,diameter_m,beacon_value\n" + rows
    headers = {**keys.admin, "content-type": "text/csv", "If-Match": "*"}
    problem = assert_problem(small.put(url, content=body, headers=headers), 422, f"more than {LIMIT} LEDs")
    assert "VLP_MAX_LEDS_PER_VENUE" in problem["detail"] and f"venue {lab['id']}" in problem["detail"]
    assert snapshot(small, keys, lab["id"]) == before
    exactly = "x_m,y_m,z_m,diameter_m,beacon_value\n" + "".join(
        f"{0.1 + 0.2 * i},1,2.5,0.2,{i}\n" for i in range(LIMIT)
    )
    assert small.put(url, content=exactly, headers=headers).status_code == 200


def test_adding_an_led_to_a_full_venue_is_409(small: TestClient, keys: Keys, lab: dict) -> None:
    url = f"/v1/venues/{lab['id']}/leds"
    for i in range(LIMIT):
        assert small.post(url, json=_leds(LIMIT)[i], headers=keys.admin).status_code == 201
    before = snapshot(small, keys, lab["id"])
    problem = assert_problem(
        small.post(url, json=led(2.5, 2.5, 99, z_m=2.5), headers=keys.admin), 409, f"limit of {LIMIT}"
    )
    assert "VLP_MAX_LEDS_PER_VENUE" in problem["detail"] and problem["max_leds_per_venue"] == LIMIT
    assert snapshot(small, keys, lab["id"]) == before  # not even the map version moved
    # after a delete there is room again
    first = before[2]["leds"][0]["id"]
    assert small.delete(f"{url}/{first}", headers=keys.admin).status_code == 204
    assert small.post(url, json=led(2.5, 2.5, 99, z_m=2.5), headers=keys.admin).status_code == 201


def test_the_default_limit_is_ten_thousand() -> None:
    assert Settings().max_leds_per_venue == 10_000
