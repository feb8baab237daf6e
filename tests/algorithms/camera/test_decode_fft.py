"""decode_fft, Luxapose's FFT-peak tone decoder (Kuo et al., MobiCom 2014), against ground truth.

Flat lamps (the simulator's default profile and a striped rectangle) are where the method works; the
peaked-lamp comparison with the robust decoder is in test_decode_tone.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from app.algorithms.beacons import tone
from app.algorithms.camera.decode_fft import decode_fft
from app.algorithms.camera.results import LedBlob
from app.simulation.camera import SimOptions
from tests.helpers.camera_frames import CAM, ROOM_CODEBOOK, frames, striped_blob

BOOK = [("tone", f) for f in (2000, 2500, 3000, 3500, 4000)]


def test_flat_striped_lamp_reads_the_tone() -> None:
    # a 50 % square wave sampled per row (no exposure blur), 300 rows: period 1/(f·t_row) rows (§1.1)
    row_time_s = 15e-6
    for f in (2000, 3000, 4000):
        rows_per_slot = 0.5 * tone.stripe_period_rows(f, row_time_s)
        blob = striped_blob(tone.tone_slots(), rows_per_slot, 300, phase_slots=0.3)
        r = decode_fft(blob, row_time_s=row_time_s, codebook=BOOK)
        assert r.value == f
        # the peak is read at its bin (Luxapose): within one bin 1 / (N·t_row) of the truth, N = 1024
        assert r.frequency_hz is not None and abs(r.frequency_hz - f) <= 1.0 / (1024 * row_time_s)
        assert r.frequency_sigma_hz is None


def test_simulated_flat_lamps_round_trip() -> None:
    # the simulator's default (flat) lamps at 0.5–2 m, 100 µs exposure: the FFT peak is where Luxapose works
    vals = [2000, 3000, 3500, 4000, 2500, 3000]
    got = [
        decode_fft(b, row_time_s=CAM.row_time_s, codebook=BOOK).value
        for _, b in frames("tone", vals, seed=51, options=SimOptions())
        if b is not None
    ]
    # measured 6/6; the nearest-tone snap leaves no room for doubt on flat lamps with ≥ 8 periods
    assert got == vals


def test_unknown_tone_is_reported() -> None:
    # 5250 Hz is 31 % above the codebook's 4000 Hz: no tone within 4 %, the peak frequency is still given
    for _, blob in frames("tone", [5250], seed=52, options=SimOptions()):
        assert blob is not None
        r = decode_fft(blob, row_time_s=CAM.row_time_s, codebook=BOOK + [("tone", 6000)])
        assert r.value is None and "no codebook tone" in (r.reason or "")
        # the bin width at 15 µs rows and N = 1024 is 65 Hz: the reported peak is within a bin
        assert r.frequency_hz is not None and abs(r.frequency_hz - 5250) < 66


def test_manchester_only_codebook_is_not_read() -> None:
    blob = striped_blob(tone.tone_slots(), 5.0, 100, phase_slots=0.0)
    r = decode_fft(blob, row_time_s=15e-6, codebook=ROOM_CODEBOOK)
    assert r.value is None and r.reason == "the fft decoder reads only tone beacons"


def test_evenly_lit_or_tiny_lamps_are_rejected() -> None:
    yy, xx = np.mgrid[0:40, 0:40]
    mask = (xx - 20) ** 2 + (yy - 20) ** 2 <= 18**2
    flat = LedBlob(20, 20, 36, 1.0, 20, 20, (0, 0, 40, 40), np.where(mask, 200, 10).astype(np.uint8), mask)
    r = decode_fft(flat, row_time_s=15e-6, codebook=BOOK)
    assert r.value is None and r.reason
    tiny = striped_blob(tone.tone_slots(), 3.0, 5, phase_slots=0.0)
    r = decode_fft(tiny, row_time_s=15e-6, codebook=BOOK)
    assert r.value is None and "too few rows" in (r.reason or "")


def test_malformed_parameters_raise() -> None:
    blob = striped_blob(tone.tone_slots(), 5.0, 100, phase_slots=0.0)
    with pytest.raises(ValueError, match="row_time_s"):
        decode_fft(blob, row_time_s=0.0, codebook=BOOK)
    with pytest.raises(ValueError, match="codebook"):
        decode_fft(blob, row_time_s=15e-6, codebook=[])
    with pytest.raises(ValueError, match="tone_tolerance"):
        decode_fft(blob, row_time_s=15e-6, codebook=BOOK, tone_tolerance=0.9)
