"""Uploaded-frame decoding: formats, header-based size checks, broken bytes."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.algorithms.camera.frames import decode_frame, image_size_from_header
from app.algorithms.errors import MeasurementRejected, MeasurementTooLarge

rng = np.random.default_rng(7)
IMAGE = rng.integers(0, 255, size=(48, 64), dtype=np.uint8)


@pytest.mark.parametrize("ext", [".png", ".jpg"])
def test_header_size_matches_the_image(ext: str) -> None:
    data = cv2.imencode(ext, IMAGE)[1].tobytes()
    kind, width, height = image_size_from_header(data)
    assert (width, height) == (64, 48) and kind in ("png", "jpeg")
    grey = decode_frame(data, max_pixels=10_000).grey
    assert grey.shape == (48, 64)
    if ext == ".png":  # lossless
        assert np.array_equal(grey, IMAGE)


def test_progressive_jpeg_and_colour_input() -> None:
    colour = cv2.merge([IMAGE, IMAGE, IMAGE])
    data = cv2.imencode(".jpg", colour, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])[1].tobytes()
    assert image_size_from_header(data)[1:] == (64, 48)
    assert decode_frame(data, max_pixels=10_000).grey.shape == (48, 64)


def test_limits_apply_before_decoding() -> None:
    data = cv2.imencode(".png", IMAGE)[1].tobytes()
    with pytest.raises(MeasurementTooLarge):
        decode_frame(data, max_pixels=1000)
    with pytest.raises(MeasurementTooLarge):
        decode_frame(b"\x00" * 10, max_pixels=10, raw_width_px=100, raw_height_px=100)


def test_raw_frames() -> None:
    grey = decode_frame(IMAGE.tobytes(), max_pixels=10_000, raw_width_px=64, raw_height_px=48).grey
    assert np.array_equal(grey, IMAGE)
    with pytest.raises(MeasurementRejected, match="bytes"):
        decode_frame(IMAGE.tobytes()[:-1], max_pixels=10_000, raw_width_px=64, raw_height_px=48)
    with pytest.raises(MeasurementRejected, match="both"):
        decode_frame(IMAGE.tobytes(), max_pixels=10_000, raw_width_px=64)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=200))
def test_garbage_bytes_never_crash(data: bytes) -> None:
    for prefix in (b"", b"\xff\xd8\xff", b"\x89PNG\r\n\x1a\n"):
        try:
            decode_frame(prefix + data, max_pixels=10_000)
        except (MeasurementRejected, MeasurementTooLarge):
            pass
