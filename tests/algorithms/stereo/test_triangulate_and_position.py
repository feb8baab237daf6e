"""Triangulation, matching and the two position solvers on exactly projected lamps with pixel noise.

Noise is Gaussian on each pixel coordinate (σ = 0.3 px, a sub-pixel lamp centre), seeded; tolerances
follow from the propagated covariance (the Z² law), as each test says.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.algorithms import geometry
from app.algorithms.stereo import position
from app.algorithms.stereo.position import LampVector
from app.algorithms.stereo.rig import paper_b_rig
from app.algorithms.stereo.triangulate import epipolar_distance_px, match_lamps, triangulate

RIG = paper_b_rig()
SIGMA_PX = 0.3
LEDS = {1: np.array([1.3, 1.4, 3.1]), 2: np.array([1.9, 1.4, 3.1])}  # Paper B: a pair 0.6 m apart


def _observe(
    truth_m: np.ndarray, heading: float, pitch: float, roll: float, rng: np.random.Generator, leds=LEDS
):
    """Noisy left/right pixels of each LED for a rig whose baseline midpoint is at ``truth_m``."""
    R = position.R_world_rig(RIG.R_imu_rig, heading, pitch, roll)
    left, right = [], []
    for P in leds.values():
        p_rig = R.T @ (P - truth_m) + RIG.midpoint_rig_m
        a, b = RIG.project(p_rig)
        left.append(a[0] + rng.normal(0, SIGMA_PX, 2))
        right.append(b[0] + rng.normal(0, SIGMA_PX, 2))
    return np.array(left), np.array(right)


def test_triangulation_follows_the_z_squared_law() -> None:
    rng = np.random.default_rng(1)
    f, baseline = RIG.left.fx_px, RIG.baseline_m
    for depth_m in (1.0, 2.0, 3.0, 4.0):
        point = np.array([0.1, -0.05, depth_m])
        errors, sigmas = [], []
        for _ in range(300):
            a, b = RIG.project(point)
            result = triangulate(
                RIG, a[0] + rng.normal(0, SIGMA_PX, 2), b[0] + rng.normal(0, SIGMA_PX, 2), sigma_px=SIGMA_PX
            )
            assert result is not None
            errors.append(result.p_rig_m[2] - depth_m)
            sigmas.append(math.sqrt(result.covariance_m2[2, 2]))
        # σ_Z = Z² σ_d / (f B), σ_d = √2 σ_px (two independent x coordinates): the covariance says so, and the
        # scatter of 300 trials agrees with it within 15 % (the standard error of a 300-sample σ is ~4 %)
        law = depth_m**2 * math.sqrt(2) * SIGMA_PX / (f * baseline)
        assert np.median(sigmas) == pytest.approx(law, rel=0.05)
        assert float(np.std(errors)) == pytest.approx(law, rel=0.15)


def test_matching_pairs_lamps_on_their_epipolar_lines_and_refuses_the_cross_pairing() -> None:
    rng = np.random.default_rng(2)
    left, right = _observe(
        np.array([1.0, 1.0, 0.5]), 0.0, 0.0, 0.0, rng
    )  # heading 0: the pair along the baseline
    distance = epipolar_distance_px(RIG, left, right)
    # both lamps lie on (nearly) the same epipolar line: the distance alone cannot tell the pairings apart …
    assert distance.max() < 3.0
    # … but the cross pairing triangulates one lamp behind the cameras, so only the right one remains
    matches = match_lamps(RIG, left, right[::-1])
    assert sorted((m.left_index, m.right_index) for m in matches) == [(0, 1), (1, 0)]


@pytest.mark.parametrize("heading_bias_deg", [3.0, 25.0])
def test_dual_led_fixes_and_heading_with_a_biased_compass(heading_bias_deg: float) -> None:
    """25°: a magnet under the compass. Ours sets the prior aside; Paper B replaces it with the lamps' heading."""
    rng = np.random.default_rng(3)
    truth, heading, pitch, roll = np.array([1.0, 1.2, 0.5]), 37.0, 2.0, -1.5
    ours_errors, paper_errors, heading_errors, covered = [], [], [], 0
    for _ in range(100):
        left, right = _observe(truth, heading, pitch, roll, rng)
        matches = match_lamps(RIG, left, right, sigma_px=SIGMA_PX)
        lamps = [
            LampVector(m.point.p_rig_m - RIG.midpoint_rig_m, m.point.covariance_m2, tuple(LEDS.items()))
            for m in matches
        ]
        ours = position.joint_solve(lamps, RIG.R_imu_rig, heading + heading_bias_deg, pitch, roll)
        paper = position.paper_b_solve(lamps, RIG.R_imu_rig, heading + heading_bias_deg, pitch, roll)
        assert ours.success and paper.success and ours.led_ids == (1, 2) and ours.position_m is not None
        error = ours.position_m - truth
        ours_errors.append(float(np.linalg.norm(error)))
        paper_errors.append(float(np.linalg.norm(paper.position_m - truth)))  # type: ignore[operator]
        heading_errors.append(abs(geometry.angle_diff_deg(ours.heading_deg or 0.0, heading)))
        covered += float(error @ np.linalg.solve(ours.covariance_m2, error)) < 7.81  # χ²₃(0.95)
    # the error is the triangulation's (σ_Z ≈ 1.6 cm per lamp at 2.6 m, two lamps): < 3 cm at the 95th
    # percentile; the heading from a 0.6 m pair to < 0.5° (atan(√2·7 mm / 0.6 m) ≈ 1° is the stated σ)
    assert np.percentile(ours_errors, 95) < 0.03 and np.percentile(paper_errors, 95) < 0.03
    assert np.percentile(heading_errors, 95) < 0.5
    # the stated covariance is not over-confident (it counts tilt and map terms the simulation lacks)
    assert covered >= 90


