"""Photodiode fix and calibration requests."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

from pydantic import Field, model_validator

from app.algorithms.photodiode.limits import (
    AREA_RANGE_M2,
    CONCENTRATOR_INDEX_RANGE,
    FILTER_GAIN_RANGE,
    FOV_RANGE_DEG,
    MAX_POWER,
    RATE_RANGE_HZ,
    RESPONSIVITY_RANGE_A_PER_W,
)
from app.algorithms.photodiode.pipeline import PowerReading
from app.api.schemas.common import MAX_DB_ID, InputModel, ReadModel
from app.api.schemas.leds import Beacon, beacon_key


class PowerMeasurement(InputModel):
    """One LED's received power, named by LED id or by beacon."""

    led_id: int | None = Field(None, ge=1, le=MAX_DB_ID)
    beacon: Beacon | None = None
    power: float = Field(
        ge=0,
        le=MAX_POWER,
        description=(
            "W for physical LEDs; the calibrated unit for LEDs with a gain K. 0 = no signal. At most "
            f"{MAX_POWER:g}: a photodiode receives well under 1 kW, and calibrated units (ADC counts, µW, nW) "
            "stay far below this; larger values are unit errors and overflow the model."
        ),
    )
    sigma: float | None = Field(
        None,
        gt=0,
        le=MAX_POWER,
        description=(
            f"1-σ noise of the power, same unit (at most {MAX_POWER:g}, as the power); enables weighting "
            "and the CRLB."
        ),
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

    sample_rate_hz: float = Field(
        ge=RATE_RANGE_HZ[0],
        le=RATE_RANGE_HZ[1],
        description=(
            f"ADC sample rate, {RATE_RANGE_HZ[0]:g} Hz – {RATE_RANGE_HZ[1]:g} Hz (photodiode front ends); an "
            "integer multiple of chip_rate_hz."
        ),
    )
    chip_rate_hz: float = Field(
        ge=RATE_RANGE_HZ[0],
        le=RATE_RANGE_HZ[1],
        description="CDMA chip rate of the LEDs; at most sample_rate_hz (a chip lasts at least one sample).",
    )
    values: list[Annotated[float, Field(ge=-MAX_POWER, le=MAX_POWER)]] = Field(
        min_length=2,
        max_length=2_000_000,
        description=(
            f"Samples in any linear unit (W, A, ADC counts), each within ±{MAX_POWER:g} (beyond it the "
            "least-squares sums of the despreader overflow)."
        ),
    )
    code_scheme: Literal["walsh", "gold"] = "walsh"
    code_length: int = Field(8, ge=2, le=4096, description="Walsh: a power of two; Gold: 31, 63 or 127.")
    asynchronous: bool = Field(
        False, description="Search each code's phase (unsynchronised Gold-coded LEDs)."
    )

    @model_validator(mode="after")
    def _chip_at_least_one_sample(self) -> SampleStreamIn:
        if self.chip_rate_hz > self.sample_rate_hz:
            raise ValueError("chip_rate_hz must not exceed sample_rate_hz: a chip lasts at least one sample")
        return self


class ReceiverIn(InputModel):
    """The photodiode front end; each bound is the physical range of that part (app.algorithms.photodiode.limits)."""

    area_m2: float = Field(
        1e-4,
        ge=AREA_RANGE_M2[0],
        le=AREA_RANGE_M2[1],
        description=(
            f"Photodiode area (Paper C: 1 cm²), {AREA_RANGE_M2[0]:g}–{AREA_RANGE_M2[1]:g} m²: from a 30 µm "
            "pixel to a 10 × 10 cm solar-cell receiver."
        ),
    )
    fov_deg: float = Field(
        90.0,
        ge=FOV_RANGE_DEG[0],
        le=FOV_RANGE_DEG[1],
        description=(
            f"Field-of-view semi-angle, {FOV_RANGE_DEG[0]:g}–{FOV_RANGE_DEG[1]:g}°: narrower than 1° a receiver "
            "sees an LED only when aimed at it; 90° is a bare photodiode."
        ),
    )
    filter_gain: float = Field(
        1.0,
        ge=FILTER_GAIN_RANGE[0],
        le=FILTER_GAIN_RANGE[1],
        description=(
            f"Optical filter transmission Ts (Paper C: 1), a fraction {FILTER_GAIN_RANGE[0]:g}–"
            f"{FILTER_GAIN_RANGE[1]:g}: an optical-density-6 filter is the darkest that still passes light."
        ),
    )
    concentrator_index: float | None = Field(
        None,
        ge=CONCENTRATOR_INDEX_RANGE[0],
        le=CONCENTRATOR_INDEX_RANGE[1],
        description=(
            "Refractive index of an ideal CPC; none = no concentrator. "
            f"{CONCENTRATOR_INDEX_RANGE[0]:g}–{CONCENTRATOR_INDEX_RANGE[1]:g}: real CPC materials are 1.3–2.5 "
            "(PMMA 1.49, glass 1.5–1.9, ZnSe 2.4)."
        ),
    )
    responsivity_a_per_w: float = Field(
        0.53,
        ge=RESPONSIVITY_RANGE_A_PER_W[0],
        le=RESPONSIVITY_RANGE_A_PER_W[1],
        description=(
            f"O/E responsivity (A/W), {RESPONSIVITY_RANGE_A_PER_W[0]:g}–{RESPONSIVITY_RANGE_A_PER_W[1]:g}: "
            "silicon PIN diodes 0.3–0.65, deep-UV diodes ~0.01, avalanche photodiodes with gain tens of A/W."
        ),
    )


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
        None,
        ge=0,
        le=MAX_DB_ID,
        description="Random seed of the immune algorithm (reproducible runs); immune only.",
    )
    loss: Literal["linear", "huber", "soft_l1", "cauchy", "arctan"] = Field(
        "linear",
        description=(
            "lsq only: the loss of each fit — linear (least squares, default) or a robust loss that down-weights "
            "large residuals (scipy.optimize.least_squares). Blocked LEDs are handled by the consensus either way."
        ),
    )
    consensus: bool = Field(
        True,
        description=(
            "lsq only: when the LEDs disagree with the model (χ² test with σ² = σ_noise² + (ε·P)²), set aside the "
            "fewest LEDs (down to 2 with a known height, 3 without) that make the rest agree — blocked or shadowed "
            "LEDs read below the model; answer 'ambiguous' with both candidates when two subsets fit equally."
        ),
    )
    device_id: str | None = Field(None, max_length=200)
    timestamp: datetime | None = None

    @model_validator(mode="after")
    def _one_input(self) -> PdFixRequest:
        if (self.measurements is None) == (self.samples is None):
            raise ValueError("give measurements (per-LED powers) or samples (a raw stream), not both")
        return self


