"""Frames, rotations and projection — the one place the service's geometric conventions live.

Frames
------
* **Venue (world) frame W**: right-handed, metres, z up, floor at z = 0, origin at a venue corner.
* **Device frame D** (the IMU's): Android axes — x to the right edge, y to the top edge, z out of the
  screen. A phone lying flat, screen up, top edge towards venue +y has ``R_world_device = I``.
* **Camera frame C**: OpenCV — x right, y down, z along the optical axis. Pixels (u, v) = (column, row).
  A camera profile's ``R_device_cam`` takes camera vectors into the device frame. A phone's rear camera
  is ``diag(1, -1, -1)`` (it looks out of the back), its front camera ``diag(-1, -1, 1)`` (it looks out
  of the screen; image x runs towards the phone's left edge).

Attitude
--------
``heading_deg`` ψ: where the device's +y axis (a phone's top edge) points, clockwise from venue +y seen
from above, in [0, 360). ``pitch_deg`` θ: rotation about the device x axis, positive lifts the top edge.
``roll_deg`` φ: rotation about the device y axis, positive lifts the left edge (right edge goes down).
Composition (intrinsic z–x–y, Android-like)::

    R_world_device = Rz(-ψ) · Rx(θ) · Ry(φ)

Rotation matrices here are *active* and right-handed: ``rot_z(a)`` turns vectors by +a about +z
(counter-clockwise seen from above). A rotation ``R_a_b`` maps coordinates in frame b to frame a:
``p_a = R_a_b @ p_b``.
"""

from __future__ import annotations

import math
from typing import cast

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

#: a phone's rear camera in the Android device frame
R_DEVICE_REAR_CAMERA: FloatArray = np.diag([1.0, -1.0, -1.0])
#: a phone's front (selfie) camera in the Android device frame
R_DEVICE_FRONT_CAMERA: FloatArray = np.diag([-1.0, -1.0, 1.0])


