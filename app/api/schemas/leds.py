"""LED and LED-map schemas.

Each LED field has one type below (``XMetres``, ``Diameter`` …) used by both :class:`LedCreate` and
:class:`LedUpdate`, so a rule is written once. The CSV columns are the same fields flattened (see
:mod:`app.services.led_csv`).
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

from pydantic import Field, model_validator

from app.api.schemas.common import InputModel, ReadModel, RecordId, UnitVector3, UpdateModel
from app.services.beacons import (
    BEACON_VALUE_MAX,
    BEACON_VALUE_MIN,
    BEACON_VALUE_RANGE,
    BeaconScheme,
    check_beacon_value,
)
from app.services.leds import PD_PARAMETER_FIELDS, usability_problem

#: largest CDMA code index an LED may carry (codes of up to 4096 chips)
MAX_CDMA_CODE_INDEX = 4095
#: largest controller output channel
MAX_CHANNEL = 65535


class Beacon(InputModel):
    """What the LED transmits: a scheme and its value (id, or tone frequency in Hz)."""

    scheme: BeaconScheme
    value: int = Field(ge=BEACON_VALUE_MIN, le=BEACON_VALUE_MAX)

    @model_validator(mode="after")
    def _value_in_range(self) -> Beacon:
        check_beacon_value(self.scheme, self.value)
        return self

    @classmethod
    def publish_rules(cls, schema: dict[str, Any]) -> None:
        """Each scheme's value range, as the schema's ``oneOf`` (the schemes are distinct constants)."""
        schema["oneOf"] = [
            {"properties": {"scheme": {"const": scheme}, "value": {"minimum": low, "maximum": high}}}
            for scheme, (low, high) in BEACON_VALUE_RANGE.items()
        ]


def beacon_key(beacon: Beacon | None) -> tuple[str, int] | None:
    """The (scheme, value) pair the services look beacons up by."""
    return None if beacon is None else (beacon.scheme, beacon.value)


# --- one type per LED field -----------------------------------------------------------------------------

Label = Annotated[str, Field(max_length=100, description="Free name, e.g. 'LED 5'.")]
XMetres = Annotated[float, Field(description="Venue-frame x of the lampshade centre (m).")]
YMetres = Annotated[float, Field(description="Venue-frame y of the lampshade centre (m).")]
ZMetres = Annotated[float, Field(description="Venue-frame height of the lampshade centre (m).")]
Diameter = Annotated[
    float,
    Field(
        gt=0,
        le=5,
        description=(
            "Lampshade (emitting disc) diameter (m). Null: unknown; a camera fix still names the LED's lamp "
            "but does not solve from it (a photodiode-only LED needs none)."
        ),
    ),
]
CameraBeacon = Annotated[
    Beacon,
    Field(
        description=(
            "The camera beacon the LED transmits. Null: none, the LED serves photodiode fixes only (it then "
            "needs tx_power_w, calibrated_gain or cdma_code_index)."
        )
    ),
]
Facing = Annotated[
    UnitVector3,
    Field(
        description="Normal of the emitting face, venue frame; normalised on input. Default straight down."
    ),
]
TxPower = Annotated[float, Field(gt=0, le=10_000, description="Optical transmit power (W).")]
LambertianOrder = Annotated[float, Field(gt=0, le=200)]
HalfPowerAngle = Annotated[
    float, Field(gt=0, lt=90, description="Semi-angle at half power; m = -ln 2 / ln cos(angle).")
]
CalibratedGain = Annotated[
    float, Field(gt=0, description="Calibrated K in RSS = K cos^m(phi) cos(psi) / d^2 (any consistent unit).")
]
CalibratedOrder = Annotated[float, Field(gt=0, le=200, description="Calibrated Lambertian m.")]
CdmaCodeIndex = Annotated[int, Field(ge=0, le=MAX_CDMA_CODE_INDEX)]
MODEL_ERROR_DESCRIPTION = (
    "1-σ relative photodiode model error ε: σ² = σ_noise² + (ε·P)²; set by POST /leds/calibrate; "
    "null uses the venue's pd_model_error_rel."
)
ModelError = Annotated[
    float,
    Field(
        ge=0,
        le=1,
        description=MODEL_ERROR_DESCRIPTION,
    ),
]
Channel = Annotated[int, Field(ge=0, le=MAX_CHANNEL)]


def _one_lambertian_spec(lambertian_order: float | None, half_power_angle_deg: float | None) -> None:
    if lambertian_order is not None and half_power_angle_deg is not None:
        raise ValueError("give lambertian_order or half_power_angle_deg, not both")


def _given(*names: str) -> dict[str, Any]:
    """JSON Schema: every field in ``names`` is present and not null."""
    return {"required": list(names), "properties": {name: {"not": {"type": "null"}} for name in names}}


#: JSON Schema of :func:`_one_lambertian_spec`: not both a Lambertian order and a half-power angle
_ONE_LAMBERTIAN_SPEC = {"not": _given("lambertian_order", "half_power_angle_deg")}
#: JSON Schema of :func:`~app.services.leds.usability_problem`: a beacon or a photodiode parameter
_USABLE = {"anyOf": [_given(name) for name in ("beacon", *PD_PARAMETER_FIELDS)]}


class LedCreate(InputModel):
    label: Label = ""
    x_m: XMetres
    y_m: YMetres
    z_m: ZMetres
    diameter_m: Diameter | None = None
    facing: Facing = Field(default_factory=lambda: [0.0, 0.0, -1.0])
    beacon: CameraBeacon | None = None
    tx_power_w: TxPower | None = None
    lambertian_order: LambertianOrder | None = None
    half_power_angle_deg: HalfPowerAngle | None = None
    calibrated_gain: CalibratedGain | None = None
    calibrated_order: CalibratedOrder | None = None
    cdma_code_index: CdmaCodeIndex | None = None
    model_error_rel: ModelError | None = None
    controller_id: RecordId | None = None
    channel: Channel | None = None

    @model_validator(mode="after")
    def _consistent(self) -> LedCreate:
        _one_lambertian_spec(self.lambertian_order, self.half_power_angle_deg)
        if self.channel is not None and self.controller_id is None:
            raise ValueError("channel needs a controller_id")
        problem = usability_problem(self.model_dump(include={"beacon", *PD_PARAMETER_FIELDS}))
        if problem is not None:
            raise ValueError(f"an LED {problem}")
        return self

    @classmethod
    def publish_rules(cls, schema: dict[str, Any]) -> None:
        """The three cross-field rules above, as JSON Schema."""
        channel_without_controller = {**_given("channel"), "not": _given("controller_id")}
        schema["allOf"] = [_ONE_LAMBERTIAN_SPEC, {"not": channel_without_controller}, _USABLE]


class LedUpdate(UpdateModel):
    """Partial update; fields left out keep their value, an explicit null clears an optional one.

    (Whether a channel has its controller, and whether the LED keeps a beacon or a photodiode parameter
    — ``"beacon": null`` removes its camera beacon — are checked on the merged LED, by the service.)
    """

    NULLABLE = frozenset(
        {"diameter_m", "beacon", "tx_power_w", "lambertian_order", "half_power_angle_deg", "calibrated_gain",
         "calibrated_order", "cdma_code_index", "model_error_rel", "controller_id", "channel"}
    )  # fmt: skip

    label: Label | None = None
    x_m: XMetres | None = None
    y_m: YMetres | None = None
    z_m: ZMetres | None = None
    diameter_m: Diameter | None = None
    facing: Facing | None = None
    beacon: CameraBeacon | None = None
    tx_power_w: TxPower | None = None
    lambertian_order: LambertianOrder | None = None
    half_power_angle_deg: HalfPowerAngle | None = None
    calibrated_gain: CalibratedGain | None = None
    calibrated_order: CalibratedOrder | None = None
    cdma_code_index: CdmaCodeIndex | None = None
    model_error_rel: ModelError | None = None
    controller_id: RecordId | None = None
    channel: Channel | None = None

    @model_validator(mode="after")
    def _consistent(self) -> LedUpdate:
        _one_lambertian_spec(self.lambertian_order, self.half_power_angle_deg)
        return self

    @classmethod
    def publish_rules(cls, schema: dict[str, Any]) -> None:
        schema["allOf"] = [_ONE_LAMBERTIAN_SPEC]


class LedRead(ReadModel):
    id: int
    venue_id: int
    label: str
    x_m: float
    y_m: float
    z_m: float
    diameter_m: float | None = Field(description="Lampshade diameter (m); null: unknown.")
    facing: list[float]
    beacon: Beacon | None = Field(description="The camera beacon; null: none (a photodiode-only LED).")
    tx_power_w: float | None
    lambertian_order: float | None
    half_power_angle_deg: float | None
    calibrated_gain: float | None
    calibrated_order: float | None
    cdma_code_index: int | None
    model_error_rel: float | None = Field(description=MODEL_ERROR_DESCRIPTION)
    controller_id: int | None
    channel: int | None
    created_at: datetime
    updated_at: datetime


class LedMapRead(ReadModel):
    venue_id: int
    map_version: int = Field(description="Also sent as the ETag header; send it back in If-Match.")
    leds: list[LedRead]


class LedMapPut(InputModel):
    """The whole LED map of a venue; replaces what is stored, atomically.

    At most ``VLP_MAX_LEDS_PER_VENUE`` LEDs (default 10 000); a longer map is 422.
    """

    leds: list[LedCreate]