def test_one_lamp_carries_the_compass_error_into_the_position() -> None:
    """Paper B eqs. 3–4: with one lamp the planar error is |l_h| · δψ; ours says so in its covariance."""
    rng = np.random.default_rng(4)
    truth, heading = np.array([1.0, 1.0, 0.5]), 10.0
    leds = {1: LEDS[1]}
    left, right = _observe(truth, heading, 0.0, 0.0, rng, leds)
    (match,) = match_lamps(RIG, left, right)
    lamp = LampVector(
        match.point.p_rig_m - RIG.midpoint_rig_m, match.point.covariance_m2, tuple(leds.items())
    )
    ours = position.joint_solve([lamp], RIG.R_imu_rig, heading + 4.0, 0.0, 0.0)
    paper = position.paper_b_solve([lamp], RIG.R_imu_rig, heading + 4.0, 0.0, 0.0)
    offset_m = float(np.hypot(*(LEDS[1] - truth)[:2]))
    expected_m = offset_m * math.radians(4.0)  # eq. 4: the planar error of a 4° heading error
    for solution in (ours, paper):
        assert solution.position_m is not None
        planar = float(np.hypot(*(solution.position_m - truth)[:2]))
        assert planar == pytest.approx(expected_m, abs=0.01)
    # ours states it: the horizontal σ along the error is about |l_h| · σ_ψ (σ_ψ = 4°)
    assert ours.covariance_m2 is not None
    assert math.sqrt(np.linalg.eigvalsh(ours.covariance_m2[:2, :2]).max()) == pytest.approx(
        expected_m, rel=0.2
    )


def test_one_lamp_of_two_heard_ids_is_an_ambiguous_no_fix_with_both_candidates() -> None:
    rng = np.random.default_rng(5)
    left, right = _observe(np.array([1.0, 1.0, 0.5]), 0.0, 0.0, 0.0, rng, {1: LEDS[1]})
    (match,) = match_lamps(RIG, left, right)
    lamp = LampVector(
        match.point.p_rig_m - RIG.midpoint_rig_m, match.point.covariance_m2, tuple(LEDS.items())
    )
    solution = position.joint_solve([lamp], RIG.R_imu_rig, 0.0, 0.0, 0.0)
    assert not solution.success and "ambiguous" in (solution.reason or "") and len(solution.candidates_m) == 2
    assert not position.paper_b_solve([lamp], RIG.R_imu_rig, 0.0, 0.0, 0.0).success
