"""Camera-profile and stereo-rig schemas (one type per field, shared by create and update)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

from pydantic import AfterValidator, Field, model_validator

from app.algorithms.camera.limits import (
    EXPOSURE_RANGE_US,
    FOCAL_TO_SIDE_RANGE,
    MAX_ABS_DISTORTION,
    ROW_TIME_RANGE_US,
)
from app.api.schemas.common import InputModel, ReadModel, RecordId, RecordName, RotationMatrix, UpdateModel

#: A phone's rear camera: camera x = device x, camera y = -device y, camera z = -device z
#: (Android device axes: x right, y to the top edge, z out of the screen).
REAR_CAMERA_R_DEVICE_CAM = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
IDENTITY = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]


def check_distortion(coefficients: list[float]) -> list[float]:
    if len(coefficients) not in (0, 4, 5, 8, 12, 14):
        raise ValueError("OpenCV takes 0, 4, 5, 8, 12 or 14 distortion coefficients")
    if any(not abs(c) <= MAX_ABS_DISTORTION for c in coefficients):
        raise ValueError(
            f"distortion coefficients must lie within ±{MAX_ABS_DISTORTION:g} (calibrated lenses stay far inside)"
        )
    return coefficients


def _check_baseline(translation: list[float]) -> list[float]:
    if sum(v * v for v in translation) ** 0.5 < 1e-3:
        raise ValueError("the stereo baseline must be at least 1 mm")
    return translation


# --- one type per field, shared by the create and update schemas ----------------------------------------

_FOCAL_LO, _FOCAL_HI = FOCAL_TO_SIDE_RANGE

ImageSide = Annotated[
    int,
    Field(ge=8, le=20_000, description="Image side (px): 8 px to 20 000 px (a 400 MP sensor's long side)."),
]
FocalLength = Annotated[
    float,
    Field(
        gt=0,
        le=1e6,
        description=(
            f"Focal length (px). Must lie within {_FOCAL_LO:g}–{_FOCAL_HI:g} × the image side along the same "
            "axis (fx against width_px, fy against height_px): a 169° to 0.6° field of view, the range of "
            "pinhole lenses (phones: 0.3–7 ×)."
        ),
    ),
]
PrincipalPoint = Annotated[
    float, Field(description="Principal point (px); must lie inside the image (0 … width_px or height_px).")
]
Distortion = Annotated[
    list[float],
    Field(
        description=(
            "OpenCV order k1 k2 p1 p2 [k3 …]; 0, 4, 5, 8, 12 or 14 coefficients, each within "
            f"±{MAX_ABS_DISTORTION:g} (calibrated lenses stay within ±10 for k1–k3 and a few hundred for the "
            "rational terms; larger values overflow the undistortion)."
        )
    ),
    AfterValidator(check_distortion),
]
RowTime = Annotated[
    float,
    Field(
        ge=ROW_TIME_RANGE_US[0],
        le=ROW_TIME_RANGE_US[1],
        description=(
            f"Rolling-shutter time between rows (µs), {ROW_TIME_RANGE_US[0]:g}–{ROW_TIME_RANGE_US[1]:g}: phone "
            "sensors read a row in 5–45 µs and no rolling shutter is outside this range (a value outside is "
            "a unit error: s or ns)."
        ),
    ),
]
Exposure = Annotated[
    float,
    Field(
        ge=EXPOSURE_RANGE_US[0],
        le=EXPOSURE_RANGE_US[1],
        description=(
            f"Exposure time (µs), {EXPOSURE_RANGE_US[0]:g}–{EXPOSURE_RANGE_US[1]:g}: a rolling shutter "
            "exposes at least about one row time and at most a 1 s night-mode exposure."
        ),
    ),
]
ReadoutAxis = Annotated[
    Literal["rows", "columns"],
    Field(description="'rows': the shutter reads image rows (v) in turn; 'columns' for sideways sensors."),
]
DeviceRotation = Annotated[
    RotationMatrix,
    Field(
        description="Rotation taking camera-frame vectors into the device (IMU) frame. Default: rear camera."
    ),
]
Mirrored = Annotated[bool, Field(description="Images are mirrored left-right (typical of front cameras).")]
Baseline = Annotated[
    list[float],
    Field(min_length=3, max_length=3, description="Translation left→right camera (m), OpenCV stereo T."),
    AfterValidator(_check_baseline),
]


class CameraFields(InputModel):
    """Intrinsics and rolling-shutter timing of a camera: a stored profile, or one sent inline with a frame."""

    width_px: ImageSide
    height_px: ImageSide
    fx_px: FocalLength
    fy_px: FocalLength
    cx_px: PrincipalPoint
    cy_px: PrincipalPoint
    distortion: Distortion = Field(default_factory=list)
    row_time_us: RowTime
    exposure_us: Exposure | None = None
    readout_axis: ReadoutAxis = "rows"
    R_device_cam: DeviceRotation = Field(default_factory=lambda: [row[:] for row in REAR_CAMERA_R_DEVICE_CAM])
    mirrored: Mirrored = False

    @model_validator(mode="after")
    def _principal_point_inside(self) -> CameraFields:
        if not (0 <= self.cx_px <= self.width_px and 0 <= self.cy_px <= self.height_px):
            raise ValueError("the principal point (cx_px, cy_px) must lie inside the image")
        return self

    @model_validator(mode="after")
    def _focal_lengths_of_a_lens(self) -> CameraFields:
        for name, focal, side in (
            ("fx_px", self.fx_px, self.width_px),
            ("fy_px", self.fy_px, self.height_px),
        ):
            if not _FOCAL_LO * side <= focal <= _FOCAL_HI * side:
                raise ValueError(
                    f"{name} = {focal:g} px must lie within {_FOCAL_LO:g}–{_FOCAL_HI:g} × the image side "
                    f"({side} px): no pinhole lens has that field of view"
                )
        return self


class CameraProfileCreate(CameraFields):
    name: RecordName


class CameraProfileUpdate(UpdateModel):
    """Partial update; the principal point is checked against the merged profile by the service."""

    NULLABLE = frozenset({"exposure_us"})

    name: RecordName | None = None
    width_px: ImageSide | None = None
    height_px: ImageSide | None = None
    fx_px: FocalLength | None = None
    fy_px: FocalLength | None = None
    cx_px: PrincipalPoint | None = None
    cy_px: PrincipalPoint | None = None
    distortion: Distortion | None = None
    row_time_us: RowTime | None = None
    exposure_us: Exposure | None = None
    readout_axis: ReadoutAxis | None = None
    R_device_cam: DeviceRotation | None = None
    mirrored: Mirrored | None = None


class CameraProfileRead(ReadModel):
    id: int
    name: str
    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    distortion: list[float]
    row_time_us: float
    exposure_us: float | None
    readout_axis: str
    R_device_cam: list[list[float]]
    mirrored: bool
    created_at: datetime
    updated_at: datetime


#: how far apart (ms) a stereo pair's left and right capture times may be
SyncSkew = Annotated[
    float,
    Field(ge=0, le=1000, description="Most the left and right capture times of one pair may differ (ms)."),
]


class StereoRigCreate(InputModel):
    name: RecordName
    left_camera_id: RecordId
    right_camera_id: RecordId
    R_right_left: RotationMatrix = Field(default_factory=lambda: [row[:] for row in IDENTITY])
    t_right_left_m: Baseline
    R_imu_rig: RotationMatrix = Field(default_factory=lambda: [row[:] for row in IDENTITY])
    max_sync_skew_ms: SyncSkew = 5.0


class StereoRigUpdate(UpdateModel):
    name: RecordName | None = None
    left_camera_id: RecordId | None = None
    right_camera_id: RecordId | None = None
    R_right_left: RotationMatrix | None = None
    t_right_left_m: Baseline | None = None
    R_imu_rig: RotationMatrix | None = None
    max_sync_skew_ms: SyncSkew | None = None


class StereoRigRead(ReadModel):
    id: int
    name: str
    left_camera_id: int
    right_camera_id: int
    R_right_left: list[list[float]]
    t_right_left_m: list[float]
    R_imu_rig: list[list[float]]
    max_sync_skew_ms: float
    created_at: datetime
    updated_at: datetime
