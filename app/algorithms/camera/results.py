"""Result types shared by camera detection, decoding and positioning.

Pixels are (u, v) = (column, row) in the frame as received (after un-mirroring, see
:mod:`app.algorithms.geometry`). Positions are venue-frame metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class LedBlob:
    """One lamp found in a frame, stripes and all."""

    centre_u_px: float  #: plain centre (centre of the lamp outline fitted through its lit rows' edges)
    centre_v_px: float
    diameter_px: float  #: apparent diameter of the lamp disc
    circularity: float  #: Paper B eq. 1: α = 4π S / L², 1 for a perfect disc
    weighted_centre_u_px: float  #: Paper B eq. 1: O = α O1 + (1 − α) O2
    weighted_centre_v_px: float
    bbox: tuple[int, int, int, int]  #: (u0, v0, width, height) in pixels
    sub_image: NDArray[np.uint8] = field(repr=False)  #: grey crop of the bbox
    mask: NDArray[np.bool_] = field(repr=False)  #: lamp pixels inside the crop
    #: the lamp's outline (fitted through its lit rows) reaches beyond the frame: centre and size are biased
    cut_by_edge: bool = False


@dataclass(frozen=True)
class DroppedCandidate:
    """A bright region the detector considered and did not keep as a lamp, and why."""

    centre_u_px: float
    centre_v_px: float
    bbox: tuple[int, int, int, int]  #: (u0, v0, width, height) in pixels
    reason: str


@dataclass(frozen=True)
class BeaconReading:
    """What a decoder made of one blob."""

    scheme: str  #: "manchester", "manchester_ext" or "tone"
    value: int | None  #: decoded id / frequency in Hz; None when nothing decoded
    confidence: float  #: 0..1
    reason: str | None = None  #: why nothing (or something doubtful) was decoded
    frequency_hz: float | None = None  #: measured stripe (tone) frequency, Hz, when the decoder measures one
    frequency_sigma_hz: float | None = None  #: 1-σ of ``frequency_hz``, Hz


@dataclass(frozen=True)
class LedObservation:
    """A decoded LED as the solvers take it: where it appears and where it is."""

    led_id: int
    u_px: float
    v_px: float
    diameter_px: float
    position_world_m: NDArray[np.float64]  #: shape (3,)
    diameter_m: float


@dataclass(frozen=True)
class PoseEstimate:
    """A camera fix, or a reported failure (``success`` False with ``reason``)."""

    success: bool
    method: str
    reason: str | None = None
    position_world_m: NDArray[np.float64] | None = None  #: camera centre, shape (3,)
    R_world_cam: NDArray[np.float64] | None = None  #: shape (3, 3)
    heading_deg: float | None = None  #: device heading, clockwise from venue +y
    covariance_m2: NDArray[np.float64] | None = None  #: shape (3, 3)
    residual_px: float | None = None  #: RMS reprojection error over the LEDs used
    used_led_ids: tuple[int, ...] = ()
    rejected: dict[int, str] = field(default_factory=dict)  #: LED id → why it was set aside
    heading_sigma_deg: float | None = None  #: 1-σ of ``heading_deg`` from the covariance, degrees
    notes: tuple[str, ...] = ()  #: remarks on a success (a prior dropped, a fallback taken, …)
    #: on an "ambiguous" failure: the camera centres (3,) m of every pose that fits equally well
    candidates_world_m: tuple[NDArray[np.float64], ...] = ()
