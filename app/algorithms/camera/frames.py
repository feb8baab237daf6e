"""Uploaded camera frames: sniff the format, refuse absurd sizes before decoding, decode to grey.

Accepted: JPEG, PNG, or raw 8-bit grey (``width_px`` × ``height_px`` bytes, row-major).
The pixel count is read from the PNG IHDR / JPEG SOF header *before* decoding, so a 20-byte file that
claims to be 100 000 × 100 000 pixels is refused without allocating anything.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

from app.algorithms.errors import MeasurementRejected, MeasurementTooLarge

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
JPEG_MAGIC = b"\xff\xd8\xff"
# JPEG start-of-frame markers that carry the image size (baseline, progressive, lossless, …)
_SOF_MARKERS = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


@dataclass(frozen=True)
class DecodedFrame:
    grey: NDArray[np.uint8]  #: shape (H, W)
    format: str  #: "jpeg", "png" or "raw"


def image_size_from_header(data: bytes) -> tuple[str, int, int]:
    """(format, width_px, height_px) read from a PNG or JPEG header.

    Raises
    ------
    MeasurementRejected
        When the bytes are neither PNG nor JPEG, or the header is truncated or broken.
    """
    if data.startswith(PNG_MAGIC):
        if len(data) < 24 or data[12:16] != b"IHDR":
            raise MeasurementRejected("broken PNG: no IHDR header")
        width, height = struct.unpack(">II", data[16:24])
        return "png", width, height
    if data.startswith(JPEG_MAGIC):
        offset = 2
        while offset + 4 <= len(data):
            if data[offset] != 0xFF:
                raise MeasurementRejected("broken JPEG: bad marker sequence before the frame header")
            marker = data[offset + 1]
            if marker == 0xFF:  # fill byte
                offset += 1
                continue
            if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # markers without a length
                offset += 2
                continue
            (length,) = struct.unpack(">H", data[offset + 2 : offset + 4])
            if marker in _SOF_MARKERS:
                if offset + 9 > len(data):
                    break
                height, width = struct.unpack(">HH", data[offset + 5 : offset + 9])
                return "jpeg", width, height
            if length < 2:
                break
            offset += 2 + length
        raise MeasurementRejected("broken JPEG: no frame header with the image size")
    raise MeasurementRejected(
        "the frame is neither JPEG nor PNG; for raw 8-bit grey give width_px and height_px"
    )


def decode_frame(
    data: bytes, *, max_pixels: int, raw_width_px: int | None = None, raw_height_px: int | None = None
) -> DecodedFrame:
    """Decode an uploaded frame to an 8-bit grey image.

    Parameters
    ----------
    data : bytes
        The uploaded file.
    max_pixels : int
        Refuse images with more pixels than this (``VLP_MAX_IMAGE_PIXELS``).
    raw_width_px, raw_height_px : int, optional
        Give both for a raw 8-bit grey frame; its length must be exactly width × height.
    """
    if not data:
        raise MeasurementRejected("the frame is empty")
    if raw_width_px is not None or raw_height_px is not None:
        if raw_width_px is None or raw_height_px is None:
            raise MeasurementRejected("a raw frame needs both width_px and height_px")
        if raw_width_px * raw_height_px > max_pixels:
            raise MeasurementTooLarge(
                f"the frame has {raw_width_px * raw_height_px} pixels; the limit is {max_pixels}"
            )
        if len(data) != raw_width_px * raw_height_px:
            raise MeasurementRejected(
                f"a raw {raw_width_px}×{raw_height_px} 8-bit frame has {raw_width_px * raw_height_px} bytes, "
                f"this one has {len(data)}"
            )
        grey = np.frombuffer(data, dtype=np.uint8).reshape(raw_height_px, raw_width_px)
        return DecodedFrame(grey=grey, format="raw")
    kind, width, height = image_size_from_header(data)
    if width == 0 or height == 0:
        raise MeasurementRejected(f"the {kind.upper()} header says {width}×{height} pixels")
    if width * height > max_pixels:
        raise MeasurementTooLarge(
            f"the {kind.upper()} frame has {width}×{height} pixels; the limit is {max_pixels}"
        )
    # IMREAD_GRAYSCALE (without IMREAD_ANYDEPTH) always decodes to 8-bit grey
    decoded = cast(
        "NDArray[np.uint8] | None", cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_GRAYSCALE)
    )
    if decoded is None:
        raise MeasurementRejected(f"the {kind.upper()} frame could not be decoded (truncated or corrupt)")
    return DecodedFrame(grey=decoded, format=kind)
