"""World position (and heading) of a stereo rig from triangulated lamps of known venue positions.

Notation: ``l_i`` is lamp i's vector from the rig's reference point (the baseline midpoint) in the rig
frame, from triangulation, with covariance Σ_i; ``P_i`` its venue position from the map; the IMU gives
pitch and roll (accurate, 0.05–0.1°) and a magnetic heading ψ_imu (1–4°, and biased near magnets).
``R(ψ) = R_world_imu(ψ, pitch, roll) · R_imu_rig``; note R(ψ) = Rz(−ψ) · R(0) (heading clockwise from
venue +y, :mod:`app.algorithms.geometry`).

* **Paper B** (Sun et al. 2020), the baseline:
  - eq. 2, one lamp: D = P − R(ψ_imu) · l;
  - §2.6, two lamps whose identities are known only as a set (the photodiode heard both ids): each of
    the two assignments implies a heading (the one turning R(0)·(l₂ − l₁) onto P₂ − P₁ in the floor
    plane); the assignment whose heading is within C = 50° of ψ_imu is accepted and its heading replaces
    the magnetic one; D = mean of P_i − R(ψ_c) · l_i.
* **Ours**: position and heading solved jointly by weighted least squares over every lamp,
  r_i = D + R(ψ) · l_i − P_i with covariance R Σ_i Rᵀ + (σ_map² + (σ_tilt |l_i|)²) I, plus the magnetic
  heading as a prior (ψ − ψ_imu)/σ_ψ. An assignment implying a heading ≥ C = 50° from the compass is
  rejected (Paper B's gate); the prior is dropped (with a note) when the lamps contradict it by more than
  3σ but less than C — a magnet's bias then does not pull the fix. With one lamp the prior is all that fixes ψ,
  and the covariance carries the heading error into the horizontal position (Paper B eqs. 3–4: a planar
  error |l_h| · δψ). Every assignment of the lamps to the map LEDs they may be is tried; two that fit
  within Δχ² = 9 at different places are an "ambiguous" no-fix with both candidates.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from app.algorithms import geometry

FloatArray = NDArray[np.float64]

#: Paper B §2.6: an assignment is accepted when the heading it implies is within C of the IMU's
PAPER_B_ACCEPT_DEG = 50.0
#: two assignments within this χ² of each other and this far apart are an ambiguous geometry
AMBIGUITY_DELTA_CHI2 = 9.0
DISTINCT_CANDIDATES_M = 0.05
#: the lamps contradict the magnetic heading prior beyond this many σ: the prior is dropped
PRIOR_CONFLICT_SIGMA = 3.0
GAUSS_NEWTON_STEPS = 8


@dataclass(frozen=True)
class LampVector:
    """One triangulated lamp: its vector from the baseline midpoint (rig frame) and its candidates.

    ``candidates`` are the map LEDs it may be: (led_id, venue position (3,) m) — one when its beacon was
    decoded, the heard set when only the photodiode named them.
    """

    l_rig_m: FloatArray
    covariance_rig_m2: FloatArray
    candidates: tuple[tuple[int, FloatArray], ...]


@dataclass(frozen=True)
class StereoSolution:
    success: bool
    reason: str | None
    position_m: FloatArray | None = None
    heading_deg: float | None = None
    covariance_m2: FloatArray | None = None
    heading_sigma_deg: float | None = None
    chi2: float | None = None
    led_ids: tuple[int, ...] = ()  #: the map LED each lamp was assigned (in lamp order)
    notes: tuple[str, ...] = ()
    candidates_m: tuple[FloatArray, ...] = field(default_factory=tuple)


def R_world_rig(R_imu_rig: FloatArray, heading_deg: float, pitch_deg: float, roll_deg: float) -> FloatArray:
    """Rig-to-venue rotation for an attitude (degrees): R_world_imu · R_imu_rig."""
    return geometry.R_world_device_from_attitude(heading_deg, pitch_deg, roll_deg) @ R_imu_rig


def implied_heading_deg(
    R0: FloatArray, l1: FloatArray, l2: FloatArray, P1: FloatArray, P2: FloatArray
) -> float:
    """The heading ψ for which Rz(−ψ) · R0 · (l₂ − l₁) points along P₂ − P₁ in the floor plane (deg)."""
    v = R0 @ (l2 - l1)
    w = P2 - P1
    # Rz(−ψ) turns a floor vector by −ψ counter-clockwise: angle(w) = angle(v) − ψ
    return geometry.wrap_deg(math.degrees(math.atan2(v[1], v[0]) - math.atan2(w[1], w[0])))


def paper_b_solve(
    lamps: Sequence[LampVector], R_imu_rig: FloatArray, heading_deg: float, pitch_deg: float, roll_deg: float
) -> StereoSolution:
    """Paper B's eq. 2 (one lamp) and §2.6 (two lamps) — module docstring. More lamps: the first two."""
    if not lamps:
        return StereoSolution(False, "no lamp seen in both images")
    R_imu = R_world_rig(R_imu_rig, heading_deg, pitch_deg, roll_deg)
    if len(lamps) == 1:
        lamp = lamps[0]
        if len(lamp.candidates) != 1:
            return StereoSolution(False, "one lamp of unknown identity: Paper B needs its LED-ID")
        led_id, P = lamp.candidates[0]
        # Paper B eq. 2: D = P − R · l
        return StereoSolution(
            True, None, P - R_imu @ lamp.l_rig_m, geometry.wrap_deg(heading_deg), led_ids=(led_id,)
        )
    first, second = lamps[0], lamps[1]
    pool = {led_id: P for lamp in (first, second) for led_id, P in lamp.candidates}
    if len(pool) != 2:
        return StereoSolution(False, "Paper B §2.6 needs exactly two known LEDs for two lamps")
    (id_a, P_a), (id_b, P_b) = pool.items()
    R0 = R_world_rig(R_imu_rig, 0.0, pitch_deg, roll_deg)
    accepted = []
    for (i1, P1), (i2, P2) in (((id_a, P_a), (id_b, P_b)), ((id_b, P_b), (id_a, P_a))):
        if not (_may_be(first, i1) and _may_be(second, i2)):
            continue
        psi = implied_heading_deg(R0, first.l_rig_m, second.l_rig_m, P1, P2)
        if abs(geometry.angle_diff_deg(psi, heading_deg)) < PAPER_B_ACCEPT_DEG:
            accepted.append((psi, (i1, i2), (P1, P2)))
    if len(accepted) != 1:
        why = "no assignment" if not accepted else "both assignments"
        return StereoSolution(
            False, f"ambiguous: {why} within Paper B's C = {PAPER_B_ACCEPT_DEG:g}° of the IMU heading"
        )
    psi, ids, (P1, P2) = accepted[0]
    R_c = R_world_rig(R_imu_rig, psi, pitch_deg, roll_deg)
    # Paper B eq. 2 with the corrected heading, averaged over the two lamps
    D = 0.5 * ((P1 - R_c @ first.l_rig_m) + (P2 - R_c @ second.l_rig_m))
    return StereoSolution(True, None, D, psi, led_ids=ids)


