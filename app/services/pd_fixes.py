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

from app import observability
from app.algorithms.fix import Fix
from app.algorithms.photodiode.calibrate import calibrate_leds, model_error_rel
from app.algorithms.photodiode.channel import LedEmitter
from app.algorithms.photodiode.pipeline import PdOptions, PowerReading, SampleStream, locate_from_powers
from app.errors import InvalidInput, NotFound
from app.services.leds import get_led_map
from app.services.snapshots import VenueSnapshotCache, as_domain_errors, load_snapshot, read_transaction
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


def locate_from_pd(
    session: Session, venue_id: int, params: PdFixParams, *, snapshots: VenueSnapshotCache | None = None
) -> Fix:
    """Run the photodiode pipeline on the venue's current LED map (from the worker's ``snapshots``)."""
    received_at = datetime.now(UTC)
    clock = time.perf_counter()
    with read_transaction(session):
        venue = load_snapshot(session, venue_id, snapshots)
    load_map_ms = (time.perf_counter() - clock) * 1000
    with as_domain_errors():
        fix = locate_from_powers(venue, params.options, readings=params.readings, stream=params.stream)
    pipeline_ms = (time.perf_counter() - clock) * 1000 - load_map_ms
    observability.record_fix("pd", fix.success, pipeline_ms)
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
    #: the model error ε stored for the LED (:func:`~app.algorithms.photodiode.calibrate.model_error_rel`)
    model_error_rel: float | None = None


@dataclass(frozen=True)
class CalibrationOutcome:
    """The survey fit of a venue: success only when every LED fitted; ``stored`` when it was written."""

    venue_id: int
    map_version: int
    success: bool
    reason: str | None
    stored: bool
    leds: tuple[LedCalibration, ...]


#: the largest model error the LED map stores (its schema's limit): a misfit beyond it says the model does
#: not describe the LED at all, and is stored as this limit
MAX_MODEL_ERROR_REL = 1.0


def _stored_model_error(value: float) -> float | None:
    """ε as the map stores it: None when undetermined (≤ 2 points), at most :data:`MAX_MODEL_ERROR_REL`."""
    if not math.isfinite(value):
        return None
    return min(value, MAX_MODEL_ERROR_REL)


