"""decode_tone against ground truth: peaked diffuser lamps, saturation, a 2.2 tone curve, few periods.

Every lamp is simulated from the exact rolling-shutter model (docs/physics.md §1.1): row v integrates the
square wave over [φ + v·t_row, φ + v·t_row + T_exp] (BeaconWaveform.mean_level of tone_waveform), times a
peaked disc envelope L(ρ) = edge + (1 − edge)(1 − ρ²)^p (optical blur acts on the envelope only: every
pixel of a row integrates in that row's window), peak 200–900 DN clipped at 255 after Poisson–Gaussian
noise, then the phone's tone curve 255·(x/255)^(1/2.2) and rounding to uint8. All draws are seeded.

The sweep is the brief's: tones 1–10 kHz in codebooks of 5–9 tones spaced 200–500 Hz, row time 7–25 µs,
exposure 30–250 µs, lamp heights giving 1.5–10 periods. A second sweep is the phone case that motivated
the decoder (41 MP sensor, fast row readout, 2–4 kHz lamps with 1.5–4 periods over hundreds of rows).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import pytest

from app.algorithms.beacons.waveform import tone_waveform
from app.algorithms.camera.decode_fft import decode_fft
from app.algorithms.camera.decode_robust import decode_robust
from app.algorithms.camera.decode_tone import decode_tone
from app.algorithms.camera.results import LedBlob
from app.algorithms.camera.stripes import mask_mean_profile

GAMMA = 2.2
#: widest simulated chord (px): wider lamps only average more pixels per row (the envelope along the rows,
#: which is what the decoder models, is unchanged), so capping the width keeps big lamps cheap and noisier
MAX_WIDTH_PX = 256


@dataclass(frozen=True)
class Lamp:
    frequency_hz: float
    row_time_s: float
    exposure_s: float
    height_rows: float
    peak_dn: float  #: linear DN at the centre of a fully on row, before clipping at 255
    edge: float  #: L at the rim
    power: float  #: L(ρ) = edge + (1 − edge)(1 − ρ²)^power
    aspect: float  #: width / height of the disc (foreshortening)
    ambient_dn: float
    blur_px: float
    electrons_per_dn: float
    read_dn: float
    phase_s: float


def lamp_blob(lamp: Lamp, rng: np.random.Generator) -> LedBlob:
    """The lamp as a detector would hand it over: grey uint8 crop, mask of the disc, bbox."""
    radius_v = lamp.height_rows / 2.0
    radius_u = min(radius_v * lamp.aspect, MAX_WIDTH_PX / 2.0)
    margin = 3 + math.ceil(3 * lamp.blur_px)
    h = math.ceil(lamp.height_rows) + 2 * margin
    w = math.ceil(2 * radius_u) + 2 * margin
    cv = margin + radius_v + rng.uniform(-0.5, 0.5)
    cu = w / 2.0 + rng.uniform(-0.5, 0.5)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    rho2 = ((xx + 0.5 - cu) / radius_u) ** 2 + ((yy + 0.5 - cv) / radius_v) ** 2
    inside = rho2 <= 1.0
    envelope = np.where(inside, lamp.edge + (1 - lamp.edge) * np.clip(1 - rho2, 0, 1) ** lamp.power, 0.0)
    if lamp.blur_px > 0:
        envelope = cv2.GaussianBlur(envelope, (0, 0), lamp.blur_px)
    # docs/physics.md §1.1: row v sees the mean of s(t) over [φ + v·t_row, φ + v·t_row + T_exp]
    t0 = lamp.phase_s + np.arange(h) * lamp.row_time_s
    level = tone_waveform(lamp.frequency_hz).mean_level(t0, t0 + lamp.exposure_s)
    linear = lamp.peak_dn * envelope * level[:, None] + lamp.ambient_dn
    # Poisson (shot) in electrons plus Gaussian read noise, docs/physics.md §1.6
    electrons = rng.poisson(np.maximum(linear, 0.0) * lamp.electrons_per_dn)
    signal = electrons / lamp.electrons_per_dn + rng.normal(0.0, lamp.read_dn, linear.shape)
    encoded = 255.0 * (np.clip(signal, 0.0, 255.0) / 255.0) ** (1.0 / GAMMA)
    sub = np.clip(np.rint(encoded), 0, 255).astype(np.uint8)
    return LedBlob(cu, cv, lamp.height_rows, 1.0, cu, cv, (0, 0, w, h), sub, inside)


def modulation_depth(frequency_hz: float, exposure_s: float) -> float:
    """max − min over a period of the box-filtered 50 % square wave (0 where T_exp is a whole period)."""
    t = np.linspace(0.0, 1.0 / frequency_hz, 400, endpoint=False)
    g = tone_waveform(frequency_hz).mean_level(t, t + exposure_s)
    return float(g.max() - g.min())


def codebook(rng: np.random.Generator, low_hz: tuple[float, float], high_hz: float) -> list[int]:
    n = int(rng.integers(5, 10))
    spacing = float(rng.choice([200, 250, 300, 400, 500]))
    lo = round(rng.uniform(low_hz[0], min(low_hz[1], high_hz - spacing * (n - 1))) / 10) * 10
    return [int(lo + spacing * i) for i in range(n)]


def brief_lamp(rng: np.random.Generator) -> tuple[list[int], Lamp, float]:
    """The brief's sweep: tones 1–10 kHz, t_row 7–25 µs, T_exp 30–250 µs, 1.5–10 periods."""
    tones = codebook(rng, (1000, 10000), 10000)
    f = float(tones[int(rng.integers(len(tones)))])
    row = rng.uniform(7e-6, 25e-6)
    periods = rng.uniform(1.5, 10.0)
    lamp = Lamp(
        f, row, rng.uniform(30e-6, 250e-6), periods / (f * row), rng.uniform(200, 900), rng.uniform(0.02, 0.1),
        rng.uniform(1.0, 2.5), rng.uniform(0.6, 1.0), rng.uniform(1, 8), rng.uniform(0, 1.5),
        rng.uniform(1, 8), rng.uniform(0.5, 2.5), rng.uniform(0, 1 / f),
    )  # fmt: skip
    return tones, lamp, periods


