"""Ids end to end: every id the API admits (1 … 2**53 - 1, the I-JSON range) is a 404 when unknown, never a 500.

PostgreSQL used to answer any id from 2**31 on with "integer out of range" (32-bit columns); the columns
are 64-bit now, and ids past 2**53 - 1 are refused at the boundary (422) before they reach a driver.
"""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from app.persistence.models import Controller, Led, Venue
from app.persistence.session import make_session_factory, session_scope
from tests.helpers.api import PIXEL_FRONT, assert_problem, led
from tests.helpers.database import Database, Keys

#: ids the API admits but no record has: past 32 bits, past float precision, the 64-bit maximum
UNKNOWN_IDS = [2**31, 2**40, 2**53 - 1]
#: ids past 64 bits: refused as input
TOO_BIG_IDS = [2**53, 2**63 - 1, 2**63, 2**64, 10**30]

#: (method, path template, body): every route that addresses a record by id; {id} is the id under test
ITEM_ROUTES: list[tuple[str, str, dict[str, Any] | None]] = [
    ("GET", "/v1/venues/{id}", None),
    ("PATCH", "/v1/venues/{id}", {"description": "renamed"}),
    ("DELETE", "/v1/venues/{id}", None),
    ("GET", "/v1/venues/{id}/leds", None),
    ("POST", "/v1/venues/{id}/leds", led(1, 1, 9)),
    ("GET", "/v1/venues/{id}/paths", None),
    ("GET", "/v1/venues/{venue}/leds/{id}", None),
    ("PATCH", "/v1/venues/{venue}/leds/{id}", {"label": "renamed"}),
    ("DELETE", "/v1/venues/{venue}/leds/{id}", None),
    ("GET", "/v1/controllers/{id}", None),
    ("PATCH", "/v1/controllers/{id}", {"name": "renamed"}),
    ("DELETE", "/v1/controllers/{id}", None),
    ("GET", "/v1/camera-profiles/{id}", None),
    ("PATCH", "/v1/camera-profiles/{id}", {"name": "renamed"}),
    ("DELETE", "/v1/camera-profiles/{id}", None),
    ("GET", "/v1/stereo-rigs/{id}", None),
    ("PATCH", "/v1/stereo-rigs/{id}", {"name": "renamed"}),
    ("DELETE", "/v1/stereo-rigs/{id}", None),
]


def _answers(client: TestClient, keys: Keys, venue_id: int, ids: list[int]) -> list[tuple[str, int, Any]]:
    """``(request, status, response)`` for every item route called with every id in ``ids``."""
    answers = []
    for method, template, body in ITEM_ROUTES:
        for record_id in ids:
            path = template.format(id=record_id, venue=venue_id)
            response = client.request(method, path, json=body, headers=keys.admin)
            answers.append((f"{method} {path}", record_id, response))
    return answers


def test_an_unknown_64_bit_id_is_404_on_every_route(
    client: TestClient, keys: Keys, venue: dict[str, Any]
) -> None:
    wrong = []
    for request, record_id, response in _answers(client, keys, venue["id"], UNKNOWN_IDS):
        if response.status_code != 404 or str(record_id) not in response.json().get("detail", ""):
            wrong.append(f"{request}: {response.status_code} {response.text[:200]}")
        else:
            assert_problem(response, 404)
    assert wrong == []


def test_an_id_past_64_bits_is_422_on_every_route(
    client: TestClient, keys: Keys, venue: dict[str, Any]
) -> None:
    wrong = []
    for request, _, response in _answers(client, keys, venue["id"], TOO_BIG_IDS):
        if response.status_code != 422 or not response.json().get("errors"):
            wrong.append(f"{request}: {response.status_code} {response.text[:200]}")
        else:
            assert_problem(response, 422)
    assert wrong == []


@pytest.mark.parametrize("record_id", UNKNOWN_IDS)
def test_an_unknown_64_bit_id_inside_a_body_is_a_4xx(
    client: TestClient, keys: Keys, venue: dict[str, Any], record_id: int
) -> None:
    """References to other records (an LED's controller, a rig's cameras) with big unknown ids."""
    url = f"/v1/venues/{venue['id']}/leds"
    response = client.post(url, json=led(1, 1, 30, controller_id=record_id, channel=1), headers=keys.admin)
    assert 400 <= response.status_code < 500, response.text
    assert_problem(response, response.status_code)
    camera = client.post("/v1/camera-profiles", json=PIXEL_FRONT, headers=keys.admin).json()
    rig = {"name": "rig", "left_camera_id": camera["id"], "right_camera_id": record_id,
           "t_right_left_m": [0.1, 0, 0]}  # fmt: skip
    response = client.post("/v1/stereo-rigs", json=rig, headers=keys.admin)
    assert 400 <= response.status_code < 500, response.text
    assert_problem(response, response.status_code)


@pytest.mark.parametrize("record_id", TOO_BIG_IDS)
def test_an_id_past_64_bits_inside_a_body_is_422(
    client: TestClient, keys: Keys, venue: dict[str, Any], record_id: int
) -> None:
    url = f"/v1/venues/{venue['id']}/leds"
    response = client.post(url, json=led(1, 1, 31, controller_id=record_id, channel=1), headers=keys.admin)
    problem = assert_problem(response, 422)
    assert problem["errors"][0]["location"][-1] == "controller_id"


def test_records_with_ids_past_32_bits_are_served_in_full(
    client: TestClient, keys: Keys, database: Database
) -> None:
    """Ids at 2**40, 2**52 + 1 and 2**53 - 1 stored in the database: read, changed and deleted exactly."""
    venue_id, led_id, controller_id = 2**52 + 1, 2**53 - 1, 2**40
    with session_scope(make_session_factory(database.engine)) as session:
        session.add(Venue(id=venue_id, name="big", size_x_m=3.0, size_y_m=3.0, size_z_m=3.0))
        session.add(Controller(id=controller_id, name="box", address="loop://"))
        session.flush()
        session.add(
            Led(id=led_id, venue_id=venue_id, x_m=1.0, y_m=1.0, z_m=2.0, diameter_m=0.1,
                beacon_scheme="manchester", beacon_value=7)
        )  # fmt: skip
        session.commit()

    read = client.get(f"/v1/venues/{venue_id}", headers=keys.viewer)
    assert read.status_code == 200, read.text
    assert read.json()["id"] == venue_id and read.json()["led_count"] == 1
    led_url = f"/v1/venues/{venue_id}/leds/{led_id}"
    wired = client.patch(led_url, json={"controller_id": controller_id, "channel": 3}, headers=keys.admin)
    assert wired.status_code == 200, wired.text
    assert (wired.json()["id"], wired.json()["venue_id"], wired.json()["controller_id"]) == (
        led_id, venue_id, controller_id
    )  # fmt: skip
    listed = client.get(f"/v1/venues/{venue_id}/leds?format=csv", headers=keys.viewer)
    assert f",{controller_id},3" in listed.text
    assert client.get(f"/v1/controllers/{controller_id}", headers=keys.admin).json()["led_count"] == 1

    assert client.delete(led_url, headers=keys.admin).status_code == 204
    assert client.delete(f"/v1/venues/{venue_id}", headers=keys.admin).status_code == 204
    with session_scope(make_session_factory(database.engine)) as session:
        assert session.scalars(select(Led)).all() == []
        assert session.get(Venue, venue_id) is None
