"""Paper A's dual-LED positioning (§2.3 (1), eqs 1–4) and the ±θ method it replaced (§4.1, eq. 8).

Both assume the camera looks straight up, so the image plane is parallel to the ceiling: Paper A's
phone lies flat, screen up, with its front camera; a rear camera does the same on a phone lying face
down. See :mod:`app.algorithms.camera.solve_single` for why, in our frames, the map from the camera's
(x, y) to the venue's (x, y) is then a *proper* 2-D rotation (no mirror) for any upward camera.

Any camera orientation: eqs 1–4 only use the camera's own image (pixel directions, offsets from the
principal point, f) and yield the camera's rotation about the vertical, ``R_world_cam = Rz(α − β)``;
the device only enters through the reported heading, ``R_world_device = R_world_cam·R_device_camᵀ``.
So the rays need no other transformation than ``R_device_cam`` on the way back, and any
``R_device_cam`` (front, rear, …) is accepted; for a rear camera on a face-down phone this is exactly
the front-camera computation (``Ry(π)·R_rear = R_front``, solve_single's module docstring).

Angles (our frames)
-------------------
* α = atan2(Y_B − Y_A, X_B − X_A): direction of AB against the venue x axis, counter-clockwise seen
  from above (venue right-handed, z up).
* β = atan2(v_b − v_a, u_b − u_a): direction of ab against the image x axis, measured from image x
  towards image y — the same sense as α once the image axes are laid on the venue, because the
  camera's (x, y) and the venue's (x, y) have the same handedness seen from above.

The image frame therefore sits rotated counter-clockwise by α − β relative to the venue frame, i.e.
*clockwise* by θ = β − α — Paper A eq. 4 with their "unique" definition ("the clockwise angle of the
image frame relative to the world frame", the orientation sensor's sense). Image offsets are turned
into venue-aligned offsets by the counter-clockwise rotation R(−θ) = R(α − β) (Paper A eq. 3 written
in our right-handed venue frame, where a positive R(·) is counter-clockwise), then eq. 2 applies.

The legacy method plugs θ1 = α − β and θ2 = β − α into eq. 3 *as printed*, R(θ_i). With atan2 angles
θ1 is the correct rotation (the paper observes the same: "θ1 always gives the result closer to the
truth") and makes the estimates from A and from B coincide exactly, so θ1 always passes eq. 8. θ2
rotates the other way; its A- and B-estimates differ by R(2(β − α))·AB − AB, of length
2·|AB|·|sin(β − α)|, so it *also* passes when the image is rotated near 0° or 180° relative to the
venue — and then the legacy method averages a right and a wrong position (Paper A §4.1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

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

METHOD = "dual"
METHOD_LEGACY = "dual_legacy"

#: Paper A eq. 8: the legacy method's hand-set agreement threshold between the A and B estimates (m)
LEGACY_THRESHOLD_M = 0.6
#: below one pixel of separation the image direction β is meaningless (degenerate geometry)
MIN_SEPARATION_PX = 1.0
#: two LEDs closer than 1 mm in the venue carry no baseline
MIN_BASELINE_M = 1e-3


@dataclass(frozen=True)
class _PairGeometry:
    led_a_world_m: np.ndarray  # (3,)
    led_b_world_m: np.ndarray  # (3,)
    pixel_a_px: np.ndarray  # (2,)
    pixel_b_px: np.ndarray  # (2,)
    centre_px: np.ndarray  # (2,) principal point = Paper A's (X_mid, Y_mid)
    scale_m_per_px: float  # D1/D2
    alpha_rad: float
    beta_rad: float
    depth_m: float  # f·D1/D2


@dataclass(frozen=True)
class LegacyCandidate:
    """One of the legacy method's two rotation hypotheses (Paper A §4.1)."""

    theta_deg: float  #: θ_i plugged into eq. 3 as printed (counter-clockwise R(θ_i) in our frame)
    position_from_a_world_m: np.ndarray  #: (3,) eq. 2 from LED A
    position_from_b_world_m: np.ndarray  #: (3,) eq. 2 from LED B
    passes_eq8: bool  #: |X_A − X_B| ≤ 0.6 m and |Y_A − Y_B| ≤ 0.6 m

    @property
    def position_world_m(self) -> np.ndarray:
        """Mean of the A and B estimates, shape (3,) m."""
        return 0.5 * (self.position_from_a_world_m + self.position_from_b_world_m)


