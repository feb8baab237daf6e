"""Photodiode fix and calibration requests."""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import Field, model_validator

from app.algorithms.photodiode.pipeline import PowerReading
from app.api.schemas.common import InputModel, ReadModel
from app.api.schemas.leds import Beacon, beacon_key


class PowerMeasurement(InputModel):
    """One LED's received power, named by LED id or by beacon."""

    led_id: int | None = Field(None, ge=1, le=2**63 - 1)
    beacon: Beacon | None = None
    power: float = Field(
        ge=0, description="W for physical LEDs; the calibrated unit for LEDs with a gain K. 0 = no signal."
    )
    sigma: float | None = Field(
        None, gt=0, description="1-σ noise of the power, same unit; enables weighting and the CRLB."
    )

    @model_validator(mode="after")
    def _one_name(self) -> PowerMeasurement:
        if (self.led_id is None) == (self.beacon is None):
            raise ValueError("name the LED by led_id or by beacon (exactly one)")
        return self

    def to_reading(self) -> PowerReading:
        return PowerReading(
            led_id=self.led_id, beacon=beacon_key(self.beacon), power=self.power, sigma=self.sigma
        )


class SampleStreamIn(InputModel):
    """Raw photodiode samples; the LEDs' CDMA codes (cdma_code_index) separate them."""

    sample_rate_hz: float = Field(gt=0, le=1e9)
    chip_rate_hz: float = Field(gt=0, le=1e9)
    values: list[float] = Field(min_length=2, max_length=2_000_000)
    code_scheme: Literal["walsh", "gold"] = "walsh"
    code_length: int = Field(8, ge=2, le=4096, description="Walsh: a power of two; Gold: 31, 63 or 127.")
    asynchronous: bool = Field(
        False, description="Search each code's phase (unsynchronised Gold-coded LEDs)."
    )


class ReceiverIn(InputModel):
    area_m2: float = Field(1e-4, gt=0, le=1, description="Photodiode area (Paper C: 1 cm²).")
    fov_deg: float = Field(90.0, gt=0, le=90, description="Field-of-view semi-angle.")
    filter_gain: float = Field(1.0, gt=0)
    concentrator_index: float | None = Field(
        None, ge=1, description="Refractive index of an ideal CPC; none = no concentrator."
    )
    responsivity_a_per_w: float = Field(0.53, gt=0)


class PdAttitude(InputModel):
    pitch_deg: float = Field(0.0, ge=-90, le=90)
    roll_deg: float = Field(0.0, ge=-180, le=180)


class PdFixRequest(InputModel):
    measurements: list[PowerMeasurement] | None = Field(None, min_length=1, max_length=1000)
    samples: SampleStreamIn | None = None
    receiver: ReceiverIn = Field(default_factory=ReceiverIn)
    solver: Literal["lsq", "immune", "trilateration"] = Field(
        "lsq", description="lsq (ours, default), immune (Paper C), trilateration (closed-form baseline)."
    )
    known_height_m: float | None = Field(None, ge=0, description="Receiver height if known: a 2-D fix.")
    max_height_m: float | None = Field(
        None,
        gt=0,
        description="Height prior (default 2.5 m): resolves the mirror solution of rectangular LED layouts.",
    )
    imu: PdAttitude | None = Field(None, description="Receiver tilt; default: facing straight up.")
    seed: int | None = Field(
        None, ge=0, le=2**63 - 1, description="Random seed of the immune algorithm (reproducible runs)."
    )
    device_id: str | None = Field(None, max_length=200)
    timestamp: datetime | None = None

    @model_validator(mode="after")
    def _one_input(self) -> PdFixRequest:
        if (self.measurements is None) == (self.samples is None):
            raise ValueError("give measurements (per-LED powers) or samples (a raw stream), not both")
        return self


class SurveyPointIn(InputModel):
    x_m: float
    y_m: float
    z_m: float
    measurements: list[PowerMeasurement] = Field(min_length=1, max_length=1000)


class CalibrationRequest(InputModel):
    survey: list[SurveyPointIn] = Field(min_length=3, max_length=100_000)
    fov_deg: float = Field(90.0, gt=0, le=90)
    apply: bool = Field(True, description="Store the fitted K and m in the LED map when every LED fits.")


class LedCalibrationRead(ReadModel):
    """One LED's survey fit: RSS = K cos^m φ cos ψ / d² (Paper C eq. 1 with the constants folded into K)."""

    led_id: int
    calibrated: bool = Field(description="False when this LED could not be fitted (see reason).")
    reason: str | None = None
    gain_k: float | None = Field(None, description="Gain K in the survey's power unit × m².")
    order_m: float | None = Field(None, description="Lambertian order m.")
    rms_residual: float | None = Field(None, description="RMS of fitted − measured power (survey unit).")
    relative_rms: float | None = Field(None, description="RMS of (fitted − measured) / measured.")
    points_used: int = Field(description="Survey points that saw this LED.")


class CalibrationRead(ReadModel):
    """The result of ``POST /v1/venues/{venue_id}/leds/calibrate``."""

    venue_id: int
    map_version: int = Field(description="The map version after the call (bumped when the fit was stored).")
    success: bool = Field(description="True when every LED fitted.")
    reason: str | None = Field(None, description="Why not every LED fitted.")
    stored: bool = Field(description="True when the fit was written to the LED map.")
    leds: list[LedCalibrationRead]
