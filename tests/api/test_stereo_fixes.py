"""Stereo fixes over HTTP: a simulated pair of Paper B's rig posted as PNGs gives the true position; bad
pairs (sizes, synchronisation, attitude) are clear 422 problems."""

from __future__ import annotations

import json
from typing import Any

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.algorithms import geometry
from app.algorithms.stereo.rig import paper_b_rig
from app.simulation import stereo as stereo_sim
from tests.helpers.database import Keys

RIG = paper_b_rig(1280, 720)
LEDS = stereo_sim.paper_b_pair_leds()
#: 2 cm: twice the 95th percentile of the dual-LED 3-D error on this grid (`vlp bench stereo`, ~1 cm)
TOLERANCE_M = 0.02


def _png(image: np.ndarray) -> bytes:
    return cv2.imencode(".png", image)[1].tobytes()


@pytest.fixture
def rig_venue(client: TestClient, keys: Keys) -> tuple[int, int]:
    venue = client.post("/v1/venues", json={"name": "corridor", "size_x_m": 12, "size_y_m": 2.5, "size_z_m": 3.1},
                        headers=keys.admin).json()  # fmt: skip
    for led in LEDS:
        body = {"label": f"D{led.led_id}", "x_m": float(led.position_world_m[0]), "y_m": float(led.position_world_m[1]),
                "z_m": float(led.position_world_m[2]), "diameter_m": led.diameter_m,
                "beacon": {"scheme": led.beacon_scheme, "value": led.beacon_value}}  # fmt: skip
        assert client.post(f"/v1/venues/{venue['id']}/leds", json=body, headers=keys.admin).status_code == 201
    camera = RIG.left
    profile = {"width_px": camera.width_px, "height_px": camera.height_px, "fx_px": camera.fx_px,
               "fy_px": camera.fy_px, "cx_px": camera.cx_px, "cy_px": camera.cy_px, "distortion": [],
               "row_time_us": stereo_sim.DEFAULT_ROW_TIME_S * 1e6, "exposure_us": stereo_sim.DEFAULT_EXPOSURE_S * 1e6}  # fmt: skip
    ids = []
    for side in ("left", "right"):
        created = client.post(
            "/v1/camera-profiles", json={"name": f"rig {side}", **profile}, headers=keys.admin
        )
        assert created.status_code == 201, created.text
        ids.append(created.json()["id"])
    rig = client.post("/v1/stereo-rigs", json={
        "name": "paper b", "left_camera_id": ids[0], "right_camera_id": ids[1], "R_right_left": np.eye(3).tolist(),
        "t_right_left_m": RIG.t_right_left_m.tolist(), "R_imu_rig": RIG.R_imu_rig.tolist(), "max_sync_skew_ms": 2.0,
    }, headers=keys.admin)  # fmt: skip
    assert rig.status_code == 201, rig.text
    return venue["id"], rig.json()["id"]


def _post(
    client: TestClient, keys: Keys, venue_id: int, left: bytes, right: bytes, params: dict[str, Any]
) -> Any:
    return client.post(
        f"/v1/venues/{venue_id}/fixes/stereo",
        files={"left": ("left.png", left, "image/png"), "right": ("right.png", right, "image/png")},
        data={"params": json.dumps(params)},
        headers=keys.device,
    )


@pytest.mark.parametrize("method", ["ours", "paper_b"])
def test_a_simulated_pair_gives_the_true_position_and_heading(
    client: TestClient, keys: Keys, rig_venue: tuple[int, int], method: str
) -> None:
    venue_id, rig_id = rig_venue
    truth = np.array([1.4, 1.1, stereo_sim.PAPER_B_RIG_HEIGHT_M])
    pose = stereo_sim.StereoPose(truth, heading_deg=30.0)
    pair = stereo_sim.simulate_stereo_pair(RIG, LEDS, pose, rng=np.random.default_rng(7))
    params = {"stereo_rig_id": rig_id, "imu": {"heading_deg": 33.0, "pitch_deg": 0.0, "roll_deg": 0.0},
              "heard_beacons": [{"scheme": "manchester", "value": 1}, {"scheme": "manchester", "value": 2}],
              "method": method, "left_timestamp_s": 100.0, "right_timestamp_s": 100.001}  # fmt: skip
    response = _post(client, keys, venue_id, _png(pair.left.image), _png(pair.right.image), params)
    assert response.status_code == 200, response.text
    fix = response.json()
    position = fix["position"]
    assert position is not None, fix["no_fix_reason"]
    error = np.array([position["x_m"], position["y_m"], position["z_m"]]) - truth
    assert float(np.linalg.norm(error)) < TOLERANCE_M
    # the compass said 33°; the lamps correct it to the true 30° (a 0.6 m pair: ~0.5°)
    assert abs(geometry.angle_diff_deg(fix["heading_deg"], 30.0)) < 1.0
    used = [led for led in fix["leds"] if led["used"]]
    assert len(used) == 2 and all(led["right_pixel_u_px"] is not None for led in used)
    assert fix["modality"] == "stereo" and fix["method"] == f"stereo_{method}"


