"""Paper A's single-LED positioning (§2.3 (2), eqs 5–6) — the flat-phone baseline.

Paper A (Liu et al., JEIT 2022) places the receiver under one decoded LED by similar triangles: the
lampshade's real diameter D1 over its diameter in pixels D2 is the metres-per-pixel scale at the
ceiling, and the LED's pixel offset from the image centre, turned into venue-aligned axes by the
orientation sensor's heading, times that scale is the horizontal offset of the LED from the phone.

Mapping from our frames (documented because the paper's figure leaves signs implicit)
-----------------------------------------------------------------------------------
The method assumes the phone lies flat with its camera looking straight up — screen up for the front
camera the paper used. For a front camera (``R_device_cam = diag(-1, -1, 1)``) that means
``R_world_device = Rz(-ψ)`` (pitch and roll ignored) and ``R_world_cam = Rz(-ψ) · R_device_cam``: the
optical axis is venue +z and the 2×2 upper-left block ``M`` of ``R_world_cam`` is a proper 2-D
rotation (no mirror): the camera's (x, y) axes, seen from above, have the same handedness as the
venue's (x, y) because x × y = z = up in both. For the front camera ``M = Rz(π − ψ)``: on a flat phone
with heading 0 an LED to the *right* of the image centre (+u) lies towards venue −x of the phone, and
one *below* it (+v) lies towards venue −y (image x runs to the phone's left edge, image y to its
bottom edge).

Any other camera (a rear camera, any ``R_device_cam``)
------------------------------------------------------
The geometry is the same once the camera looks up; only the device attitude that makes it do so
differs. Let ``a = R_device_cam·ẑ`` be the optical axis in the device and ``F`` the rotation with
``F·a = ẑ`` (the minimal one; for a = −ẑ, the rear camera, ``F = Ry(π)``: the phone rolled over its
long axis, face down). The paper's assumption becomes ``R_world_device = Rz(−ψ')·F``, i.e. the
camera's rays, rotated into the device by ``R_device_cam`` and by ``F``, are those of an upward
camera whose image axes are those of the "flat device" frame: ``R_world_cam = Rz(−ψ')·F·R_device_cam``
with ``(F·R_device_cam)·ẑ = ẑ``, so the optical axis is again venue +z and ``M`` again a proper
rotation. ψ' follows from the sensor heading ψ of the device's +y axis: ``Rz(−ψ')`` turns ``F·ŷ``
(horizontal) to heading ψ, so ``ψ' = ψ − heading(F·ŷ)`` (0 for the front and the rear camera). The
solver then runs eqs 5–6 unchanged in the camera's own image and maps back through that
``R_world_cam``; for the front camera F = I and nothing changes. A camera looking out of the top or
bottom edge (F·ŷ vertical) has no heading when it looks up and is refused; so is an IMU attitude that
points the camera at or below the horizon (e.g. a rear camera on a phone lying screen up).

A point at camera coordinates (x_c, y_c, z_c) images at u − c_x = f·x_c/z_c, and a horizontal disc
of diameter D facing a camera that looks straight up images as a circle of diameter d = f·D/z_c.
Hence ``x_c = (u − c_x)·D/d`` exactly and the venue offset of the LED from the camera is
``M · (u − c_x, v − c_y) · D/d`` — Paper A eq. 6 with the "horizontal image frame" of eq. 3 being
``M`` applied to the pixel offset. The paper's "image centre" (X_mid, Y_mid) is taken as the
principal point (c_x, c_y); its single scale D1/D2 for both axes assumes square pixels (f_x = f_y),
and no lens undistortion is applied — both faithful to the paper.
"""

from __future__ import annotations

import math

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

#: F·ŷ must keep this much horizontal length for the device heading to define the image rotation
_MIN_HEADING_AXIS = 0.1


def flat_device_rotation(camera: CameraIntrinsics) -> np.ndarray:
    """``F`` (3, 3): the device rotation that makes this camera look along device +z (module docstring).

    The minimal rotation taking the optical axis ``a = R_device_cam·ẑ`` to ẑ (Rodrigues about a × ẑ);
    for a = ẑ (front camera) the identity, for a = −ẑ (rear camera) ``Ry(π)`` — the phone face down.
    """
    a = camera.R_device_cam[:, 2]
    cos_angle = float(a[2])
    if cos_angle > 1.0 - 1e-12:
        return np.eye(3)
    axis = np.cross(a, [0.0, 0.0, 1.0])
    norm = float(np.linalg.norm(axis))
    if norm < 1e-9:  # a = −ẑ: roll over the long axis (keeps the heading of device +y)
        return geometry.rot_y(np.pi)
    # Rodrigues: R = I + sin φ [k]× + (1 − cos φ) [k]×², k = axis/|axis|, φ = acos(a·ẑ)
    k = axis / norm
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    angle = math.acos(max(-1.0, min(1.0, cos_angle)))
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


