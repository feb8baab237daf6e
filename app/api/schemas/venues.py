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

MapSigma = Annotated[
    float,
    Field(
        ge=0.0005,
        le=1.0,
        description=(
            "1-σ error of a surveyed LED position (m; default 0.01). The camera solver widens each LED's pixel "
            "tolerance and outlier gate by it: state how well the map was surveyed."
        ),
    ),
]
LampSizeSigma = Annotated[
    float,
    Field(
        ge=0.005,
        le=1.0,
        description=(
            "Relative 1-σ of a lamp's apparent size as a range cue (default 0.1: the spread over flat, "
            "diffuser and halo lamps of a venue that has not measured its lamps). A venue that states its "
            "lamp_size_bias can lower it to ~0.05; a single-LED fix's range uncertainty follows from it."
        ),
    ),
]
LampSizeBias = Annotated[
    float,
    Field(
        ge=-0.5,
        le=1.0,
        description=(
            "How much larger (as a fraction) the venue's lamps image than their lampshade diameter_m (default "
            "0). Lamps with a bright halo image ~20 % larger; a fix from two or more LEDs reports the ratio it "
            "measured in its notes."
        ),
    ),
]

PdModelError = Annotated[
    float,
    Field(
        ge=0,
        le=1,
        description=(
            "Photodiode model-error fraction ε of the LEDs that state none (their model_error_rel is null; "
            "default 0.1): the 1-σ of measured/model − 1 that the noise does not explain, so a reading's "
            "σ² = σ_noise² + (ε·P)². Calibration (POST /leds/calibrate) measures it per LED."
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
    map_sigma_m: MapSigma = 0.01
    lamp_size_sigma_rel: LampSizeSigma = 0.1
    lamp_size_bias: LampSizeBias = 0.0
    pd_model_error_rel: PdModelError = 0.1


class VenueUpdate(UpdateModel):
    name: RecordName | None = None
    description: Description | None = None
    size_x_m: SizeX | None = None
    size_y_m: SizeY | None = None
    size_z_m: SizeZ | None = None
    y_axis_azimuth_deg: Azimuth | None = None
    default_beacon_scheme: BeaconScheme | None = None
    map_sigma_m: MapSigma | None = None
    lamp_size_sigma_rel: LampSizeSigma | None = None
    lamp_size_bias: LampSizeBias | None = None
    pd_model_error_rel: PdModelError | None = None


class VenueRead(ReadModel):
    id: int
    name: str
    description: str
    size_x_m: float
    size_y_m: float
    size_z_m: float
    y_axis_azimuth_deg: float
    default_beacon_scheme: str
    map_sigma_m: float
    lamp_size_sigma_rel: float
    lamp_size_bias: float
    pd_model_error_rel: float
    map_version: int = Field(description="Bumped by every change to the venue's LEDs or paths.")
    led_count: int
    created_at: datetime
    updated_at: datetime
