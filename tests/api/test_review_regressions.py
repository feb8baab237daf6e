"""Regressions for defects a review found: each test sends what a user could send and checks the answer."""

from __future__ import annotations

import json

from fastapi.testclient import TestClient

from app.config import Settings
from app.main import create_app
from tests.helpers.api import assert_problem, led, snapshot
from tests.helpers.database import Keys

HUGE = 10**30


def _venue(client: TestClient, keys: Keys, name: str = "hall") -> dict:
    response = client.post(
        "/v1/venues", json={"name": name, "size_x_m": 4, "size_y_m": 4, "size_z_m": 3}, headers=keys.admin
    )
    assert response.status_code == 201, response.text
    return response.json()


def _line_graph(x: float) -> dict:
    return {"nodes": [{"key": "a", "x_m": x, "y_m": 0.5}, {"key": "b", "x_m": x, "y_m": 2.5}],
            "edges": [{"from_key": "a", "to_key": "b"}]}  # fmt: skip


def test_routes_never_use_a_deleted_venues_graph(client: TestClient, keys: Keys) -> None:
    first = _venue(client, keys)
    assert (
        client.put(f"/v1/venues/{first['id']}/paths", json=_line_graph(0.5), headers=keys.admin).status_code
        == 200
    )
    body = {"from": {"x_m": 2.5, "y_m": 0.5}, "to": {"node": "b"}}
    assert client.post(f"/v1/venues/{first['id']}/routes", json=body, headers=keys.viewer).json()["success"]
    assert client.delete(f"/v1/venues/{first['id']}", headers=keys.admin).status_code == 204
    second = _venue(client, keys)  # may reuse the id, and its map version starts again
    assert (
        client.put(f"/v1/venues/{second['id']}/paths", json=_line_graph(2.5), headers=keys.admin).status_code
        == 200
    )
    route = client.post(f"/v1/venues/{second['id']}/routes", json=body, headers=keys.viewer).json()
    assert route["waypoints"] == [[2.5, 0.5], [2.5, 2.5]] and abs(route["length_m"] - 2.0) < 1e-9


def test_venue_cannot_shrink_below_its_paths(client: TestClient, keys: Keys) -> None:
    venue = _venue(client, keys)
    client.put(f"/v1/venues/{venue['id']}/paths", json=_line_graph(3.0), headers=keys.admin)
    assert_problem(
        client.patch(f"/v1/venues/{venue['id']}", json={"size_x_m": 2.0}, headers=keys.admin),
        409,  # a conflict with the stored path graph (see update_venue)
        "path node",
    )
    assert client.get(f"/v1/venues/{venue['id']}", headers=keys.viewer).json()["size_x_m"] == 4


def test_huge_ids_are_422_not_500(client: TestClient, keys: Keys) -> None:
    venue = _venue(client, keys)
    for url in (f"/v1/venues/{HUGE}", f"/v1/controllers/{HUGE}", f"/v1/camera-profiles/{HUGE}",
                f"/v1/stereo-rigs/{HUGE}", f"/v1/venues/{venue['id']}/leds/{HUGE}"):  # fmt: skip
        assert_problem(client.get(url, headers=keys.admin), 422)
    assert_problem(client.get(f"/v1/venues?offset={2**63}", headers=keys.viewer), 422)
    assert_problem(
        client.post(
            f"/v1/venues/{venue['id']}/leds",
            json=led(1, 1, 1, z_m=2.0, controller_id=HUGE),
            headers=keys.admin,
        ),
        422,
    )
    route = {"from": {"x_m": 1, "y_m": 1}, "to": {"led_id": HUGE}}
    assert_problem(client.post(f"/v1/venues/{venue['id']}/routes", json=route, headers=keys.viewer), 422)


def test_pd_inputs_that_used_to_crash(client: TestClient, keys: Keys) -> None:
    venue = _venue(client, keys)
    url = f"/v1/venues/{venue['id']}/fixes/pd"
    assert_problem(client.post(url, json={"measurements": []}, headers=keys.device), 422)
    client.put(f"/v1/venues/{venue['id']}/leds", json=[led(0.5, 0.5, 1, z_m=3.0, tx_power_w=5, cdma_code_index=0),
               led(3.5, 0.5, 2, z_m=3.0, tx_power_w=5, cdma_code_index=1), led(2, 3.5, 3, z_m=3.0, tx_power_w=5, cdma_code_index=2)],
               headers={**keys.admin, "If-Match": "*"})  # fmt: skip
    dark = {
        "samples": {"sample_rate_hz": 40000, "chip_rate_hz": 10000, "values": [0.0] * 640, "code_length": 8}
    }
    assert_problem(client.post(url, json=dark, headers=keys.device), 422, "no usable LED signal")
    assert_problem(
        client.post(
            url, json={**dark, "samples": {**dark["samples"], "chip_rate_hz": 1e-300}}, headers=keys.device
        ),
        422,
    )
    measurements = [{"led_id": 1, "power": 1e-6}, {"led_id": 2, "power": 1e-6}, {"led_id": 3, "power": 1e-6}]
    assert_problem(
        client.post(
            url, json={"measurements": measurements, "solver": "immune", "seed": -1}, headers=keys.device
        ),
        422,
    )
    assert_problem(
        client.post(
            url,
            json={"measurements": measurements, "receiver": {"concentrator_index": 0.5}},
            headers=keys.device,
        ),
        422,
    )