def rot_x(angle_rad: float) -> FloatArray:
    """Active rotation by ``angle_rad`` about +x, shape (3, 3)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle_rad: float) -> FloatArray:
    """Active rotation by ``angle_rad`` about +y, shape (3, 3)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle_rad: float) -> FloatArray:
    """Active rotation by ``angle_rad`` about +z (counter-clockwise seen from above), shape (3, 3)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def proper_rotation(value: ArrayLike, name: str) -> FloatArray:
    """``value`` as a read-only (3, 3) rotation matrix (RᵀR = I within 1e-6, det = +1); ValueError if not."""
    R = np.array(value, dtype=float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ValueError(f"{name} must be a finite 3×3 matrix")
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError(f"{name} must be a proper rotation matrix")
    R.setflags(write=False)
    return R


def wrap_deg(angle_deg: float) -> float:
    """Wrap an angle into [0, 360)."""
    wrapped = math.fmod(angle_deg, 360.0)
    if wrapped < 0:
        wrapped += 360.0
    return 0.0 if wrapped >= 360.0 else wrapped


def venue_heading_from_compass(compass_heading_deg: float, y_axis_azimuth_deg: float) -> float:
    """Venue heading (clockwise from venue +y, [0, 360)) of a compass heading (clockwise from north).

    The venue's +y axis has compass heading ``y_axis_azimuth_deg``, so ψ_venue = ψ_compass − azimuth.
    """
    return wrap_deg(compass_heading_deg - y_axis_azimuth_deg)


def compass_from_venue_heading(venue_heading_deg: float, y_axis_azimuth_deg: float) -> float:
    """Compass heading (clockwise from north, [0, 360)) of a venue heading: ψ_compass = ψ_venue + azimuth."""
    return wrap_deg(venue_heading_deg + y_axis_azimuth_deg)


def heading_of_direction_deg(dx_m: float, dy_m: float) -> float:
    """Heading (deg, clockwise from venue +y seen from above, [0, 360)) of the floor direction (dx, dy)."""
    return wrap_deg(math.degrees(math.atan2(dx_m, dy_m)))


def angle_diff_deg(a_deg: float, b_deg: float) -> float:
    """Signed smallest difference a − b in (−180, 180]."""
    d = math.fmod(a_deg - b_deg, 360.0)
    if d > 180.0:
        d -= 360.0
    elif d <= -180.0:
        d += 360.0
    return d


def R_world_device_from_attitude(
    heading_deg: float, pitch_deg: float = 0.0, roll_deg: float = 0.0
) -> FloatArray:
    """Device-to-venue rotation from heading, pitch and roll (degrees), shape (3, 3).

    ``R_world_device = Rz(-ψ) · Rx(θ) · Ry(φ)`` (module docstring: heading clockwise from venue +y).
    """
    return rot_z(-math.radians(heading_deg)) @ rot_x(math.radians(pitch_deg)) @ rot_y(math.radians(roll_deg))


def R_world_front_camera(heading_deg: float, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> FloatArray:
    """R_world_cam, shape (3, 3), of a phone's front camera for a device attitude (degrees, conventions above).

    The phone lying face up has its front camera looking at the ceiling (Paper A's receiver):
    R_world_cam = R_world_device · R_device_cam with :data:`R_DEVICE_FRONT_CAMERA`.
    """
    return R_world_device_from_attitude(heading_deg, pitch_deg, roll_deg) @ R_DEVICE_FRONT_CAMERA


def attitude_from_R_world_device(R_world_device: ArrayLike) -> tuple[float, float, float]:
    """Inverse of :func:`R_world_device_from_attitude`: (heading_deg, pitch_deg, roll_deg).

    With R = Rz(−ψ)Rx(θ)Ry(φ): R[2,1] = sin θ, R[0,1] = sin ψ cos θ, R[1,1] = cos ψ cos θ,
    R[2,0] = −cos θ sin φ, R[2,2] = cos θ cos φ. Heading is undefined when the top edge points
    straight up or down (|θ| = 90°); then 0 is returned for it.
    """
    R = np.asarray(R_world_device, dtype=float)
    pitch = math.asin(max(-1.0, min(1.0, R[2, 1])))
    heading = math.atan2(R[0, 1], R[1, 1])
    roll = math.atan2(-R[2, 0], R[2, 2])
    return wrap_deg(math.degrees(heading)), math.degrees(pitch), math.degrees(roll)


def tilt_from_gravity(gravity_device: ArrayLike) -> tuple[float, float]:
    """Pitch and roll (degrees) from an accelerometer's gravity reading in the device frame.

    An Android accelerometer at rest reads the reaction to gravity, i.e. the venue's +z ("up")
    direction in device coordinates: (0, 0, +9.81) for a phone lying flat, screen up. Since
    ``up_device = R_world_deviceᵀ · ẑ = (−cos θ sin φ, sin θ, cos θ cos φ)``, θ = asin(u_y),
    φ = atan2(−u_x, u_z).

    Only the direction matters, so the vector is first scaled by a power of two that brings its
    largest component into [0.5, 1): the norm of a reading such as (1e200, 0, 1e200) then neither
    overflows (which made it look like a flat phone) nor underflows, and because scaling by 2^k is
    exact in binary floating point, ordinary readings give bit-for-bit the angles they gave unscaled.

    Raises
    ------
    ValueError
        If the vector is not finite or has (near) zero length (below 1e-6 in the caller's unit).
    """
    g = np.asarray(gravity_device, dtype=float).reshape(-1)
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise ValueError("gravity_device must be three finite numbers")
    largest = float(np.max(np.abs(g)))
    if largest < 1e-6 and float(np.linalg.norm(g)) < 1e-6:  # the norm is ≥ the largest component
        raise ValueError("gravity_device must not be the zero vector")
    exponent = math.frexp(largest)[1]  # largest = mantissa · 2^exponent, mantissa in [0.5, 1)
    scaled = np.ldexp(g, -exponent)  # exact: g · 2^−exponent
    up = scaled / float(np.linalg.norm(scaled))
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, up[1]))))
    roll = math.degrees(math.atan2(-up[0], up[2]))
    return pitch, roll


def heading_of_device(R_world_device: ArrayLike) -> float:
    """Heading (deg) of the device +y axis projected on the floor, clockwise from venue +y."""
    R = np.asarray(R_world_device, dtype=float)
    forward_world = R[:, 1]
    return heading_of_direction_deg(float(forward_world[0]), float(forward_world[1]))


def camera_matrix(fx_px: float, fy_px: float, cx_px: float, cy_px: float) -> FloatArray:
    """Pinhole intrinsic matrix K, shape (3, 3)."""
    return np.array([[fx_px, 0.0, cx_px], [0.0, fy_px, cy_px], [0.0, 0.0, 1.0]])


def project_points(
    points_world: ArrayLike,
    R_world_cam: ArrayLike,
    t_world_cam: ArrayLike,
    K: ArrayLike,
    distortion: ArrayLike | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Project venue points into the image.

    Parameters
    ----------
    points_world : array of shape (N, 3)
        Points in the venue frame (m).
    R_world_cam : array of shape (3, 3)
        Camera-to-venue rotation.
    t_world_cam : array of shape (3,)
        Camera centre in the venue frame (m).
    K : array of shape (3, 3)
        Intrinsics.
    distortion : array of shape (0,), (4,), (5,), (8,), (12,) or (14,), optional
        OpenCV distortion coefficients.

    Returns
    -------
    pixels : ndarray of shape (N, 2)
        (u, v) pixel coordinates (distorted, as the sensor sees them).
    depth_m : ndarray of shape (N,)
        Depth along the optical axis; a point with depth ≤ 0 is behind the camera.
    """
    P = np.asarray(points_world, dtype=float).reshape(-1, 3)
    R = np.asarray(R_world_cam, dtype=float)
    t = np.asarray(t_world_cam, dtype=float).reshape(3)
    # p_cam = R_world_camᵀ (p_world − t_world_cam)
    p_cam = (P - t) @ R
    depth = p_cam[:, 2].copy()
    dist = np.zeros(0) if distortion is None else np.asarray(distortion, dtype=float)
    if P.shape[0] == 0:
        return np.zeros((0, 2)), depth
    pixels, _ = cv2.projectPoints(
        p_cam.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), np.asarray(K, float), dist
    )
    # float64 points in, float64 pixels out (OpenCV keeps the input depth)
    return cast(FloatArray, pixels.reshape(-1, 2)), depth


def undistort_pixels(pixels: ArrayLike, K: ArrayLike, distortion: ArrayLike | None) -> FloatArray:
    """Normalised, undistorted image coordinates (x/z, y/z) of pixels, shape (N, 2)."""
    uv = np.asarray(pixels, dtype=float).reshape(-1, 1, 2)
    if uv.shape[0] == 0:
        return np.zeros((0, 2))
    dist = np.zeros(0) if distortion is None else np.asarray(distortion, dtype=float)
    # float64 points in, float64 points out (OpenCV keeps the input depth)
    return cast(FloatArray, cv2.undistortPoints(uv, np.asarray(K, float), dist).reshape(-1, 2))