def test_bad_pairs_are_clear_problems(client: TestClient, keys: Keys, rig_venue: tuple[int, int]) -> None:
    venue_id, rig_id = rig_venue
    pose = stereo_sim.StereoPose(np.array([1.5, 1.25, 0.5]))
    pair = stereo_sim.simulate_stereo_pair(RIG, LEDS, pose, rng=np.random.default_rng(8))
    left, right = _png(pair.left.image), _png(pair.right.image)
    params = {"stereo_rig_id": rig_id, "imu": {"heading_deg": 0.0, "pitch_deg": 0.0, "roll_deg": 0.0}}

    def problem(response: Any, status: int, text: str) -> None:
        assert response.status_code == status, response.text
        assert response.headers["content-type"] == "application/problem+json"
        assert text in json.dumps(response.json(), ensure_ascii=False)

    small = _png(cv2.resize(pair.right.image, (640, 360)))
    problem(_post(client, keys, venue_id, left, small, params), 422, "a stereo pair's frames have the sizes")
    both_small = _png(cv2.resize(pair.left.image, (640, 360)))
    problem(_post(client, keys, venue_id, both_small, small, params), 422, "calibrated at 1280×720")
    skewed = {**params, "left_timestamp_s": 10.0, "right_timestamp_s": 10.01}
    problem(_post(client, keys, venue_id, left, right, skewed), 422, "10.0 ms apart")
    one_stamp = {**params, "left_timestamp_s": 10.0}
    problem(_post(client, keys, venue_id, left, right, one_stamp), 422, "give both left_timestamp_s")
    nan = json.dumps(params).replace('"pitch_deg": 0.0', '"pitch_deg": NaN')
    response = client.post(f"/v1/venues/{venue_id}/fixes/stereo", headers=keys.device, data={"params": nan},
                           files={"left": ("l.png", left, "image/png"), "right": ("r.png", right, "image/png")})  # fmt: skip
    assert response.status_code == 422
    problem(_post(client, keys, venue_id, b"not an image", right, params), 422, "")
    problem(_post(client, keys, venue_id, left, right, {**params, "stereo_rig_id": 999999}), 404, "999999")
    # no beacon heard: the lamps' stripes are decoded (the rig's profiles give the row time) and name them
    decoded = _post(client, keys, venue_id, left, right, params).json()
    assert decoded["position"] is not None, decoded["no_fix_reason"]
    position = np.array([decoded["position"][axis] for axis in ("x_m", "y_m", "z_m")])
    assert float(np.linalg.norm(position - pose.position_m)) < TOLERANCE_M
    # a frame pair in which nothing is identified is an honest no-fix (here: frames of a dark ceiling)
    dark = _png(np.zeros_like(pair.left.image))
    nothing = _post(client, keys, venue_id, dark, dark, params).json()
    assert nothing["position"] is None and "no identified lamp" in nothing["no_fix_reason"]


def test_stereo_pairs_on_a_device_stream(client: TestClient, keys: Keys, rig_venue: tuple[int, int]) -> None:
    venue_id, rig_id = rig_venue
    truth = np.array([1.6, 1.3, stereo_sim.PAPER_B_RIG_HEIGHT_M])
    pair = stereo_sim.simulate_stereo_pair(RIG, LEDS, stereo_sim.StereoPose(truth, heading_deg=10.0),
                                           rng=np.random.default_rng(9))  # fmt: skip
    left, right = _png(pair.left.image), _png(pair.right.image)
    heard = [{"scheme": "manchester", "value": 1}, {"scheme": "manchester", "value": 2}]
    params = {
        "stereo_rig_id": rig_id,
        "imu": {"heading_deg": 12.0, "pitch_deg": 0.0, "roll_deg": 0.0},
        "heard_beacons": heard,
    }
    with client.websocket_connect(
        f"/v1/venues/{venue_id}/stream?device_id=robot-9", headers=keys.device
    ) as ws:
        ws.send_json({"type": "stereo", "params": params, "left_bytes": len(left)})
        ws.send_bytes(left + right)
        reply = ws.receive_json()
        assert reply["type"] == "fix", reply
        position = np.array([reply["fix"]["position"][axis] for axis in ("x_m", "y_m", "z_m")])
        assert float(np.linalg.norm(position - truth)) < TOLERANCE_M
        assert reply["location"]["provider_id"] == "robot-9"
        ws.send_json({"type": "stereo", "params": params, "left_bytes": len(left) + len(right)})
        ws.send_bytes(left + right)
        assert "left_bytes" in ws.receive_json()["detail"]
