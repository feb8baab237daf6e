"""Photodiode (RSS) fixes and LED calibration: LED map → Lambertian emitters → solver → fix dict.

A request carries either per-LED powers (by LED id or beacon) or a raw sample stream that is despread
with the LEDs' CDMA codes. Powers are in watts for LEDs described by physical constants (transmit
power + Lambertian order), or in any consistent unit for LEDs that carry a calibrated gain K.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any, Literal

import numpy as np
from sqlalchemy.orm import Session

from app.algorithms import geometry
from app.algorithms.photodiode.calibrate import calibrate_leds
from app.algorithms.photodiode.cdma import despread, spreading_codes
from app.algorithms.photodiode.channel import LedEmitter, Receiver, lambertian_order
from app.algorithms.photodiode.crlb import position_crlb
from app.algorithms.photodiode.results import RssSolverResult
from app.algorithms.photodiode.solve_immune import solve_immune
from app.algorithms.photodiode.solve_lsq import solve_lsq
from app.algorithms.photodiode.solve_trilateration import solve_trilateration
from app.errors import InvalidInput, NotFound
from app.persistence.models import Led, Venue
from app.services.fix_records import fix_record, uncertainty_from_covariance
from app.services.leds import get_led_map
from app.services.venues import IfMatch, claim_map_version

PdSolver = Literal["lsq", "immune", "trilateration"]
#: a receiver whose height nobody states is taken to be carried at most this high (m): the height prior
#: that resolves the mirror ("twin") solution of LEDs at the corners of a rectangle; see solve_lsq
DEFAULT_MAX_RECEIVER_HEIGHT_M = 2.5
#: the LED schema's limit on a Lambertian order: a calibrated order must fit in the map it is stored in
MAX_CALIBRATED_ORDER = 200.0


@dataclass(frozen=True)
class PowerReading:
    led_id: int | None
    beacon: tuple[str, int] | None
    power: float
    sigma: float | None = None


@dataclass(frozen=True)
class SampleStream:
    sample_rate_hz: float
    chip_rate_hz: float
    values: Sequence[float]
    code_scheme: Literal["walsh", "gold"] = "walsh"
    code_length: int = 8
    asynchronous: bool = False


@dataclass(frozen=True)
class PdFixParams:
    readings: Sequence[PowerReading] = ()
    stream: SampleStream | None = None
    receiver: Receiver = field(default_factory=Receiver)
    solver: PdSolver = "lsq"
    known_height_m: float | None = None
    max_height_m: float | None = None
    pitch_deg: float | None = None
    roll_deg: float | None = None
    seed: int | None = None
    device_id: str | None = None
    timestamp: datetime | None = None


def emitter_for(led: Led) -> LedEmitter:
    """The LED map entry as a Lambertian emitter; a calibrated gain K (and order) overrides the physics."""
    if led.calibrated_gain is not None:
        order = led.calibrated_order if led.calibrated_order is not None else _order_of(led)
        return LedEmitter(position_m=np.array([led.x_m, led.y_m, led.z_m]), normal=np.array(led.facing),
                          order_m=order, gain_k=led.calibrated_gain, code_index=led.cdma_code_index)  # fmt: skip
    if led.tx_power_w is None:
        raise InvalidInput(
            f"LED {led.id} has neither tx_power_w nor a calibrated gain: set one of them (PATCH the LED, "
            "or calibrate the venue) before photodiode fixes can use it"
        )
    return LedEmitter(position_m=np.array([led.x_m, led.y_m, led.z_m]), normal=np.array(led.facing),
                      power_w=led.tx_power_w, order_m=_order_of(led), code_index=led.cdma_code_index)  # fmt: skip


def _order_of(led: Led) -> float:
    if led.lambertian_order is not None:
        return led.lambertian_order
    if led.half_power_angle_deg is not None:
        return lambertian_order(led.half_power_angle_deg)  # Paper C eq. 2: m = −ln 2 / ln cos θ½
    return 1.0  # θ½ = 60°, Paper C Table 1


def locate_from_pd(session: Session, venue_id: int, params: PdFixParams) -> dict[str, Any]:
    received_at = datetime.now(UTC)
    clock = time.perf_counter()
    timings: dict[str, float] = {}
    venue, leds = get_led_map(session, venue_id)
    if params.known_height_m is not None and not 0 <= params.known_height_m < venue.size_z_m:
        raise InvalidInput(f"known_height_m must lie within the venue's height 0–{venue.size_z_m} m")

    if params.stream is not None:
        used_leds, powers, sigmas = _despread(leds, params.stream)
        timings["despread_ms"] = (time.perf_counter() - clock) * 1000
    else:
        used_leds, powers, sigmas = _match_readings(venue, leds, params.readings)
    emitters = [emitter_for(led) for led in used_leds]
    session.close()

    R_world_device = None
    if params.pitch_deg is not None or params.roll_deg is not None:
        # heading does not change the receiver normal (device +z): any heading will do
        R_world_device = geometry.R_world_device_from_attitude(
            0.0, params.pitch_deg or 0.0, params.roll_deg or 0.0
        )
    room = (venue.size_x_m, venue.size_y_m, venue.size_z_m)
    z_high = min(params.max_height_m or DEFAULT_MAX_RECEIVER_HEIGHT_M, venue.size_z_m)
    start = time.perf_counter()
    result = run_pd_solver(
        params.solver, powers, emitters, params.receiver, sigmas=sigmas, height_m=params.known_height_m,
        R_world_device=R_world_device, room_size_m=room, z_range_m=(0.0, z_high), seed=params.seed,
    )  # fmt: skip
    timings["solve_ms"] = (time.perf_counter() - start) * 1000
    timings["total_ms"] = (time.perf_counter() - clock) * 1000
    return fix_from_rss(result, venue=venue, leds=used_leds, powers=powers, sigmas=sigmas, timings=timings,
                        emitters=emitters, receiver=params.receiver, known_height=params.known_height_m is not None,
                        R_world_device=R_world_device, timestamp=params.timestamp or received_at,
                        device_id=params.device_id)  # fmt: skip


def run_pd_solver(
    solver: PdSolver,
    powers: np.ndarray,
    emitters: Sequence[LedEmitter],
    receiver: Receiver,
    *,
    sigmas: np.ndarray | None,
    height_m: float | None,
    R_world_device: np.ndarray | None,
    room_size_m: tuple[float, float, float],
    z_range_m: tuple[float, float] | None,
    seed: int | None = None,
) -> RssSolverResult:
    """One solver on one set of powers (benchmarks call this too, so they time what the service runs)."""
    if solver == "lsq":
        return solve_lsq(powers, list(emitters), receiver, sigmas=sigmas, height_m=height_m,
                         R_world_device=R_world_device, room_size_m=room_size_m, z_range_m=z_range_m)  # fmt: skip
    if solver == "trilateration":
        return solve_trilateration(powers, list(emitters), receiver, height_m=height_m, z_range_m=z_range_m)
    rng = np.random.default_rng(seed)
    return solve_immune(
        powers, list(emitters), receiver, room_size_m=room_size_m, rng=rng, z_range_m=z_range_m
    )


def _match_readings(
    venue: Venue, leds: Sequence[Led], readings: Sequence[PowerReading]
) -> tuple[list[Led], np.ndarray, np.ndarray | None]:
    by_id = {led.id: led for led in leds}
    by_beacon = {(led.beacon_scheme, led.beacon_value): led for led in leds}
    chosen: list[Led] = []
    for i, reading in enumerate(readings):
        led = by_id.get(reading.led_id) if reading.led_id is not None else by_beacon.get(reading.beacon)  # type: ignore[arg-type]
        if led is None:
            what = f"LED {reading.led_id}" if reading.led_id is not None else f"beacon {reading.beacon}"
            raise NotFound(f"measurements[{i}]: {what} is not in the LED map of venue {venue.id}")
        if any(c.id == led.id for c in chosen):
            raise InvalidInput(f"measurements[{i}]: LED {led.id} is measured twice")
        chosen.append(led)
    powers = np.array([r.power for r in readings], dtype=float)
    given = [r.sigma is not None for r in readings]
    if any(given) and not all(given):
        raise InvalidInput("give a sigma for every measurement or for none")
    sigmas = np.array([r.sigma for r in readings], dtype=float) if all(given) and readings else None
    return chosen, powers, sigmas


def _despread(leds: Sequence[Led], stream: SampleStream) -> tuple[list[Led], np.ndarray, np.ndarray]:
    coded = [led for led in leds if led.cdma_code_index is not None]
    if not coded:
        raise InvalidInput(
            "no LED of this venue has a cdma_code_index, so a sample stream cannot be despread"
        )
    if stream.sample_rate_hz % stream.chip_rate_hz > 1e-9 * stream.sample_rate_hz:
        raise InvalidInput("sample_rate_hz must be an integer multiple of chip_rate_hz")
    try:
        codes = spreading_codes(
            stream.code_scheme, stream.code_length, [led.cdma_code_index for led in coded]
        )
    except ValueError as error:
        raise InvalidInput(f"stream codes: {error}") from error
    try:
        result = despread(
            np.asarray(stream.values, dtype=float), sample_rate_hz=stream.sample_rate_hz,
            chip_rate_hz=stream.chip_rate_hz, codes=codes, search_phase=stream.asynchronous,
        )  # fmt: skip
    except (ValueError, OverflowError) as error:
        raise InvalidInput(f"the sample stream could not be despread: {error}") from error
    if not result.success or result.powers is None or result.sigmas is None:
        raise InvalidInput(f"the sample stream could not be despread: {result.reason}")
    if not (
        np.all(np.isfinite(result.powers))
        and np.all(np.isfinite(result.sigmas))
        and np.all(result.sigmas > 0)
    ):
        raise InvalidInput(
            "the sample stream carries no usable LED signal (constant, dark or saturated samples): "
            "its despread powers have no finite, positive noise estimate"
        )
    return coded, result.powers, result.sigmas


def fix_from_rss(
    result: RssSolverResult,
    *,
    venue: Venue,
    leds: Sequence[Led],
    powers: np.ndarray,
    sigmas: np.ndarray | None,
    timings: dict[str, float],
    emitters: Sequence[LedEmitter],
    receiver: Receiver,
    known_height: bool,
    R_world_device: np.ndarray | None,
    timestamp: datetime,
    device_id: str | None,
) -> dict[str, Any]:
    uncertainty: dict[str, Any] = {}
    if result.success and result.position_m is not None:
        if result.covariance_m2 is not None:
            uncertainty = uncertainty_from_covariance(result.covariance_m2)
        if sigmas is not None:
            bound = position_crlb(result.position_m, list(emitters), receiver, sigmas, known_height=known_height,
                                  R_world_device=R_world_device)  # fmt: skip
            if math.isfinite(bound.rms_m):
                uncertainty["crlb_m"] = bound.rms_m
    observed = []
    for index, led in enumerate(leds):
        reason = result.set_aside.get(index)
        power = float(powers[index])
        sigma = None if sigmas is None else float(sigmas[index])
        observed.append(
            {
                "led_id": led.id,
                "beacon": {"scheme": led.beacon_scheme, "value": led.beacon_value},
                "used": bool(result.success and reason is None),
                "rejected_reason": reason,
                "power": power,
                "power_sigma": sigma,
                "snr_db": 20 * math.log10(power / sigma) if sigma and sigma > 0 and power > 0 else None,
            }
        )
    return fix_record(
        venue=venue, modality="pd", method=result.method, success=result.success, reason=result.reason,
        position_m=result.position_m, uncertainty=uncertainty, residual=result.residual, leds=observed,
        timings_ms=timings, timestamp=timestamp, device_id=device_id,
    )  # fmt: skip


# --- calibration -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class SurveyPoint:
    position_m: tuple[float, float, float]
    readings: Sequence[PowerReading]


def calibrate_venue(
    session: Session,
    venue_id: int,
    survey: Sequence[SurveyPoint],
    *,
    fov_deg: float = 90.0,
    apply: bool = True,
    if_match: IfMatch = None,
) -> dict[str, Any]:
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
    per_led = []
    led_reasons = {i: reason for i, reason in result.led_reasons.items()}
    for i in range(len(leds)):
        order = float(result.order_m[i])
        if i not in led_reasons and math.isfinite(order) and not 0.0 < order <= MAX_CALIBRATED_ORDER:
            led_reasons[i] = f"fitted Lambertian order {order:.3g} is outside (0, {MAX_CALIBRATED_ORDER:g}]"
    all_ok = result.success and not led_reasons
    for i, led in enumerate(leds):
        ok = i not in led_reasons and math.isfinite(result.gain_k[i])
        per_led.append({
            "led_id": led.id, "calibrated": ok, "reason": led_reasons.get(i),
            "gain_k": float(result.gain_k[i]) if ok else None, "order_m": float(result.order_m[i]) if ok else None,
            "rms_residual": float(result.rms_residual[i]) if ok else None,
            "relative_rms": float(result.relative_rms[i]) if ok else None, "points_used": int(result.points_used[i]),
        })  # fmt: skip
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
    return {"venue_id": venue_id, "map_version": venue.map_version, "success": all_ok,
            "reason": reason, "stored": stored, "leds": per_led}  # fmt: skip
