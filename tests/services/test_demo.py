"""The demo venues are the papers' rooms."""

from __future__ import annotations

from fastapi.testclient import TestClient

from app.persistence.session import make_session_factory, session_scope
from app.services.demo import load_demo
from tests.helpers.database import Database


def test_demo_loads_three_venues_and_keys_that_work(database: Database, client: TestClient) -> None:
    with session_scope(make_session_factory(database.engine)) as session:
        result = load_demo(session)
    assert len(result.venues_created) == 3 and set(result.keys) == {"admin", "device", "viewer"}
    venues = client.get("/v1/venues", headers={"X-API-Key": result.keys["viewer"]}).json()["items"]
    by_name = {v["name"]: v for v in venues}
    assert set(by_name) == {"Paper A room", "Paper B corridor", "Paper C room"}

    room_a = by_name["Paper A room"]
    assert (room_a["size_x_m"], room_a["size_y_m"], room_a["size_z_m"]) == (3.2, 3.0, 2.65)
    leds_a = client.get(
        f"/v1/venues/{room_a['id']}/leds", headers={"X-API-Key": result.keys["viewer"]}
    ).json()["leds"]
    assert len(leds_a) == 9 and all(l["diameter_m"] == 0.2 for l in leds_a)
    xs, ys = {l["x_m"] for l in leds_a}, {l["y_m"] for l in leds_a}
    assert {0.465, 1.484} <= xs and 1.578 in ys and len(xs) == 3 and len(ys) == 3
    led5 = next(l for l in leds_a if l["label"] == "LED 5")
    assert (led5["x_m"], led5["y_m"]) == (1.484, 1.578)

    corridor = by_name["Paper B corridor"]
    leds_b = client.get(
        f"/v1/venues/{corridor['id']}/leds", headers={"X-API-Key": result.keys["viewer"]}
    ).json()["leds"]
    assert all(l["z_m"] == 3.1 and l["diameter_m"] == 0.07 for l in leds_b)
    pairs = sorted(l["x_m"] for l in leds_b)
    assert abs((pairs[1] - pairs[0]) - 0.6) < 1e-9

    room_c = by_name["Paper C room"]
    leds_c = client.get(
        f"/v1/venues/{room_c['id']}/leds", headers={"X-API-Key": result.keys["viewer"]}
    ).json()["leds"]
    assert {(l["x_m"], l["y_m"], l["z_m"]) for l in leds_c} == {(0, 0, 4), (3, 0, 4), (3, 3, 4), (0, 3, 4)}
    assert all(l["tx_power_w"] == 5.0 and l["half_power_angle_deg"] == 60.0 for l in leds_c)
    assert sorted(l["cdma_code_index"] for l in leds_c) == [0, 1, 2, 3]


def test_demo_is_idempotent(database: Database) -> None:
    factory = make_session_factory(database.engine)
    with session_scope(factory) as session:
        load_demo(session, make_keys=False)
    with session_scope(factory) as session:
        again = load_demo(session, make_keys=False)
    assert again.venues_created == [] and len(again.venues_present) == 3
