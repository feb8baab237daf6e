"""API-test helpers: LED bodies, a snapshot to prove nothing changed, problem+json checks, a camera profile."""

from __future__ import annotations

from typing import Any

from fastapi.testclient import TestClient

from tests.helpers.database import Keys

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


#: a real phone's front camera (sensor orientation, mirrored preview) as a camera-profile body
PIXEL_FRONT = {
    "name": "Pixel front",
    "width_px": 2448,
    "height_px": 3264,
    "fx_px": 2600,
    "fy_px": 2600,
    "cx_px": 1224,
    "cy_px": 1632,
    "distortion": [0.05, -0.02, 0, 0, 0],
    "row_time_us": 10.0,
    "exposure_us": 100,
    "R_device_cam": [[-1, 0, 0], [0, -1, 0], [0, 0, 1]],
    "mirrored": True,
}