def phone_lamp(rng: np.random.Generator) -> tuple[list[int], Lamp, float]:
    """41 MP phone under the lamps: t_row 1.5–5 µs, 2–4 kHz codebooks, T_exp 30–120 µs, 1.5–4 periods."""
    tones = codebook(rng, (2000, 4000), 8000)
    f = float(tones[int(rng.integers(len(tones)))])
    row = rng.uniform(1.5e-6, 5e-6)
    periods = rng.uniform(1.5, 4.0)
    lamp = Lamp(
        f, row, rng.uniform(30e-6, 120e-6), periods / (f * row), rng.uniform(200, 900), rng.uniform(0.02, 0.1),
        rng.uniform(1.0, 2.5), rng.uniform(0.6, 1.0), rng.uniform(1, 8), rng.uniform(0, 1.5),
        rng.uniform(1, 8), rng.uniform(0.5, 2.5), rng.uniform(0, 1 / f),
    )  # fmt: skip
    return tones, lamp, periods


def decode(blob: LedBlob, lamp: Lamp, tones: list[int], exposure_known: bool = True):
    return decode_robust(
        blob,
        row_time_s=lamp.row_time_s,
        codebook=[("tone", t) for t in tones],
        exposure_s=lamp.exposure_s if exposure_known else None,
    )


