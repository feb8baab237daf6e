"""solve_single: Paper A eqs 5–6, the flat-phone single-LED baseline."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.algorithms import geometry
from app.algorithms.camera.intrinsics import CameraIntrinsics, ImuAttitude
from app.algorithms.camera.results import LedObservation
from app.algorithms.camera.solve_single import solve_single
from tests.helpers.camera_poses import CAMERA_IDEAL, PAPER_A_LEDS, observe

LED5 = PAPER_A_LEDS[5]


@pytest.mark.parametrize("heading_deg", [0.0, 37.0, 90.0, 180.0, 271.5])
def test_single_is_exact_on_a_flat_phone(heading_deg):
    t = np.array([1.35, 1.45, 1.4])
    obs = [o for o in observe(t, heading_deg, 0.0, 0.0, CAMERA_IDEAL) if o.led_id == 5]
    assert obs
    est = solve_single(obs[0], CAMERA_IDEAL, ImuAttitude(heading_deg, 0.0, 0.0))
    assert est.success and est.method == "single"
    # 0.1 mm: on a flat phone without distortion eqs 5–6 are exact (the simulator fits an ellipse to
    # the projected outline's 180 points, which lie exactly on the image circle)
    np.testing.assert_allclose(est.position_world_m, t, atol=1e-4)
    assert est.heading_deg == pytest.approx(heading_deg)
    assert est.used_led_ids == (5,)


def test_single_sign_convention_of_the_front_camera():
    # heading 0, flat: image +u is venue −x and image +v is venue −y (front camera, module docstring);
    # so an LED imaged right of and below the centre lies to venue −x, −y of the phone
    cam = CAMERA_IDEAL
    obs = LedObservation(5, cam.cx_px + 100.0, cam.cy_px + 50.0, 100.0, LED5.copy(), 0.2)
    est = solve_single(obs, cam, ImuAttitude(0.0, 0.0, 0.0))
    # eq. 5: scale 0.2 m / 100 px = 2 mm/px → the phone is 0.2 m east and 0.1 m north of the LED
    np.testing.assert_allclose(est.position_world_m[:2], LED5[:2] + [0.2, 0.1], atol=1e-12)
    # distance = f·D/d = 1000 px · 0.2 m / 100 px = 2 m below the LED
    assert est.position_world_m[2] == pytest.approx(LED5[2] - 2.0)


def test_single_ignores_tilt_so_a_tilted_phone_errs_by_h_tan_tilt():
    t = np.array([1.40, 1.50, 1.15])  # 1.5 m below the ceiling
    pitch = 5.0
    (obs,) = [o for o in observe(t, 0.0, pitch, 0.0, CAMERA_IDEAL) if o.led_id == 5]
    est = solve_single(obs, CAMERA_IDEAL, ImuAttitude(0.0, pitch, 0.0))
    err = est.position_world_m - t
    # pitching the top edge up by 5° swings the image as if the LED were h·tan 5° ≈ 13 cm further
    # along venue +y; 1 cm slack for the tilt's effect on the apparent diameter (scale) and offset
    assert abs(np.hypot(*err[:2]) - 1.5 * math.tan(math.radians(pitch))) < 0.01


def test_single_without_heading_fails_with_reason():
    obs = LedObservation(5, 600.0, 500.0, 100.0, LED5.copy(), 0.2)
    est = solve_single(obs, CAMERA_IDEAL, ImuAttitude(None, 0.0, 0.0))
    assert not est.success and "heading" in est.reason


def test_single_needs_an_upward_camera():
    rear = CameraIntrinsics.from_pinhole(
        1000.0, 1000.0, 640.0, 480.0, width_px=1280, height_px=960, R_device_cam=geometry.R_DEVICE_REAR_CAMERA
    )
    obs = LedObservation(5, 600.0, 500.0, 100.0, LED5.copy(), 0.2)
    est = solve_single(obs, rear, ImuAttitude(0.0, 0.0, 0.0))
    assert not est.success and "front camera" in est.reason


def test_single_malformed_input_raises():
    good = LedObservation(5, 600.0, 500.0, 100.0, LED5.copy(), 0.2)
    with pytest.raises(ValueError, match="obs.v_px"):
        solve_single(
            LedObservation(5, 600.0, float("inf"), 100.0, LED5.copy(), 0.2),
            CAMERA_IDEAL,
            ImuAttitude(0, 0, 0),
        )
    with pytest.raises(ValueError, match="obs.diameter_m"):
        solve_single(
            LedObservation(5, 600.0, 500.0, 100.0, LED5.copy(), 0.0), CAMERA_IDEAL, ImuAttitude(0, 0, 0)
        )
    with pytest.raises(ValueError, match="imu"):
        solve_single(good, CAMERA_IDEAL, None)


def test_camera_intrinsics_validation():
    with pytest.raises(ValueError, match="distortion"):
        CameraIntrinsics.from_pinhole(
            1000, 1000, 640, 480, width_px=1280, height_px=960, distortion=[0.1, 0.2, 0.3]
        )
    with pytest.raises(ValueError, match="R_device_cam"):
        CameraIntrinsics.from_pinhole(
            1000, 1000, 640, 480, width_px=1280, height_px=960, R_device_cam=np.diag([1, 1, -1])
        )
    with pytest.raises(ValueError, match="width_px"):
        CameraIntrinsics.from_pinhole(1000, 1000, 640, 480, width_px=0, height_px=960)
    with pytest.raises(ValueError, match="K"):
        CameraIntrinsics(np.eye(2), np.zeros(0), 10, 10, np.eye(3))
    cam = CameraIntrinsics.from_pinhole(1000, 900, 640, 480, width_px=1280, height_px=960)
    assert (cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px) == (1000, 900, 640, 480)
    assert not cam.K.flags.writeable