def _pair_geometry(
    obs_a: LedObservation, obs_b: LedObservation, camera: CameraIntrinsics, method: str
) -> _PairGeometry | PoseEstimate:
    A = np.asarray(obs_a.position_world_m, dtype=float)
    B = np.asarray(obs_b.position_world_m, dtype=float)
    a = np.array([obs_a.u_px, obs_a.v_px], dtype=float)
    b = np.array([obs_b.u_px, obs_b.v_px], dtype=float)
    # Paper A eq. 1: D1 = |AB| (venue, horizontal, m), D2 = |ab| (image, px)
    D1_m = float(np.hypot(*(B[:2] - A[:2])))
    D2_px = float(np.hypot(*(b - a)))
    if D2_px < MIN_SEPARATION_PX:
        return PoseEstimate(
            success=False,
            method=method,
            reason=f"degenerate geometry: LEDs {obs_a.led_id} and {obs_b.led_id} are {D2_px:.3g} px apart in the image",
        )
    if D1_m < MIN_BASELINE_M:
        return PoseEstimate(
            success=False,
            method=method,
            reason=f"degenerate geometry: LEDs {obs_a.led_id} and {obs_b.led_id} share a venue position",
        )
    scale = D1_m / D2_px
    return _PairGeometry(
        led_a_world_m=A,
        led_b_world_m=B,
        pixel_a_px=a,
        pixel_b_px=b,
        centre_px=np.array([camera.cx_px, camera.cy_px]),
        scale_m_per_px=scale,
        # Paper A eq. 4 operands: α against the venue x axis, β against the image x axis (module docstring)
        alpha_rad=math.atan2(B[1] - A[1], B[0] - A[0]),
        beta_rad=math.atan2(b[1] - a[1], b[0] - a[0]),
        # pinhole similar triangles on the eq. 1 scale: vertical distance = f·D1/D2
        depth_m=camera.f_px * scale,
    )


