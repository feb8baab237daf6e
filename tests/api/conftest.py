"""API-test fixtures: a venue with a small LED map."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient

from tests.helpers.api import led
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
