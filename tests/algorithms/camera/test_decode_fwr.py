"""Paper A's fringe-width-ratio decoder: its ratios, its two decoding modes, and round trips."""

from __future__ import annotations

import numpy as np

from app.algorithms.beacons import manchester
from app.algorithms.camera.decode_fwr import classify_stripes, decode_fwr, single_header_code_table
from app.algorithms.camera.stripes import cyclic_runs_from_slots
from app.simulation.camera import SimOptions
from tests.helpers.camera_frames import frames, ids, rate, striped_blob


def test_step7_ratios() -> None:
    w = np.array([10, 16.4, 16.6, 30, 30.1, 10, 16.4, 16.6])
    white = np.array([True] * 5 + [False] * 3)
    # white: < 1.6 → W1, 1.6–3 → W2, > 3 → W5; black: > 1.65 → B2 else B1 (Paper A step 7)
    assert classify_stripes(w, white, 10, 10) == ["W1", "W2", "W2", "W2", "W5", "B1", "B1", "B2"]


def test_two_headers_step_6_1() -> None:
    for beacon_id in (1, 5, 9, 200):
        slots = manchester.paper_a_slots(beacon_id)
        # 2.3 periods: two complete headers on the line
        blob = striped_blob(slots, 4.0, int(2.3 * 22 * 4), phase_slots=17.5)
        assert decode_fwr(blob).value == beacon_id


def test_single_header_window_step_6_2() -> None:
    slots = manchester.paper_a_slots(6)
    # 1.3 periods with the header near the middle: one complete header, 7 stripes before, 8 after
    blob = striped_blob(slots, 5.0, int(1.3 * 22 * 5), phase_slots=22 - 14.0)
    r = decode_fwr(blob, ids=range(1, 10))
    assert r.value == 6
    table = single_header_code_table(tuple(range(1, 10)))
    assert len(table) == 9 and all(len(k) == 16 for k in table)


def test_known_limit_no_w1_stripe() -> None:
    # 0x55: every data white stripe is 2 slots, so the shortest white is a W2 (faithful failure)
    runs = cyclic_runs_from_slots(manchester.paper_a_slots(0x55))
    assert min(n for high, n in runs if high) == 2
    blob = striped_blob(manchester.paper_a_slots(0x55), 4.0, int(2.3 * 22 * 4), phase_slots=17.5)
    r = decode_fwr(blob)
    assert r.value is None and r.reason


def test_round_trip_default_sensor() -> None:
    truth = ids(16, 71)
    got = list(frames("manchester", truth, seed=71, options=SimOptions()))
    results = [decode_fwr(b, ids=range(1, 10)) for _, b in got]
    r = rate([res.value == v for res, v in zip(results, truth)])
    print(f"fwr decode rate, default sensor, 0.5–2 m: {r:.2f}")
    # measured 0.81 on this seeded set; Otsu on saturated stripes moves widths, the ratios absorb most
    assert r >= 0.7
