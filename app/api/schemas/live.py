"""Schemas of live positioning: batch tracks and the devices of a venue."""

from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import BaseModel, Field, field_validator

from app.algorithms.tracking.kalman import TrackerParams
from app.api.schemas.common import InputModel
from app.api.schemas.fixes import Position
from app.services.tracking import SmoothedPoint

#: most epochs one posted trajectory may hold
MAX_TRACK_POINTS = 20_000


class TrackPositionIn(InputModel):
    x_m: float
    y_m: float
    z_m: float


class TrackPointIn(InputModel):
    t_s: float = Field(
        ge=-1e12, le=1e12, description="Epoch time (s, any origin; non-decreasing along the trajectory)."
    )
    position: TrackPositionIn | None = Field(
        None, description="The fix (venue frame, m); null for an epoch without one."
    )
    covariance_m2: list[Annotated[list[float], Field(min_length=3, max_length=3)]] | None = Field(
        None,
        min_length=3,
        max_length=3,
        description="3×3 covariance of the fix (m²), as fixes report it in uncertainty.covariance_m2.",
    )

    @field_validator("covariance_m2")
    @classmethod
    def _three_by_three(cls, value: list[list[float]] | None) -> list[list[float]] | None:
        if value is not None and (len(value) != 3 or any(len(r) != 3 for r in value)
                                  or not all(math.isfinite(v) for r in value for v in r)):  # fmt: skip
            raise ValueError("covariance_m2 must be a 3×3 matrix of finite numbers")
        return value


class TrackRequest(InputModel):
    points: list[TrackPointIn] = Field(min_length=1, max_length=MAX_TRACK_POINTS)
    accel_sigma_m_s2: float = Field(
        TrackerParams().accel_sigma_m_s2, gt=0, le=20,
        description="Acceleration σ of the motion model (m/s²): 0.2 robots and carts, 0.5–1 walkers.",
    )  # fmt: skip
    velocity_time_constant_s: float | None = Field(
        TrackerParams().velocity_time_constant_s, gt=0, le=3600,
        description="How long the device holds its velocity (s): the velocity is damped over this time, so "
        "a gap without fixes is bridged by a bounded move; null for a constant-velocity (white-acceleration) "
        "model.",
    )  # fmt: skip

    def tracker_params(self) -> TrackerParams:
        return TrackerParams(
            accel_sigma_m_s2=self.accel_sigma_m_s2, velocity_time_constant_s=self.velocity_time_constant_s
        )


class SmoothedPointRead(BaseModel):
    t_s: float
    filtered: Position = Field(description="The forward filter's estimate at this epoch (real time).")
    smoothed: Position = Field(description="The RTS smoother's estimate (using the whole trajectory).")
    covariance_m2: list[list[float]] = Field(description="3×3 covariance of the smoothed position (m²).")
    accuracy_m: float = Field(description="95 % horizontal radius of the smoothed position (m).")
    used_fix: bool = Field(description="False when the epoch had no fix or its fix failed the outlier gate.")


class TrackResponse(BaseModel):
    venue_id: int
    points: list[SmoothedPointRead]

    @classmethod
    def from_points(cls, venue_id: int, points: list[SmoothedPoint]) -> TrackResponse:
        def pos(v: tuple[float, float, float]) -> Position:
            return Position(x_m=v[0], y_m=v[1], z_m=v[2])

        return cls(
            venue_id=venue_id,
            points=[
                SmoothedPointRead(
                    t_s=p.t_s,
                    filtered=pos(p.filtered_m),
                    smoothed=pos(p.smoothed_m),
                    covariance_m2=p.smoothed_covariance_m2,
                    accuracy_m=p.accuracy_m,
                    used_fix=p.used_fix,
                )
                for p in points
            ],
        )


class DeviceRead(BaseModel):
    device_id: str
    last: dict[str, Any] = Field(description="The device's latest location update (omlox Location).")
    trail: list[dict[str, Any]] = Field(description="Its recent location updates, oldest first.")


class DevicesRead(BaseModel):
    venue_id: int
    devices: list[DeviceRead]
