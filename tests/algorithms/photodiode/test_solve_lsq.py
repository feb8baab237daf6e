"""Our weighted least-squares solver: exactness, efficiency vs the CRLB, the rectangle twin, tilt,
calibrated units, a blocked LED among 5, degenerate and malformed input, timing."""

from __future__ import annotations

import numpy as np
import pytest

from app.algorithms import geometry
from app.algorithms.photodiode.channel import LedEmitter, received_power
from app.algorithms.photodiode.crlb import position_crlb
from app.algorithms.photodiode.noise import sigma_for_snr
from app.algorithms.photodiode.solve_lsq import solve_lsq
from app.simulation.photodiode import (
    PAPER_C_ROOM_SIZE_M,
    paper_c_leds,
    paper_c_receiver,
    paper_c_test_grid,
    simulate_powers,
)

ROOM = PAPER_C_ROOM_SIZE_M
#: a "handheld" height prior that excludes the rectangle's twin for receivers up to 1.25 m (the twins of
#: Paper C's grid points at ≤ 1.25 m all lie above 2.3 m)
PRIOR = (0.0, 2.0)


def five_leds():
    return paper_c_leds() + (LedEmitter.from_half_power_angle((1.5, 1.5, 4.0), 5.0, 60.0, code_index=4),)


def test_noise_free_fix_is_exact_under_the_prior():
    leds, rx = paper_c_leds(), paper_c_receiver()
    grid = paper_c_test_grid()
    grid = grid[grid[:, 2] <= 1.25]
    power = received_power(grid, leds, rx)
    for p, truth in zip(power, grid):
        fix = solve_lsq(p, leds, rx, room_size_m=ROOM, z_range_m=PRIOR)
        assert fix.success, fix.reason
        np.testing.assert_allclose(fix.position_m, truth, atol=1e-7)  # noise-free: LM converges to ~1e-9 m


def test_rectangle_twin_is_reported_as_ambiguous_without_a_prior():
    leds, rx = paper_c_leds(), paper_c_receiver()
    p = received_power([2.0, 0.5, 0.25], leds, rx)[0]
    fix = solve_lsq(p, leds, rx, room_size_m=ROOM)
    assert not fix.success and fix.position_m is None
    assert "ambiguous" in fix.reason and "1.647" in fix.reason  # the twin at (1.647, 1.206, 2.898)
    # a fifth LED off the rectangle breaks the twin
    leds5 = five_leds()
    fix5 = solve_lsq(received_power([2.0, 0.5, 0.25], leds5, rx)[0], leds5, rx, room_size_m=ROOM)
    assert fix5.success
    np.testing.assert_allclose(fix5.position_m, [2.0, 0.5, 0.25], atol=1e-7)


def test_error_tracks_the_crlb():
    """Seeded Monte Carlo at 40 dB per-LED SNR: RMS error / sqrt(tr CRLB) over 6 points × 60 trials."""
    rng = np.random.default_rng(2024)
    leds, rx = paper_c_leds(), paper_c_receiver()
    points = np.array(
        [
            [0.5, 0.5, 0.25],
            [1.5, 1.0, 0.5],
            [2.5, 2.0, 0.75],
            [1.0, 1.5, 1.0],
            [2.0, 2.5, 0.5],
            [1.5, 1.5, 0.25],
        ]
    )
    ratios = []
    for truth in points:
        p0 = received_power(truth, leds, rx)[0]
        sig = sigma_for_snr(p0, 40.0)
        bound = position_crlb(truth, leds, rx, sig).rms_m
        errs = []
        for _ in range(60):
            fix = solve_lsq(
                p0 + sig * rng.standard_normal(4), leds, rx, sigmas=sig, room_size_m=ROOM, z_range_m=PRIOR
            )
            assert fix.success, fix.reason
            errs.append(np.sum((fix.position_m - truth) ** 2))
        ratios.append(np.sqrt(np.mean(errs)) / bound)
    mean_ratio = float(np.mean(ratios))
    print(f"lsq RMS error / CRLB per point: {np.round(ratios, 2)}, mean {mean_ratio:.2f}")
    # measured ≈ 1.0 (ML is efficient at 40 dB); 60 trials give ±10 % on an RMS, so 1.5× is a safe ceiling
    assert mean_ratio < 1.5


