"""LED and LED-map schemas."""

from __future__ import annotations

from datetime import datetime

from pydantic import Field, model_validator

from app.api.schemas.common import InputModel, ReadModel, UnitVector3, UpdateModel
from app.services.beacons import BeaconScheme, check_beacon_value


class Beacon(InputModel):
    """What the LED transmits: a scheme and its value (id, or tone frequency in Hz)."""

    scheme: BeaconScheme
    value: int = Field(ge=0)

    @model_validator(mode="after")
    def _value_in_range(self) -> Beacon:
        check_beacon_value(self.scheme, self.value)
        return self


def beacon_key(beacon: Beacon | None) -> tuple[str, int] | None:
    """The (scheme, value) pair the services look beacons up by."""
    return None if beacon is None else (beacon.scheme, beacon.value)


class _LedFields(InputModel):
    label: str = Field("", max_length=100, description="Free name, e.g. 'LED 5'.")
    x_m: float = Field(description="Venue-frame x of the lampshade centre (m).")
    y_m: float = Field(description="Venue-frame y of the lampshade centre (m).")
    z_m: float = Field(description="Venue-frame height of the lampshade centre (m).")
    diameter_m: float = Field(gt=0, le=5, description="Lampshade (emitting disc) diameter (m).")
    facing: UnitVector3 = Field(
        default_factory=lambda: [0.0, 0.0, -1.0],
        description="Normal of the emitting face, venue frame; normalised on input. Default straight down.",
    )
    beacon: Beacon
    tx_power_w: float | None = Field(None, gt=0, le=10_000, description="Optical transmit power (W).")
    lambertian_order: float | None = Field(None, gt=0, le=200)
    half_power_angle_deg: float | None = Field(
        None, gt=0, lt=90, description="Semi-angle at half power; m = -ln 2 / ln cos(angle)."
    )
    calibrated_gain: float | None = Field(
        None, gt=0, description="Calibrated K in RSS = K cos^m(phi) cos(psi) / d^2 (any consistent unit)."
    )
    calibrated_order: float | None = Field(None, gt=0, le=200, description="Calibrated Lambertian m.")
    cdma_code_index: int | None = Field(None, ge=0, le=4095)
    controller_id: int | None = Field(None, ge=1, le=2**63 - 1)
    channel: int | None = Field(None, ge=0, le=65535)

    @model_validator(mode="after")
    def _one_lambertian_spec(self) -> _LedFields:
        if self.lambertian_order is not None and self.half_power_angle_deg is not None:
            raise ValueError("give lambertian_order or half_power_angle_deg, not both")
        if self.channel is not None and self.controller_id is None:
            raise ValueError("channel needs a controller_id")
        return self


class LedCreate(_LedFields):
    pass


class LedUpdate(UpdateModel):
    """Partial update; fields left out keep their value, an explicit null clears an optional one."""

    NULLABLE = frozenset(
        {"tx_power_w", "lambertian_order", "half_power_angle_deg", "calibrated_gain", "calibrated_order",
         "cdma_code_index", "controller_id", "channel"}
    )  # fmt: skip

    label: str | None = Field(None, max_length=100)
    x_m: float | None = None
    y_m: float | None = None
    z_m: float | None = None
    diameter_m: float | None = Field(None, gt=0, le=5)
    facing: UnitVector3 | None = None
    beacon: Beacon | None = None
    tx_power_w: float | None = Field(None, gt=0, le=10_000)
    lambertian_order: float | None = Field(None, gt=0, le=200)
    half_power_angle_deg: float | None = Field(None, gt=0, lt=90)
    calibrated_gain: float | None = Field(None, gt=0)
    calibrated_order: float | None = Field(None, gt=0, le=200)
    cdma_code_index: int | None = Field(None, ge=0, le=4095)
    controller_id: int | None = Field(None, ge=1, le=2**63 - 1)
    channel: int | None = Field(None, ge=0, le=65535)

    @model_validator(mode="after")
    def _one_lambertian_spec(self) -> LedUpdate:
        if self.lambertian_order is not None and self.half_power_angle_deg is not None:
            raise ValueError("give lambertian_order or half_power_angle_deg, not both")
        return self


class LedRead(ReadModel):
    id: int
    venue_id: int
    label: str
    x_m: float
    y_m: float
    z_m: float
    diameter_m: float
    facing: list[float]
    beacon: Beacon
    tx_power_w: float | None
    lambertian_order: float | None
    half_power_angle_deg: float | None
    calibrated_gain: float | None
    calibrated_order: float | None
    cdma_code_index: int | None
    controller_id: int | None
    channel: int | None
    created_at: datetime
    updated_at: datetime


class LedMapRead(ReadModel):
    venue_id: int
    map_version: int = Field(description="Also sent as the ETag header; send it back in If-Match.")
    leds: list[LedRead]


class LedMapPut(InputModel):
    """The whole LED map of a venue; replaces what is stored, atomically."""

    leds: list[LedCreate] = Field(max_length=10_000)
