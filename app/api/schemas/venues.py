"""Venue schemas."""

from __future__ import annotations

from datetime import datetime

from pydantic import Field

from app.api.schemas.common import InputModel, ReadModel, UpdateModel
from app.services.beacons import BeaconScheme

_SIZE = {"gt": 0, "le": 10_000}


class VenueCreate(InputModel):
    name: str = Field(min_length=1, max_length=200, examples=["Paper A room"])
    description: str = Field("", max_length=5000)
    size_x_m: float = Field(description="Extent along x (m).", **_SIZE)
    size_y_m: float = Field(description="Extent along y (m).", **_SIZE)
    size_z_m: float = Field(description="Floor-to-ceiling height (m).", **_SIZE)
    y_axis_azimuth_deg: float = Field(
        0.0,
        ge=0,
        lt=360,
        description=(
            "Compass heading of the venue's +y axis (deg, clockwise from magnetic north). "
            "0 means +y points north. Turns an IMU's magnetic heading into venue heading."
        ),
    )
    default_beacon_scheme: BeaconScheme = "manchester"


class VenueUpdate(UpdateModel):
    name: str | None = Field(None, min_length=1, max_length=200)
    description: str | None = Field(None, max_length=5000)
    size_x_m: float | None = Field(None, **_SIZE)
    size_y_m: float | None = Field(None, **_SIZE)
    size_z_m: float | None = Field(None, **_SIZE)
    y_axis_azimuth_deg: float | None = Field(None, ge=0, lt=360)
    default_beacon_scheme: BeaconScheme | None = None


class VenueRead(ReadModel):
    id: int
    name: str
    description: str
    size_x_m: float
    size_y_m: float
    size_z_m: float
    y_axis_azimuth_deg: float
    default_beacon_scheme: str
    map_version: int = Field(description="Bumped by every change to the venue's LEDs or paths.")
    led_count: int
    created_at: datetime
    updated_at: datetime
