"""Calibrating a camera profile from photos: the multipart upload, its JSON ``params`` part, the report."""

from __future__ import annotations

import dataclasses

from fastapi import UploadFile
from pydantic import BaseModel, ConfigDict, Field, Json, model_validator

from app.api.schemas.cameras import CameraProfileRead, RowTime
from app.api.schemas.common import InputModel
from app.api.schemas.leds import Beacon
from app.services import camera_calibration as service

#: slot times (µs) a Manchester beacon may be given: 1 µs (a row time or less) to 100 ms
SLOT_TIME_RANGE_US = (1.0, 100_000.0)


class CalibrationBeacon(Beacon):
    """The beacon the lamp in the ``frames`` plays: a scheme and its value (id, or tone frequency in Hz)."""

    slot_time_us: float | None = Field(
        None,
        ge=SLOT_TIME_RANGE_US[0],
        le=SLOT_TIME_RANGE_US[1],
        description="Manchester schemes only: the slot (unit-code) time the controller plays (µs); default 80 "
        "(Paper A). A tone's timing follows from its frequency.",
    )

    @model_validator(mode="after")
    def _slot_time_for_ids_only(self) -> CalibrationBeacon:
        if self.scheme == "tone" and self.slot_time_us is not None:
            raise ValueError("slot_time_us applies to manchester and manchester_ext beacons, not to a tone")
        return self


class ChessboardPattern(InputModel):
    """The printed chessboard of the ``chessboards`` photos."""

    columns: int = Field(
        ge=2,
        le=100,
        description="Inner corners along a board row: squares across minus one (OpenCV pattern).",
    )
    rows: int = Field(ge=2, le=100, description="Inner corners along a board column: squares down minus one.")
    square_size_m: float = Field(gt=0, le=10, description="Side of one square (m), as printed.")
    fix_k3: bool = Field(
        False, description="Keep the radial term k3 at 0 (narrow lenses, or few photos); default: fit it."
    )


class CameraCalibrationRequest(InputModel):
    """The ``params`` part of ``POST /v1/camera-profiles/{profile_id}/calibrate``."""

    beacon: CalibrationBeacon | None = Field(None, description="Required with `frames`: what the lamp plays.")
    chessboard: ChessboardPattern | None = Field(None, description="Required with `chessboards`.")
    apply: bool = Field(
        False,
        description="Store the estimates in the profile (one transaction; If-Match honoured). Default: report only.",
    )
    row_time_guess_us: RowTime | None = Field(
        None,
        description="Search the row time only within ×/÷ 1.5 of this (µs); default: every row time the lamp can "
        "resolve within the physical range.",
    )
    width_px: int | None = Field(None, ge=1, le=20_000, description="Raw 8-bit grey parts only (all parts).")
    height_px: int | None = Field(None, ge=1, le=20_000, description="Raw 8-bit grey parts only (all parts).")


class CameraCalibrationUpload(BaseModel):
    """Multipart body: repeated `frames` and/or `chessboards` files, and the JSON `params` part."""

    model_config = ConfigDict(extra="forbid")

    params: Json[CameraCalibrationRequest] = Field(
        description="The calibration request as a JSON object (`CameraCalibrationRequest`)."
    )
    frames: list[UploadFile] = Field(
        default_factory=list,
        description=f"Up to {service.MAX_LAMP_FRAMES} frames (JPEG, PNG or raw grey) of one lamp whose beacon is "
        "`params.beacon`, all one size, at the exposure the camera uses for fixes; the lamp the largest in view.",
    )
    chessboards: list[UploadFile] = Field(
        default_factory=list,
        description=f"Up to {service.MAX_CHESSBOARD_PHOTOS} photos of the chessboard `params.chessboard`, all one "
        "size, tilted differently in each.",
    )


class RowTimeFrameRead(BaseModel):
    """One lamp frame: its fit (µs of the profile's rows), or why it was not used."""

    index: int = Field(description="Position of the part among the `frames`, from 0.")
    used: bool
    reason: str | None = None
    row_time_us: float | None = None
    row_time_sigma_us: float | None = None
    exposure_us: float | None = None
    exposure_sigma_us: float | None = None
    stripe_period_rows: float | None = Field(None, description="The beacon period in rows of this frame.")
    r_squared: float | None = Field(
        None, description="Fraction of the lamp's row profile the model explains."
    )
    rows: int | None = Field(None, description="Rows of the lamp fitted.")
    saturated_rows: int | None = Field(None, description="Of which saturated (fitted as lower bounds).")
    reversed: bool | None = Field(
        None, description="The pattern ran bottom-to-top (the frame is upside down)."
    )
    lamp_u_px: float | None = Field(
        None, description="The fitted lamp's centre in the frame as uploaded (px)."
    )
    lamp_v_px: float | None = None


class ExposureCheckRead(BaseModel):
    """The profile's exposure against the one the stripes show."""

    given_us: float
    estimate_us: float
    sigma_us: float = Field(description="1-σ of the estimate with the model's systematic floor.")
    consistent: bool
    detail: str


