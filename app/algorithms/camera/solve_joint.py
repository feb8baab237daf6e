"""One entry point for a camera fix: Paper A's joint algorithm (§4.2) or our full pose.

Paper A §4.2 switches on the number of decoded beacons: ≥ 2 → the (rotation-optimised) dual-LED
method on two of them — even when 3 or more decode, "to keep the complexity low" — and 1 → the
single-LED method with the orientation sensor's heading, so that "as long as one sub-image decodes,
positioning never fails". ``method="pose"`` instead hands every LED to :func:`solve_pose`.

Which two LEDs (the paper does not say): the two whose centres are closest to the principal point —
they suffer least from lens distortion and from the flat-phone assumption (an LED's image shift under
a tilt grows with its off-axis angle), and their decoding is most reliable (least vignetting/blur).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal, TypedDict, Unpack

import numpy as np

from app.algorithms.camera.intrinsics import (
    CameraIntrinsics,
    ImuAttitude,
    validate_solver_inputs,
)
from app.algorithms.camera.results import LedObservation, PoseEstimate
from app.algorithms.camera.solve_dual import solve_dual, solve_dual_legacy
from app.algorithms.camera.solve_pose import solve_pose
from app.algorithms.camera.solve_single import solve_single

Method = Literal["pose", "dual", "dual_legacy", "single"]
METHODS: tuple[str, ...] = ("pose", "dual", "dual_legacy", "single")


class PoseOptions(TypedDict, total=False):
    """The keyword options of :func:`solve_pose` that :func:`solve_camera_fix` forwards.

    The client's stated accuracies (``pixel_sigma_px``, ``heading_sigma_deg``, ``tilt_sigma_deg``)
    and the venue's (``map_sigma_m``, ``diameter_rel_sigma``) weight the fit and its covariance; see
    :func:`solve_pose` for units and defaults. A test keeps these keys equal to solve_pose's options.
    """

    pixel_sigma_px: float
    diameter_sigma_px: float
    heading_sigma_deg: float
    tilt_sigma_deg: float
    outlier_threshold_px: float | None
    diameter_model: Literal["major_axis", "area_equivalent"]
    map_sigma_m: float
    diameter_rel_sigma: float
    diameter_bias: float


def rank_by_centrality(
    observations: Sequence[LedObservation], camera: CameraIntrinsics
) -> list[LedObservation]:
    """Observations sorted by pixel distance of their centre from the principal point (nearest first)."""
    centre = np.array([camera.cx_px, camera.cy_px])
    return sorted(observations, key=lambda o: float(np.hypot(o.u_px - centre[0], o.v_px - centre[1])))


def solve_camera_fix(
    observations: Sequence[LedObservation],
    camera: CameraIntrinsics,
    imu: ImuAttitude | None,
    *,
    method: Method = "pose",
    **pose_options: Unpack[PoseOptions],
) -> PoseEstimate:
    """Camera fix from the decoded LEDs of one frame.

    Parameters
    ----------
    observations : sequence of LedObservation, length N ≥ 0
        Decoded LEDs of the frame.
    camera : CameraIntrinsics
        The camera that took it (any orientation in the phone; the paper methods assume it looks up).
    imu : ImuAttitude or None
        Orientation sensor reading at capture (the paper methods need its heading only for N = 1).
    method : {"pose", "dual", "dual_legacy", "single"}
        ``"pose"`` (default): :func:`solve_pose` over every LED. ``"dual"``: Paper A §4.2 — two most
        central LEDs with the unique-θ dual method when N ≥ 2, else the single-LED method.
        ``"dual_legacy"``: the same switching with the ±θ dual method (eq. 8) for N ≥ 2 (the
        reference [12] system itself had no single-LED mode; the fallback keeps the comparison fair).
        ``"single"``: the single-LED method on the most central LED whatever N.
    **pose_options
        Keyword options forwarded to :func:`solve_pose` (:class:`PoseOptions`: the client's pixel and
        IMU sigmas, the venue's map and lamp-size sigmas, size bias, outlier override,
        diameter_model); only for "pose".

    Returns
    -------
    PoseEstimate
        From the chosen solver; ``success=False`` with a reason when no LED decoded, when one LED
        decoded but the heading is unknown (paper methods), or when the solver fails.

    Raises
    ------
    ValueError
        On an unknown method, options given to a paper method, or malformed input.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if method == "pose":
        return solve_pose(observations, camera, imu, **pose_options)
    if pose_options:
        raise ValueError(f"pose_options {sorted(pose_options)} only apply to method='pose'")
    validate_solver_inputs(observations, camera, imu)

    if len(observations) == 0:
        return PoseEstimate(success=False, method=method, reason="no decoded LED in the frame")
    ranked = rank_by_centrality(observations, camera)
    if method != "single" and len(ranked) >= 2:
        # Paper A §4.2: ≥ 2 decoded beacons → dual-LED on two of them (≥ 3 still use only two)
        a, b = ranked[0], ranked[1]
        return solve_dual(a, b, camera, imu) if method == "dual" else solve_dual_legacy(a, b, camera)
    # Paper A §4.2: exactly one decoded beacon (or method="single") → single-LED with the sensor heading
    if imu is None or imu.heading_deg is None:
        return PoseEstimate(
            success=False,
            method="single",
            reason="one decoded LED and no sensor heading: the single-LED method cannot rotate the image",
            used_led_ids=(int(ranked[0].led_id),),
        )
    return solve_single(ranked[0], camera, imu)


__all__ = ["METHODS", "Method", "PoseOptions", "rank_by_centrality", "solve_camera_fix"]
