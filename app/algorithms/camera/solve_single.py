"""Paper A's single-LED positioning (§2.3 (2), eqs 5–6) — the flat-phone baseline.

Paper A (Liu et al., JEIT 2022) places the receiver under one decoded LED by similar triangles: the
lampshade's real diameter D1 over its diameter in pixels D2 is the metres-per-pixel scale at the
ceiling, and the LED's pixel offset from the image centre, turned into venue-aligned axes by the
orientation sensor's heading, times that scale is the horizontal offset of the LED from the phone.

Mapping from our frames (documented because the paper's figure leaves signs implicit)
-----------------------------------------------------------------------------------
The method assumes the phone lies flat, screen up, so ``R_world_device = Rz(-ψ)`` (pitch and roll
ignored) and ``R_world_cam = Rz(-ψ) · R_device_cam``. For a camera whose optical axis is the device
+z (the front camera, ``R_device_cam = diag(-1, -1, 1)``) the optical axis is venue +z and the 2×2
upper-left block ``M`` of ``R_world_cam`` is a proper 2-D rotation (no mirror): the camera's
(x, y) axes, seen from above, have the same handedness as the venue's (x, y) because x × y = z = up
in both. For the front camera ``M = Rz(π − ψ)``: on a flat phone with heading 0 an LED to the
*right* of the image centre (+u) lies towards venue −x of the phone, and one *below* it (+v) lies
towards venue −y (image x runs to the phone's left edge, image y to its bottom edge).

A point at camera coordinates (x_c, y_c, z_c) images at u − c_x = f·x_c/z_c, and a horizontal disc
of diameter D facing a camera that looks straight up images as a circle of diameter d = f·D/z_c.
Hence ``x_c = (u − c_x)·D/d`` exactly and the venue offset of the LED from the camera is
``M · (u − c_x, v − c_y) · D/d`` — Paper A eq. 6 with the "horizontal image frame" of eq. 3 being
``M`` applied to the pixel offset. The paper's "image centre" (X_mid, Y_mid) is taken as the
principal point (c_x, c_y); its single scale D1/D2 for both axes assumes square pixels (f_x = f_y),
and no lens undistortion is applied — both faithful to the paper.
"""

from __future__ import annotations

import numpy as np

from app.algorithms import geometry
from app.algorithms.camera.intrinsics import (
    CameraIntrinsics,
    ImuAttitude,
    validate_camera,
    validate_imu,
    validate_observation,
)
from app.algorithms.camera.results import LedObservation, PoseEstimate

METHOD = "single"

#: the baseline needs the optical axis within ~8° of the device +z (screen normal): cos 8° ≈ 0.99
_MIN_AXIS_COSINE = 0.99


def upward_camera_problem(camera: CameraIntrinsics) -> str | None:
    """Why the flat-phone paper methods cannot use this camera, or None if they can.

    They assume the optical axis is the venue vertical when the phone lies flat, screen up, i.e. the
    camera's z axis is the device +z (front camera).
    """
    axis_device = camera.R_device_cam[:, 2]  # camera +z in device coordinates
    if axis_device[2] < _MIN_AXIS_COSINE:
        return (
            "the flat-phone paper methods need a camera looking out of the screen "
            "(R_device_cam z axis = device +z, i.e. the front camera looking up)"
        )
    return None


def flat_R_world_cam(camera: CameraIntrinsics, heading_deg: float) -> np.ndarray:
    """``R_world_cam`` of a flat, screen-up phone at ``heading_deg``: Rz(−ψ)·R_device_cam, shape (3, 3)."""
    return geometry.R_world_device_from_attitude(heading_deg, 0.0, 0.0) @ camera.R_device_cam


def solve_single(obs: LedObservation, camera: CameraIntrinsics, imu: ImuAttitude) -> PoseEstimate:
    """Position a flat phone under one decoded LED (Paper A eqs 5–6).

    Parameters
    ----------
    obs : LedObservation
        The LED: image centre (u, v) px, apparent diameter px, venue position (3,) m, real diameter m.
    camera : CameraIntrinsics
        Must look out of the screen (front camera); K gives the principal point and focal length.
    imu : ImuAttitude
        Only ``heading_deg`` is used (the method ignores pitch and roll: it assumes the phone is flat).

    Returns
    -------
    PoseEstimate
        ``method="single"``; ``position_world_m`` (3,) m is the camera centre, z from the same scale
        (distance = f·D/d); ``R_world_cam`` the assumed flat orientation; ``heading_deg`` the sensor's.
        ``success=False`` with a reason when the heading is unknown or the camera does not look up.

    Raises
    ------
    ValueError
        On malformed input (wrong types, non-finite numbers, non-positive diameters).
    """
    validate_observation(obs, "obs")
    validate_camera(camera, "camera")
    validate_imu(imu, "imu", optional=False)
    if imu.heading_deg is None:
        return PoseEstimate(
            success=False, method=METHOD, reason="single-LED positioning needs the sensor heading"
        )
    problem = upward_camera_problem(camera)
    if problem is not None:
        return PoseEstimate(success=False, method=METHOD, reason=problem)

    # Paper A eq. 5: D1/D2 = real lampshade diameter / its diameter in pixels (m per px at the LED)
    scale_m_per_px = obs.diameter_m / obs.diameter_px
    # Paper A eq. 6 operands: (X_f − X_mid, Y_f − Y_mid), image centre = principal point (px)
    offset_image_px = np.array([obs.u_px - camera.cx_px, obs.v_px - camera.cy_px])
    # Paper A eq. 3 with the sensor heading: rotate the image offset into venue-aligned axes
    # (M = upper-left 2×2 of Rz(−ψ)·R_device_cam; = Rz(π − ψ) for the front camera, module docstring)
    R_world_cam = flat_R_world_cam(camera, imu.heading_deg)
    offset_horizontal_px = R_world_cam[:2, :2] @ offset_image_px
    led_world_m = np.asarray(obs.position_world_m, dtype=float)
    # Paper A eq. 6: X = X_s − (X_f − X_mid)·D1/D2, Y = Y_s − (Y_f − Y_mid)·D1/D2
    xy_world_m = led_world_m[:2] - offset_horizontal_px * scale_m_per_px
    # pinhole similar triangles on the same scale: vertical distance = f·D/d = f·(D1/D2)
    depth_m = camera.f_px * scale_m_per_px
    position_world_m = np.array([xy_world_m[0], xy_world_m[1], led_world_m[2] - depth_m])
    return PoseEstimate(
        success=True,
        method=METHOD,
        position_world_m=position_world_m,
        R_world_cam=R_world_cam,
        heading_deg=geometry.wrap_deg(float(imu.heading_deg)),
        used_led_ids=(int(obs.led_id),),
    )


__all__ = ["METHOD", "flat_R_world_cam", "solve_single", "upward_camera_problem"]