def test_inline_camera_is_checked_like_a_profile(client: TestClient, keys: Keys) -> None:
    venue = _venue(client, keys)
    camera = {
        "width_px": 640,
        "height_px": 480,
        "fx_px": 500,
        "fy_px": 500,
        "cx_px": 320,
        "cy_px": 240,
        "row_time_us": 20,
    }
    for bad in ({"distortion": [1, 2, 3]}, {"cx_px": -1e9}):
        response = client.post(
            f"/v1/venues/{venue['id']}/fixes/camera", files={"frame": ("f.png", b"\x89PNG", "image/png")},
            data={"params": json.dumps({"camera": {**camera, **bad}})}, headers=keys.device,
        )  # fmt: skip
        assert_problem(response, 422)


def test_led_patch_follows_the_post_rules(client: TestClient, keys: Keys, venue: dict) -> None:
    before = snapshot(client, keys, venue["id"])
    led_id = before[2]["leds"][0]["id"]
    url = f"/v1/venues/{venue['id']}/leds/{led_id}"
    assert_problem(client.patch(url, json={"channel": 5}, headers=keys.admin), 422, "controller_id")
    assert_problem(
        client.patch(url, json={"lambertian_order": 2, "half_power_angle_deg": 30}, headers=keys.admin), 422
    )
    assert client.patch(url, json={}, headers=keys.admin).status_code == 200
    assert snapshot(client, keys, venue["id"]) == before  # a no-op PATCH keeps the ETag


def test_stereo_rig_patch_keeps_a_baseline(client: TestClient, keys: Keys) -> None:
    from tests.helpers.api import PIXEL_FRONT

    left = client.post("/v1/camera-profiles", json={**PIXEL_FRONT, "name": "l"}, headers=keys.admin).json()
    right = client.post("/v1/camera-profiles", json={**PIXEL_FRONT, "name": "r"}, headers=keys.admin).json()
    rig = client.post("/v1/stereo-rigs", json={"name": "rig", "left_camera_id": left["id"], "right_camera_id": right["id"],
                                               "t_right_left_m": [-0.17, 0, 0]}, headers=keys.admin).json()  # fmt: skip
    assert_problem(
        client.patch(f"/v1/stereo-rigs/{rig['id']}", json={"t_right_left_m": [0, 0, 0]}, headers=keys.admin),
        422,
    )


def test_multipart_does_not_lift_the_body_limit_elsewhere(settings: Settings, keys: Keys) -> None:
    with TestClient(create_app(settings.model_copy(update={"max_body_bytes": 10_000}))) as small:
        response = small.post("/v1/venues", files={"x": ("x", b"0" * 40_000)}, headers=keys.admin)
    assert_problem(response, 413)


def test_csv_with_a_repeated_column_or_underscored_numbers(
    client: TestClient, keys: Keys, venue: dict
) -> None:
    before = snapshot(client, keys, venue["id"])
    headers = {**keys.admin, "content-type": "text/csv", "If-Match": before[0]}
    repeated = "label,x_m,x_m,y_m,z_m,diameter_m,beacon_value\nA,1,3,1,2.65,0.2,1\n"
    assert_problem(
        client.put(f"/v1/venues/{venue['id']}/leds", content=repeated, headers=headers), 422, "more than once"
    )
    underscored = "x_m,y_m,z_m,diameter_m,beacon_value\n1,1,2.65,0.2,1_0\n"
    assert_problem(
        client.put(f"/v1/venues/{venue['id']}/leds", content=underscored, headers=headers),
        422,
        "beacon_value",
    )
    assert snapshot(client, keys, venue["id"]) == before


def test_weak_etags_never_satisfy_if_match(client: TestClient, keys: Keys, venue: dict) -> None:
    before = snapshot(client, keys, venue["id"])
    weak = "W/" + before[0]
    assert_problem(
        client.put(
            f"/v1/venues/{venue['id']}/leds", json=[led(1, 1, 1)], headers={**keys.admin, "If-Match": weak}
        ),
        412,
    )
    cached = client.get(f"/v1/venues/{venue['id']}/leds", headers={**keys.viewer, "If-None-Match": "*"})
    assert cached.status_code == 304


def test_patching_a_wired_led_does_not_conflict_with_itself(
    client: TestClient, keys: Keys, venue: dict
) -> None:
    controller = client.post(
        "/v1/controllers", json={"name": "c", "address": "loop://"}, headers=keys.admin
    ).json()
    wired = client.post(
        f"/v1/venues/{venue['id']}/leds",
        json=led(2, 2, 20, controller_id=controller["id"], channel=3),
        headers=keys.admin,
    ).json()
    renamed = client.patch(
        f"/v1/venues/{venue['id']}/leds/{wired['id']}", json={"label": "door"}, headers=keys.admin
    )
    assert renamed.status_code == 200, renamed.text
    assert renamed.json()["label"] == "door" and renamed.json()["channel"] == 3