def _may_be(lamp: LampVector, led_id: int) -> bool:
    return any(candidate == led_id for candidate, _ in lamp.candidates)


@dataclass(frozen=True)
class JointParams:
    """Ours: the accuracies the joint solve weighs with (1-σ)."""

    heading_sigma_deg: float = 4.0  #: the magnetic heading (Paper B: 1–4°)
    tilt_sigma_deg: float = 0.1  #: pitch and roll (Paper B: 0.05–0.1°)
    map_sigma_m: float = 0.005  #: the surveyed LED positions


def joint_solve(
    lamps: Sequence[LampVector],
    R_imu_rig: FloatArray,
    heading_deg: float | None,
    pitch_deg: float,
    roll_deg: float,
    params: JointParams = JointParams(),
) -> StereoSolution:
    """Ours (module docstring): position and heading by weighted least squares over every lamp."""
    if not lamps:
        return StereoSolution(False, "no lamp seen in both images")
    if any(not lamp.candidates for lamp in lamps):
        return StereoSolution(False, "a lamp with no candidate LED")
    if len(lamps) == 1 and heading_deg is None:
        return StereoSolution(False, "one lamp and no heading: the heading is undetermined")
    options = [lamp.candidates for lamp in lamps]
    results: list[tuple[float, StereoSolution]] = []
    for assignment in itertools.islice(itertools.product(*options), 5040):
        ids = [led_id for led_id, _ in assignment]
        if len(set(ids)) != len(ids):
            continue
        solution = _solve_assignment(
            lamps, [P for _, P in assignment], ids, R_imu_rig, heading_deg, pitch_deg, roll_deg, params
        )
        if solution.success and solution.chi2 is not None:
            results.append((solution.chi2, solution))
    if not results:
        return StereoSolution(False, "no assignment of the lamps to the map LEDs converged")
    results.sort(key=lambda item: item[0])
    best_chi2, best = results[0]
    rivals = [
        s
        for chi2, s in results[1:]
        if chi2 - best_chi2 < AMBIGUITY_DELTA_CHI2
        and s.position_m is not None
        and best.position_m is not None
        and float(np.linalg.norm(s.position_m - best.position_m)) > DISTINCT_CANDIDATES_M
    ]
    if rivals:
        return StereoSolution(
            False,
            f"ambiguous: {len(rivals) + 1} assignments of the lamps to the map LEDs fit equally well",
            candidates_m=tuple(s.position_m for s in [best, *rivals] if s.position_m is not None),
        )
    return best