def test_covariance_and_crlb_are_reported():
    rng = np.random.default_rng(1)
    leds, rx = paper_c_leds(), paper_c_receiver()
    truth = np.array([1.0, 2.0, 0.5])
    s = simulate_powers(truth, leds, rx, rng, snr_db=40.0)
    fix = solve_lsq(s.measured[0], leds, rx, sigmas=s.sigmas[0], room_size_m=ROOM, z_range_m=PRIOR)
    assert fix.success and fix.covariance_m2.shape == (3, 3)
    bound = position_crlb(truth, leds, rx, s.sigmas[0]).rms_m
    assert fix.crlb_m == pytest.approx(bound, rel=0.05)  # evaluated at the fix, cm away from the truth
    assert np.sqrt(np.trace(fix.covariance_m2)) == pytest.approx(fix.crlb_m, rel=1e-9)


def test_known_height_two_unknowns():
    leds, rx = paper_c_leds(), paper_c_receiver()
    truth = np.array([0.7, 2.1, 1.75])
    fix = solve_lsq(received_power(truth, leds, rx)[0], leds, rx, height_m=1.75, room_size_m=ROOM)
    assert fix.success
    np.testing.assert_allclose(fix.position_m, truth, atol=1e-7)
    assert fix.covariance_m2[2, 2] == 0.0  # z known: its row and column are zero


def test_tilted_receiver_from_imu():
    leds, rx = five_leds(), paper_c_receiver()
    truth = np.array([1.8, 1.1, 0.9])
    R = geometry.R_world_device_from_attitude(35.0, pitch_deg=12.0, roll_deg=-8.0)
    p = received_power(truth, leds, rx, R_world_device=R)[0]
    sig = sigma_for_snr(p, 50.0)
    p_noisy = p + sig * np.random.default_rng(3).standard_normal(p.size)
    fix = solve_lsq(p_noisy, leds, rx, sigmas=sig, R_world_device=R, room_size_m=ROOM)
    assert fix.success, fix.reason
    assert np.linalg.norm(fix.position_m - truth) < 4 * fix.crlb_m  # single draw within 4× the RMS bound
    flat = solve_lsq(p_noisy, leds, rx, sigmas=sig, room_size_m=ROOM)  # ignoring the tilt
    assert not flat.success or np.linalg.norm(flat.position_m - truth) > 10 * fix.crlb_m


def test_calibrated_gains_in_arbitrary_units():
    rx = paper_c_receiver()
    base = five_leds()
    from app.algorithms.photodiode.channel import effective_gain

    counts_per_w = 3.7e9  # ADC counts per watt
    cal = tuple(
        LedEmitter(position_m=l.position_m, gain_k=effective_gain(l, rx) * counts_per_w, order_m=1.0)
        for l in base
    )
    truth = np.array([2.4, 0.8, 1.1])
    fix = solve_lsq(received_power(truth, base, rx)[0] * counts_per_w, cal, rx, room_size_m=ROOM)
    assert fix.success
    np.testing.assert_allclose(fix.position_m, truth, atol=1e-7)


@pytest.mark.parametrize("blocked", [0, 2])
def test_blocked_led_among_five_is_set_aside(blocked):
    rng = np.random.default_rng(10 + blocked)
    leds, rx = five_leds(), paper_c_receiver()
    truth = np.array([1.0, 1.2, 0.8])
    clean = received_power(truth, leds, rx)[0]
    s = simulate_powers(truth, leds, rx, rng, snr_db=40.0, blocked_led=blocked, blocked_fraction=0.3)
    fix = solve_lsq(s.measured[0], leds, rx, sigmas=s.sigmas[0], room_size_m=ROOM)
    assert fix.success, fix.reason
    assert list(fix.set_aside) == [blocked] and "blocked or shadowed" in fix.set_aside[blocked]
    assert np.linalg.norm(fix.position_m - truth) < 4 * fix.crlb_m  # clean 4-LED fix, within 4× its bound
    assert clean[blocked] > 0