def calibrate_venue(
    session: Session,
    venue_id: int,
    survey: Sequence[SurveyPoint],
    *,
    fov_deg: float = 90.0,
    apply: bool = True,
    if_match: IfMatch = None,
) -> CalibrationOutcome:
    """Fit K and m per LED from survey points; store them in the LED map when ``apply`` and all fit.

    A survey point outside the venue box, or one that measures an LED twice, is refused (422) before
    anything is fitted. An LED whose stored position or facing cannot be used (a zero facing) is not
    fitted and says why; the fit is then not a success and nothing is stored. Every number reported is
    finite (the fit turns overflow into a per-LED "numerical failure" reason).
    """
    venue, leds = get_led_map(session, venue_id)
    if len(survey) < 3:
        raise InvalidInput("a calibration survey needs at least 3 points")
    size = (venue.size_x_m, venue.size_y_m, venue.size_z_m)
    for s, point in enumerate(survey):
        if not all(
            math.isfinite(v) and 0.0 <= v <= side for v, side in zip(point.position_m, size, strict=True)
        ):
            raise InvalidInput(
                f"survey[{s}]: position {tuple(point.position_m)} m lies outside the venue "
                f"(0–{size[0]:g} × 0–{size[1]:g} × 0–{size[2]:g} m)"
            )
    index = {led.id: i for i, led in enumerate(leds)}
    by_beacon = {
        (led.beacon_scheme, led.beacon_value): led.id for led in leds if led.beacon_scheme is not None
    }
    powers = np.full((len(survey), len(leds)), np.nan)
    for s, point in enumerate(survey):
        seen: set[int] = set()
        for reading in point.readings:
            led_id = reading.led_id if reading.led_id is not None else by_beacon.get(reading.beacon)  # type: ignore[arg-type]
            if led_id not in index:
                raise NotFound(
                    f"survey[{s}]: LED {reading.led_id or reading.beacon} is not in venue {venue_id}"
                )
            assert led_id is not None  # index holds only stored ids
            if led_id in seen:
                raise InvalidInput(f"survey[{s}]: LED {led_id} is measured twice at this point")
            seen.add(led_id)
            powers[s, index[led_id]] = reading.power
    positions = np.array([p.position_m for p in survey], dtype=float)
    # only position and facing matter to the fit; K = 1 is a placeholder the fit replaces
    led_reasons: dict[int, str] = {}
    emitters: list[LedEmitter] = []
    fitted: list[int] = []  # LED indices handed to the fit
    for i, l in enumerate(leds):
        try:
            emitters.append(
                LedEmitter(position_m=np.array([l.x_m, l.y_m, l.z_m]), normal=np.array(l.facing), gain_k=1.0)
            )
            fitted.append(i)
        except ValueError as error:
            led_reasons[i] = f"its stored position or facing cannot be used ({error})"
    gain_k = np.full(len(leds), np.nan)
    order_m = np.full(len(leds), np.nan)
    rms_residual = np.full(len(leds), np.nan)
    relative_rms = np.full(len(leds), np.nan)
    points_used = np.zeros(len(leds), dtype=np.int64)
    if emitters:
        result = calibrate_leds(positions, powers[:, fitted], emitters, fov_deg=fov_deg)
        for k, i in enumerate(fitted):
            gain_k[i], order_m[i] = result.gain_k[k], result.order_m[k]
            rms_residual[i], relative_rms[i] = result.rms_residual[k], result.relative_rms[k]
            points_used[i] = result.points_used[k]
            if k in result.led_reasons:
                led_reasons[i] = result.led_reasons[k]
    per_led: list[LedCalibration] = []
    for i in range(len(leds)):
        order = float(order_m[i])
        if i not in led_reasons and math.isfinite(order) and not 0.0 < order <= MAX_CALIBRATED_ORDER:
            led_reasons[i] = f"fitted Lambertian order {order:.3g} is outside (0, {MAX_CALIBRATED_ORDER:g}]"
        numbers = (gain_k[i], order_m[i], rms_residual[i], relative_rms[i])
        if i not in led_reasons and not all(math.isfinite(float(v)) for v in numbers):
            led_reasons[i] = "numerical failure: the fit's gain, order or residuals are not finite"
    all_ok = bool(leds) and not led_reasons
    model_error = model_error_rel(relative_rms, points_used)  # ε per LED (NaN where undetermined)
    for i, led in enumerate(leds):
        ok = i not in led_reasons
        per_led.append(
            LedCalibration(
                led_id=led.id, calibrated=ok, reason=led_reasons.get(i),
                gain_k=float(gain_k[i]) if ok else None, order_m=float(order_m[i]) if ok else None,
                rms_residual=float(rms_residual[i]) if ok else None,
                relative_rms=float(relative_rms[i]) if ok else None, points_used=int(points_used[i]),
                model_error_rel=_stored_model_error(float(model_error[i])) if ok else None,
            )
        )  # fmt: skip
    stored = False
    if apply and all_ok:
        claim_map_version(session, venue, if_match, required=False)
        for i, led in enumerate(leds):
            led.calibrated_gain = float(gain_k[i])
            led.calibrated_order = float(order_m[i])
            led.model_error_rel = _stored_model_error(float(model_error[i]))
        session.commit()
        stored = True
    reason = None
    if not all_ok:
        reason = (
            "; ".join(f"LED {leds[i].id}: {why}" for i, why in sorted(led_reasons.items()))
            or "the venue has no LED to calibrate"
        )
    return CalibrationOutcome(
        venue_id=venue_id, map_version=venue.map_version, success=all_ok, reason=reason, stored=stored,
        leds=tuple(per_led),
    )  # fmt: skip
