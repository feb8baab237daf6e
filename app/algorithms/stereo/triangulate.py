"""Left/right matching on the epipolar constraint, and triangulation with a covariance.

Matching: a lamp at pixel x_l in the left image can only appear on its epipolar line in the right
image, x̂_rᵀ E x̂_l = 0 with E = [t]ₓ R (x̂ the normalised, undistorted coordinates; Hartley & Zisserman
§9.6). Pairs are scored by their distance to that line (px), the agreement of the two apparent
diameters and of the decoded beacons, and must triangulate in front of both cameras; the assignment of
least total cost is taken (Hungarian algorithm, ``scipy.optimize.linear_sum_assignment``).

Triangulation: the linear (DLT) solution (OpenCV ``triangulatePoints``) refined by Gauss–Newton on the
reprojection error in both images, each pixel coordinate weighted 1/σ². The covariance of the point
is the inverse of the normal matrix, (JᵀWJ)⁻¹; for a parallel rig its depth part is the familiar
σ_Z = Z² σ_d / (f B) (docs/physics.md §4, the Z² law of stereo ranging).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from app.algorithms import geometry
from app.algorithms.stereo.rig import StereoRigModel

FloatArray = NDArray[np.float64]

#: nearest and farthest a ceiling lamp may triangulate (m): outside it a pair is not a match
MIN_DEPTH_M = 0.2
MAX_DEPTH_M = 30.0
#: cost (px-equivalent) of a factor e difference between the two apparent diameters
DIAMETER_COST_PX = 4.0
#: Gauss–Newton refinement steps (the DLT start is already within a fraction of a pixel)
REFINE_STEPS = 5


@dataclass(frozen=True)
class TriangulatedPoint:
    """One lamp triangulated from a left/right pair.

    Attributes
    ----------
    p_rig_m : ndarray (3,)
        The lamp centre in the rig (left-camera) frame, m.
    covariance_m2 : ndarray (3, 3)
        Its covariance from the pixel noise, m².
    reprojection_px : float
        RMS reprojection error of the refined point over the four pixel coordinates, px.
    disparity_px : float
        |x_l − x_r| along the baseline after undistortion, px (for diagnostics).
    """

    p_rig_m: FloatArray
    covariance_m2: FloatArray
    reprojection_px: float
    disparity_px: float


def _normalised(
    rig: StereoRigModel, uv_left: FloatArray, uv_right: FloatArray
) -> tuple[FloatArray, FloatArray]:
    xl = geometry.undistort_pixels(uv_left.reshape(-1, 2), rig.left.K, rig.left.distortion)
    xr = geometry.undistort_pixels(uv_right.reshape(-1, 2), rig.right.K, rig.right.distortion)
    return xl, xr


def triangulate(
    rig: StereoRigModel, uv_left_px: Sequence[float], uv_right_px: Sequence[float], *, sigma_px: float = 0.3
) -> TriangulatedPoint | None:
    """Triangulate one lamp seen at ``uv_left_px`` (2,) and ``uv_right_px`` (2,) (pixels, distorted).

    Parameters
    ----------
    sigma_px : float
        1-σ of each measured pixel coordinate (px): the centre's error, not the pixel pitch.

    Returns
    -------
    TriangulatedPoint, or None when the rays do not meet in front of both cameras.
    """
    xl, xr = _normalised(rig, np.asarray(uv_left_px, float), np.asarray(uv_right_px, float))
    R, t = rig.R_right_left, rig.t_right_left_m
    P_left = np.hstack([np.eye(3), np.zeros((3, 1))])
    P_right = np.hstack([R, t.reshape(3, 1)])
    # linear (DLT) triangulation on normalised coordinates (Hartley & Zisserman §12.2)
    X_h = cv2.triangulatePoints(P_left, P_right, xl.reshape(2, 1), xr.reshape(2, 1)).reshape(4)
    if abs(X_h[3]) < 1e-12:
        return None
    X = X_h[:3] / X_h[3]
    # weights: a pixel error σ_px is σ_px / f in normalised coordinates (each camera its own f)
    s = np.array([rig.left.fx_px, rig.left.fy_px, rig.right.fx_px, rig.right.fy_px]) / sigma_px
    measured = np.concatenate([xl.reshape(2), xr.reshape(2)])
    J = np.zeros((4, 3))
    for _ in range(REFINE_STEPS):
        Xr = R @ X + t
        if X[2] <= 1e-9 or Xr[2] <= 1e-9:
            return None
        predicted = np.array([X[0] / X[2], X[1] / X[2], Xr[0] / Xr[2], Xr[1] / Xr[2]])
        # ∂(x/z, y/z)/∂X for each camera (the right one through its rotation R)
        J[0:2] = _projection_jacobian(X)
        J[2:4] = _projection_jacobian(Xr) @ R
        Jw = J * s[:, None]
        rw = (measured - predicted) * s
        step, *_ = np.linalg.lstsq(Jw, rw, rcond=None)
        X = X + step
        if float(np.linalg.norm(step)) < 1e-10:
            break
    Xr = R @ X + t
    if not MIN_DEPTH_M <= X[2] <= MAX_DEPTH_M or Xr[2] <= 0:
        return None
    predicted = np.array([X[0] / X[2], X[1] / X[2], Xr[0] / Xr[2], Xr[1] / Xr[2]])
    J[0:2] = _projection_jacobian(X)
    J[2:4] = _projection_jacobian(Xr) @ R
    Jw = J * s[:, None]
    normal = Jw.T @ Jw
    try:
        covariance = np.linalg.inv(normal)  # (JᵀWJ)⁻¹: the pixel noise propagated to the point
    except np.linalg.LinAlgError:
        return None
    residual_px = (measured - predicted) * s * sigma_px
    disparity = float(abs(xl[0, 0] - xr[0, 0]) * rig.left.fx_px)
    return TriangulatedPoint(
        X, 0.5 * (covariance + covariance.T), float(np.sqrt(np.mean(residual_px**2))), disparity
    )


def _projection_jacobian(X: FloatArray) -> FloatArray:
    """∂(X/Z, Y/Z)/∂(X, Y, Z), shape (2, 3)."""
    x, y, z = X
    return np.array([[1 / z, 0.0, -x / z**2], [0.0, 1 / z, -y / z**2]])


@dataclass(frozen=True)
class StereoMatch:
    left_index: int
    right_index: int
    epipolar_distance_px: float
    point: TriangulatedPoint


def epipolar_distance_px(rig: StereoRigModel, uv_left_px: FloatArray, uv_right_px: FloatArray) -> FloatArray:
    """Distance (px) of each right point (M, 2) to the epipolar line of each left point (N, 2): (N, M)."""
    xl, xr = _normalised(rig, uv_left_px, uv_right_px)
    t = rig.t_right_left_m
    tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    E = tx @ rig.R_right_left  # essential matrix: x̂_rᵀ E x̂_l = 0
    hl = np.column_stack([xl, np.ones(len(xl))])
    hr = np.column_stack([xr, np.ones(len(xr))])
    lines = hl @ E.T  # (N, 3): the epipolar line of each left point in the right normalised image
    numerator = np.abs(lines @ hr.T)  # (N, M)
    norm = np.hypot(lines[:, 0], lines[:, 1])[:, None]
    return np.asarray(numerator / np.maximum(norm, 1e-12) * rig.right.fx_px, dtype=float)


def match_lamps(
    rig: StereoRigModel,
    uv_left_px: FloatArray,
    uv_right_px: FloatArray,
    *,
    diameters_left_px: FloatArray | None = None,
    diameters_right_px: FloatArray | None = None,
    beacons_left: Sequence[tuple[str, int] | None] | None = None,
    beacons_right: Sequence[tuple[str, int] | None] | None = None,
    max_epipolar_px: float = 3.0,
    sigma_px: float = 0.3,
) -> list[StereoMatch]:
    """Pair left lamps (N, 2) with right lamps (M, 2) on the epipolar constraint (module docstring).

    A pair must lie within ``max_epipolar_px`` of the epipolar line, triangulate in front of both
    cameras between :data:`MIN_DEPTH_M` and :data:`MAX_DEPTH_M`, and not carry two different decoded
    beacons. Lamps without a partner are left out.
    """
    n, m = len(uv_left_px), len(uv_right_px)
    if n == 0 or m == 0:
        return []
    distance = epipolar_distance_px(rig, np.asarray(uv_left_px, float), np.asarray(uv_right_px, float))
    big = 1e9
    cost = np.full((n, m), big)
    points: dict[tuple[int, int], TriangulatedPoint] = {}
    for i in range(n):
        for j in range(m):
            if distance[i, j] > max_epipolar_px:
                continue
            if beacons_left is not None and beacons_right is not None:
                a, b = beacons_left[i], beacons_right[j]
                if a is not None and b is not None and a != b:
                    continue
            point = triangulate(rig, uv_left_px[i], uv_right_px[j], sigma_px=sigma_px)
            if point is None:
                continue
            c = float(distance[i, j])
            if diameters_left_px is not None and diameters_right_px is not None:
                ratio = float(diameters_left_px[i]) / max(float(diameters_right_px[j]), 1e-9)
                c += DIAMETER_COST_PX * abs(np.log(max(ratio, 1e-9)))
            cost[i, j] = c
            points[(i, j)] = point
    rows, cols = linear_sum_assignment(cost)
    return [
        StereoMatch(int(i), int(j), float(distance[i, j]), points[(int(i), int(j))])
        for i, j in zip(rows, cols, strict=True)
        if cost[i, j] < big
    ]
