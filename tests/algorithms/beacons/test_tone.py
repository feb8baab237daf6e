"""Frequency-ID (tone) beacons."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.algorithms.beacons import tone
from app.algorithms.beacons.waveform import tone_waveform


def test_fifty_percent_is_two_slots():
    assert tone.tone_slots().tolist() == [1, 0]
    w = tone_waveform(2_500.0)
    assert w.slots.tolist() == [1, 0]
    # 50 % duty square wave: slot time = 1/(2f) exactly
    assert w.slot_time_s == 1.0 / (2 * 2_500.0)
    assert w.period_s == pytest.approx(1 / 2_500.0, rel=1e-15)


@settings(max_examples=200, deadline=None)
@given(frequency_hz=st.floats(100.0, 50_000.0), duty=st.floats(0.02, 0.98))
def test_period_is_exact_and_duty_close(frequency_hz, duty):
    w = tone_waveform(frequency_hz, duty)
    # the period is n·(1/(n·f)): exact up to one rounding of the division (1e-12 relative)
    assert w.period_s == pytest.approx(1.0 / frequency_hz, rel=1e-12)
    # the closest fraction with denominator ≤ 100 is within half a grid step 1/200 of the duty
    assert abs(w.duty - duty) <= 1.0 / 200.0
    assert w.n_slots >= 2
    # one high run then one low run: a square wave, not a code
    assert np.all(np.diff(w.slots) <= 0)
    # over 7 whole periods the mean level is the duty (mean_level is exact, 1e-9 absorbs rounding)
    t0 = 0.0123
    assert w.mean_level(t0, t0 + 7 * w.period_s) == pytest.approx(w.duty, abs=1e-9)


def test_exposure_attenuation_matches_physics_doc_table():
    # docs/physics.md §1.3 table (three decimals): 6.25 kHz at 100 µs → 0.471, 1 kHz → 0.984,
    # 8 kHz at 62.5 µs → 0.637
    assert tone.exposure_attenuation(6_250.0, 100e-6) == pytest.approx(0.471, abs=5e-4)
    assert tone.exposure_attenuation(1_000.0, 100e-6) == pytest.approx(0.984, abs=5e-4)
    assert tone.exposure_attenuation(8_000.0, 62.5e-6) == pytest.approx(0.637, abs=5e-4)
    # first null at f = 1/T_exp
    assert tone.exposure_attenuation(10_000.0, 100e-6) == pytest.approx(0.0, abs=1e-12)


def test_stripe_period_rows():
    # docs/physics.md §1.1: period = 1/(f·t_row); 2 kHz at 25 µs → 20 rows
    assert tone.stripe_period_rows(2_000.0, 25e-6) == pytest.approx(20.0, rel=1e-12)


def test_frequency_plan():
    plan = tone.tone_frequency_plan_hz(4)
    assert plan.tolist() == [2000.0, 2500.0, 3000.0, 3500.0]
    with pytest.raises(ValueError, match="spacing_hz"):
        tone.tone_frequency_plan_hz(3, spacing_hz=100.0)
    with pytest.raises(ValueError, match="high_hz"):
        tone.tone_frequency_plan_hz(20)


@pytest.mark.parametrize("bad", [0.0, -5.0, math.inf, math.nan, "x"])
def test_bad_frequency(bad):
    with pytest.raises(ValueError, match="frequency_hz"):
        tone_waveform(bad)


@pytest.mark.parametrize("bad", [0.0, 1.0, -0.1, 1.5, math.nan])
def test_bad_duty(bad):
    with pytest.raises(ValueError, match="duty"):
        tone_waveform(1000.0, bad)
