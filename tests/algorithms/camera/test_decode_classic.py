"""The classic hard-threshold decoder (Paper A's baseline, Liu [12])."""

from __future__ import annotations

import numpy as np

from app.algorithms.beacons import manchester
from app.algorithms.camera.decode_classic import decode_classic
from app.algorithms.camera.decode_fwr import decode_fwr
from app.simulation.camera import SimOptions
from tests.helpers.camera_frames import frames, ids, rate, striped_blob


def test_clean_stripes_decode() -> None:
    # MSB-0 ids only: with MSB 1 the header stripe is 6 slots, so "unit = header / 5" is 20 % too wide
    # and the baseline fails — a real limit of the classic rule (Paper A's own ids 1–9 have MSB 0)
    for beacon_id in (1, 7, 100, 127):
        blob = striped_blob(manchester.paper_a_slots(beacon_id), 5.0, int(2.2 * 22 * 5), phase_slots=20.0)
        assert decode_classic(blob).value == beacon_id


def test_period_cut_by_edge_fails() -> None:
    # header near the bottom: the period after it is not complete → the classic method gives up
    blob = striped_blob(manchester.paper_a_slots(3), 5.0, 60, phase_slots=22 - 8.0)
    r = decode_classic(blob)
    assert r.value is None and r.reason


def test_round_trip_ideal_frames() -> None:
    truth = ids(12, 81)
    got = list(frames("manchester", truth, seed=81, options=SimOptions.ideal()))
    r = rate([b is not None and decode_classic(b).value == v for v, b in got])
    print(f"classic decode rate, ideal frames: {r:.2f}")
    # measured ~0.8 on ideal frames; the header/5 unit shifts with the 100 µs exposure's ISI
    assert r >= 0.6
    assert np.isfinite(r)


def test_hard_threshold_fails_on_tone_curved_frames() -> None:
    # Paper A §6.2: [12]'s hard thresholds "cannot change with the light environment". On sRGB phone
    # frames the fixed grey level 128 is only 22 % of full scale in linear light, so the dark stripes
    # shrink to a fraction of a unit and the hard width thresholds reject them. Measured 0/500 on the
    # full sweep (and 0/12 here) while the FWR decoder reads ≥ 11 of these 12 frames (measured 12/12).
    truth = ids(12, 83)
    got = list(frames("manchester", truth, seed=83, options=SimOptions(tone_curve="srgb")))
    r_cls = rate([b is not None and decode_classic(b).value == v for v, b in got])
    r_fwr = rate([b is not None and decode_fwr(b).value == v for v, b in got])
    print(f"sRGB frames: classic {r_cls:.2f}, fwr {r_fwr:.2f}")
    assert r_cls <= 1 / 12
    assert r_fwr >= 11 / 12
