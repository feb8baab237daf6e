"""Calibration of K and m from a noisy survey, and refusals when the survey cannot determine them."""

from __future__ import annotations

import numpy as np
import pytest

from app.algorithms.photodiode.calibrate import calibrate_leds, calibrated_leds
from app.algorithms.photodiode.channel import LedEmitter, effective_gain, received_power
from app.algorithms.photodiode.solve_lsq import solve_lsq
from app.simulation.photodiode import PAPER_C_ROOM_SIZE_M, paper_c_receiver


def true_leds():
    return (
        LedEmitter(position_m=(0.0, 0.0, 4.0), power_w=5.0, order_m=1.0),
        LedEmitter(position_m=(3.0, 0.0, 4.0), power_w=4.0, order_m=1.4),
        LedEmitter(position_m=(3.0, 3.0, 4.0), power_w=6.0, order_m=0.8),
        LedEmitter(position_m=(0.0, 3.0, 4.0), power_w=5.5, order_m=1.2),
        LedEmitter(position_m=(1.5, 1.5, 4.0), power_w=5.0, order_m=2.0),
    )


def test_recovers_gain_and_order_from_noisy_survey():
    rng = np.random.default_rng(9)
    rx = paper_c_receiver()
    leds = true_leds()
    survey = np.array([(x, y, z) for x in (0.3, 1.5, 2.7) for y in (0.3, 1.5, 2.7) for z in (0.5, 1.5)])
    counts = 1e9  # the survey reports ADC counts, not watts
    clean = received_power(survey, leds, rx) * counts
    noisy = clean * (1 + 0.01 * rng.standard_normal(clean.shape))  # 1 % (40 dB) multiplicative noise
    out = calibrate_leds(survey, noisy, [LedEmitter(position_m=l.position_m, power_w=1.0) for l in leds])
    assert out.success, out.reason
    k_true = np.array([effective_gain(l, rx) for l in leds]) * counts
    m_true = np.array([l.order_m for l in leds])
    print(
        f"calibration: K rel. error {np.round(out.gain_k / k_true - 1, 4)}, m error {np.round(out.order_m - m_true, 4)}"
    )
    # 18 points at 1 % noise: σ(ln K) and σ(m) are ~1e-2 or below; 4 % / 0.06 are > 3σ margins
    np.testing.assert_allclose(out.gain_k, k_true, rtol=0.04)
    np.testing.assert_allclose(out.order_m, m_true, atol=0.06)
    assert np.all(out.relative_rms < 0.02)  # the fit leaves the 1 % noise, not a model error
    # the calibrated LEDs position a receiver in counts
    cal = calibrated_leds(leds, out)
    truth = np.array([1.1, 2.0, 0.9])
    fix = solve_lsq(received_power(truth, leds, rx)[0] * counts, cal, rx, room_size_m=PAPER_C_ROOM_SIZE_M)
    assert fix.success and np.linalg.norm(fix.position_m - truth) < 0.05  # 5 cm: calibration error ~1 %


def test_refuses_undetermined_survey():
    rx = paper_c_receiver()
    leds = true_leds()[:2]
    # all points straight below LED 0 → same irradiance angle (0°) for LED 0
    below = np.array([[0.0, 0.0, z] for z in (0.5, 1.0, 1.5, 2.0)])
    p = received_power(below, leds, rx)
    out = calibrate_leds(below, p, leds)
    assert not out.success and 0 in out.led_reasons and "same irradiance angle" in out.led_reasons[0]
    assert np.isnan(out.gain_k[0]) and np.isfinite(out.gain_k[1])
    # too few points with signal
    p2 = received_power(np.array([[1, 1, 1.0], [2, 2, 1.0], [1, 2, 0.5]]), leds, rx)
    p2[0, 1] = 0.0
    out2 = calibrate_leds(np.array([[1, 1, 1.0], [2, 2, 1.0], [1, 2, 0.5]]), p2, leds)
    assert not out2.success and "usable survey points" in out2.led_reasons[1]
    with pytest.raises(ValueError, match="calibration failed"):
        calibrated_leds(leds, out2)
    with pytest.raises(ValueError, match="powers"):
        calibrate_leds(below, p[:, :1], leds)