class RowTimeRead(BaseModel):
    """Row time (and exposure) from the lamp frames, inverse-variance weighted over the frames used."""

    row_time_us: float
    row_time_sigma_us: float = Field(
        description="1-σ: the fits', scaled up by the frames' scatter (Birge ratio)."
    )
    exposure_us: float
    exposure_sigma_us: float
    exposure_check: ExposureCheckRead | None = Field(
        None, description="When the profile states an exposure: whether the frames agree with it."
    )
    exposure_aliases_us: list[float] = Field(
        default_factory=list,
        description="Other exposures (≤ 1 ms) whose stripes look the same: n·P ± T for the beacon period P "
        "(a box filter and its complement in the period shape a periodic signal alike).",
    )
    birge_ratio: float | None = Field(None, description="√(χ²/(n−1)) of the frames about their mean.")
    frames_used: int
    frames_rejected: int
    frames: list[RowTimeFrameRead]


class ChessboardViewRead(BaseModel):
    index: int = Field(description="Position of the part among the `chessboards`, from 0.")
    used: bool
    reason: str | None = None
    rms_px: float | None = Field(None, description="RMS reprojection error of this photo (px).")


class IntrinsicsRead(BaseModel):
    """Pinhole intrinsics (px of the profile's image size) and distortion (k1 k2 p1 p2 k3) with 1-σ."""

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    fx_sigma_px: float
    fy_sigma_px: float
    cx_sigma_px: float
    cy_sigma_px: float
    distortion: list[float]
    distortion_sigma: list[float]
    rms_px: float = Field(description="RMS reprojection error over every corner used (px of the photos).")
    photo_width_px: int = Field(description="Photo size, in the sensor's orientation.")
    photo_height_px: int
    views_used: int
    views_rejected: int
    views: list[ChessboardViewRead]


class CameraCalibrationRead(BaseModel):
    """What the photos say about the camera, and whether the profile was updated."""

    profile_id: int
    row_time: RowTimeRead | None = Field(None, description="From the `frames` (null when none were sent).")
    intrinsics: IntrinsicsRead | None = Field(
        None, description="From the `chessboards` (null when none were sent)."
    )
    applied: bool = Field(description="The profile was updated with the estimates (`params.apply`).")
    updated_fields: list[str] = Field(default_factory=list, description="The profile fields that changed.")
    notes: list[str] = Field(default_factory=list)
    profile: CameraProfileRead = Field(description="The profile after the request.")

    @classmethod
    def from_outcome(cls, outcome: service.CalibrationOutcome) -> CameraCalibrationRead:
        return cls(
            profile_id=outcome.profile.id,
            row_time=None if outcome.row_time is None else _row_time(outcome.row_time),
            intrinsics=None if outcome.intrinsics is None else _intrinsics(outcome.intrinsics),
            applied=outcome.applied,
            updated_fields=list(outcome.updated_fields),
            notes=list(outcome.notes),
            profile=CameraProfileRead.model_validate(outcome.profile),
        )


def _row_time(report: service.RowTimeReport) -> RowTimeRead:
    check = report.exposure_check
    return RowTimeRead(
        row_time_us=report.row_time_us,
        row_time_sigma_us=report.row_time_sigma_us,
        exposure_us=report.exposure_us,
        exposure_sigma_us=report.exposure_sigma_us,
        exposure_check=None
        if check is None
        else ExposureCheckRead(
            given_us=check.given_us,
            estimate_us=check.estimate_us,
            sigma_us=check.sigma_us,
            consistent=check.consistent,
            detail=check.detail,
        ),
        exposure_aliases_us=list(report.exposure_aliases_us),
        birge_ratio=report.birge_ratio,
        frames_used=sum(1 for f in report.frames if f.used),
        frames_rejected=sum(1 for f in report.frames if not f.used),
        frames=[RowTimeFrameRead(**dataclasses.asdict(frame)) for frame in report.frames],
    )


def _intrinsics(report: service.IntrinsicsReport) -> IntrinsicsRead:
    return IntrinsicsRead(
        fx_px=report.fx_px,
        fy_px=report.fy_px,
        cx_px=report.cx_px,
        cy_px=report.cy_px,
        fx_sigma_px=report.fx_sigma_px,
        fy_sigma_px=report.fy_sigma_px,
        cx_sigma_px=report.cx_sigma_px,
        cy_sigma_px=report.cy_sigma_px,
        distortion=list(report.distortion),
        distortion_sigma=list(report.distortion_sigma),
        rms_px=report.rms_px,
        photo_width_px=report.photo_width_px,
        photo_height_px=report.photo_height_px,
        views_used=sum(1 for v in report.views if v.used),
        views_rejected=sum(1 for v in report.views if not v.used),
        views=[
            ChessboardViewRead(index=v.index, used=v.used, reason=v.reason, rms_px=v.rms_px)
            for v in report.views
        ],
    )
