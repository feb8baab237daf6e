"""Venue schemas (one type per field, shared by create and update)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated

from pydantic import Field

from app.api.schemas.common import FREE_TEXT, InputModel, ReadModel, RecordName, UpdateModel
from app.services.beacons import BeaconScheme

#: largest venue extent along any axis (m)
MAX_EXTENT_M = 10_000

#: free text: the one text field that may hold tab, line feed and carriage return (no other control)
Description = Annotated[str, Field(max_length=5000), FREE_TEXT]
SizeX = Annotated[float, Field(gt=0, le=MAX_EXTENT_M, description="Extent along x (m).")]
SizeY = Annotated[float, Field(gt=0, le=MAX_EXTENT_M, description="Extent along y (m).")]
SizeZ = Annotated[float, Field(gt=0, le=MAX_EXTENT_M, description="Floor-to-ceiling height (m).")]
Azimuth = Annotated[
    float,
    Field(
        ge=0,
        lt=360,
        description=(
            "Compass heading of the venue's +y axis (deg, clockwise from magnetic north). "
            "0 means +y points north. Turns an IMU's magnetic heading into venue heading."
        ),
    ),
]


class VenueCreate(InputModel):
    name: RecordName = Field(examples=["Paper A room"])
    description: Description = ""
    size_x_m: SizeX
    size_y_m: SizeY
    size_z_m: SizeZ
    y_axis_azimuth_deg: Azimuth = 0.0
    default_beacon_scheme: BeaconScheme = "manchester"


class VenueUpdate(UpdateModel):
    name: RecordName | None = None
    description: Description | None = None
    size_x_m: SizeX | None = None
    size_y_m: SizeY | None = None
    size_z_m: SizeZ | None = None
    y_axis_azimuth_deg: Azimuth | None = None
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