class SurveyPointIn(InputModel):
    """A known receiver position (venue frame, m; it must lie inside the venue) and the powers seen there."""

    x_m: float = Field(description="Venue-frame x (m), within the venue.")
    y_m: float = Field(description="Venue-frame y (m), within the venue.")
    z_m: float = Field(description="Venue-frame height (m), within the venue.")
    measurements: list[PowerMeasurement] = Field(min_length=1, max_length=1000)


class CalibrationRequest(InputModel):
    survey: list[SurveyPointIn] = Field(
        min_length=3,
        max_length=100_000,
        description="Points inside the venue, each with the powers seen there.",
    )
    fov_deg: float = Field(
        90.0,
        ge=FOV_RANGE_DEG[0],
        le=FOV_RANGE_DEG[1],
        description=f"Receiver FOV semi-angle during the survey, {FOV_RANGE_DEG[0]:g}–{FOV_RANGE_DEG[1]:g}°.",
    )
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
    model_error_rel: float | None = Field(
        None,
        description=(
            "The LED's model error ε stored with the fit: relative_rms × √(n / (n − 2)) for n points, at most 1. "
            "Photodiode fixes weigh the LED with σ² = σ_noise² + (ε·P)²."
        ),
    )
    points_used: int = Field(description="Survey points that saw this LED.")


class CalibrationRead(ReadModel):
    """The result of ``POST /v1/venues/{venue_id}/leds/calibrate``."""

    venue_id: int
    map_version: int = Field(description="The map version after the call (bumped when the fit was stored).")
    success: bool = Field(description="True when every LED fitted.")
    reason: str | None = Field(None, description="Why not every LED fitted.")
    stored: bool = Field(description="True when the fit was written to the LED map.")
    leds: list[LedCalibrationRead]
