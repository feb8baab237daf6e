"""Photodiode (RSS) fixes and LED calibration.

A fix reads the venue snapshot in one short transaction and runs the pure pipeline
:func:`app.algorithms.photodiode.pipeline.locate_from_powers` (despread or select → emitters → solve).
Calibration fits each LED's gain K and Lambertian order m from a survey at known positions and stores
them in the LED map.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime

import numpy as np
from sqlalchemy.orm import Session

from app.algorithms.fix import Fix
from app.algorithms.photodiode.calibrate import calibrate_leds
from app.algorithms.photodiode.channel import LedEmitter
from app.algorithms.photodiode.pipeline import PdOptions, PowerReading, SampleStream, locate_from_powers
from app.errors import InvalidInput, NotFound
from app.services.leds import get_led_map
from app.services.snapshots import as_domain_errors, load_venue_snapshot, read_transaction
from app.services.venues import IfMatch, claim_map_version

#: the LED schema's limit on a Lambertian order: a calibrated order must fit in the map it is stored in
MAX_CALIBRATED_ORDER = 200.0


@dataclass(frozen=True)
class PdFixParams:
    """A photodiode fix request: per-LED readings or a raw stream, the receiver and solver options."""

    readings: Sequence[PowerReading] = ()
    stream: SampleStream | None = None
    options: PdOptions = field(default_factory=PdOptions)
    device_id: str | None = None
    timestamp: datetime | None = None


def locate_from_pd(session: Session, venue_id: int, params: PdFixParams) -> Fix:
    """Run the photodiode pipeline on the venue's current LED map."""
    received_at = datetime.now(UTC)
    clock = time.perf_counter()
    with read_transaction(session):
        venue = load_venue_snapshot(session, venue_id)
    load_map_ms = (time.perf_counter() - clock) * 1000
    with as_domain_errors():
        fix = locate_from_powers(venue, params.options, readings=params.readings, stream=params.stream)
    timings = {"load_map_ms": load_map_ms, **fix.timings_ms, "total_ms": (time.perf_counter() - clock) * 1000}
    return dataclasses.replace(
        fix, timings_ms=timings, device_id=params.device_id, timestamp=params.timestamp or received_at
    )


# --- calibration -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class SurveyPoint:
    """Powers measured at one known venue-frame position (m)."""

    position_m: tuple[float, float, float]
    readings: Sequence[PowerReading]


@dataclass(frozen=True)
class LedCalibration:
    """One LED's fit: gain K (power unit·m²), Lambertian order m, residuals; or why it was not calibrated."""

    led_id: int
    calibrated: bool
    reason: str | None
    gain_k: float | None
    order_m: float | None
    rms_residual: float | None
    relative_rms: float | None
    points_used: int


@dataclass(frozen=True)
class CalibrationOutcome:
    """The survey fit of a venue: success only when every LED fitted; ``stored`` when it was written."""

    venue_id: int
    map_version: int
    success: bool
    reason: str | None
    stored: bool
    leds: tuple[LedCalibration, ...]


def calibrate_venue(
    session: Session,
    venue_id: int,
    survey: Sequence[SurveyPoint],
    *,
    fov_deg: float = 90.0,
    apply: bool = True,
    if_match: IfMatch = None,
) -> CalibrationOutcome:
    """Fit K and m per LED from survey points; store them in the LED map when ``apply`` and all fit."""
    venue, leds = get_led_map(session, venue_id)
    if len(survey) < 3:
        raise InvalidInput("a calibration survey needs at least 3 points")
    index = {led.id: i for i, led in enumerate(leds)}
    by_beacon = {(led.beacon_scheme, led.beacon_value): led.id for led in leds}
    powers = np.full((len(survey), len(leds)), np.nan)
    for s, point in enumerate(survey):
        for reading in point.readings:
            led_id = reading.led_id if reading.led_id is not None else by_beacon.get(reading.beacon)  # type: ignore[arg-type]
            if led_id not in index:
                raise NotFound(
                    f"survey[{s}]: LED {reading.led_id or reading.beacon} is not in venue {venue_id}"
                )
            powers[s, index[led_id]] = reading.power
    positions = np.array([p.position_m for p in survey], dtype=float)
    # only position and facing matter to the fit; K = 1 is a placeholder the fit replaces
    emitters = [
        LedEmitter(position_m=np.array([l.x_m, l.y_m, l.z_m]), normal=np.array(l.facing), gain_k=1.0)
        for l in leds
    ]
    result = calibrate_leds(positions, powers, emitters, fov_deg=fov_deg)
    per_led: list[LedCalibration] = []
    led_reasons = {i: reason for i, reason in result.led_reasons.items()}
    for i in range(len(leds)):
        order = float(result.order_m[i])
        if i not in led_reasons and math.isfinite(order) and not 0.0 < order <= MAX_CALIBRATED_ORDER:
            led_reasons[i] = f"fitted Lambertian order {order:.3g} is outside (0, {MAX_CALIBRATED_ORDER:g}]"
    all_ok = result.success and not led_reasons
    for i, led in enumerate(leds):
        ok = i not in led_reasons and math.isfinite(result.gain_k[i])
        per_led.append(
            LedCalibration(
                led_id=led.id, calibrated=ok, reason=led_reasons.get(i),
                gain_k=float(result.gain_k[i]) if ok else None, order_m=float(result.order_m[i]) if ok else None,
                rms_residual=float(result.rms_residual[i]) if ok else None,
                relative_rms=float(result.relative_rms[i]) if ok else None, points_used=int(result.points_used[i]),
            )
        )  # fmt: skip
    stored = False
    if apply and all_ok:
        claim_map_version(session, venue, if_match, required=False)
        for i, led in enumerate(leds):
            led.calibrated_gain = float(result.gain_k[i])
            led.calibrated_order = float(result.order_m[i])
        session.commit()
        stored = True
    reason = None
    if not all_ok:
        reason = (
            "; ".join(f"LED {leds[i].id}: {why}" for i, why in sorted(led_reasons.items())) or result.reason
        )
    return CalibrationOutcome(
        venue_id=venue_id, map_version=venue.map_version, success=all_ok, reason=reason, stored=stored,
        leds=tuple(per_led),
    )  # fmt: skip
