"""The service's frame and attitude conventions (app/algorithms/geometry.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.algorithms import geometry

angles = st.floats(min_value=-80, max_value=80, allow_nan=False)


def test_flat_phone_pointing_north_is_identity() -> None:
    assert np.allclose(geometry.R_world_device_from_attitude(0, 0, 0), np.eye(3))


def test_heading_is_clockwise_from_venue_y() -> None:
    # heading 90°: the top edge (device +y) points along venue +x
    R = geometry.R_world_device_from_attitude(90, 0, 0)
    assert np.allclose(R @ [0, 1, 0], [1, 0, 0], atol=1e-12)
    assert geometry.heading_of_device(R) == pytest.approx(90)


def test_pitch_lifts_the_top_edge_and_roll_lifts_the_left_edge() -> None:
    assert (geometry.R_world_device_from_attitude(0, 10, 0) @ [0, 1, 0])[2] > 0
    assert (geometry.R_world_device_from_attitude(0, 0, 10) @ [-1, 0, 0])[2] > 0


@settings(max_examples=200, deadline=None)
@given(heading=st.floats(0, 359.9), pitch=angles, roll=angles)
def test_attitude_round_trips(heading: float, pitch: float, roll: float) -> None:
    R = geometry.R_world_device_from_attitude(heading, pitch, roll)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.linalg.det(R) == pytest.approx(1)
    h, p, r = geometry.attitude_from_R_world_device(R)
    assert (
        abs(geometry.angle_diff_deg(h, heading)) < 1e-7
        and p == pytest.approx(pitch)
        and r == pytest.approx(roll)
    )
    # the accelerometer reads venue "up" in device coordinates: the same tilt comes back
    gravity = R.T @ np.array([0, 0, 9.81])
    assert geometry.tilt_from_gravity(gravity) == pytest.approx((pitch, roll), abs=1e-9)


def test_gravity_must_be_finite_and_non_zero() -> None:
    for bad in ([0, 0, 0], [math.nan, 0, 9.8], [1, 2]):
        with pytest.raises(ValueError, match="gravity_device"):
            geometry.tilt_from_gravity(bad)


def test_camera_frames_of_a_phone() -> None:
    # the rear camera looks out of the back (-z of the device), the front camera out of the screen (+z)
    assert np.allclose(geometry.R_DEVICE_REAR_CAMERA @ [0, 0, 1], [0, 0, -1])
    assert np.allclose(geometry.R_DEVICE_FRONT_CAMERA @ [0, 0, 1], [0, 0, 1])
    for R in (geometry.R_DEVICE_REAR_CAMERA, geometry.R_DEVICE_FRONT_CAMERA):
        assert np.linalg.det(R) == pytest.approx(1)


def test_projection_of_a_point_straight_above_a_flat_front_camera() -> None:
    K = geometry.camera_matrix(1000, 1000, 640, 360)
    R_world_cam = geometry.R_DEVICE_FRONT_CAMERA  # phone flat, heading 0
    pixels, depth = geometry.project_points([[1.0, 2.0, 3.0]], R_world_cam, [1.0, 2.0, 1.0], K)
    assert np.allclose(pixels, [[640, 360]]) and depth[0] == pytest.approx(2.0)
    # a point further along venue +x appears at smaller u (front-camera image x runs to the phone's left)
    pixels, _ = geometry.project_points([[1.2, 2.0, 3.0]], R_world_cam, [1.0, 2.0, 1.0], K)
    assert pixels[0, 0] == pytest.approx(640 - 1000 * 0.2 / 2.0)
    undistorted = geometry.undistort_pixels(pixels, K, None)
    assert undistorted[0] == pytest.approx([-0.1, 0.0])


def test_angle_helpers() -> None:
    assert geometry.wrap_deg(-10) == 350 and geometry.wrap_deg(720) == 0
    assert geometry.angle_diff_deg(10, 350) == pytest.approx(20) and geometry.angle_diff_deg(
        350, 10
    ) == pytest.approx(-20)
