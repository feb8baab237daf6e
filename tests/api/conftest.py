"""API-test helpers: a venue with a small LED map, and a snapshot to prove nothing changed."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient

from tests.conftest import Keys

PROBLEM_JSON = "application/problem+json"


def led(x: float, y: float, beacon: int, **extra: Any) -> dict[str, Any]:
    return {
        "x_m": x,
        "y_m": y,
        "z_m": 2.65,
        "diameter_m": 0.2,
        "beacon": {"scheme": "manchester", "value": beacon},
        **extra,
    }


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


def snapshot(client: TestClient, keys: Keys, venue_id: int) -> tuple[str, Any, Any]:
    """Everything stored about a venue: its record, its LED map and the map's ETag."""
    record = client.get(f"/v1/venues/{venue_id}", headers=keys.viewer).json()
    leds = client.get(f"/v1/venues/{venue_id}/leds", headers=keys.viewer)
    return leds.headers["etag"], record, leds.json()


def assert_problem(response: Any, status: int, detail_contains: str | None = None) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM_JSON)
    body = response.json()
    assert body["status"] == status
    assert body["type"].startswith("https://") and body["title"] and body["detail"]
    if detail_contains is not None:
        assert detail_contains in body["detail"], body["detail"]
    return body
