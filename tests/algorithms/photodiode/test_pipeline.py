"""The whole photodiode pipeline on simulated powers and CDMA streams in Paper C's room."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from app.algorithms.errors import MeasurementRejected, UnknownLed
from app.algorithms.photodiode.pipeline import (
    PdOptions,
    PowerReading,
    SampleStream,
    emitter_for,
    locate_from_powers,
)
from app.simulation.photodiode import paper_c_receiver, simulate_cdma_stream, simulate_powers
from app.simulation.scenes import paper_c_room, scene_snapshot

#: the readings below are simulated from the exact Lambertian model, so the venue states no model error
#: (with the default ε = 10 %, the rectangle's mirror twin pinned on the 2.5 m height prior fits within
#: Δχ² 2.5 and the answer is, honestly, "ambiguous": test_model_error_widens_the_fix covers that case)
VENUE = dataclasses.replace(scene_snapshot(paper_c_room()), pd_model_error_rel=0.0)
EMITTERS = tuple(emitter_for(led) for led in VENUE.leds)
RECEIVER = paper_c_receiver()
TRUTH = np.array([1.0, 2.0, 0.8])


def _readings(seed: int, snr_db: float = 50.0) -> list[PowerReading]:
    samples = simulate_powers(TRUTH[None, :], EMITTERS, RECEIVER, np.random.default_rng(seed), snr_db=snr_db)
    return [
        PowerReading(led_id=led.id, beacon=None, power=float(p), sigma=float(s))
        for led, p, s in zip(VENUE.leds, samples.measured[0], samples.sigmas[0], strict=True)
    ]


def test_fix_from_powers_is_near_the_truth_and_reports_the_bound() -> None:
    fix = locate_from_powers(VENUE, PdOptions(receiver=RECEIVER), readings=_readings(1))
    assert fix.success and fix.position_m is not None, fix.no_fix_reason
    assert fix.crlb_m is not None and fix.accuracy_m is not None
    # 5 × the Cramér–Rao RMS bound: lsq sits on the bound (bench ratio 0.94–1.02); 5σ fails ~never
    assert np.linalg.norm(fix.position_m - TRUTH) < 5 * fix.crlb_m
    assert fix.modality == "pd" and fix.method == "lsq"
    assert [led.led_id for led in fix.leds] == [1, 2, 3, 4] and all(led.used for led in fix.leds)
    assert all(led.snr_db is not None and 45 < led.snr_db < 55 for led in fix.leds)  # 50 dB as simulated


def test_known_height_gives_a_2d_fix_at_that_height() -> None:
    fix = locate_from_powers(VENUE, PdOptions(receiver=RECEIVER, known_height_m=0.8), readings=_readings(2))
    assert fix.position_m is not None
    assert fix.position_m[2] == pytest.approx(0.8)
    assert np.linalg.norm(fix.position_m[:2] - TRUTH[:2]) < 0.03  # 50 dB: 2-D bound ~0.5 cm (bench)


def test_readings_by_beacon_match_the_map() -> None:
    by_id = _readings(3)
    by_beacon = [
        PowerReading(None, VENUE.leds_by_id[r.led_id].beacon, r.power, r.sigma) for r in by_id if r.led_id
    ]
    a = locate_from_powers(VENUE, PdOptions(receiver=RECEIVER), readings=by_id)
    b = locate_from_powers(VENUE, PdOptions(receiver=RECEIVER), readings=by_beacon)
    assert a.position_m is not None and b.position_m is not None
    np.testing.assert_array_equal(a.position_m, b.position_m)


def test_a_cdma_stream_is_despread_and_solved() -> None:
    stream = simulate_cdma_stream(TRUTH, EMITTERS, RECEIVER, np.random.default_rng(4), sigma_sample_w=1e-9)
    fix = locate_from_powers(
        VENUE, PdOptions(receiver=RECEIVER),
        stream=SampleStream(stream.sample_rate_hz, stream.chip_rate_hz, stream.samples.tolist()),
    )  # fmt: skip
    assert fix.position_m is not None, fix.no_fix_reason
    assert "despread_ms" in fix.timings_ms
    assert np.linalg.norm(fix.position_m - TRUTH) < 0.05  # small per-sample noise: centimetre fixes


def test_too_few_leds_is_a_no_fix_not_an_error() -> None:
    fix = locate_from_powers(VENUE, PdOptions(receiver=RECEIVER), readings=_readings(5)[:2])
    assert not fix.success and fix.no_fix_reason and fix.position_m is None and fix.crlb_m is None


def test_refusals() -> None:
    with pytest.raises(UnknownLed, match="LED 99"):
        locate_from_powers(VENUE, PdOptions(), readings=[PowerReading(99, None, 1e-6)])
    with pytest.raises(MeasurementRejected, match="twice"):
        locate_from_powers(
            VENUE, PdOptions(), readings=[PowerReading(1, None, 1e-6), PowerReading(1, None, 1e-6)]
        )
    with pytest.raises(MeasurementRejected, match="sigma for every"):
        locate_from_powers(
            VENUE, PdOptions(), readings=[PowerReading(1, None, 1e-6, 1e-8), PowerReading(2, None, 1e-6)]
        )
    with pytest.raises(MeasurementRejected, match="known_height_m"):
        locate_from_powers(VENUE, PdOptions(known_height_m=9.0), readings=_readings(6))


def test_model_error_widens_the_fix() -> None:
    # the same readings against a venue that states a 10 % model error: the fit is weighted by
    # σ² = σ_noise² + (0.1·P)², so the rectangle's twin at the height prior's edge is within reach and the
    # answer is "ambiguous" with both candidates (the truth among them); with a known height the 2-D fix is
    # made, and its accuracy is wider than with the exact model (the stated error is in the covariance)
    loose = dataclasses.replace(VENUE, pd_model_error_rel=0.1)
    fix = locate_from_powers(loose, PdOptions(receiver=RECEIVER), readings=_readings(3))
    assert not fix.success and "ambiguous" in (fix.no_fix_reason or "")
    assert min(np.linalg.norm(np.asarray(c) - TRUTH) for c in fix.candidates_m) < 0.02
    exact = locate_from_powers(VENUE, PdOptions(receiver=RECEIVER, known_height_m=0.8), readings=_readings(3))
    wide = locate_from_powers(loose, PdOptions(receiver=RECEIVER, known_height_m=0.8), readings=_readings(3))
    assert exact.success and wide.success
    assert wide.accuracy_m > 5 * exact.accuracy_m  # 10 % model error against 50 dB (0.3 %) noise
    assert np.linalg.norm(np.asarray(wide.position_m)[:2] - TRUTH[:2]) < wide.accuracy_m