def test_reflected_light_is_model_error_not_a_blocked_led():
    # +25 % on one LED at 1 % noise, with the 5 % model error a calibrated venue states at least. A blocked
    # LED only loses light; one reading *above* the model is model error: it is never set aside, the fit
    # keeps it and widens its covariance by the misfit (Birge ratio), so the truth stays inside the reported
    # 95 % radius
    from app.algorithms.fix import horizontal_radius_95_m
    from app.algorithms.photodiode.solve_lsq import LsqParams

    rng = np.random.default_rng(4)
    leds, rx = five_leds(), paper_c_receiver()
    truth = np.array([2.1, 2.2, 0.6])
    for reflected in (1, 4):
        s = simulate_powers(truth, leds, rx, rng, snr_db=40.0, reflection_led=reflected, reflection_bias=0.25)
        fix = solve_lsq(s.measured[0], leds, rx, sigmas=s.sigmas[0], model_error_rel=[0.05] * 5, room_size_m=ROOM,
                        z_range_m=PRIOR)  # fmt: skip
        assert fix.success and not fix.set_aside, fix.reason
        error = np.linalg.norm(fix.position_m[:2] - truth[:2])
        assert error <= horizontal_radius_95_m(fix.covariance_m2)
    # a robust loss down-weights the odd LED: closer than plain least squares on the same powers
    s = simulate_powers(truth, leds, rx, rng, snr_db=40.0, reflection_led=4, reflection_bias=0.25)
    robust = solve_lsq(s.measured[0], leds, rx, sigmas=s.sigmas[0], room_size_m=ROOM, z_range_m=PRIOR,
                       params=LsqParams(loss="soft_l1"))  # fmt: skip
    plain = solve_lsq(s.measured[0], leds, rx, sigmas=s.sigmas[0], room_size_m=ROOM, z_range_m=PRIOR,
                      params=LsqParams(max_reduced_chi2=1e9))  # fmt: skip
    err, err_plain = (np.linalg.norm(f.position_m - truth) for f in (robust, plain))
    print(f"+25 % reflection on the centre LED: soft_l1 {err * 100:.2f} cm, plain {err_plain * 100:.2f} cm")
    # measured 9.5 vs 22.5 cm before model-error weighting; the robust loss must stay clearly better
    assert err < 0.6 * err_plain


def test_degenerate_and_failing_inputs_are_reported():
    rx = paper_c_receiver()
    line = [LedEmitter(position_m=(x, 1.5, 4.0), power_w=5.0) for x in (0.0, 1.5, 3.0)]
    p = received_power([1.0, 1.0, 1.0], line, rx)[0]
    fix = solve_lsq(p, line, rx, room_size_m=ROOM)
    assert not fix.success and "collinear" in fix.reason and fix.position_m is None
    leds = paper_c_leds()
    out_of_view = solve_lsq(
        received_power([1.5, 1.5, 4.5], leds, rx)[0], leds, rx
    )  # above the LEDs: all zero
    assert not out_of_view.success and "0 LED(s) with signal" in out_of_view.reason
    some = received_power([1.0, 1.0, 1.0], leds, rx)[0]
    some[[0, 1]] = [0.0, -1e-9]
    fix = solve_lsq(some, leds, rx)
    assert not fix.success and set(fix.set_aside) == {0, 1}


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_powers_raise(bad):
    leds, rx = paper_c_leds(), paper_c_receiver()
    p = received_power([1.0, 1.0, 1.0], leds, rx)[0]
    p[1] = bad
    with pytest.raises(ValueError, match="powers"):
        solve_lsq(p, leds, rx)
    with pytest.raises(ValueError, match="sigmas"):
        solve_lsq(np.abs(np.nan_to_num(p, posinf=1e-6)), leds, rx, sigmas=[1, 1, 0, 1])


def test_two_leds_with_a_known_height() -> None:
    """2 unknowns need 2 LEDs; the mirror about their line is ruled out by the room, or reported."""
    from app.simulation.photodiode import paper_c_leds, paper_c_receiver, simulate_powers

    leds = list(paper_c_leds())
    receiver = paper_c_receiver()
    truth = np.array([1.0, 2.0, 0.75])
    samples = simulate_powers(truth[None], tuple(leds), receiver, np.random.default_rng(3), snr_db=50)
    p, s = samples.measured[0], samples.sigmas[0]
    # LEDs (0,0) and (3,0): the mirror image (y < 0) lies outside the room, so the fix is unique.
    # 50 dB gives a ~1 cm CRLB in (x, y) here; 4 cm is ≈ 4 σ.
    edge = solve_lsq(p[:2], leds[:2], receiver, sigmas=s[:2], height_m=0.75, room_size_m=(3, 3, 4))
    assert edge.success and np.linalg.norm(edge.position_m[:2] - truth[:2]) < 0.04
    # LEDs (0,0) and (3,3): the mirror about the diagonal is inside the room → no guess
    diagonal = solve_lsq(
        p[[0, 2]], [leds[0], leds[2]], receiver, sigmas=s[[0, 2]], height_m=0.75, room_size_m=(3, 3, 4)
    )
    assert not diagonal.success and "ambiguous" in diagonal.reason and "off the line" in diagonal.reason
    one = solve_lsq(p[:1], leds[:1], receiver, sigmas=s[:1], height_m=0.75, room_size_m=(3, 3, 4))
    assert not one.success and "need ≥ 2" in one.reason