def _positions(geom: _PairGeometry, ccw_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 2 from A and from B after rotating image offsets counter-clockwise by ``ccw_rad`` (eq. 3)."""
    R2 = geometry.rot_z(ccw_rad)[:2, :2]
    z_m = 0.5 * (geom.led_a_world_m[2] + geom.led_b_world_m[2]) - geom.depth_m
    out = []
    for led, pix in ((geom.led_a_world_m, geom.pixel_a_px), (geom.led_b_world_m, geom.pixel_b_px)):
        # Paper A eq. 3: venue-aligned offset = R · (image offset); eq. 2: X = X_A + (X_mid − X_a)·D1/D2
        xy = led[:2] + (R2 @ (geom.centre_px - pix)) * geom.scale_m_per_px
        out.append(np.array([xy[0], xy[1], z_m]))
    return out[0], out[1]


def _validate_pair(obs_a: object, obs_b: object, camera: object) -> None:
    validate_observation(obs_a, "obs_a")
    validate_observation(obs_b, "obs_b")
    validate_camera(camera, "camera")


def solve_dual(
    obs_a: LedObservation,
    obs_b: LedObservation,
    camera: CameraIntrinsics,
    imu: ImuAttitude | None = None,
) -> PoseEstimate:
    """Position a flat phone from two decoded LEDs with Paper A's unique clockwise rotation.

    Parameters
    ----------
    obs_a, obs_b : LedObservation
        Two LEDs (image centres px, venue positions (3,) m). Order does not matter.
    camera : CameraIntrinsics
        Any camera, assumed to look straight up (front camera on a screen-up phone, rear camera on a
        face-down one, module docstring); the principal point is the paper's image centre.
    imu : ImuAttitude, optional
        Accepted for a uniform signature and validated, but not used: the method takes θ from the
        geometry (eq. 4) and assumes the phone is flat.

    Returns
    -------
    PoseEstimate
        ``method="dual"``; position (3,) m with z from f·D1/D2; ``R_world_cam = Rz(α − β)``;
        ``heading_deg`` of the device implied by θ (through ``R_device_cam``). Failure (degenerate
        geometry) has ``success=False`` and a reason.

    Raises
    ------
    ValueError
        On malformed input.
    """
    _validate_pair(obs_a, obs_b, camera)
    validate_imu(imu, "imu")
    geom = _pair_geometry(obs_a, obs_b, camera, METHOD)
    if isinstance(geom, PoseEstimate):
        return geom
    # Paper A eq. 4 (their unique definition): θ = β − α, the clockwise angle of the image frame
    # relative to the venue frame, in [0°, 360°)
    theta_cw_deg = geometry.wrap_deg(math.degrees(geom.beta_rad - geom.alpha_rad))
    # Paper A eq. 3 in our right-handed venue frame: offsets turn counter-clockwise by −θ
    ccw_rad = -math.radians(theta_cw_deg)
    from_a, from_b = _positions(geom, ccw_rad)
    # Paper A eq. 2 gives the same point from A and from B; average the two (identical up to rounding)
    position_world_m = 0.5 * (from_a + from_b)
    # upward camera: the optical axis is venue +z and the image frame is turned by −θ about it (any
    # R_device_cam: the device enters only through the heading below)
    R_world_cam = geometry.rot_z(ccw_rad)
    heading_deg = geometry.heading_of_device(R_world_cam @ camera.R_device_cam.T)
    return PoseEstimate(
        success=True,
        method=METHOD,
        position_world_m=position_world_m,
        R_world_cam=R_world_cam,
        heading_deg=heading_deg,
        used_led_ids=(int(obs_a.led_id), int(obs_b.led_id)),
    )


def legacy_candidates(
    obs_a: LedObservation, obs_b: LedObservation, camera: CameraIntrinsics
) -> tuple[LegacyCandidate, LegacyCandidate] | PoseEstimate:
    """The legacy method's two hypotheses θ1 = α − β and θ2 = β − α with their eq. 8 verdicts.

    Returns a failed PoseEstimate instead when the pair is degenerate. Exposed for inspection/tests.
    """
    _validate_pair(obs_a, obs_b, camera)
    geom = _pair_geometry(obs_a, obs_b, camera, METHOD_LEGACY)
    if isinstance(geom, PoseEstimate):
        return geom
    candidates = []
    # Paper A §4.1: θ1 = α − β, θ2 = β − α, each put into eq. 3 as printed
    for theta_rad in (geom.alpha_rad - geom.beta_rad, geom.beta_rad - geom.alpha_rad):
        from_a, from_b = _positions(geom, theta_rad)
        # Paper A eq. 8: |X_θiA − X_θiB| ≤ 0.6 and |Y_θiA − Y_θiB| ≤ 0.6 (m)
        passes = bool(np.all(np.abs(from_a[:2] - from_b[:2]) <= LEGACY_THRESHOLD_M))
        candidates.append(
            LegacyCandidate(
                theta_deg=geometry.wrap_deg(math.degrees(theta_rad)),
                position_from_a_world_m=from_a,
                position_from_b_world_m=from_b,
                passes_eq8=passes,
            )
        )
    return candidates[0], candidates[1]


def solve_dual_legacy(obs_a: LedObservation, obs_b: LedObservation, camera: CameraIntrinsics) -> PoseEstimate:
    """The ±θ dual-LED method Paper A replaced (§4.1), reproduced with its flaw.

    Both rotations θ1 = α − β and θ2 = β − α are tried; a candidate is kept when its A- and
    B-estimates agree within 0.6 m in x and in y (eq. 8). One kept → its position; both kept → their
    **average** (the paper's wrong fix, returned as the method returns it but flagged in ``reason``);
    none kept → failure.

    Returns
    -------
    PoseEstimate
        ``method="dual_legacy"``. When the averaging branch fires, ``success`` is True, ``reason``
        starts with ``"averaged"`` and ``heading_deg``/``R_world_cam`` are None (no single rotation
        underlies the result).

    Raises
    ------
    ValueError
        On malformed input.
    """
    result = legacy_candidates(obs_a, obs_b, camera)
    if isinstance(result, PoseEstimate):
        return result
    kept = [c for c in result if c.passes_eq8]
    ids = (int(obs_a.led_id), int(obs_b.led_id))
    if not kept:
        return PoseEstimate(
            success=False,
            method=METHOD_LEGACY,
            reason="neither ±θ candidate satisfies eq. 8 (A/B estimates differ by more than 0.6 m)",
            used_led_ids=ids,
        )
    if len(kept) == 2:
        return PoseEstimate(
            success=True,
            method=METHOD_LEGACY,
            reason=(
                "averaged: both ±θ candidates satisfied eq. 8, so the legacy method averaged them "
                f"(θ1={kept[0].theta_deg:.1f}°, θ2={kept[1].theta_deg:.1f}°) — Paper A §4.1's flaw, "
                "the result mixes the right and the wrongly rotated estimate"
            ),
            # Paper A §4.1: "take the mean of the two angles' results as the final result"
            position_world_m=0.5 * (kept[0].position_world_m + kept[1].position_world_m),
            used_led_ids=ids,
        )
    (only,) = kept
    R_world_cam = geometry.rot_z(math.radians(only.theta_deg))
    return PoseEstimate(
        success=True,
        method=METHOD_LEGACY,
        position_world_m=only.position_world_m,
        R_world_cam=R_world_cam,
        heading_deg=geometry.heading_of_device(R_world_cam @ camera.R_device_cam.T),
        used_led_ids=ids,
    )


__all__ = [
    "LEGACY_THRESHOLD_M",
    "METHOD",
    "METHOD_LEGACY",
    "LegacyCandidate",
    "legacy_candidates",
    "solve_dual",
    "solve_dual_legacy",
]