def test_sweep_meets_the_id_targets() -> None:
    rng = np.random.default_rng(2024)
    records = []
    for _ in range(240):
        tones, lamp, _ = brief_lamp(rng)
        blob = lamp_blob(lamp, rng)
        r = decode(blob, lamp, tones)
        rows = int(blob.mask.any(axis=1).sum())
        depth = modulation_depth(lamp.frequency_hz, lamp.exposure_s)
        records.append((r, lamp.frequency_hz, rows, depth))
    wrong = [r for r, f, _, _ in records if r.value is not None and r.value != f]
    # a wrong id is far worse than a rejection: none anywhere in the sweep (tiny lamps, washed-out
    # stripes where T_exp is near a whole period, and 200 Hz neighbours at 9 kHz included)
    assert not wrong
    # the σ must be honest on what is accepted: |f̂ − f| ≤ 3σ for ≥ 97 % (measured 0.985–0.995 on the
    # development seeds; 97 % leaves binomial room for ~150 accepted lamps)
    accepted = [(r, f) for r, f, _, _ in records if r.value is not None]
    z = np.array([abs(r.frequency_hz - f) / r.frequency_sigma_hz for r, f in accepted])
    assert np.mean(z <= 3.0) >= 0.97
    # identification where the lamp resolves the tones: ≥ 100 rows and a stripe contrast ≥ 20 % of full
    # swing (T_exp not near a whole period). Measured 0.987–1.000 on development seeds; ≥ 0.97 asserted
    # (one miss in ~70 lamps allowed). Smaller lamps are reported, not asserted: there the 1-σ of the
    # frequency reaches the 100–250 Hz half-spacing of the codebooks and the decoder rejects instead.
    good = [r.value == f for r, f, rows, depth in records if rows >= 100 and depth >= 0.2]
    assert len(good) >= 40
    assert np.mean(good) >= 0.97
    mid = [r.value == f for r, f, rows, depth in records if 60 <= rows < 100 and depth >= 0.2]
    # 60–100 rows: measured 0.93–0.99; ≥ 0.85 guards against a regression
    assert np.mean(mid) >= 0.85


def test_phone_case_few_periods_on_big_lamps() -> None:
    rng = np.random.default_rng(41)
    ok_new = ok_fft = wrong_new = wrong_fft = 0
    z = []
    n = 45
    for _ in range(n):
        tones, lamp, _ = phone_lamp(rng)
        blob = lamp_blob(lamp, rng)
        r = decode(blob, lamp, tones)
        b = decode_fft(blob, row_time_s=lamp.row_time_s, codebook=[("tone", t) for t in tones])
        ok_new += r.value == lamp.frequency_hz
        ok_fft += b.value == lamp.frequency_hz
        wrong_new += r.value is not None and r.value != lamp.frequency_hz
        wrong_fft += b.value is not None and b.value != lamp.frequency_hz
        if r.value is not None:
            z.append(abs(r.frequency_hz - lamp.frequency_hz) / r.frequency_sigma_hz)
    print(f"phone case: new {ok_new}/{n} ({wrong_new} wrong), fft {ok_fft}/{n} ({wrong_fft} wrong)")
    assert wrong_new == 0
    # measured 0.86–0.91 over 150-lamp development runs (1.5–2 periods: ~0.5–0.6, 3–4 periods: 1.0);
    # 0.75 leaves room for n = 45
    assert ok_new / n >= 0.75
    # Luxapose's FFT peak is pulled by the envelope: it identifies far fewer and mis-identifies many
    # (measured ~0.5 identified, ~30 % wrong)
    assert ok_new > ok_fft and wrong_fft > 0
    assert np.mean(np.array(z) <= 3.0) >= 0.9


def test_clean_lamp_frequency_and_sigma() -> None:
    # a flat, unsaturated lamp of 12 periods: the model is exact, so the frequency must be within a few σ
    # of the truth and σ small (≤ 0.5 % of f: 300 rows, low noise)
    rng = np.random.default_rng(5)
    for f in (2000.0, 4750.0, 7300.0):
        row = 12e-6
        lamp = Lamp(f, row, 40e-6, 12 / (f * row), 180, 1.0, 1.0, 1.0, 3, 0.0, 8, 1.0, rng.uniform(0, 1 / f))
        blob = lamp_blob(lamp, rng)
        tones = [int(f) - 500, int(f) - 250, int(f), int(f) + 250, int(f) + 500]
        r = decode(blob, lamp, tones)
        assert r.value == int(f)
        assert r.frequency_sigma_hz is not None and r.frequency_sigma_hz < 0.005 * f
        assert abs(r.frequency_hz - f) <= 4 * r.frequency_sigma_hz
        assert 0.0 < r.confidence <= 1.0