def _solve_assignment(
    lamps: Sequence[LampVector],
    points_m: Sequence[FloatArray],
    ids: Sequence[int],
    R_imu_rig: FloatArray,
    heading_deg: float | None,
    pitch_deg: float,
    roll_deg: float,
    params: JointParams,
) -> StereoSolution:
    P = np.array(points_m, dtype=float)
    notes: list[str] = []
    R0 = R_world_rig(R_imu_rig, 0.0, pitch_deg, roll_deg)
    if len(lamps) >= 2:
        psi0 = implied_heading_deg(R0, lamps[0].l_rig_m, lamps[1].l_rig_m, P[0], P[1])
        if heading_deg is not None and abs(geometry.angle_diff_deg(psi0, heading_deg)) >= PAPER_B_ACCEPT_DEG:
            # as Paper B §2.6: an assignment implying a heading ≥ C from the compass is not the right one
            # (a magnet's bias stays well inside C; the mirror assignment is ~180° off)
            return StereoSolution(
                False, f"the assignment implies a heading ≥ {PAPER_B_ACCEPT_DEG:g}° from the compass"
            )
    else:
        assert heading_deg is not None
        psi0 = heading_deg
    use_prior = heading_deg is not None
    for attempt in range(2):
        state = _gauss_newton(lamps, P, R0, psi0, heading_deg if use_prior else None, params)
        if state is None:
            return StereoSolution(False, "numerical failure: the normal equations are singular")
        D, psi, cov4, chi2, prior_z = state
        if use_prior and len(lamps) >= 2 and abs(prior_z) > PRIOR_CONFLICT_SIGMA and attempt == 0:
            # the lamps disagree with the magnetic heading by > 3σ: a magnet's bias; solve without it
            notes.append(
                f"magnetic heading set aside: the lamps put the heading {geometry.angle_diff_deg(psi, heading_deg or 0.0):+.1f}° "
                "from it (beyond 3σ), e.g. a magnet near the compass"
            )
            use_prior = False
            continue
        break
    n_residuals = 3 * len(lamps) + (1 if use_prior else 0)
    dof = n_residuals - 4
    scale = max(1.0, chi2 / dof) if dof > 0 else 1.0  # Birge: widen when the misfit exceeds the stated noise
    cov4 = cov4 * scale
    return StereoSolution(
        True, None, D, geometry.wrap_deg(psi), cov4[:3, :3], math.degrees(math.sqrt(max(cov4[3, 3], 0.0))),
        chi2, tuple(ids), tuple(notes),
    )  # fmt: skip


