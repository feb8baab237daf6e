"""Camera-profile and stereo-rig schemas."""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import Field, field_validator, model_validator

from app.api.schemas.common import InputModel, ReadModel, RotationMatrix, UpdateModel

#: A phone's rear camera: camera x = device x, camera y = -device y, camera z = -device z
#: (Android device axes: x right, y to the top edge, z out of the screen).
REAR_CAMERA_R_DEVICE_CAM = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
IDENTITY = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]


def check_distortion(coefficients: list[float]) -> list[float]:
    if len(coefficients) not in (0, 4, 5, 8, 12, 14):
        raise ValueError("OpenCV takes 0, 4, 5, 8, 12 or 14 distortion coefficients")
    return coefficients


class CameraFields(InputModel):
    """Intrinsics and rolling-shutter timing of a camera: a stored profile, or one sent inline with a frame."""

    width_px: int = Field(ge=8, le=20_000)
    height_px: int = Field(ge=8, le=20_000)
    fx_px: float = Field(gt=0, le=1e6)
    fy_px: float = Field(gt=0, le=1e6)
    cx_px: float
    cy_px: float
    distortion: list[float] = Field(default_factory=list, description="OpenCV order k1 k2 p1 p2 [k3 …].")
    row_time_us: float = Field(gt=0, le=1000, description="Rolling-shutter time between rows (µs).")
    exposure_us: float | None = Field(None, gt=0, le=1e6)
    readout_axis: Literal["rows", "columns"] = Field(
        "rows",
        description="'rows': the shutter reads image rows (v) in turn; 'columns' for sideways sensors.",
    )
    R_device_cam: RotationMatrix = Field(
        default_factory=lambda: [row[:] for row in REAR_CAMERA_R_DEVICE_CAM],
        description="Rotation taking camera-frame vectors into the device (IMU) frame. Default: rear camera.",
    )
    mirrored: bool = Field(False, description="Images are mirrored left-right (typical of front cameras).")

    @field_validator("distortion")
    @classmethod
    def _distortion_ok(cls, value: list[float]) -> list[float]:
        return check_distortion(value)

    @model_validator(mode="after")
    def _principal_point_inside(self) -> CameraFields:
        if not (0 <= self.cx_px <= self.width_px and 0 <= self.cy_px <= self.height_px):
            raise ValueError("the principal point (cx_px, cy_px) must lie inside the image")
        return self


class CameraProfileCreate(CameraFields):
    name: str = Field(min_length=1, max_length=200)


class CameraProfileUpdate(UpdateModel):
    NULLABLE = frozenset({"exposure_us"})

    name: str | None = Field(None, min_length=1, max_length=200)
    width_px: int | None = Field(None, ge=8, le=20_000)
    height_px: int | None = Field(None, ge=8, le=20_000)
    fx_px: float | None = Field(None, gt=0, le=1e6)
    fy_px: float | None = Field(None, gt=0, le=1e6)
    cx_px: float | None = None
    cy_px: float | None = None
    distortion: list[float] | None = None
    row_time_us: float | None = Field(None, gt=0, le=1000)
    exposure_us: float | None = Field(None, gt=0, le=1e6)
    readout_axis: Literal["rows", "columns"] | None = None
    R_device_cam: RotationMatrix | None = None
    mirrored: bool | None = None

    @field_validator("distortion")
    @classmethod
    def _distortion_ok(cls, value: list[float] | None) -> list[float] | None:
        return None if value is None else check_distortion(value)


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


class StereoRigCreate(InputModel):
    name: str = Field(min_length=1, max_length=200)
    left_camera_id: int = Field(ge=1, le=2**63 - 1)
    right_camera_id: int = Field(ge=1, le=2**63 - 1)
    R_right_left: RotationMatrix = Field(default_factory=lambda: [row[:] for row in IDENTITY])
    t_right_left_m: list[float] = Field(
        min_length=3, max_length=3, description="Translation left→right camera (m), OpenCV stereo T."
    )
    R_imu_rig: RotationMatrix = Field(default_factory=lambda: [row[:] for row in IDENTITY])

    @field_validator("t_right_left_m")
    @classmethod
    def _non_zero_baseline(cls, value: list[float]) -> list[float]:
        if sum(v * v for v in value) ** 0.5 < 1e-3:
            raise ValueError("the stereo baseline must be at least 1 mm")
        return value


class StereoRigUpdate(UpdateModel):
    name: str | None = Field(None, min_length=1, max_length=200)
    left_camera_id: int | None = Field(None, ge=1, le=2**63 - 1)
    right_camera_id: int | None = Field(None, ge=1, le=2**63 - 1)
    R_right_left: RotationMatrix | None = None
    t_right_left_m: list[float] | None = Field(None, min_length=3, max_length=3)
    R_imu_rig: RotationMatrix | None = None

    @field_validator("t_right_left_m")
    @classmethod
    def _non_zero_baseline(cls, value: list[float] | None) -> list[float] | None:
        if value is not None and sum(v * v for v in value) ** 0.5 < 1e-3:
            raise ValueError("the stereo baseline must be at least 1 mm")
        return value


class StereoRigRead(ReadModel):
    id: int
    name: str
    left_camera_id: int
    right_camera_id: int
    R_right_left: list[list[float]]
    t_right_left_m: list[float]
    R_imu_rig: list[list[float]]
    created_at: datetime
    updated_at: datetime
