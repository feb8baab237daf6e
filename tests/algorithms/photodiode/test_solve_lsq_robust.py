"""Issue 11's solver behaviours against simulated truth: model-error weighting, two blocked LEDs of five,
the mirror twin of the two LEDs that remain, and fixes pinned on the venue box (outside the venue)."""

from __future__ import annotations

import numpy as np

from app.algorithms.fix import horizontal_radius_95_m
from app.algorithms.photodiode.channel import received_power
from app.algorithms.photodiode.solve_lsq import LsqParams, solve_lsq
from app.simulation.photodiode import (
    FIVE_LED_HALL_SIZE_M,
    five_led_hall,
    paper_c_leds,
    paper_c_receiver,
)

HALL = FIVE_LED_HALL_SIZE_M
HEIGHT_M = 0.31
RX = paper_c_receiver()


def _readings(truth: np.ndarray, leds, rng: np.random.Generator, noise_rel: float = 0.005):
    clean = received_power(truth, leds, RX)[0]
    sigma = noise_rel * clean
    return clean + sigma * rng.standard_normal(clean.size), sigma


def test_model_error_widens_the_covariance_by_its_share_of_sigma():
    # σ² = σ_noise² + (ε·P)²: at 0.5 % noise a stated 10 % model error dominates, so the 95 % radius must grow
    # by roughly the σ ratio (≥ 8×, the ratio of 10.0 to 0.5 % less the geometry's weighting); the position
    # itself is near the truth either way (the readings carry no model error)
    rng = np.random.default_rng(1)
    leds = five_led_hall()
    truth = np.array([2.0, 1.9, HEIGHT_M])
    y, sigma = _readings(truth, leds, rng)
    tight = solve_lsq(y, leds, RX, sigmas=sigma, height_m=HEIGHT_M, room_size_m=HALL)
    loose = solve_lsq(
        y, leds, RX, sigmas=sigma, model_error_rel=[0.1] * 5, height_m=HEIGHT_M, room_size_m=HALL
    )
    assert tight.success and loose.success
    r_tight, r_loose = (horizontal_radius_95_m(f.covariance_m2) for f in (tight, loose))
    assert r_loose > 8 * r_tight
    assert np.linalg.norm(loose.position_m[:2] - truth[:2]) < r_tight * 3


def test_two_blocked_leds_of_five_are_set_aside():
    # LEDs 0 and 3 read 10 % and 25 % of their power (a person and a shelf): a leave-one-out consensus
    # cannot repair two; the subset search sets both aside as blocked, and the fix from the other three is
    # within its own 95 % radius of the truth (ε = 5 %, 0.5 % noise, seeded)
    rng = np.random.default_rng(2)
    leds = five_led_hall()
    for truth in (
        np.array([1.6, 1.8, HEIGHT_M]),
        np.array([2.4, 2.2, HEIGHT_M]),
        np.array([1.2, 2.8, HEIGHT_M]),
    ):
        y, sigma = _readings(truth, leds, rng)
        y[0] *= 0.10
        y[3] *= 0.25
        fix = solve_lsq(
            y, leds, RX, sigmas=sigma, model_error_rel=[0.05] * 5, height_m=HEIGHT_M, room_size_m=HALL
        )
        assert fix.success, fix.reason
        assert sorted(fix.set_aside) == [0, 3] and all("blocked" in r for r in fix.set_aside.values())
        assert np.linalg.norm(fix.position_m[:2] - truth[:2]) <= horizontal_radius_95_m(fix.covariance_m2)
        plain = solve_lsq(y, leds, RX, sigmas=sigma, height_m=HEIGHT_M, room_size_m=HALL,
                          params=LsqParams(consensus=False, max_reduced_chi2=np.inf))  # fmt: skip
        # the naive fit is pulled metres-to-decimetres off by the two dark LEDs
        assert np.linalg.norm(plain.position_m[:2] - truth[:2]) > 5 * np.linalg.norm(
            fix.position_m[:2] - truth[:2]
        )


def test_mirror_twin_of_the_two_leds_left_is_ruled_out_or_reported():
    # Paper C's rectangle at a known height with two adjacent corners blocked: the two LEDs left lie on a line,
    # and the mirror image of the truth about it fits them exactly. A blocked LED only loses light, so a twin
    # at which a "blocked" LED would read more than the model allows is ruled out; where both survive, the
    # answer is "ambiguous" with both candidates — never a confident twin
    rng = np.random.default_rng(3)
    leds = paper_c_leds()
    outcomes = []
    for _ in range(12):
        truth = np.array([rng.uniform(0.5, 2.5), rng.uniform(0.5, 2.5), HEIGHT_M])
        y, sigma = _readings(truth, leds, rng)
        y[0] *= 0.05
        y[1] *= 0.05
        fix = solve_lsq(y, leds, RX, sigmas=sigma, model_error_rel=[0.05] * 4, height_m=HEIGHT_M,
                        room_size_m=(3.0, 3.0, 4.0))  # fmt: skip
        if fix.success:
            error = np.linalg.norm(fix.position_m[:2] - truth[:2])
            assert error <= 3 * horizontal_radius_95_m(fix.covariance_m2), (truth, fix.position_m)
            outcomes.append("fix")
        else:
            assert "ambiguous" in fix.reason or "inconsistent" in fix.reason, fix.reason
            if "ambiguous" in fix.reason:
                assert min(np.linalg.norm(np.asarray(c)[:2] - truth[:2]) for c in fix.candidates_m) < 0.1
            outcomes.append("no-fix")
    assert "fix" in outcomes  # the one-sided test does resolve some twins (measured 7 of 12)


def test_a_receiver_outside_the_venue_is_a_no_fix_not_a_fix_on_the_wall():
    # the robot has driven 0.8 m past the venue's x = 0 wall (the map ends there): the best fit inside the
    # box sits on the wall, and the unconstrained minimum lies far beyond it — a no-fix "outside the venue"
    # with the pinned point as its candidate, never a success with a small accuracy_m
    rng = np.random.default_rng(4)
    leds = five_led_hall()
    truth = np.array([-0.8, 2.0, HEIGHT_M])
    y, sigma = _readings(truth, leds, rng)
    fix = solve_lsq(
        y, leds, RX, sigmas=sigma, model_error_rel=[0.05] * 5, height_m=HEIGHT_M, room_size_m=HALL
    )
    assert not fix.success and fix.reason.startswith("outside the venue"), fix.reason
    assert abs(fix.candidates_m[0][0]) < 1e-3
    # just inside the wall (0.05 m) the fix is made and covers the truth
    inside = np.array([0.05, 2.0, HEIGHT_M])
    y, sigma = _readings(inside, leds, rng)
    fix = solve_lsq(
        y, leds, RX, sigmas=sigma, model_error_rel=[0.05] * 5, height_m=HEIGHT_M, room_size_m=HALL
    )
    assert fix.success, fix.reason
    assert np.linalg.norm(fix.position_m[:2] - inside[:2]) <= horizontal_radius_95_m(fix.covariance_m2)