def upward_camera_problem(camera: CameraIntrinsics) -> str | None:
    """Why the flat-phone paper methods cannot map this camera's image to a heading, or None if they can.

    Any camera works once it looks up (module docstring); only one looking out of the top or bottom
    edge cannot, because the device heading (its +y axis) is then vertical and says nothing about
    the image rotation.
    """
    heading_axis = flat_device_rotation(camera) @ np.array([0.0, 1.0, 0.0])
    if float(np.hypot(heading_axis[0], heading_axis[1])) < _MIN_HEADING_AXIS:
        return (
            "the flat-phone paper methods need the device heading axis (+y) horizontal when the camera "
            "looks up; this camera looks out of the phone's top or bottom edge"
        )
    return None


def flat_R_world_cam(camera: CameraIntrinsics, heading_deg: float) -> np.ndarray:
    """``R_world_cam`` (3, 3) of a phone lying so that this camera looks straight up, at ``heading_deg``.

    ``Rz(−ψ')·F·R_device_cam`` with ``ψ' = ψ − heading(F·ŷ)`` (module docstring); for the front camera
    ``Rz(−ψ)·R_device_cam``, the paper's screen-up phone.
    """
    F = flat_device_rotation(camera)
    heading_axis = F @ np.array([0.0, 1.0, 0.0])
    # ψ' = ψ − heading(F·ŷ): Rz(−ψ') turns F·ŷ clockwise by ψ' onto the sensor heading ψ
    offset_deg = geometry.heading_of_direction_deg(float(heading_axis[0]), float(heading_axis[1]))
    return geometry.R_world_device_from_attitude(heading_deg - offset_deg, 0.0, 0.0) @ F @ camera.R_device_cam


def camera_looks_down_problem(camera: CameraIntrinsics, imu: ImuAttitude) -> str | None:
    """Why the IMU attitude rules out an upward camera (optical axis at or below the horizon), or None."""
    axis_world = imu.R_world_device() @ camera.R_device_cam[:, 2]
    if axis_world[2] <= 0.0:
        return (
            f"the IMU attitude (pitch {imu.pitch_deg:g}°, roll {imu.roll_deg:g}°) points this camera "
            f"{math.degrees(math.asin(min(1.0, -float(axis_world[2])))):.0f}° below the horizon; the "
            "flat-phone paper methods need it looking up (a rear camera: phone face down)"
        )
    return None


def solve_single(obs: LedObservation, camera: CameraIntrinsics, imu: ImuAttitude) -> PoseEstimate:
    """Position a flat phone under one decoded LED (Paper A eqs 5–6).

    Parameters
    ----------
    obs : LedObservation
        The LED: image centre (u, v) px, apparent diameter px, venue position (3,) m, real diameter m.
    camera : CameraIntrinsics
        Any camera orientation (front, rear, …): the phone is assumed to lie so that this camera looks
        straight up (module docstring); K gives the principal point and focal length.
    imu : ImuAttitude
        ``heading_deg`` gives the image rotation; pitch and roll are only checked to point the camera
        above the horizon (the method otherwise ignores them: it assumes the camera looks straight up).

    Returns
    -------
    PoseEstimate
        ``method="single"``; ``position_world_m`` (3,) m is the camera centre, z from the same scale
        (distance = f·D/d); ``R_world_cam`` the assumed flat orientation; ``heading_deg`` the sensor's.
        ``success=False`` with a reason when the heading is unknown, the IMU points the camera at or
        below the horizon, or the camera looks out of the phone's top/bottom edge (no heading).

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
    problem = upward_camera_problem(camera) or camera_looks_down_problem(camera, imu)
    if problem is not None:
        return PoseEstimate(success=False, method=METHOD, reason=problem)

    # Paper A eq. 5: D1/D2 = real lampshade diameter / its diameter in pixels (m per px at the LED)
    scale_m_per_px = obs.diameter_m / obs.diameter_px
    # Paper A eq. 6 operands: (X_f − X_mid, Y_f − Y_mid), image centre = principal point (px)
    offset_image_px = np.array([obs.u_px - camera.cx_px, obs.v_px - camera.cy_px])
    # Paper A eq. 3 with the sensor heading: rotate the image offset into venue-aligned axes
    # (M = upper-left 2×2 of Rz(−ψ')·F·R_device_cam; = Rz(π − ψ) for the front and the rear camera
    # looking up, module docstring)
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


__all__ = [
    "METHOD",
    "camera_looks_down_problem",
    "flat_R_world_cam",
    "flat_device_rotation",
    "solve_single",
    "upward_camera_problem",
]