def test_unknown_tone_is_rejected_with_its_frequency() -> None:
    rng = np.random.default_rng(6)
    f = 3370.0  # 7 % above 3150 and 11 % below 3800: outside the 4 % tolerance of every codebook tone
    lamp = Lamp(f, 15e-6, 60e-6, 8 / (f * 15e-6), 600, 0.05, 2.0, 0.9, 4, 0.8, 4, 1.5, 1e-4)
    r = decode(lamp_blob(lamp, rng), lamp, [2500, 2800, 3150, 3800, 4100])
    assert r.value is None and "no codebook tone" in (r.reason or "")
    # measured anyway: the reading carries the frequency and its σ for the caller
    assert r.frequency_hz is not None and r.frequency_sigma_hz is not None
    assert abs(r.frequency_hz - f) <= 4 * r.frequency_sigma_hz


def test_fewer_than_one_and_a_half_periods_is_rejected() -> None:
    rng = np.random.default_rng(7)
    f = 2000.0
    lamp = Lamp(f, 10e-6, 50e-6, 1.1 / (f * 10e-6), 500, 0.05, 1.5, 0.9, 4, 0.5, 4, 1.5, 2e-4)
    r = decode(lamp_blob(lamp, rng), lamp, [1600, 1800, 2000, 2200, 2400])
    assert r.value is None and "periods" in (r.reason or "")


def test_evenly_lit_lamp_is_rejected() -> None:
    yy, xx = np.mgrid[0:80, 0:80]
    mask = (xx - 40) ** 2 + (yy - 40) ** 2 <= 38**2
    env = np.clip(1 - ((xx - 40) ** 2 + (yy - 40) ** 2) / 38**2, 0, 1) ** 1.5
    sub = np.where(mask, 20 + 200 * env, 10).astype(np.uint8)
    blob = LedBlob(40, 40, 76, 1.0, 40, 40, (0, 0, 80, 80), sub, mask)
    # a peaked lamp without stripes: the envelope alone explains it, no tone may be read
    r = decode_robust(blob, row_time_s=15e-6, codebook=[("tone", t) for t in (2000, 2500, 3000)])
    assert r.value is None and r.reason


def test_unknown_exposure_is_fitted() -> None:
    rng = np.random.default_rng(8)
    n_ok = 0
    for i in range(6):
        f = 2500.0 + 500 * i
        lamp = Lamp(f, 12e-6, 80e-6, 7 / (f * 12e-6), 700, 0.05, 2.0, 0.9, 4, 0.8, 4, 1.5, 1e-4)
        tones = [int(f) - 400, int(f), int(f) + 400]
        n_ok += decode(lamp_blob(lamp, rng), lamp, tones, exposure_known=False).value == int(f)
    # 100–300-row lamps, 7 periods, exposure searched: all identified in development; allow one rejection
    assert n_ok >= 5


