"""CDMA codes, drive waveforms and the despreader: simulate → despread → compare (and → solve)."""

from __future__ import annotations

import numpy as np
import pytest

from app.algorithms.photodiode.cdma import (
    chip_sequence,
    despread,
    drive_waveform,
    gold_codes,
    spreading_codes,
    walsh_codes,
)
from app.algorithms.photodiode.noise import KomineNoiseParams
from app.algorithms.photodiode.solve_lsq import solve_lsq
from app.simulation.photodiode import (
    PAPER_C_ROOM_SIZE_M,
    paper_c_leds,
    paper_c_receiver,
    simulate_cdma_stream,
)


@pytest.mark.parametrize("degree, values", [(5, {-9, -1, 7}), (6, {-17, -1, 15})])
def test_gold_cross_correlation_is_three_valued(degree, values):
    g = gold_codes(degree).astype(int)
    seen = {
        int(g[i] @ np.roll(g[j], s)) for i in range(5) for j in range(i + 1, 6) for s in range(g.shape[1])
    }
    assert seen <= values  # §2.3: {−1, −t, t − 2}, t = 1 + 2^⌊(n+2)/2⌋


def test_walsh_rows_orthogonal_and_balanced():
    w = walsh_codes(8).astype(int)
    np.testing.assert_array_equal(w @ w.T, 8 * np.eye(8))
    codes = spreading_codes("walsh", 8, [0, 1, 2, 3])
    assert np.all(codes.sum(axis=1) == 0)  # row 0 (all ones) is never assigned
    with pytest.raises(ValueError, match="code_indices"):
        spreading_codes("walsh", 8, [7])


def test_drive_waveform_is_what_the_controller_plays():
    code = spreading_codes("walsh", 4, [0])[0]
    chips = chip_sequence(code)
    wave = drive_waveform(
        code, chip_rate_hz=1e3, sample_rate_hz=2e3, n_periods=2, on_level_w=1.0, off_level_w=0.1
    )
    np.testing.assert_allclose(wave, np.tile(np.repeat(0.1 + 0.9 * chips, 2), 2))
    with pytest.raises(ValueError, match="sample_rate_hz"):
        drive_waveform(code, chip_rate_hz=1e3, sample_rate_hz=2.5e3, n_periods=1, on_level_w=1.0)


def test_walsh_round_trip_cancels_ambient_and_other_leds():
    rng = np.random.default_rng(7)
    leds, rx = paper_c_leds(), paper_c_receiver()
    stream = simulate_cdma_stream(
        (1.1, 1.9, 0.8),
        leds,
        rx,
        rng,
        scheme="walsh",
        code_length=8,
        n_periods=50,
        ambient_w=2e-5,
        sigma_sample_w=2e-7,
        off_level_fraction=0.1,
    )
    out = despread(
        stream.samples,
        sample_rate_hz=stream.sample_rate_hz,
        chip_rate_hz=stream.chip_rate_hz,
        codes=stream.codes,
    )
    assert out.success
    # theory for orthogonal balanced codes: σ_a = σ · 2/sqrt(S) (§2.3: var = 4σ²/N per frame)
    sigma_theory = 2 * stream.sigma_sample_w / np.sqrt(stream.samples.size)
    np.testing.assert_allclose(out.sigmas, sigma_theory, rtol=0.1)  # s² from 1600 samples: ~2 % spread
    # 4.5 σ: a seeded draw of 4 Gaussians stays far inside (p ≈ 3e-5 per LED)
    assert np.all(np.abs(out.powers - stream.received_swing_w) < 4.5 * out.sigmas)


def test_gold_asynchronous_round_trip_finds_code_phases():
    rng = np.random.default_rng(11)
    leds, rx = paper_c_leds(), paper_c_receiver()
    stream = simulate_cdma_stream(
        (2.2, 0.6, 1.2),
        leds,
        rx,
        rng,
        scheme="gold",
        code_length=31,
        n_periods=20,
        samples_per_chip=2,
        ambient_w=1e-5,
        sigma_sample_w=3e-7,
        asynchronous=True,
    )
    out = despread(
        stream.samples,
        sample_rate_hz=stream.sample_rate_hz,
        chip_rate_hz=stream.chip_rate_hz,
        codes=stream.codes,
        search_phase=True,
    )
    assert out.success
    np.testing.assert_array_equal(out.phases_samples, stream.phases_samples)
    assert np.all(np.abs(out.powers - stream.received_swing_w) < 4.5 * out.sigmas)  # as above
    assert out.ambient == pytest.approx(1e-5, abs=5 * out.residual_rms / np.sqrt(stream.samples.size))


def test_stream_to_fix_round_trip_with_komine_noise():
    """Simulate raw samples (Komine noise) → despread → lsq; the fix must sit within 4× its own CRLB."""
    rng = np.random.default_rng(5)
    leds, rx = paper_c_leds(), paper_c_receiver()
    truth = np.array([1.2, 1.7, 0.75])
    stream = simulate_cdma_stream(
        truth,
        leds,
        rx,
        rng,
        scheme="walsh",
        code_length=8,
        n_periods=125,
        samples_per_chip=4,
        chip_rate_hz=1e6,
        komine=KomineNoiseParams(),
    )  # 1 ms of samples at 4 MS/s
    out = despread(
        stream.samples,
        sample_rate_hz=stream.sample_rate_hz,
        chip_rate_hz=stream.chip_rate_hz,
        codes=stream.codes,
    )
    fix = solve_lsq(
        out.powers, leds, rx, sigmas=out.sigmas, room_size_m=PAPER_C_ROOM_SIZE_M, z_range_m=(0.0, 2.0)
    )
    assert fix.success, fix.reason
    err = np.linalg.norm(fix.position_m - truth)
    assert err < 4 * fix.crlb_m  # 4× the RMS bound: a single draw, ≈ 3-D Gaussian tail p < 1e-3


def test_despread_reports_short_stream_and_repeated_codes():
    codes = spreading_codes("gold", 31, [0, 1])
    short = despread(np.zeros(30), sample_rate_hz=1e3, chip_rate_hz=1e3, codes=codes)
    assert not short.success and "shorter" in short.reason
    twice = np.stack([codes[0], codes[0]])
    out = despread(
        np.random.default_rng(0).normal(size=310), sample_rate_hz=1e3, chip_rate_hz=1e3, codes=twice
    )
    assert not out.success and "separable" in out.reason
    with pytest.raises(ValueError, match="samples"):
        despread([np.nan] * 40, sample_rate_hz=1e3, chip_rate_hz=1e3, codes=codes)
