"""A stored venue's snapshot carries its photodiode-only LEDs and its model errors as stored."""

from __future__ import annotations

from app.persistence.session import make_session_factory, session_scope
from app.services.leds import replace_led_map
from app.services.snapshots import load_venue_snapshot
from app.services.venues import create_venue
from tests.helpers.database import Database


def test_snapshot_of_a_venue_with_photodiode_only_leds(database: Database) -> None:
    factory = make_session_factory(database.engine)
    with session_scope(factory) as session:
        venue = create_venue(session, {"name": "hall", "size_x_m": 3, "size_y_m": 3, "size_z_m": 4,
                                       "pd_model_error_rel": 0.04})  # fmt: skip
        camera = {
            "x_m": 1,
            "y_m": 1,
            "z_m": 4,
            "diameter_m": 0.2,
            "beacon": {"scheme": "tone", "value": 2000},
        }
        pd_only = {"x_m": 2, "y_m": 1, "z_m": 4, "beacon": None, "tx_power_w": 5.0, "model_error_rel": 0.015}
        replace_led_map(session, venue.id, [camera, pd_only], "*")
        venue_id = venue.id
    with session_scope(factory) as session:
        snapshot = load_venue_snapshot(session, venue_id)
    assert snapshot.pd_model_error_rel == 0.04
    first, second = snapshot.leds
    assert (first.beacon, first.diameter_m, first.model_error_rel) == (("tone", 2000), 0.2, None)
    assert (second.beacon, second.diameter_m, second.model_error_rel) == (None, None, 0.015)
    assert list(snapshot.leds_by_beacon) == [("tone", 2000)]
    assert [snapshot.model_error_rel_of(led) for led in snapshot.leds] == [0.04, 0.015]