def _gauss_newton(
    lamps: Sequence[LampVector],
    P: FloatArray,
    R0: FloatArray,
    psi0_deg: float,
    prior_deg: float | None,
    params: JointParams,
) -> tuple[FloatArray, float, FloatArray, float, float] | None:
    """Minimise Σ r_iᵀ S_i⁻¹ r_i + ((ψ − ψ_imu)/σ_ψ)², r_i = D + Rz(−ψ) R0 l_i − P_i; returns (D, ψ°, cov, χ², prior z)."""
    psi = math.radians(psi0_deg)
    L = np.array([lamp.l_rig_m for lamp in lamps])
    D = np.mean(P - (geometry.rot_z(-psi) @ R0 @ L.T).T, axis=0)
    sigma_psi = math.radians(params.heading_sigma_deg)
    tilt = math.radians(params.tilt_sigma_deg)
    for _ in range(GAUSS_NEWTON_STEPS + 1):
        Rz = geometry.rot_z(-psi)
        R = Rz @ R0
        # d/dψ of Rz(−ψ) = −[[−sin, −cos],[cos, −sin]] evaluated at −ψ
        dRz = (
            np.array(
                [
                    [-math.sin(-psi), -math.cos(-psi), 0.0],
                    [math.cos(-psi), -math.sin(-psi), 0.0],
                    [0.0, 0.0, 0.0],
                ]
            )
            * -1.0
        )
        rows_J, rows_r = [], []
        for lamp, P_i in zip(lamps, P, strict=True):
            S = R @ lamp.covariance_rig_m2 @ R.T + (
                params.map_sigma_m**2 + (tilt * float(np.linalg.norm(lamp.l_rig_m))) ** 2
            ) * np.eye(3)
            W_half = np.linalg.cholesky(np.linalg.inv(S)).T  # S⁻¹ = W_halfᵀ W_half
            r = D + R @ lamp.l_rig_m - P_i
            J = np.hstack([np.eye(3), (dRz @ R0 @ lamp.l_rig_m).reshape(3, 1)])
            rows_J.append(W_half @ J)
            rows_r.append(W_half @ r)
        if prior_deg is not None:
            rows_J.append(np.array([[0.0, 0.0, 0.0, 1.0 / sigma_psi]]))
            rows_r.append(
                np.array([math.radians(geometry.angle_diff_deg(math.degrees(psi), prior_deg)) / sigma_psi])
            )
        J_all = np.vstack(rows_J)
        r_all = np.concatenate(rows_r)
        normal = J_all.T @ J_all
        try:
            cov = np.linalg.inv(normal)
        except np.linalg.LinAlgError:
            return None
        step = -cov @ (J_all.T @ r_all)
        D = D + step[:3]
        psi = psi + float(step[3])
        if float(np.linalg.norm(step[:3])) < 1e-9 and abs(float(step[3])) < 1e-10:
            break
    # the final residuals and the prior's standardised misfit at the solution
    chi2 = float(r_all @ r_all)
    prior_z = (
        0.0
        if prior_deg is None
        else math.radians(geometry.angle_diff_deg(math.degrees(psi), prior_deg)) / sigma_psi
    )
    return np.asarray(D, dtype=float), math.degrees(psi), np.asarray(cov, dtype=float), chi2, prior_z
