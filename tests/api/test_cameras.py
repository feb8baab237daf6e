"""Camera profiles and stereo rigs."""

from __future__ import annotations

from fastapi.testclient import TestClient

from tests.helpers.api import PIXEL_FRONT, assert_problem
from tests.helpers.database import Keys


def test_camera_profile_crud(client: TestClient, keys: Keys) -> None:
    created = client.post("/v1/camera-profiles", json=PIXEL_FRONT, headers=keys.admin)
    assert created.status_code == 201, created.text
    profile = created.json()
    assert profile["mirrored"] is True and profile["readout_axis"] == "rows"
    assert client.get(f"/v1/camera-profiles/{profile['id']}", headers=keys.viewer).json()["fx_px"] == 2600
    patched = client.patch(
        f"/v1/camera-profiles/{profile['id']}", json={"row_time_us": 12.5}, headers=keys.admin
    )
    assert patched.json()["row_time_us"] == 12.5
    assert client.delete(f"/v1/camera-profiles/{profile['id']}", headers=keys.admin).status_code == 204


def test_default_rotation_is_the_rear_camera(client: TestClient, keys: Keys) -> None:
    body = {k: v for k, v in PIXEL_FRONT.items() if k != "R_device_cam"}
    profile = client.post("/v1/camera-profiles", json=body, headers=keys.admin).json()
    assert profile["R_device_cam"] == [[1, 0, 0], [0, -1, 0], [0, 0, -1]]


def test_bad_camera_profiles_are_422(client: TestClient, keys: Keys) -> None:
    bad = [
        {"R_device_cam": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]},  # a reflection
        {"R_device_cam": [[2, 0, 0], [0, 1, 0], [0, 0, 1]]},  # not orthonormal
        {"R_device_cam": [[1, 0], [0, 1]]},
        {"distortion": [0.1, 0.2, 0.3]},
        {"cx_px": 5000},
        {"fx_px": -1},
        {"row_time_us": 0},
        {"readout_axis": "diagonal"},
    ]
    for change in bad:
        assert_problem(
            client.post("/v1/camera-profiles", json={**PIXEL_FRONT, **change}, headers=keys.admin), 422
        )
    assert client.get("/v1/camera-profiles", headers=keys.viewer).json()["total"] == 0
    profile = client.post("/v1/camera-profiles", json=PIXEL_FRONT, headers=keys.admin).json()
    assert_problem(
        client.patch(f"/v1/camera-profiles/{profile['id']}", json={"cx_px": 9000}, headers=keys.admin), 422
    )
    assert client.get(f"/v1/camera-profiles/{profile['id']}", headers=keys.viewer).json()["cx_px"] == 1224


def test_stereo_rig_references_existing_profiles(client: TestClient, keys: Keys) -> None:
    left = client.post("/v1/camera-profiles", json={**PIXEL_FRONT, "name": "left"}, headers=keys.admin).json()
    right = client.post(
        "/v1/camera-profiles", json={**PIXEL_FRONT, "name": "right"}, headers=keys.admin
    ).json()
    rig_body = {
        "name": "robot",
        "left_camera_id": left["id"],
        "right_camera_id": right["id"],
        "t_right_left_m": [-0.17, 0, 0],
    }
    rig = client.post("/v1/stereo-rigs", json=rig_body, headers=keys.admin)
    assert rig.status_code == 201, rig.text
    assert rig.json()["R_imu_rig"] == [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    assert_problem(
        client.post(
            "/v1/stereo-rigs", json={**rig_body, "name": "r2", "right_camera_id": 999}, headers=keys.admin
        ),
        422,
        "999",
    )
    assert_problem(
        client.post(
            "/v1/stereo-rigs",
            json={**rig_body, "name": "r3", "t_right_left_m": [0, 0, 0]},
            headers=keys.admin,
        ),
        422,
    )
    assert_problem(
        client.post(
            "/v1/stereo-rigs",
            json={**rig_body, "name": "r4", "right_camera_id": left["id"]},
            headers=keys.admin,
        ),
        422,
    )
    # a profile in use by a rig cannot be deleted
    assert_problem(client.delete(f"/v1/camera-profiles/{left['id']}", headers=keys.admin), 409, "stereo rig")
    assert client.delete(f"/v1/stereo-rigs/{rig.json()['id']}", headers=keys.admin).status_code == 204
    assert client.delete(f"/v1/camera-profiles/{left['id']}", headers=keys.admin).status_code == 204
