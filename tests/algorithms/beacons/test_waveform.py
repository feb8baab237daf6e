"""BeaconWaveform: exact interval means of the periodic 0/1 drive signal."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.algorithms.beacons import manchester
from app.algorithms.beacons.waveform import (
    BeaconWaveform,
    extended_waveform,
    paper_a_waveform,
    tone_waveform,
    waveform_for_beacon,
)

N_SAMPLES = 20_000


def _brute_force_mean(w: BeaconWaveform, t0: float, t1: float) -> float:
    """Midpoint-rule average of the level on N_SAMPLES equal cells of [t0, t1]."""
    dt = (t1 - t0) / N_SAMPLES
    t = t0 + (np.arange(N_SAMPLES) + 0.5) * dt
    k = np.floor(np.mod(t, w.period_s) / w.slot_time_s).astype(int) % w.n_slots
    return float(w.slots[k].mean())


@settings(max_examples=300, deadline=None)
@given(
    slots=st.lists(st.integers(0, 1), min_size=1, max_size=30),
    slot_time_s=st.floats(1e-6, 1e-3),
    start_slots=st.floats(-1e4, 1e4),
    span_slots=st.floats(0.01, 50.0),
)
def test_mean_level_equals_brute_force(slots, slot_time_s, start_slots, span_slots):
    w = BeaconWaveform(np.array(slots), slot_time_s)
    t0 = start_slots * slot_time_s
    t1 = t0 + span_slots * slot_time_s
    exact = float(w.mean_level(t0, t1))
    # a midpoint-sampled step function is wrong only in the cells holding a jump, by ≤ one cell each:
    # |error| ≤ (jumps in the interval) / N ≤ (span/slot_time + 2) / N; 1e-9 absorbs float rounding of
    # times ~1e4 slots from the origin
    tol = (span_slots + 2.0) / N_SAMPLES + 1e-9
    assert abs(exact - _brute_force_mean(w, t0, t1)) <= tol


def test_mean_level_is_vectorised_and_exact_on_simple_cases():
    w = BeaconWaveform(np.array([1, 1, 0, 0]), 1e-3)
    t0 = np.array([0.0, 0.5e-3, 1.5e-3, -4e-3, 10.0])
    t1 = np.array([1e-3, 2.5e-3, 2.5e-3, 0.0, 10.0 + 400e-3])
    # [0,1ms] all on; [0.5,2.5] ms: 1.5 ms on of 2 → 0.75; [1.5,2.5]: 0.5 on of 1; a whole period: 0.5;
    # 100 whole periods: 0.5
    np.testing.assert_allclose(w.mean_level(t0, t1), [1.0, 0.75, 0.5, 0.5, 0.5], atol=1e-9)
    spans = np.array([0.0, 1e-4, 3e-3])
    grid = w.mean_level(t0[:, None], t0[:, None] + spans[None, :])
    assert grid.shape == (5, 3)
    np.testing.assert_allclose(grid[:, 2], [w.mean_level(a, a + 3e-3) for a in t0], atol=1e-12)


def test_zero_length_interval_is_the_instantaneous_level():
    w = paper_a_waveform(0b01000000)
    t = np.arange(22) * 80e-6 + 40e-6
    np.testing.assert_array_equal(w.mean_level(t, t), w.slots)
    np.testing.assert_array_equal(w.level_at(t + 5 * w.period_s), w.slots)


def test_many_periods_and_periodicity():
    w = extended_waveform(40_000)
    on_fraction = w.duty
    # any window of exactly k periods averages to the duty, wherever it starts
    for start in (-3.3, 0.0, 0.0001234, 7.77):
        assert float(w.mean_level(start, start + 13 * w.period_s)) == pytest.approx(on_fraction, abs=1e-9)
    # shifting by whole periods does not change a mean (1e-9: rounding of times up to ~1 s)
    a = w.mean_level(0.0003, 0.0004)
    b = w.mean_level(0.0003 + 250 * w.period_s, 0.0004 + 250 * w.period_s)
    assert float(a) == pytest.approx(float(b), abs=1e-9)


def test_constructors():
    a = paper_a_waveform(9)
    assert a.n_slots == 22 and a.slot_time_s == 80e-6
    assert a.period_s == pytest.approx(22 * 80e-6, rel=1e-15)
    np.testing.assert_array_equal(a.slots, manchester.paper_a_slots(9))
    e = extended_waveform(300, id_bits=12, slot_time_s=50e-6)
    np.testing.assert_array_equal(e.slots, manchester.extended_slots(300, id_bits=12))
    assert e.slot_time_s == 50e-6
    t = tone_waveform(4000.0)
    assert t.slot_time_s == 1 / 8000.0
    assert waveform_for_beacon("manchester", 9) == a
    assert waveform_for_beacon("manchester_ext", 300, id_bits=12, slot_time_s=50e-6) == e
    assert waveform_for_beacon("tone", 4000) == t
    assert waveform_for_beacon("manchester_ext", 65535).n_slots == 47
    assert hash(waveform_for_beacon("manchester", 9)) == hash(a)


def test_slots_are_read_only_copies():
    src = np.array([1, 0, 1])
    w = BeaconWaveform(src, 1e-4)
    src[0] = 0
    assert w.slots[0] == 1
    with pytest.raises(ValueError):
        w.slots[0] = 0


@pytest.mark.parametrize(
    "slots, slot_time_s, match",
    [
        ([], 1e-4, "slots"),
        ([0, 2], 1e-4, "slots"),
        ([[1, 0]], 1e-4, "slots"),
        ([1, 0], 0.0, "slot_time_s"),
        ([1, 0], -1.0, "slot_time_s"),
        ([1, 0], float("nan"), "slot_time_s"),
    ],
)
def test_bad_waveforms(slots, slot_time_s, match):
    with pytest.raises(ValueError, match=match):
        BeaconWaveform(np.array(slots), slot_time_s)


def test_bad_intervals_and_schemes():
    w = tone_waveform(1000.0)
    with pytest.raises(ValueError, match="t_end_s"):
        w.mean_level(1.0, 0.5)
    with pytest.raises(ValueError, match="finite"):
        w.mean_level(np.nan, 1.0)
    with pytest.raises(ValueError, match="scheme"):
        waveform_for_beacon("ook", 3)
    with pytest.raises(ValueError, match="beacon_id"):
        waveform_for_beacon("manchester", 300)
