"""The venue snapshot: LEDs without a camera beacon, and which photodiode model error applies to an LED."""

from __future__ import annotations

import dataclasses

from app.algorithms.venue import MapLed, VenueSnapshot

CAMERA_LED = MapLed(id=1, beacon_scheme="manchester", beacon_value=7, x_m=1, y_m=1, z_m=3, diameter_m=0.2)
PD_LED = MapLed(id=2, beacon_scheme=None, beacon_value=None, x_m=2, y_m=1, z_m=3, diameter_m=None,
                tx_power_w=5.0, model_error_rel=0.03)  # fmt: skip


def test_an_led_without_a_beacon_has_none_and_is_not_looked_up_by_one() -> None:
    venue = VenueSnapshot(id=1, map_version=1, size_x_m=3, size_y_m=3, size_z_m=3, leds=(CAMERA_LED, PD_LED))
    assert CAMERA_LED.beacon == ("manchester", 7) and PD_LED.beacon is None
    assert dict(venue.leds_by_beacon) == {("manchester", 7): CAMERA_LED}
    assert set(venue.leds_by_id) == {1, 2}


def test_an_led_states_its_model_error_or_takes_the_venues() -> None:
    venue = VenueSnapshot(id=1, map_version=1, size_x_m=3, size_y_m=3, size_z_m=3, leds=(CAMERA_LED, PD_LED))
    assert venue.pd_model_error_rel == 0.1  # the documented default
    assert venue.model_error_rel_of(PD_LED) == 0.03 and venue.model_error_rel_of(CAMERA_LED) == 0.1
    stricter = dataclasses.replace(venue, pd_model_error_rel=0.02)
    assert stricter.model_error_rel_of(CAMERA_LED) == 0.02
    # a stated ε of 0 (a perfect model) is the LED's own, not "unset"
    assert stricter.model_error_rel_of(dataclasses.replace(PD_LED, model_error_rel=0.0)) == 0.0
