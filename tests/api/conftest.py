"""API-test fixtures: a venue with a small LED map; the demo's Paper A room with a camera profile."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.persistence.session import make_session_factory, session_scope
from app.services.demo import load_demo
from tests.helpers.api import led
from tests.helpers.camera_api import profile_body
from tests.helpers.database import Keys


@pytest.fixture
def venue(client: TestClient, keys: Keys) -> dict[str, Any]:
    """A 3.2 × 3.0 × 2.65 m venue holding two LEDs."""
    response = client.post(
        "/v1/venues",
        json={"name": "lab", "size_x_m": 3.2, "size_y_m": 3.0, "size_z_m": 2.65},
        headers=keys.admin,
    )
    assert response.status_code == 201, response.text
    venue = response.json()
    put = client.put(
        f"/v1/venues/{venue['id']}/leds",
        json={"leds": [led(0.465, 0.578, 1, label="LED 1"), led(1.484, 1.578, 5, label="LED 5")]},
        headers={**keys.admin, "If-Match": "*"},
    )
    assert put.status_code == 200, put.text
    return venue


def _demo_venue(
    client: TestClient, keys: Keys, database: Any, name: str
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Load the demo venues into the test database; the named one and its LEDs, as the API lists them."""
    with session_scope(make_session_factory(database.engine)) as session:
        load_demo(session, make_keys=False)
    venues = client.get("/v1/venues", headers=keys.viewer).json()["items"]
    venue = next(v for v in venues if v["name"] == name)
    leds = client.get(f"/v1/venues/{venue['id']}/leds", headers=keys.viewer).json()["leds"]
    return venue, leds


@pytest.fixture
def room(client: TestClient, keys: Keys, database: Any) -> dict[str, Any]:
    """The demo's Paper A room and a 1080p front-camera profile (tests/helpers/camera_api.py)."""
    venue, leds = _demo_venue(client, keys, database, "Paper A room")
    profile = client.post("/v1/camera-profiles", json=profile_body(), headers=keys.admin)
    assert profile.status_code == 201, profile.text
    return {"venue": venue, "profile": profile.json(), "leds": {l["beacon"]["value"]: l for l in leds}}


@pytest.fixture
def room_c(client: TestClient, keys: Keys, database: Any) -> dict[str, Any]:
    """The demo's Paper C room: its venue and its LEDs, in the order of ``paper_c_leds()``."""
    venue, leds = _demo_venue(client, keys, database, "Paper C room")
    # the demo map lists the corners in the order of paper_c_leds(): (0,0), (3,0), (3,3), (0,3)
    assert [(l["x_m"], l["y_m"]) for l in leds] == [(0, 0), (3, 0), (3, 3), (0, 3)]
    return {"venue": venue, "leds": leds}
