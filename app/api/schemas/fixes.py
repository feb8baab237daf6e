"""The one fix schema every modality (camera, stereo, photodiode) fills.

Conventions (also in the README):

* position in the venue frame: right-handed, metres, z up, floor at z = 0;
* ``heading_deg``: where the device's forward axis points, clockwise from the venue's +y axis
  seen from above, in [0, 360). For a phone "forward" is its top edge (Android +y); for a robot,
  its body +x. A venue whose +y is magnetic north (``y_axis_azimuth_deg`` = 0) thus reports
  compass headings;
* a no-fix is a fix with ``position = null`` and ``no_fix_reason`` set, returned with 200.
"""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, Field

from app.algorithms.fix import Fix
from app.algorithms.fix import ObservedLed as ObservedLedResult

Modality = Literal["camera", "stereo", "pd"]


class Position(BaseModel):
    x_m: float
    y_m: float
    z_m: float


class Uncertainty(BaseModel):
    covariance_m2: list[list[float]] | None = Field(
        None,
        description=(
            "3x3 covariance of (x, y, z) in the venue frame (m²): the measurement noise a tracking filter should "
            "weigh this fix with. Photodiode lsq: (JᵀWJ)⁻¹ at the fix with W = diag(1/σᵢ²), σᵢ² = σ_noise,ᵢ² + "
            "(εᵢ·Pᵢ)² (εᵢ the LED's model error), multiplied by the reduced χ² when the LEDs scatter more than σ "
            "says; camera pose: the Gauss–Newton covariance of the pose fit with the pixel, map and lamp-size σ. "
            "A known height leaves z's row and column zero."
        ),
    )
    accuracy_m: float | None = Field(
        None,
        description="Radius (m) of the horizontal circle holding the true position with 95 % probability.",
    )
    heading_sigma_deg: float | None = None
    crlb_m: float | None = Field(
        None, description="Cramér–Rao lower bound on the 3-D RMS error (m), if known."
    )


class BeaconRef(BaseModel):
    scheme: str
    value: int


class ObservedLed(BaseModel):
    """One LED as the receiver saw it, and whether the solver used it."""

    led_id: int | None = Field(None, description="The LED map entry it matched; null when undecoded.")
    beacon: BeaconRef | None = None
    confidence: float | None = Field(None, ge=0, le=1)
    used: bool
    rejected_reason: str | None = None
    # camera / stereo observations
    pixel_u_px: float | None = Field(None, description="Image column of the LED centre.")
    pixel_v_px: float | None = Field(None, description="Image row of the LED centre.")
    diameter_px: float | None = None
    right_pixel_u_px: float | None = None
    right_pixel_v_px: float | None = None
    # photodiode observations
    power: float | None = Field(None, description="Received power (W, or the LED's calibrated unit).")
    power_sigma: float | None = None
    snr_db: float | None = None
    residual: float | None = Field(None, description="Model misfit of this LED in the final solution.")
    frequency_hz: float | None = Field(None, description="Measured stripe (tone) frequency of the lamp (Hz).")
    frequency_sigma_hz: float | None = Field(None, description="1-σ of frequency_hz (Hz).")


class FixRead(BaseModel):
    """A position fix, or a reported no-fix, from any modality."""

    venue_id: int
    map_version: int
    modality: Modality
    method: str = Field(description="Solver used, e.g. 'pose', 'dual', 'lsq', 'immune'.")
    decoder: str | None = Field(None, description="Beacon decoder used (camera modalities).")
    device_id: str | None = None
    position: Position | None
    heading_deg: float | None = Field(None, ge=0, lt=360)
    uncertainty: Uncertainty | None = None
    residual: float | None = Field(
        None, description="Solver misfit (unit depends on method; see method docs)."
    )
    leds: list[ObservedLed] = Field(default_factory=list)
    no_fix_reason: str | None = None
    notes: list[str] = Field(
        default_factory=list,
        description="Remarks on how the fix was made (a prior dropped, a fallback taken).",
    )
    candidates: list[Position] = Field(
        default_factory=list,
        description="On an ambiguous no-fix: every position that explains the measurements equally well.",
    )
    timings_ms: dict[str, float] = Field(default_factory=dict)
    timestamp: datetime = Field(
        description="Measurement time if the client sent one, else server receive time."
    )

    @classmethod
    def from_fix(cls, fix: Fix) -> FixRead:
        """The one mapping of a pipeline's typed :class:`~app.algorithms.fix.Fix` to the response schema."""
        position = None
        uncertainty = None
        if fix.position_m is not None:
            x, y, z = (float(v) for v in fix.position_m)
            position = Position(x_m=x, y_m=y, z_m=z)
            if fix.has_uncertainty:
                uncertainty = Uncertainty(
                    covariance_m2=None if fix.covariance_m2 is None else fix.covariance_m2.tolist(),
                    accuracy_m=fix.accuracy_m,
                    heading_sigma_deg=fix.heading_sigma_deg,
                    crlb_m=fix.crlb_m,
                )
        assert fix.timestamp is not None, "the service stamps every fix"
        return cls(
            venue_id=fix.venue_id,
            map_version=fix.map_version,
            modality=fix.modality,
            method=fix.method,
            decoder=fix.decoder,
            device_id=fix.device_id,
            position=position,
            heading_deg=fix.heading_deg if position is not None else None,
            uncertainty=uncertainty,
            residual=fix.residual,
            leds=[_observed_led(led) for led in fix.leds],
            no_fix_reason=fix.no_fix_reason,
            notes=list(fix.notes),
            candidates=[
                Position(x_m=float(c[0]), y_m=float(c[1]), z_m=float(c[2])) for c in fix.candidates_m
            ],
            timings_ms={k: round(v, 3) for k, v in fix.timings_ms.items()},
            timestamp=fix.timestamp,
        )


def _observed_led(led: ObservedLedResult) -> ObservedLed:
    beacon = None if led.beacon is None else BeaconRef(scheme=led.beacon[0], value=led.beacon[1])
    return ObservedLed(
        led_id=led.led_id,
        beacon=beacon,
        confidence=led.confidence,
        used=led.used,
        rejected_reason=led.rejected_reason,
        pixel_u_px=led.pixel_u_px,
        pixel_v_px=led.pixel_v_px,
        diameter_px=led.diameter_px,
        right_pixel_u_px=led.right_pixel_u_px,
        right_pixel_v_px=led.right_pixel_v_px,
        power=led.power,
        power_sigma=led.power_sigma,
        snr_db=led.snr_db,
        residual=led.residual,
        frequency_hz=led.frequency_hz,
        frequency_sigma_hz=led.frequency_sigma_hz,
    )
