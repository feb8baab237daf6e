"""Real-log realism of the photodiode simulator: true installation vs map, robot run, blockage, survey.

The reference figures (RSS logs of a real robot: one upward PD at ~0.31 m, five calibrated ceiling LEDs,
1 Hz) are in the module docstring of :mod:`app.simulation.photodiode`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from app.algorithms.geometry import R_world_device_from_attitude, attitude_from_R_world_device
from app.algorithms.photodiode.calibrate import calibrate_leds, calibrated_leds
from app.algorithms.photodiode.channel import LedEmitter, Receiver, received_power
from app.simulation.photodiode import (
    FIVE_LED_HALL_ROBOT_HEIGHT_M,
    FIVE_LED_HALL_SIZE_M,
    PdInstallation,
    blockage_runs,
    draw_pd_installation,
    five_led_hall,
    ideal_pd_installation,
    paper_c_receiver,
    robot_trajectory,
    simulate_pd_run,
    survey_powers,
    true_received_power,
)

LEDS = five_led_hall()
RX = paper_c_receiver()
HEIGHT_M = FIVE_LED_HALL_ROBOT_HEIGHT_M
MARGIN_M = 0.3
#: every effect of the true installation switched off through the ranges of draw_pd_installation
ALL_OFF = {
    "gain_bias_range": (0.0, 0.0),
    "order_factor_range": (1.0, 1.0),
    "asymmetry_range": (0.0, 0.0),
    "multipath_level_range": (0.0, 0.0),
}


def _floor_points(rng: np.random.Generator, n: int, z_m: float = HEIGHT_M) -> np.ndarray:
    """n points uniform over the hall minus the margin, at height z_m, shape (n, 3)."""
    lo, hi = MARGIN_M, FIVE_LED_HALL_SIZE_M[0] - MARGIN_M
    return np.column_stack([rng.uniform(lo, hi, n), rng.uniform(lo, hi, n), np.full(n, z_m)])


def _tilted_attitudes(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.stack(
        [
            R_world_device_from_attitude(h, p, r)
            for h, p, r in zip(rng.uniform(0, 360, n), rng.uniform(-5, 5, n), rng.uniform(-5, 5, n))
        ]
    )


# --- the hall -----------------------------------------------------------------------------------------


def test_five_led_hall_is_an_irregular_ceiling_layout() -> None:
    pos = np.array([led.position_m for led in LEDS])
    assert pos.shape == (5, 3)
    assert np.all(pos[:, 2] == FIVE_LED_HALL_SIZE_M[2])  # on the ceiling
    assert np.all((pos[:, :2] > 0) & (pos[:, :2] < FIVE_LED_HALL_SIZE_M[0]))
    assert all(np.allclose(led.normal, (0, 0, -1)) for led in LEDS)
    d = np.linalg.norm(pos[:, None, :2] - pos[None, :, :2], axis=2) + np.diag(np.full(5, np.inf))
    nearest = d.min(axis=1)
    assert np.all((nearest >= 1.2) & (nearest <= 2.0))  # brief: spaced ~1.2–2 m
    # not on a rectangle (nor a regular polygon): the x and y coordinates are all distinct
    assert len(set(np.round(pos[:, 0], 3))) == 5 and len(set(np.round(pos[:, 1], 3))) == 5
    # every LED is seen inside the receiver's FOV from everywhere the robot can be
    g = _floor_points(np.random.default_rng(0), 2000)
    assert np.all(received_power(g, LEDS, RX) > 0)


# --- the true installation ----------------------------------------------------------------------------


@pytest.mark.parametrize("use_ideal", [True, False])
def test_all_effects_off_gives_exactly_the_channel_model(use_ideal: bool) -> None:
    rng = np.random.default_rng(1)
    inst = ideal_pd_installation(LEDS) if use_ideal else draw_pd_installation(LEDS, rng, **ALL_OFF)
    pts = _floor_points(rng, 300, 0.5)
    R = _tilted_attitudes(rng, 300)
    # exact: the same float operations (K·1.0, m·1.0, no factor, no floor)
    assert np.array_equal(true_received_power(inst, pts, RX), received_power(pts, LEDS, RX))
    assert np.array_equal(
        true_received_power(inst, pts, RX, R), received_power(pts, LEDS, RX, R_world_device=R)
    )
    narrow = dataclasses.replace(RX, fov_deg=35.0)  # some LEDs outside the FOV read exactly 0
    got = true_received_power(inst, pts, narrow)
    assert np.any(got == 0) and np.array_equal(got, received_power(pts, LEDS, narrow))


def test_gain_and_order_truth_follow_their_definitions() -> None:
    rng = np.random.default_rng(2)
    off = dict(ALL_OFF)
    del off["gain_bias_range"], off["order_factor_range"]
    inst = draw_pd_installation(LEDS, rng, **off)
    assert np.all((inst.gain_bias >= -0.15) & (inst.gain_bias <= 0.35))
    assert np.all((inst.order_factor >= 0.75) & (inst.order_factor <= 1.3))
    true_leds = tuple(
        LedEmitter(led.position_m, led.normal, order_m=m, gain_k=k)
        for led, k, m in zip(LEDS, inst.true_gains_k(RX), inst.true_orders_m, strict=True)
    )
    pts = _floor_points(rng, 200)
    # rounding only: the same model with (K_true, m_true) through the public channel
    np.testing.assert_allclose(
        true_received_power(inst, pts, RX), received_power(pts, true_leds, RX), rtol=1e-12
    )
    below = np.array([[*led.position_m[:2], HEIGHT_M] for led in LEDS])
    ratio = np.diag(true_received_power(inst, below, RX) / received_power(below, LEDS, RX))
    np.testing.assert_allclose(ratio, 1 + inst.gain_bias, rtol=1e-12)  # b is the on-axis error


def test_asymmetry_factor_matches_its_formula_and_survives_calibration() -> None:
    rng = np.random.default_rng(3)
    inst = draw_pd_installation(LEDS, rng, **{**ALL_OFF, "asymmetry_range": (0.03, 0.25)})  # asymmetry only
    assert np.all((inst.asymmetry >= 0.03) & (inst.asymmetry <= 0.25))
    pts = _floor_points(rng, 300)
    ratio = true_received_power(inst, pts, RX) / received_power(pts, LEDS, RX)
    pos = np.array([led.position_m for led in LEDS])
    v = pts[:, None, :] - pos[None]  # LED → receiver
    sin_phi = np.hypot(v[..., 0], v[..., 1]) / np.linalg.norm(v, axis=2)
    azimuth = np.arctan2(v[..., 1], v[..., 0])  # downlight: venue azimuth, counter-clockwise from +x
    expected = 1 + inst.asymmetry * sin_phi * np.cos(azimuth - inst.asymmetry_azimuth_rad)
    np.testing.assert_allclose(ratio, expected, rtol=1e-12)
    # a rotationally symmetric (K, m) cannot absorb it: before calibration its rms is a·rms(sin φ)/√2
    # ≈ 0.4 a; a noise-free calibration removes only the part that correlates with the radius (an LED
    # near a wall is seen mostly from one side) and leaves 0.15–0.27 a here, so > 0.1 a must remain
    survey = _floor_points(rng, 40)
    cal = calibrate_leds(survey, true_received_power(inst, survey, RX), LEDS)
    held = _floor_points(rng, 300)
    r = true_received_power(inst, held, RX) / received_power(held, calibrated_leds(LEDS, cal), RX) - 1
    assert np.all(np.sqrt(np.mean(r**2, axis=0)) > 0.1 * inst.asymmetry)


def test_multipath_floor_is_a_smooth_additive_1_to_4_percent_of_the_power_below() -> None:
    rng = np.random.default_rng(4)
    inst = draw_pd_installation(LEDS, rng, **{**ALL_OFF, "multipath_level_range": (0.01, 0.04)})
    pts = _floor_points(rng, 500)
    floor = true_received_power(inst, pts, RX) - received_power(pts, LEDS, RX)
    h_m = FIVE_LED_HALL_SIZE_M[2] - HEIGHT_M
    # LOS power directly below each LED at the robot height: K/h², K = P_t (m+1) A / 2π with m = 1
    below = np.full(5, 5.0 * 2.0 * RX.area_m2 / (2 * math.pi) / h_m**2)
    under = np.array([[*led.position_m[:2], HEIGHT_M] for led in LEDS])
    np.testing.assert_allclose(np.diag(received_power(under, LEDS, RX)), below, rtol=1e-12)
    rel = floor / (inst.multipath_level[None, :] * below[None, :])  # the shape s(x, y)
    assert np.all((rel >= 0.5 - 1e-12) & (rel <= 1.5 + 1e-12))  # Σ A_j = 0.5 bounds s to [0.5, 1.5]
    assert np.all(rel.std(axis=0) > 0.02)  # it does vary over the hall
    assert np.all((floor / below[None, :] >= 0.005) & (floor / below[None, :] <= 0.06))  # 1–4 % × s
    # smooth: |∇s| ≤ Σ A_j |k_j| ≤ 0.5 · 2π/(2 m) and s ≥ 0.5, so |∇s|/s ≤ π/m: < 3.2 % per cm
    step = true_received_power(inst, pts + [0.01, 0, 0], RX) - received_power(pts + [0.01, 0, 0], LEDS, RX)
    assert np.max(np.abs(step / floor - 1)) < 0.04


def test_calibrated_model_misfit_is_in_the_realistic_band() -> None:
    """With the default installation a 40-point survey calibration leaves a misfit well above the noise.

    Measured over these 8 seeds (200 held-out points × 5 LEDs each, noisy readings, receiver
    horizontal): pooled median |P/P_model − 1| ≈ 2.2 %, 90th percentile ≈ 5.8 %; per-LED median |r|
    1.0–5.5 %, per-LED std 1.5–6.8 %; the nominal map before calibration ≈ 16 %. The real logs show 5–40 % spread per LED at
    0.2–1.3 % noise: the calibrated simulator sits at the low (kind) end of that, which is what the
    brief's ranges give (the survey absorbs gain and order errors, and most of the multipath via m).
    """
    pooled, per_led, nominal, clean = [], [], [], []
    for seed in range(8):
        rng = np.random.default_rng(100 + seed)
        inst = draw_pd_installation(LEDS, rng)
        survey = _floor_points(rng, 40)
        cal = calibrate_leds(survey, survey_powers(inst, rng, survey, RX), LEDS)
        assert cal.success
        held = _floor_points(rng, 200)
        measured = survey_powers(inst, rng, held, RX)
        r = measured / received_power(held, calibrated_leds(LEDS, cal), RX) - 1
        pooled.append(np.abs(r).ravel())
        per_led.append(np.median(np.abs(r), axis=0))
        nominal.append(np.abs(measured / received_power(held, LEDS, RX) - 1).ravel())
        # the same with asymmetry and multipath off: only noise is left after calibration
        plain = draw_pd_installation(LEDS, rng, asymmetry_range=(0.0, 0.0), multipath_level_range=(0.0, 0.0))
        cal_p = calibrate_leds(survey, survey_powers(plain, rng, survey, RX), LEDS)
        meas_p = survey_powers(plain, rng, held, RX)
        clean.append(np.abs(meas_p / received_power(held, calibrated_leds(LEDS, cal_p), RX) - 1).ravel())
    a = np.concatenate(pooled)
    med, p90 = np.median(a), np.percentile(a, 90)
    # bands of about ±40 % around the measured 2.2 % / 5.8 % (seed-to-seed spread of the pooled median
    # is ~±0.5 %): far above the noise (median |ξ|σ ≈ 0.5 %) and below the real logs' worst LEDs; a
    # change of model or ranges that moves the misfit out of them should be looked at
    assert 0.015 < med < 0.035, med
    assert 0.045 < p90 < 0.095, p90
    led = np.concatenate(per_led)
    assert led.max() > 0.04  # some LEDs are clearly worse than others (real: 5–40 % by LED)
    assert led.min() < 0.015
    # calibration matters: the nominal map is off by gain/order errors of 10–35 %
    assert np.median(np.concatenate(nominal)) > 0.08
    # and what it cannot remove is asymmetry/multipath: without them the misfit is the noise
    # (σ_rel ≤ 1.3 %: median |ξ| σ ≤ 0.9 %)
    assert np.median(np.concatenate(clean)) < 0.009


# --- the robot run ------------------------------------------------------------------------------------


def test_trajectory_stays_inside_the_margin_with_bounded_slow_tilt() -> None:
    rng = np.random.default_rng(5)
    n = 2000
    pos, R = robot_trajectory(rng, FIVE_LED_HALL_SIZE_M, n, HEIGHT_M)
    assert pos.shape == (n, 3) and R.shape == (n, 3, 3)
    lo, hi = MARGIN_M, FIVE_LED_HALL_SIZE_M[0] - MARGIN_M
    assert np.all((pos[:, :2] >= lo - 1e-12) & (pos[:, :2] <= hi + 1e-12))
    assert np.all(pos[:, 2] == HEIGHT_M)
    step = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    assert np.all(step <= 0.3 + 1e-9)  # a chord of a 0.3 m arc (speed · dt) is at most 0.3 m
    assert np.median(step) > 0.28  # and nearly straight at 1 s (turn radius ≳ 1 m)
    # it goes everywhere: every 1 m cell of the inner box is visited
    cells = {(int(x), int(y)) for x, y in np.floor(pos[:, :2] - lo)}
    assert len(cells) == 16
    att = np.array([attitude_from_R_world_device(r) for r in R])
    pitch, roll = att[:, 1], att[:, 2]
    assert np.all(np.abs(pitch) <= 5 + 1e-9) and np.all(np.abs(roll) <= 5 + 1e-9)
    assert pitch.std() > 1.0 and roll.std() > 1.0  # it does tilt (stationary σ 2°, clipped at 5°)
    # slowly: per-epoch OU kick σ = 2°·√(1 − e^(−2/20)) ≈ 0.62°; 5σ ≈ 3.1°
    assert np.max(np.abs(np.diff(pitch))) < 3.1 and np.max(np.abs(np.diff(roll))) < 3.1
    # heading along the travel: the device +y axis points roughly along the next step (bounces excepted)
    forward = R[:-1, :2, 1] / np.linalg.norm(R[:-1, :2, 1], axis=1, keepdims=True)
    along = np.sum(forward * np.diff(pos, axis=0)[:, :2], axis=1) / step
    assert np.mean(along > 0.8) > 0.9


def test_blockage_runs_hit_the_fraction_with_runs_of_shadowed_leds() -> None:
    for fraction, max_blocked in [(0.2, 2), (0.35, 3), (0.05, 1)]:
        rng = np.random.default_rng(6)
        n = 1500
        att = blockage_runs(rng, n, 5, blocked_epoch_fraction=fraction, max_blocked=max_blocked)
        assert att.shape == (n, 5)
        blocked = att < 1.0
        any_blocked = blocked.any(axis=1)
        assert any_blocked.sum() == round(fraction * n)  # exact by construction
        assert np.all(att[blocked] <= 0.3) and np.all(att >= 0.0)
        assert np.all(att[~blocked] == 1.0)
        counts = blocked.sum(axis=1)
        assert counts.max() == max_blocked  # (seeded: some run draws the maximum)
        # maximal runs of blocked epochs: one LED set and one factor per LED throughout, 3–15 long
        edges = np.flatnonzero(np.diff(np.concatenate([[0], any_blocked.astype(int), [0]])))
        starts, ends = edges[::2], edges[1::2]
        lengths = ends - starts
        assert np.all(lengths <= 15)
        assert np.sum(lengths < 3) <= 1  # only the last run may be shortened to hit the fraction
        for s, e in zip(starts, ends, strict=True):
            assert np.all(att[s:e] == att[s])
        if max_blocked >= 2:
            # "often two at once": the LED count is uniform in 1..max_blocked per run
            per_run = counts[starts]
            assert np.mean(per_run >= 2) > 0.3


def test_simulated_run_noise_blockage_and_truth() -> None:
    rng = np.random.default_rng(7)
    inst = draw_pd_installation(LEDS, rng)
    pos, R = robot_trajectory(rng, FIVE_LED_HALL_SIZE_M, 600, HEIGHT_M)
    att = blockage_runs(rng, 600, 5)
    run = simulate_pd_run(inst, pos, RX, rng, R_world_device=R, attenuation=att)
    np.testing.assert_array_equal(run.true_powers, true_received_power(inst, pos, RX, R))
    np.testing.assert_array_equal(run.positions_m, pos)
    np.testing.assert_array_equal(run.attenuation, att)
    assert np.all((run.noise_rel >= 0.002) & (run.noise_rel <= 0.013))
    np.testing.assert_allclose(run.sigmas, run.noise_rel[None, :] * run.true_powers, rtol=1e-12)
    z = (run.measured - run.true_powers * att) / run.sigmas
    # 600 samples per LED: the sample std of N(0,1) has σ ≈ 1/√1200 ≈ 0.03; ±0.12 is 4σ
    assert np.all(np.abs(z.std(axis=0) - 1) < 0.12) and np.all(np.abs(z.mean(axis=0)) < 0.17)
    # blocked readings are 0–30 % of the truth (plus ≤ 4σ of noise, σ ≤ 1.3 % of the truth)
    blocked = att < 1
    assert np.all(run.measured[blocked] <= (0.3 + 4 * 0.013) * run.true_powers[blocked])
    # the tilt matters: the same run with a horizontal receiver differs by up to ~tan5°·tan55° ≈ 12 %
    flat = true_received_power(inst, pos, RX)
    change = np.abs(run.true_powers / flat - 1)
    assert 0.03 < change.max() < 0.2


def test_fixed_seed_is_deterministic_and_seeds_differ() -> None:
    def once(seed: int) -> tuple[PdInstallation, np.ndarray, np.ndarray, np.ndarray]:
        rng = np.random.default_rng(seed)
        inst = draw_pd_installation(LEDS, rng)
        pos, R = robot_trajectory(rng, FIVE_LED_HALL_SIZE_M, 50, HEIGHT_M)
        att = blockage_runs(rng, 50, 5)
        run = simulate_pd_run(inst, pos, RX, rng, R_world_device=R, attenuation=att)
        return inst, run.measured, R, survey_powers(inst, rng, pos[:10], RX)

    a, b, c = once(11), once(11), once(12)
    for x, y in zip(a[1:], b[1:], strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a[0].multipath_wavevector_rad_m, b[0].multipath_wavevector_rad_m)
    assert not np.array_equal(a[1], c[1]) and not np.array_equal(a[2], c[2])


def test_bad_arguments_are_refused() -> None:
    rng = np.random.default_rng(8)
    with pytest.raises(ValueError):
        blockage_runs(rng, 100, 5, max_blocked=6)
    with pytest.raises(ValueError):
        blockage_runs(rng, 100, 5, blocked_epoch_fraction=1.0)
    with pytest.raises(ValueError):
        draw_pd_installation(LEDS, rng, asymmetry_range=(0.2, 0.1))
    with pytest.raises(ValueError):
        robot_trajectory(rng, (0.5, 0.5), 10, HEIGHT_M)  # nothing left inside the margin
    inst = ideal_pd_installation(LEDS)
    with pytest.raises(ValueError):
        simulate_pd_run(inst, np.zeros((3, 3)) + 1, Receiver(), rng, attenuation=np.full((3, 5), 2.0))
    with pytest.raises(ValueError):
        dataclasses.replace(inst, gain_bias=np.zeros(4))  # one LED short
