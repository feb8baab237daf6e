"""Transmitter-controller records."""

from __future__ import annotations

from fastapi.testclient import TestClient

from tests.helpers.api import assert_problem, led, snapshot
from tests.helpers.database import Keys


def test_controller_crud(client: TestClient, keys: Keys) -> None:
    created = client.post(
        "/v1/controllers",
        json={"name": "ceiling A", "address": "socket://127.0.0.1:4001", "settings": {"timeout_s": 1}},
        headers=keys.admin,
    )
    assert created.status_code == 201, created.text
    controller = created.json()
    assert controller["led_count"] == 0
    patched = client.patch(
        f"/v1/controllers/{controller['id']}", json={"address": "/dev/ttyUSB0"}, headers=keys.admin
    )
    assert patched.json()["address"] == "/dev/ttyUSB0"
    assert client.get("/v1/controllers", headers=keys.admin).json()["total"] == 1
    assert client.delete(f"/v1/controllers/{controller['id']}", headers=keys.admin).status_code == 204
    assert_problem(client.get(f"/v1/controllers/{controller['id']}", headers=keys.admin), 404)


def test_bad_addresses_are_422(client: TestClient, keys: Keys) -> None:
    for address in ("http://example.com", "socket://host", "", "rm -rf /", "socket://h:99999999"):
        response = client.post("/v1/controllers", json={"name": "c", "address": address}, headers=keys.admin)
        assert_problem(response, 422)
    assert client.get("/v1/controllers", headers=keys.admin).json()["total"] == 0


def test_controller_in_use_cannot_be_deleted(client: TestClient, keys: Keys, venue: dict) -> None:
    controller = client.post(
        "/v1/controllers", json={"name": "c", "address": "loop://"}, headers=keys.admin
    ).json()
    wired = client.post(
        f"/v1/venues/{venue['id']}/leds",
        json=led(2, 2, 20, controller_id=controller["id"], channel=0),
        headers=keys.admin,
    )
    assert wired.status_code == 201, wired.text
    assert client.get(f"/v1/controllers/{controller['id']}", headers=keys.admin).json()["led_count"] == 1
    before = snapshot(client, keys, venue["id"])
    assert_problem(
        client.delete(f"/v1/controllers/{controller['id']}", headers=keys.admin), 409, "still drives"
    )
    # a second LED on the same channel of that controller is a conflict
    assert_problem(
        client.post(
            f"/v1/venues/{venue['id']}/leds",
            json=led(1, 2, 21, controller_id=controller["id"], channel=0),
            headers=keys.admin,
        ),
        409,
        "channel 0",
    )
    assert snapshot(client, keys, venue["id"]) == before


def test_duplicate_controller_name_is_409(client: TestClient, keys: Keys) -> None:
    client.post("/v1/controllers", json={"name": "c", "address": "loop://"}, headers=keys.admin)
    assert_problem(
        client.post("/v1/controllers", json={"name": "c", "address": "loop://"}, headers=keys.admin), 409
    )
