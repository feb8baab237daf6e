"""Request of a camera fix: the JSON part that travels next to the frame in the multipart body."""

from __future__ import annotations

import math
from datetime import datetime
from typing import Annotated, Literal

from pydantic import Field, model_validator

from app.algorithms.camera.limits import MAX_ABS_GRAVITY_M_S2
from app.api.schemas.cameras import CameraFields
from app.api.schemas.common import MAX_DB_ID, InputModel


class InlineCamera(CameraFields):
    """A camera described in the request instead of by a stored profile (same fields and checks)."""


class ImuReadingIn(InputModel):
    """The phone's IMU at capture.

    ``heading_deg`` is the compass heading of the device's top edge, clockwise from magnetic north (the
    venue's ``y_axis_azimuth_deg`` turns it into venue heading). Tilt is either ``pitch_deg`` +
    ``roll_deg`` (README conventions) or a ``gravity`` vector: the accelerometer's reading at rest in the
    device frame ((0, 0, 9.81) for a phone lying flat, screen up).
    """

    heading_deg: float | None = Field(None, ge=-360, le=720)
    pitch_deg: float | None = Field(None, ge=-90, le=90)
    roll_deg: float | None = Field(None, ge=-180, le=180)
    gravity: list[Annotated[float, Field(ge=-MAX_ABS_GRAVITY_M_S2, le=MAX_ABS_GRAVITY_M_S2)]] | None = Field(
        None,
        min_length=3,
        max_length=3,
        description=(
            f"Accelerometer reading at rest, device frame; each component within ±{MAX_ABS_GRAVITY_M_S2:g} "
            "(phone accelerometers saturate at ±16 g ≈ 157 m/s²). Only its direction is used (m/s², g or a "
            "unit vector all work); its length must be at least 0.001."
        ),
    )

    heading_sigma_deg: float | None = Field(
        None, gt=0, le=180, description="1-σ of heading_deg as the client knows its compass (default 3°)."
    )
    tilt_sigma_deg: float | None = Field(
        None, gt=0, le=45, description="1-σ of the tilt (pitch/roll or gravity direction; default 0.5°)."
    )

    @model_validator(mode="after")
    def _one_tilt(self) -> ImuReadingIn:
        if self.gravity is not None and (self.pitch_deg is not None or self.roll_deg is not None):
            raise ValueError("give pitch_deg/roll_deg or gravity, not both")
        # math.hypot scales internally: its length neither overflows nor underflows
        if self.gravity is not None and math.hypot(*self.gravity) < 1e-3:
            raise ValueError("gravity must not be the zero vector")
        return self


class CameraFixRequest(InputModel):
    """The ``params`` part of ``POST /v1/venues/{venue_id}/fixes/camera``."""

    camera_profile_id: int | None = Field(None, ge=1, le=MAX_DB_ID)
    camera: InlineCamera | None = None
    imu: ImuReadingIn | None = None
    decoder: Literal["robust", "fwr", "classic", "fft"] = Field(
        "robust",
        description=(
            "robust (ours, default; reads manchester, manchester_ext and tone beacons), fwr (Paper A) and "
            "classic (Paper A's baseline) read 8-bit manchester ids, fft (Luxapose) reads tone beacons. A "
            "decoder that reads none of the venue's schemes is refused (422)."
        ),
    )
    solver: Literal["pose", "dual", "dual_legacy", "single"] = Field(
        "pose",
        description="pose (ours, default: pinhole + IMU, every LED), dual / single (Paper A), dual_legacy (±θ).",
    )
    centre: Literal["plain", "weighted"] = Field(
        "plain", description="LED centre: region centroid, or Paper B's circularity-weighted centre."
    )
    pixel_sigma_px: float | None = Field(
        None,
        gt=0,
        le=100,
        description="1-σ of a lamp centre per image axis (px; pose solver only, default 1).",
    )
    rotation_deg: Literal[0, 90, 180, 270] | None = Field(
        None,
        description=(
            "Clockwise rotation from the sensor image (the profile's orientation) to the uploaded frame. "
            "Default: 90 when the frame's sides are the profile's swapped (a portrait photo of a landscape "
            "sensor, as a rear camera delivers it held upright), else 0."
        ),
    )
    width_px: int | None = Field(None, ge=1, le=20_000, description="Raw 8-bit grey frames only.")
    height_px: int | None = Field(None, ge=1, le=20_000, description="Raw 8-bit grey frames only.")
    device_id: str | None = Field(None, max_length=200)
    timestamp: datetime | None = Field(
        None, description="Capture time; default: when the server received it."
    )

    @model_validator(mode="after")
    def _one_camera(self) -> CameraFixRequest:
        if (self.camera_profile_id is None) == (self.camera is None):
            raise ValueError("give exactly one of camera_profile_id and camera")
        return self