def test_rows_with_a_gap_decode_the_same_tone() -> None:
    rng = np.random.default_rng(9)
    f = 3600.0
    lamp = Lamp(f, 14e-6, 60e-6, 6 / (f * 14e-6), 650, 0.05, 2.0, 0.9, 4, 0.8, 4, 1.5, 1e-4)
    blob = lamp_blob(lamp, rng)
    profile, rows = mask_mean_profile(blob)
    keep = np.ones(rows.size, bool)
    keep[rows.size // 2 : rows.size // 2 + 4] = False  # a scratch across the lamp
    r = decode_tone(
        profile[keep], rows[keep], row_time_s=14e-6, exposure_s=60e-6, tones_hz=[3000, 3600, 4200]
    )
    assert r.value == 3600


def test_malformed_inputs_raise() -> None:
    p = np.linspace(0, 1, 20)
    rows = np.arange(20)

    def call(profile=p, rows_=rows, row_time_s=10e-6, exposure_s=50e-6, tones_hz=(2000.0,), tolerance=0.04):
        return decode_tone(
            profile,
            rows_,
            row_time_s=row_time_s,
            exposure_s=exposure_s,
            tones_hz=tones_hz,
            tolerance=tolerance,
        )

    with pytest.raises(ValueError, match="row_time_s"):
        call(row_time_s=0.0)
    with pytest.raises(ValueError, match="tones_hz"):
        call(tones_hz=())
    with pytest.raises(ValueError, match="increasing"):
        call(rows_=rows[::-1])
    with pytest.raises(ValueError, match="one length"):
        call(rows_=rows[:-1])
    with pytest.raises(ValueError, match="tolerance"):
        call(tolerance=0.7)
    with pytest.raises(ValueError, match="exposure_s"):
        call(exposure_s=-1.0)


def test_sharp_clipped_stripes_decode_with_an_edge_resolution_sigma() -> None:
    # a saturated lamp at an exposure of 0.07 period: every stripe edge falls inside one row, so only those
    # rows see ∂g/∂f and the response's free shape there absorbs any sub-row edge shift (the fit's own σ is
    # then infinite or ~100 Hz). The edges still sit in known rows: σ falls back to that resolution, and it
    # floors σ everywhere. Measured 12/12 identified with |f̂ − f| ≤ 3σ; before, 8/12 (the rest "degenerate"
    # or "ambiguous") and those with σ 0.1–0.5 Hz for errors of 1–2 Hz. Noise is seeded; no lamp is marginal
    rng = np.random.default_rng(77)
    results = []
    for f in (2000.0, 2500.0, 3000.0, 4000.0) * 3:
        row = rng.uniform(12e-6, 25e-6)
        periods = rng.uniform(4.0, 8.0)
        lamp = Lamp(f, row, 0.07 / f, periods / (f * row), rng.uniform(600, 900), rng.uniform(0.02, 0.1),
                    rng.uniform(1.0, 2.5), 1.0, 5, 1.0, 4, 1.5, rng.uniform(0, 1 / f))  # fmt: skip
        tones = [2000, 2500, 3000, 3500, 4000]
        results.append((decode(lamp_blob(lamp, rng), lamp, tones), f))
    assert all(r.value == f for r, f in results), [(r.reason, f) for r, f in results if r.value != f]
    assert all(abs(r.frequency_hz - f) <= 3.0 * r.frequency_sigma_hz for r, f in results)


def test_sharp_stripes_with_two_to_three_periods_decode() -> None:
    # the realistic tone hall's misses at short exposures: 1 kHz lamps of 2.5–2.9 periods at 30–50 µs (0.03–
    # 0.05 period) whose fits sat within 1 Hz of the tone but were refused — "degenerate fit" while the
    # edge-resolution σ needed 6 edges (now 4), and "no monotone response" while the fold test read the
    # response between the sharp template's two levels, where no row constrains it (now at its quantiles).
    # Measured 12/12 identified within 3σ on this seed; each half of the change alone leaves some refused
    rng = np.random.default_rng(78)
    tones = [1000, 2000, 3000, 4000, 5000]
    results = []
    for k in range(12):
        f = float(tones[k % 3])
        row = rng.uniform(12e-6, 25e-6)
        periods = rng.uniform(2.2, 3.0)
        lamp = Lamp(f, row, rng.uniform(0.03, 0.06) / f, periods / (f * row), rng.uniform(600, 900),
                    rng.uniform(0.02, 0.1), rng.uniform(1.0, 2.5), 1.0, 5, 1.0, 4, 1.5, rng.uniform(0, 1 / f))  # fmt: skip
        results.append((decode(lamp_blob(lamp, rng), lamp, tones), f))
    assert all(r.value == f for r, f in results), [(r.reason, f) for r, f in results if r.value != f]
    assert all(abs(r.frequency_hz - f) <= 3.0 * r.frequency_sigma_hz for r, f in results)
