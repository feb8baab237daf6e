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


REAR_IDEAL = CameraIntrinsics.from_pinhole(
    1000.0, 1000.0, 640.0, 480.0, width_px=1280, height_px=960, R_device_cam=geometry.R_DEVICE_REAR_CAMERA
)


@pytest.mark.parametrize("heading_deg", [0.0, 37.0, 90.0, 180.0, 271.5])
def test_single_rear_camera_on_a_face_down_phone_is_exact(heading_deg):
    # phone face down (roll 180°): the rear camera looks straight up — Paper A's geometry with another
    # device attitude; the sensor heading (device +y) is the same one the front camera would use
    t = np.array([1.35, 1.45, 1.4])
    obs = [o for o in observe(t, heading_deg, 0.0, 180.0, REAR_IDEAL) if o.led_id == 5]
    assert obs
    est = solve_single(obs[0], REAR_IDEAL, ImuAttitude(heading_deg, 0.0, 180.0))
    assert est.success, est.reason
    # 0.1 mm: as the front-camera test — an upward camera without distortion makes eqs 5–6 exact
    np.testing.assert_allclose(est.position_world_m, t, atol=1e-4)
    truth_R = geometry.R_world_device_from_attitude(heading_deg, 0.0, 180.0) @ REAR_IDEAL.R_device_cam
    np.testing.assert_allclose(est.R_world_cam, truth_R, atol=1e-12)
    assert est.heading_deg == pytest.approx(heading_deg)


def test_single_rear_camera_pointing_at_the_floor_fails_with_reason():
    # the IMU says screen up: the rear camera looks at the floor, so it cannot be seeing a ceiling LED
    obs = LedObservation(5, 600.0, 500.0, 100.0, LED5.copy(), 0.2)
    est = solve_single(obs, REAR_IDEAL, ImuAttitude(0.0, 0.0, 0.0))
    assert not est.success and "below the horizon" in est.reason


def test_single_camera_looking_out_of_the_top_edge_has_no_heading():
    # optical axis = device +y: when it looks up the heading axis is vertical, no image rotation follows
    top_edge = CameraIntrinsics.from_pinhole(
        1000.0, 1000.0, 640.0, 480.0, width_px=1280, height_px=960,
        R_device_cam=np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),
    )  # fmt: skip
    obs = LedObservation(5, 600.0, 500.0, 100.0, LED5.copy(), 0.2)
    est = solve_single(obs, top_edge, ImuAttitude(0.0, 90.0, 0.0))
    assert not est.success and "top or bottom edge" in est.reason


def test_single_any_camera_orientation_is_exact_when_it_looks_up():
    """A camera mounted 20° off the screen normal: the phone lies tilted so that the camera looks up."""
    from app.algorithms.camera.solve_single import flat_device_rotation

    R_device_cam = geometry.rot_x(np.radians(20.0)) @ geometry.R_DEVICE_FRONT_CAMERA
    cam = CameraIntrinsics.from_pinhole(
        1000.0, 1000.0, 640.0, 480.0, width_px=1280, height_px=960, R_device_cam=R_device_cam
    )
    F = flat_device_rotation(cam)
    np.testing.assert_allclose(F @ R_device_cam[:, 2], [0.0, 0.0, 1.0], atol=1e-12)
    t = np.array([1.35, 1.45, 1.4])
    heading_deg = 63.0
    # ground truth: the device attitude Rz(−ψ')·F that points the camera up with device heading ψ
    R_world_device = geometry.R_world_device_from_attitude(heading_deg) @ F
    assert geometry.heading_of_device(R_world_device) == pytest.approx(heading_deg)
    _, pitch, roll = geometry.attitude_from_R_world_device(R_world_device)
    obs = [o for o in observe(t, heading_deg, pitch, roll, cam) if o.led_id == 5]
    assert obs
    est = solve_single(obs[0], cam, ImuAttitude(heading_deg, pitch, roll))
    assert est.success, est.reason
    np.testing.assert_allclose(est.position_world_m, t, atol=1e-4)  # exact as above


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
