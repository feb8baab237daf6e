"""The camera pipeline on LED maps that mix camera LEDs with LEDs it cannot use.

An LED without a camera beacon (photodiode-only) is never matched to a lamp, nor in the decoders'
codebook; an LED with a beacon but no diameter names its lamp but is not solved from. Ground truth is the
simulator's camera centre in Paper A's room (map LED ids 1..9, lamp n flashes Manchester id n).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from app.algorithms import geometry
from app.algorithms.camera.pipeline import (
    NO_CAMERA_BEACON_REASON,
    ImuReading,
    check_decoder_reads_venue,
    locate_from_frame,
    map_led_problem,
)
from app.algorithms.errors import MeasurementRejected
from app.algorithms.venue import MapLed, VenueSnapshot
from app.simulation.camera import SimOptions, hd_camera, simulate_frame
from app.simulation.scenes import paper_a_room, scene_leds, scene_snapshot
from tests.helpers.camera_frames import front_camera_spec

ROOM = paper_a_room()
VENUE = scene_snapshot(ROOM)
CAMERA = hd_camera()
SPEC = front_camera_spec(CAMERA)
# 1.5 cm: the pose solver is sub-centimetre on these 1080p frames (bench: mean < 1 cm with ≥ 2 LEDs);
# a wrong LED match would be off by ≥ 1 m
TOLERANCE_M = 0.015
#: below LED 5 with a wide view: lamps 1, 2, 4, 5, 7 and 8 are whole in the frame
TRUTH = (1.1, 1.5, 0.5)
HEADING_DEG = 90.0


def _frame(seed: int) -> np.ndarray:
    sim_leds, _ = scene_leds(ROOM)
    R_world_cam = (
        geometry.R_world_device_from_attitude(HEADING_DEG, 0.0, 0.0) @ geometry.R_DEVICE_FRONT_CAMERA
    )
    frame = simulate_frame(CAMERA, sim_leds, R_world_cam, np.array(TRUTH), options=SimOptions(),
                           rng=np.random.default_rng(seed))  # fmt: skip
    return frame.image


def _imu() -> ImuReading:
    heading = geometry.compass_from_venue_heading(HEADING_DEG, ROOM.y_axis_azimuth_deg)
    return ImuReading(heading_deg=heading, pitch_deg=0.0, roll_deg=0.0)


def _without_beacon(led: MapLed) -> MapLed:
    """The LED as a photodiode-only one: no beacon, no diameter, a transmit power."""
    return dataclasses.replace(led, beacon_scheme=None, beacon_value=None, diameter_m=None, tx_power_w=5.0)


def _with(changes: dict[int, MapLed], extra: tuple[MapLed, ...] = ()) -> VenueSnapshot:
    leds = tuple(changes.get(led.id, led) for led in VENUE.leds) + extra
    return dataclasses.replace(VENUE, leds=leds)


@pytest.mark.parametrize("decoder", ["robust", "fwr"])
def test_a_beacon_less_led_is_never_matched_and_the_fix_holds(decoder: str) -> None:
    led5 = VENUE.leds_by_id[5]
    extra = (MapLed(id=20, beacon_scheme=None, beacon_value=None, x_m=2.0, y_m=2.0, z_m=2.65, diameter_m=None,
                    tx_power_w=5.0),)  # fmt: skip
    venue = _with({5: _without_beacon(led5)}, extra)
    fix = locate_from_frame(_frame(23), SPEC, venue, _imu(), decoder=decoder)  # type: ignore[arg-type]
    assert fix.position_m is not None, fix.no_fix_reason
    assert np.linalg.norm(fix.position_m - np.array(TRUTH)) < TOLERANCE_M
    assert {led.led_id for led in fix.leds if led.used} == {1, 2, 4, 7, 8}
    assert all(led.led_id not in (5, 20) for led in fix.leds)
    # lamp 5 is seen but matched to nothing: robust fits the venue's codebook (no id 5 in it any more),
    # fwr reads any id and finds no LED sending it
    [lamp5] = [led for led in fix.leds if led.led_id is None and led.pixel_u_px is not None
               and not (led.rejected_reason or "").startswith("not used as a lamp")]  # fmt: skip
    expected = (
        "beacon not decoded" if decoder == "robust" else "beacon manchester 5 is not in this venue's LED map"
    )
    assert lamp5.rejected_reason is not None and lamp5.rejected_reason.startswith(expected)


def test_an_led_without_diameter_is_named_but_not_solved_from() -> None:
    venue = _with({4: dataclasses.replace(VENUE.leds_by_id[4], diameter_m=None)})
    fix = locate_from_frame(_frame(23), SPEC, venue, _imu())
    assert fix.position_m is not None, fix.no_fix_reason
    assert np.linalg.norm(fix.position_m - np.array(TRUTH)) < TOLERANCE_M
    [named] = [led for led in fix.leds if led.led_id == 4]
    assert not named.used and named.beacon == ("manchester", 4)
    assert named.rejected_reason is not None and named.rejected_reason.startswith("LED 4 has no diameter_m: ")
    assert {led.led_id for led in fix.leds if led.used} == {1, 2, 5, 7, 8}


@pytest.mark.parametrize("decoder", ["robust", "fft", "fwr"])
def test_a_venue_without_camera_beacons_is_a_no_fix_with_the_reason(decoder: str) -> None:
    venue = dataclasses.replace(VENUE, leds=tuple(_without_beacon(led) for led in VENUE.leds))
    check_decoder_reads_venue(decoder, venue.leds)  # type: ignore[arg-type]  # no scheme to refuse
    fix = locate_from_frame(_frame(24), SPEC, venue, _imu(), decoder=decoder)  # type: ignore[arg-type]
    assert fix.position_m is None and fix.no_fix_reason == "no detected LED decoded to a beacon of this venue"
    lamps = [led for led in fix.leds if not (led.rejected_reason or "").startswith("not used as a lamp")]
    assert len(lamps) == 6 and all(led.led_id is None for led in lamps)
    if decoder != "fwr":  # the codebook decoders have nothing to fit; fwr still reads the ids it sees
        assert all(NO_CAMERA_BEACON_REASON in (led.rejected_reason or "") for led in lamps)


def test_the_decoder_check_looks_only_at_leds_with_a_beacon() -> None:
    tone = MapLed(id=1, beacon_scheme="tone", beacon_value=2000, x_m=1, y_m=1, z_m=2, diameter_m=0.1)
    pd_only = _without_beacon(dataclasses.replace(tone, id=2))
    with pytest.raises(MeasurementRejected, match=r"this venue's LEDs use tone;"):
        check_decoder_reads_venue("fwr", [tone, pd_only])
    check_decoder_reads_venue("fft", [tone, pd_only])


def test_map_led_problem_names_the_missing_diameter() -> None:
    led = VENUE.leds_by_id[3]
    assert map_led_problem(led) is None
    assert (map_led_problem(dataclasses.replace(led, diameter_m=None)) or "").startswith(
        "LED 3 has no diameter_m: "
    )
    assert "unusable diameter" in (map_led_problem(dataclasses.replace(led, diameter_m=0.0)) or "")
