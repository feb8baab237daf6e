"""Round trips simulate → detect → decode_robust against ground truth (Paper A room and camera).

Paper A setting: lamps Ø 0.20 m on a 2.65 m ceiling, phone 0.5–2.0 m below, exposure 100 µs, slot 80 µs,
codebook = the room's ids 1–9. All frames are seeded.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from app.algorithms.beacons.waveform import paper_a_waveform
from app.algorithms.camera.decode_classic import decode_classic
from app.algorithms.camera.decode_fwr import decode_fwr
from app.algorithms.camera.decode_robust import decode_robust
from app.algorithms.camera.detect import detect_leds
from app.algorithms.camera.results import LedBlob
from app.simulation.camera import SimLed, SimOptions, simulate_frame
from app.simulation.scenes import PAPER_A_CEILING_M, paper_a_room
from tests.helpers.camera_frames import CAM, CAMERA_UP, ROOM_CODEBOOK, frames, ids, rate


def robust(blob: LedBlob | None, codebook=ROOM_CODEBOOK, **kw):
    assert blob is not None
    return decode_robust(blob, row_time_s=CAM.row_time_s, codebook=codebook, **kw)


def test_no_blur_round_trip() -> None:
    # ideal optics and sensor: every frame must decode (no noise source can excuse a miss)
    out = [
        robust(b).value == v for v, b in frames("manchester", ids(12, 1), seed=11, options=SimOptions.ideal())
    ]
    assert rate(out) == 1.0


def test_optical_blur_and_noise_round_trip() -> None:
    opts = SimOptions(optical_blur_sigma_px=2.0)  # defocused; default noise, bloom and saturation
    out = [robust(b).value == v for v, b in frames("manchester", ids(12, 2), seed=12, options=opts)]
    # optical blur does not smear the stripes (each row integrates in its own window): expect all
    assert rate(out) == 1.0


def test_motion_blur_round_trip() -> None:
    opts = SimOptions(
        camera_velocity_world_m_s=(0.5, 0.3, 0.0), motion_blur_px=8.0, motion_blur_angle_deg=90.0
    )
    results = [
        robust(b) for _, b in frames("manchester", ids(12, 3), seed=13, options=opts, exposure_s=150e-6)
    ]
    truth = ids(12, 3)
    ok = [r.value == v for r, v in zip(results, truth)]
    # a walking user (0.5 m/s) with hand shake and a 150 µs exposure: ≥ 11 of 12 (measured 12/12)
    assert rate(ok) >= 11 / 12
    # whatever it does not decode it rejects: never a wrong id
    assert all(r.value in (None, v) for r, v in zip(results, truth))


def test_several_leds() -> None:
    rng = np.random.default_rng(21)
    leds = [
        SimLed(
            int(l.beacon_value),
            np.array([l.x_m, l.y_m, l.z_m]),
            l.diameter_m,
            paper_a_waveform(l.beacon_value),
            "manchester",
            l.beacon_value,
        )
        for l in paper_a_room().leds
    ]
    frame = simulate_frame(
        CAM, leds, CAMERA_UP, np.array([1.9, 1.4, PAPER_A_CEILING_M - 2.0]), options=SimOptions(), rng=rng
    )
    inside = [t for t in frame.leds if t.fully_inside]
    assert len(inside) >= 2
    blobs = detect_leds(frame.image)
    for t in inside:
        b = min(blobs, key=lambda b: np.hypot(b.centre_u_px - t.centre_px[0], b.centre_v_px - t.centre_px[1]))
        assert robust(b).value == t.beacon_value


def test_unknown_id_is_rejected() -> None:
    # the lamps send ids that are not in the venue's codebook (1–9): robust must never return an id
    for value, blob in frames("manchester", [77, 200, 13, 130], seed=31, options=SimOptions()):
        r = robust(blob)
        assert r.value is None and r.reason
    for value, blob in frames("manchester_ext", [4242, 999], seed=32, options=SimOptions()):
        r = robust(blob, codebook=[("manchester_ext", v) for v in (4241, 4243, 1000, 12345)])
        assert r.value is None and r.reason


def test_extended_ids_round_trip() -> None:
    book = [("manchester_ext", v) for v in (17, 4242, 999, 31000, 65535)]
    vals = [4242, 999, 31000, 65535]
    out = [
        robust(b, codebook=book).value == v
        for v, b in frames("manchester_ext", vals, seed=41, options=SimOptions(), distances_m=(0.5, 1.0, 1.5))
    ]
    assert rate(out) == 1.0


def test_tone_round_trip_and_unknown_tone() -> None:
    book = [("tone", f) for f in (2000, 2500, 3000, 3500, 4000)]
    vals = [2000, 3000, 3500, 4000, 2500, 3000]
    results = [robust(b, codebook=book) for _, b in frames("tone", vals, seed=51, options=SimOptions())]
    assert [r.value for r in results] == vals
    assert all(r.scheme == "tone" and 0.0 < r.confidence <= 1.0 for r in results)
    # 5250 Hz is 31 % above the nearest codebook tone: rejected
    for _, b in frames("tone", [5250], seed=52, options=SimOptions()):
        r = robust(b, codebook=book)
        assert r.value is None and "no codebook tone" in (r.reason or "")


def test_evenly_lit_disc_is_rejected() -> None:
    yy, xx = np.mgrid[0:60, 0:60]
    mask = (xx - 30) ** 2 + (yy - 30) ** 2 <= 28**2
    sub = np.where(mask, 200, 10).astype(np.uint8)
    blob = LedBlob(30, 30, 56, 1.0, 30, 30, (0, 0, 60, 60), sub, mask)
    r = robust(blob)
    assert r.value is None and r.reason


def test_malformed_parameters_raise() -> None:
    yy, xx = np.mgrid[0:20, 0:20]
    mask = (xx - 10) ** 2 + (yy - 10) ** 2 <= 81
    blob = LedBlob(10, 10, 18, 1.0, 10, 10, (0, 0, 20, 20), np.full((20, 20), 100, np.uint8), mask)
    with pytest.raises(ValueError, match="row_time_s"):
        decode_robust(blob, row_time_s=0.0, codebook=ROOM_CODEBOOK)
    with pytest.raises(ValueError, match="codebook"):
        decode_robust(blob, row_time_s=15e-6, codebook=[])
    with pytest.raises(ValueError, match="codebook"):
        decode_robust(blob, row_time_s=15e-6, codebook=[("morse", 1)])


def test_robust_beats_fwr_beats_classic_on_blurred_frames() -> None:
    # blurred: motion (0.3 m/s, 6 px hand shake), defocus σ 1.5 px, exposure 120 µs, default sensor
    opts = SimOptions(
        optical_blur_sigma_px=1.5,
        camera_velocity_world_m_s=(0.3, 0.0, 0.0),
        motion_blur_px=6.0,
        motion_blur_angle_deg=80.0,
    )
    truth = ids(16, 61)
    got = list(
        frames(
            "manchester",
            truth,
            seed=61,
            options=opts,
            exposure_s=120e-6,
            distances_m=(1.0, 1.25, 1.5, 1.75, 2.0),
        )
    )
    r_rob = rate([robust(b).value == v for v, b in got])
    r_fwr = rate([decode_fwr(b, ids=range(1, 10)).value == v for v, b in got])
    r_cls = rate([decode_classic(b).value == v for v, b in got])
    print(f"decode rate on blurred frames: robust {r_rob:.2f}, fwr {r_fwr:.2f}, classic {r_cls:.2f}")
    assert r_rob >= r_fwr >= r_cls
    assert r_rob >= 0.9


# --- the fast paths agree with the direct model (BeaconWaveform.mean_level + Pearson over all phases) ---

from app.algorithms.beacons import manchester
from app.algorithms.beacons.waveform import BeaconWaveform
from app.algorithms.camera import decode_robust as dr


def _direct_pearson(templates: np.ndarray, pc: np.ndarray) -> np.ndarray:
    tc = templates - templates.mean(axis=-1, keepdims=True)
    norms = np.linalg.norm(tc, axis=-1)
    return np.where(norms > 1e-9, (tc @ pc) / (norms * np.linalg.norm(pc)), -1.0)


def test_slot_patterns_match_the_beacon_formats() -> None:
    for value in (0, 1, 77, 255):
        assert np.array_equal(dr._slots_for("manchester", value, 16), manchester.paper_a_slots(value))
    for value in (0, 999, 4242, 65535):
        assert np.array_equal(dr._slots_for("manchester_ext", value, 16), manchester.extended_slots(value))


@pytest.mark.parametrize("exposure_s", [0.0, 37e-6, 100e-6, 1.3 * 22 * 80e-6])
def test_box_filter_levels_match_mean_level(exposure_s: float) -> None:
    rng = np.random.default_rng(5)
    waves = [paper_a_waveform(v) for v in (3, 77, 200)]
    slots = np.stack([w.slots for w in waves])
    t0 = rng.uniform(-0.01, 0.01, (1, 40, 30))
    got = dr._mean_levels(slots, 80e-6, t0, t0 + exposure_s)
    want = np.stack([w.mean_level(t0[0], t0[0] + exposure_s) for w in waves])
    np.testing.assert_allclose(got, want, atol=1e-12)
    for w in waves:
        np.testing.assert_allclose(
            dr._box_levels(w.slots, 80e-6, exposure_s, t0[0]),
            w.mean_level(t0[0], t0[0] + exposure_s),
            atol=1e-12,
        )


@pytest.mark.parametrize("row_time_s", [15e-6, 25e-6, 130e-6])
@pytest.mark.parametrize("gappy", [False, True])
def test_coarse_fft_scores_match_direct_correlation(row_time_s: float, gappy: bool) -> None:
    rng = np.random.default_rng(6)
    group = tuple(("manchester", v) for v in (1, 2, 9, 77))
    rows = np.arange(120)
    if gappy:
        rows = np.delete(rows, [40, 41, 90])
    profile = rng.normal(0.0, 1.0, rows.size)
    pc = profile - profile.mean()
    pn = float(np.linalg.norm(pc))
    scores, phases, _ = dr._coarse_scores(group, 16, 80e-6, row_time_s, 100e-6, rows, pc, pn)
    for (scheme, value), got in zip(group, scores):
        wave = paper_a_waveform(value)
        t0 = phases[:, None] + rows[None, :] * row_time_s
        want = _direct_pearson(wave.mean_level(t0, t0 + 100e-6), pc)
        np.testing.assert_allclose(got, want, atol=1e-9)


@pytest.mark.parametrize("scheme,value", [("manchester", 77), ("manchester_ext", 4242)])
def test_bit_flip_ascent_matches_direct_trials(scheme: str, value: int) -> None:
    # profile from another id, so the ascent has flips to make
    other = {"manchester": 5, "manchester_ext": 999}[scheme]
    true_wave = BeaconWaveform(dr._slots_for(scheme, other, 16), 80e-6)
    rows = np.arange(150, dtype=np.float64)
    t = 3.1e-4 + rows * 15e-6
    profile = 200.0 * true_wave.mean_level(t, t + 100e-6)
    pc = profile - profile.mean()
    pn = float(np.linalg.norm(pc))
    slots = dr._slots_for(scheme, value, 16)
    step = 15e-6 / 4
    t_start = 3.1e-4 + np.linspace(-step, step, 5)[:, None] + rows * 15e-6
    start_levels = BeaconWaveform(slots, 80e-6).mean_level(t_start, t_start + 100e-6)
    start = float(_direct_pearson(start_levels, pc).max())
    best = dr._Match(scheme, value, start, 3.1e-4, 100e-6, slots, 80e-6)
    bits, score = dr._bit_flip_ascent(best, rows, 15e-6, pc, pn, 16, step)
    # reference: the greedy loop with every trial waveform built and sampled directly
    ref = dr._payload_bits(scheme, value, 16).copy()
    ref_score = best.score
    fine = best.phase_s + np.linspace(-step, step, 5)
    t0 = fine[:, None] + rows * 15e-6
    for _ in range(ref.size):
        trial_scores = []
        for i in range(ref.size):
            trial = ref.copy()
            trial[i] ^= 1
            wave = BeaconWaveform(dr._slots_from_bits(scheme, trial), 80e-6)
            trial_scores.append(_direct_pearson(wave.mean_level(t0, t0 + 100e-6), pc).max())
        i = int(np.argmax(trial_scores))
        if trial_scores[i] <= ref_score + 1e-6:
            break
        ref[i] ^= 1
        ref_score = float(trial_scores[i])
    assert np.array_equal(bits, ref)
    assert score == pytest.approx(ref_score, abs=1e-9)
    if scheme == "manchester":
        # the whole 22-slot period is in view: the ascent recovers the id actually sent
        assert np.array_equal(bits, dr._payload_bits(scheme, other, 16))
    else:
        assert not np.array_equal(ref, dr._payload_bits(scheme, value, 16))  # flips were made


def test_rows_with_a_gap_and_repeated_calls_decode_the_same() -> None:
    # rows missing from the mask (a gap in the profile) take the general correlation path; a second call
    # (cached templates) must give exactly the same reading
    for value, blob in frames("manchester", [3, 8], seed=71, options=SimOptions(), distances_m=(1.0, 1.5)):
        assert blob is not None
        mask = blob.mask.copy()
        mid = mask.shape[0] // 2
        mask[mid : mid + 3] = False
        gappy = dataclasses.replace(blob, mask=mask)
        first = robust(gappy, exposure_s=100e-6)
        assert first.value == value
        assert robust(gappy, exposure_s=100e-6) == first


def test_tone_readings_carry_an_honest_frequency() -> None:
    # the tone path reports the measured stripe frequency and its 1-σ (BeaconReading.frequency_hz /
    # frequency_sigma_hz) on success; flat simulated lamps, 100 µs exposure given
    book = [("tone", f) for f in (2000, 2500, 3000, 3500, 4000)]
    vals = [2000, 3500, 4000, 2500]
    for v, b in frames("tone", vals, seed=53, options=SimOptions()):
        r = robust(b, codebook=book, exposure_s=100e-6)
        assert r.value == v
        assert r.frequency_hz is not None and r.frequency_sigma_hz is not None
        # 4 σ: the σ is a 1-σ of a near-Gaussian estimate; 4 keeps a one-in-15 000 false alarm per lamp
        assert 0.0 < r.frequency_sigma_hz and abs(r.frequency_hz - v) <= 4.0 * r.frequency_sigma_hz


def test_saturated_lamp_with_an_exposure_longer_than_a_slot_decodes() -> None:
    # a flat lamp at 2× full scale, exposure 1.5 slots: a single dark slot never drops a clipped row below
    # full scale, so only the clipped template min(k·g, 1) fits. Measured 12/12 (2/12 with a linear template);
    # the frames carry no noise source that could excuse a miss of a clipped, well-lit lamp
    truth = ids(12, 21)
    opts = SimOptions(led_peak_dn=500.0)
    results = [robust(b, exposure_s=120e-6) for _, b in frames("manchester", truth, seed=21, options=opts,
                                                                 exposure_s=120e-6)]  # fmt: skip
    assert [r.value for r in results] == truth


def test_saturated_diffuser_lamp_reads_its_rims_and_never_a_wrong_id() -> None:
    # a diffuser lamp at 3.5× full scale, exposure 1.75 slots: the clipped centre hides the short dark
    # gaps, the dim rims keep them. Measured 6/12 read (0/12 without the clipped-envelope look); ≥ 5 leaves
    # one frame of margin for the seeded noise, and a lamp that is not read must be rejected, not mis-read
    truth = ids(12, 22)
    opts = SimOptions(led_peak_dn=900.0, lamp_profile="diffuser")
    results = [robust(b, exposure_s=140e-6) for _, b in frames("manchester", truth, seed=22, options=opts,
                                                                 exposure_s=140e-6)]  # fmt: skip
    assert sum(r.value == v for r, v in zip(results, truth)) >= 5
    assert all(r.value in (None, v) for r, v in zip(results, truth))
