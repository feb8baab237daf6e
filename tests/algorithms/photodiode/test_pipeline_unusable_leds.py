"""A stored LED the photodiode model cannot use is set aside with a reason, never a 422 for the request.

Paper C's room plus a fifth LED in the middle of the ceiling (so four usable LEDs off a rectangle remain
when one is broken). Simulate the five true LEDs → break one LED's stored values in the map → the fix
comes from the other four, near the truth, and the broken LED is reported ``used`` False with the reason.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from app.algorithms.errors import MeasurementRejected
from app.algorithms.photodiode.pipeline import (
    PdOptions,
    PowerReading,
    SampleStream,
    emitter_for,
    locate_from_powers,
    usable_emitter,
)
from app.algorithms.venue import MapLed, VenueSnapshot
from app.simulation.photodiode import paper_c_receiver, simulate_cdma_stream, simulate_powers
from app.simulation.scenes import paper_c_room, scene_snapshot

_C = scene_snapshot(paper_c_room())
CENTRE = MapLed(id=5, beacon_scheme="manchester", beacon_value=5, x_m=1.5, y_m=1.5, z_m=4.0, diameter_m=0.1,
                tx_power_w=5.0, half_power_angle_deg=60.0, cdma_code_index=4)  # fmt: skip
VENUE = dataclasses.replace(_C, leds=(*_C.leds, CENTRE))
EMITTERS = tuple(emitter_for(led) for led in VENUE.leds)
RECEIVER = paper_c_receiver()
TRUTH = np.array([1.0, 2.0, 0.8])
# 50 dB: the CRLB here is ~1 cm (bench); a fix 5 cm off would be a broken solve, a wrong LED ≥ 1 m
TOLERANCE_M = 0.05

#: ways a stored LED can be unusable, and a word its reason must contain
BROKEN = {
    "no power nor gain": ({"tx_power_w": None, "half_power_angle_deg": None}, "neither tx_power_w nor"),
    "zero facing": ({"facing": (0.0, 0.0, 0.0)}, "normal"),
    "nan facing": ({"facing": (math.nan, 0.0, -1.0)}, "normal"),
    "nan position": ({"x_m": math.nan}, "position"),
    "negative calibrated gain": ({"calibrated_gain": -1.0}, "gain_k"),
    "infinite calibrated gain": ({"calibrated_gain": math.inf}, "gain_k"),
    "nan lambertian order": ({"lambertian_order": math.nan}, "order"),
    "half-power angle too small": ({"half_power_angle_deg": 1e-10}, "too small"),
    "half-power angle of 2 degrees": ({"half_power_angle_deg": 2.0}, "beyond the map's limit"),
    "zero tx power": ({"tx_power_w": 0.0}, "power_w"),
}


def _venue_with_broken(led_id: int, changes: dict) -> VenueSnapshot:
    leds = tuple(dataclasses.replace(led, **changes) if led.id == led_id else led for led in VENUE.leds)
    return dataclasses.replace(VENUE, leds=leds)


def _readings(seed: int) -> list[PowerReading]:
    samples = simulate_powers(TRUTH[None, :], EMITTERS, RECEIVER, np.random.default_rng(seed), snr_db=50.0)
    return [
        PowerReading(led_id=led.id, beacon=None, power=float(p), sigma=float(s))
        for led, p, s in zip(VENUE.leds, samples.measured[0], samples.sigmas[0], strict=True)
    ]


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_a_named_unusable_led_is_set_aside_and_the_fix_comes_from_the_rest(case: str) -> None:
    changes, word = BROKEN[case]
    venue = _venue_with_broken(2, changes)
    assert isinstance(usable_emitter(venue.leds_by_id[2]), str)
    with pytest.raises(MeasurementRejected, match=word):
        emitter_for(venue.leds_by_id[2])
    fix = locate_from_powers(venue, PdOptions(receiver=RECEIVER), readings=_readings(1))
    assert fix.success and fix.position_m is not None, fix.no_fix_reason
    assert np.linalg.norm(fix.position_m - TRUTH) < TOLERANCE_M
    by_id = {led.led_id: led for led in fix.leds}
    assert list(by_id) == [1, 2, 3, 4, 5]  # every reading is reported, in the request's order
    broken = by_id[2]
    assert not broken.used and broken.rejected_reason is not None
    assert broken.rejected_reason.startswith("reading set aside: ") and word in broken.rejected_reason
    assert broken.power is not None  # the reading itself is still shown
    assert all(by_id[i].used for i in (1, 3, 4, 5))


def test_an_unusable_coded_led_is_despread_but_not_solved_from() -> None:
    stream = simulate_cdma_stream(TRUTH, EMITTERS, RECEIVER, np.random.default_rng(4), sigma_sample_w=1e-9)
    venue = _venue_with_broken(3, {"tx_power_w": None, "half_power_angle_deg": None})
    fix = locate_from_powers(
        venue, PdOptions(receiver=RECEIVER),
        stream=SampleStream(stream.sample_rate_hz, stream.chip_rate_hz, stream.samples.tolist()),
    )  # fmt: skip
    assert fix.position_m is not None, fix.no_fix_reason
    assert np.linalg.norm(fix.position_m - TRUTH) < TOLERANCE_M
    (broken,) = [led for led in fix.leds if led.led_id == 3]
    assert not broken.used and (broken.rejected_reason or "").startswith("not solved from: ")
    assert broken.power is not None and broken.power > 0  # its code was still separated from the others


def test_too_few_usable_leds_is_a_no_fix_naming_the_unusable_ones() -> None:
    venue = VENUE
    for led_id in (1, 2, 3):
        venue = dataclasses.replace(
            venue,
            leds=tuple(
                dataclasses.replace(l, facing=(0.0, 0.0, 0.0)) if l.id == led_id else l for l in venue.leds
            ),
        )
    fix = locate_from_powers(venue, PdOptions(receiver=RECEIVER), readings=_readings(2))
    assert not fix.success and fix.position_m is None
    assert fix.no_fix_reason is not None and "set aside as unusable" in fix.no_fix_reason
    assert [led.used for led in fix.leds] == [False] * 5
    assert all(led.rejected_reason for led in fix.leds[:3])


def test_no_usable_led_at_all_is_a_no_fix() -> None:
    venue = dataclasses.replace(
        VENUE,
        leds=tuple(dataclasses.replace(l, tx_power_w=None, half_power_angle_deg=None) for l in VENUE.leds),
    )
    for solver in ("lsq", "trilateration", "immune"):
        fix = locate_from_powers(venue, PdOptions(receiver=RECEIVER, solver=solver), readings=_readings(3))
        assert not fix.success and fix.method == solver
        assert fix.no_fix_reason is not None and fix.no_fix_reason.startswith("no usable LED among the 5")
        assert all(not led.used and led.rejected_reason for led in fix.leds)


def test_an_unusable_led_nobody_measured_changes_nothing() -> None:
    """A broken LED the readings do not name is not part of the fix at all (not even reported)."""
    venue = _venue_with_broken(5, {"facing": (0.0, 0.0, 0.0)})
    readings = [r for r in _readings(4) if r.led_id != 5]
    a = locate_from_powers(venue, PdOptions(receiver=RECEIVER, max_height_m=2.0), readings=readings)
    b = locate_from_powers(VENUE, PdOptions(receiver=RECEIVER, max_height_m=2.0), readings=readings)
    assert a.position_m is not None and b.position_m is not None
    np.testing.assert_array_equal(a.position_m, b.position_m)
    assert [led.led_id for led in a.leds] == [1, 2, 3, 4]


def test_an_snr_that_underflows_is_reported_as_none_not_a_math_error() -> None:
    """power/σ underflows to 0 for σ = 1e300 and power 1e-320: 20 log10(0) used to raise ValueError."""
    readings = [dataclasses.replace(r, power=1e-320, sigma=1e300) for r in _readings(5)]
    fix = locate_from_powers(VENUE, PdOptions(receiver=RECEIVER), readings=readings)
    assert all(led.snr_db is None for led in fix.leds)
