"""The whole photodiode (RSS) pipeline: powers or a raw CDMA stream and a venue snapshot → a :class:`Fix`.

Stages (timed in ``Fix.timings_ms``):

1. **despread** (a raw sample stream only) — separate the LEDs by their CDMA codes
   (:func:`app.algorithms.photodiode.cdma.despread`), giving per-LED powers and noise estimates; or
   **select** — match per-LED power readings (by LED id or beacon) to the map.
2. **emitters** — each LED as a Lambertian emitter (Paper C eq. 1–2): physical constants, or a
   calibrated gain K (and order) that overrides them (:func:`usable_emitter`). A stored LED that
   cannot be one — neither ``tx_power_w`` nor a calibrated gain, a zero or non-finite facing, a
   non-finite or non-positive stored number — is not solved from but reported in the fix's ``leds``
   (``used`` False, ``rejected_reason`` saying why); the fix comes from the other LEDs, or is a no-fix
   when too few remain. It never refuses the whole request.
3. **solve** — ``lsq`` (ours), ``immune`` (Paper C), ``trilateration`` (closed-form baseline)
   (:func:`run_pd_solver`), with the venue box and a receiver-height prior as the search region; the
   Cramér–Rao bound at the fix when per-LED noise is known.

Powers are in watts for LEDs described by physical constants, or in any consistent unit for LEDs that
carry a calibrated gain K. No I/O, no web or database types.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal, cast

import numpy as np
from numpy.typing import NDArray

from app.algorithms import geometry
from app.algorithms.errors import MeasurementRejected, UnknownLed
from app.algorithms.fix import Fix, ObservedLed, make_fix
from app.algorithms.photodiode.cdma import despread, spreading_codes
from app.algorithms.photodiode.channel import LedEmitter, Receiver, lambertian_order
from app.algorithms.photodiode.crlb import position_crlb
from app.algorithms.photodiode.results import RssSolverResult
from app.algorithms.photodiode.solve_immune import solve_immune
from app.algorithms.photodiode.solve_lsq import LsqParams, solve_lsq
from app.algorithms.photodiode.solve_trilateration import solve_trilateration
from app.algorithms.venue import MapLed, VenueSnapshot

FloatArray = NDArray[np.float64]
PdSolver = Literal["lsq", "immune", "trilateration"]

#: a receiver whose height nobody states is taken to be carried at most this high (m): the height prior
#: that resolves the mirror ("twin") solution of LEDs at the corners of a rectangle; see solve_lsq
DEFAULT_MAX_RECEIVER_HEIGHT_M = 2.5


@dataclass(frozen=True)
class PowerReading:
    """One LED's received power, named by LED id or by beacon (scheme, value), with an optional 1-σ noise."""

    led_id: int | None
    beacon: tuple[str, int] | None
    power: float
    sigma: float | None = None


@dataclass(frozen=True)
class SampleStream:
    """Raw photodiode samples at ``sample_rate_hz``; LEDs play CDMA codes at ``chip_rate_hz``."""

    sample_rate_hz: float
    chip_rate_hz: float
    values: Sequence[float]
    code_scheme: Literal["walsh", "gold"] = "walsh"
    code_length: int = 8
    asynchronous: bool = False


@dataclass(frozen=True)
class PdOptions:
    """The receiver and the solver choices of one photodiode fix.

    ``known_height_m`` makes it a 2-D fix; ``max_height_m`` is the height prior (default
    :data:`DEFAULT_MAX_RECEIVER_HEIGHT_M`); pitch/roll tilt the receiver normal (default: facing up);
    ``seed`` makes the immune algorithm reproducible; ``loss`` and ``consensus`` tune ``lsq``. A solver
    refuses (:func:`check_solver_options`) what it cannot honour rather than ignore it.
    """

    receiver: Receiver = field(default_factory=Receiver)
    solver: PdSolver = "lsq"
    known_height_m: float | None = None
    max_height_m: float | None = None
    pitch_deg: float | None = None
    roll_deg: float | None = None
    seed: int | None = None
    #: lsq only: the loss of each fit ("linear" = least squares; "huber", "soft_l1", "cauchy", "arctan")
    loss: str = "linear"
    #: lsq only: set aside blocked or inconsistent LEDs by consensus over LED subsets
    consensus: bool = True


def order_of(led: MapLed) -> float:
    """The LED's Lambertian order m: stated, or from its half-power angle, or Paper C's m = 1."""
    if led.lambertian_order is not None:
        return led.lambertian_order
    if led.half_power_angle_deg is not None:
        return lambertian_order(led.half_power_angle_deg)  # Paper C eq. 2: m = −ln 2 / ln cos θ½
    return 1.0  # θ½ = 60°, Paper C Table 1


#: the largest Lambertian order the LED map stores (its schema's limit); an order computed from a
#: half-power angle beyond it (Φ½ ≲ 4.7°) is not used either
MAX_LAMBERTIAN_ORDER = 200.0


@functools.lru_cache(maxsize=4096)
def usable_emitter(led: MapLed) -> LedEmitter | str:
    """The LED map entry as a Lambertian emitter, or why it cannot be one (for the fix's ``leds``).

    Cached per map entry (a frozen value; the emitter is immutable): every fix on an unchanged map reuses
    its emitters instead of re-checking and re-normalising them (a third of a photodiode fix's time).

    A calibrated gain K (and order) overrides the physics. Unusable: neither ``tx_power_w`` nor a
    calibrated gain; a zero or non-finite facing; a position, power, gain, order or half-power angle that
    is not a finite number in its range (:class:`~app.algorithms.photodiode.channel.LedEmitter` checks).
    """
    if led.calibrated_gain is None and led.tx_power_w is None:
        return (
            f"LED {led.id} has neither tx_power_w nor a calibrated gain: set one of them (PATCH the LED, "
            "or calibrate the venue) before photodiode fixes can use it"
        )
    try:
        if led.calibrated_gain is not None:
            order = led.calibrated_order if led.calibrated_order is not None else order_of(led)
        else:
            order = order_of(led)
        if not order <= MAX_LAMBERTIAN_ORDER:  # also catches NaN
            raise ValueError(
                f"Lambertian order m = {order:g} is beyond the map's limit {MAX_LAMBERTIAN_ORDER:g}"
            )
        if led.calibrated_gain is not None:
            return LedEmitter(position_m=led.position_m, normal=np.array(led.facing), order_m=order,
                              gain_k=led.calibrated_gain, code_index=led.cdma_code_index)  # fmt: skip
        return LedEmitter(position_m=led.position_m, normal=np.array(led.facing), power_w=led.tx_power_w,
                          order_m=order, code_index=led.cdma_code_index)  # fmt: skip
    except (ValueError, TypeError, OverflowError) as error:
        return f"LED {led.id} cannot be used for photodiode fixes: its stored values are unusable ({error})"


def emitter_for(led: MapLed) -> LedEmitter:
    """The LED map entry as a Lambertian emitter; a calibrated gain K (and order) overrides the physics.

    Raises
    ------
    MeasurementRejected
        The LED cannot be used (:func:`usable_emitter` says why).
    """
    emitter = usable_emitter(led)
    if isinstance(emitter, str):
        raise MeasurementRejected(emitter)
    return emitter


def check_solver_options(options: PdOptions) -> None:
    """Refuse a parameter the chosen solver cannot honour (it would otherwise be silently ignored).

    ``immune`` (Paper C) and ``trilateration`` model a horizontal receiver and plain least squares:
    neither takes a receiver tilt, a robust loss or the consensus switch; ``seed`` is the immune
    algorithm's alone.

    Raises
    ------
    MeasurementRejected
        Naming the parameter and the solver that would ignore it.
    """
    solver = options.solver
    refused = []
    if solver != "lsq":
        if options.pitch_deg is not None or options.roll_deg is not None:
            refused.append("imu (a tilted receiver: only lsq models it)")
        if options.loss != "linear":
            refused.append(f"loss {options.loss!r} (only lsq takes a robust loss)")
        if not options.consensus:
            refused.append("consensus false (only lsq runs a consensus)")
    if solver != "immune" and options.seed is not None:
        refused.append("seed (only the immune algorithm is random)")
    if refused:
        raise MeasurementRejected(f"the {solver} solver cannot honour: {'; '.join(refused)}")


def run_pd_solver(
    solver: PdSolver,
    powers: FloatArray,
    emitters: Sequence[LedEmitter],
    receiver: Receiver,
    *,
    sigmas: FloatArray | None,
    height_m: float | None,
    R_world_device: FloatArray | None,
    room_size_m: tuple[float, float, float],
    z_range_m: tuple[float, float] | None,
    seed: int | None = None,
    model_error_rel: FloatArray | None = None,
    lsq_params: LsqParams | None = None,
) -> RssSolverResult:
    """One solver on one set of powers, shape (L,) (benchmarks call this too, so they time what the service runs).

    ``model_error_rel`` (L,) and ``lsq_params`` are used by ``lsq`` only (the baselines weigh every LED
    alike); ``height_m`` is honoured by every solver.
    """
    if solver == "lsq":
        return solve_lsq(powers, list(emitters), receiver, sigmas=sigmas, model_error_rel=model_error_rel,
                         height_m=height_m, R_world_device=R_world_device, room_size_m=room_size_m,
                         z_range_m=z_range_m, params=lsq_params or LsqParams())  # fmt: skip
    if solver == "trilateration":
        return solve_trilateration(powers, list(emitters), receiver, height_m=height_m, z_range_m=z_range_m)
    rng = np.random.default_rng(seed)
    return solve_immune(
        powers,
        list(emitters),
        receiver,
        room_size_m=room_size_m,
        rng=rng,
        z_range_m=z_range_m,
        height_m=height_m,
    )


def select_readings(
    venue: VenueSnapshot, readings: Sequence[PowerReading]
) -> tuple[list[MapLed], FloatArray, FloatArray | None]:
    """The map LEDs the readings name, their powers (L,) and their sigmas (L,) (None when none were given).

    Raises
    ------
    UnknownLed
        A reading names an LED that is not in the map.
    MeasurementRejected
        An LED is measured twice, or sigmas are given for some readings but not all.
    """
    chosen: list[MapLed] = []
    for i, reading in enumerate(readings):
        if reading.led_id is not None:
            led = venue.leds_by_id.get(reading.led_id)
        else:
            led = None if reading.beacon is None else venue.leds_by_beacon.get(reading.beacon)
        if led is None:
            what = f"LED {reading.led_id}" if reading.led_id is not None else f"beacon {reading.beacon}"
            raise UnknownLed(f"measurements[{i}]: {what} is not in the LED map of venue {venue.id}")
        if any(c.id == led.id for c in chosen):
            raise MeasurementRejected(f"measurements[{i}]: LED {led.id} is measured twice")
        chosen.append(led)
    powers = np.array([r.power for r in readings], dtype=float)
    given = [r.sigma is not None for r in readings]
    if any(given) and not all(given):
        raise MeasurementRejected("give a sigma for every measurement or for none")
    sigmas = np.array([r.sigma for r in readings], dtype=float) if all(given) and readings else None
    return chosen, powers, sigmas


def despread_stream(
    venue: VenueSnapshot, stream: SampleStream
) -> tuple[list[MapLed], FloatArray, FloatArray]:
    """Per-LED powers (L,) and noise sigmas (L,) of the venue's CDMA-coded LEDs from a raw sample stream.

    Raises
    ------
    MeasurementRejected
        No LED has a code, the rates do not fit, the codes do not exist, or the stream carries no usable
        LED signal.
    """
    coded = [led for led in venue.leds if led.cdma_code_index is not None]
    if not coded:
        raise MeasurementRejected(
            "no LED of this venue has a cdma_code_index, so a sample stream cannot be despread"
        )
    if stream.sample_rate_hz % stream.chip_rate_hz > 1e-9 * stream.sample_rate_hz:
        raise MeasurementRejected("sample_rate_hz must be an integer multiple of chip_rate_hz")
    try:
        # coded holds only the LEDs whose cdma_code_index is not None
        code_indices = cast("list[int]", [led.cdma_code_index for led in coded])
        codes = spreading_codes(stream.code_scheme, stream.code_length, code_indices)
    except ValueError as error:
        raise MeasurementRejected(f"stream codes: {error}") from error
    try:
        result = despread(
            np.asarray(stream.values, dtype=float), sample_rate_hz=stream.sample_rate_hz,
            chip_rate_hz=stream.chip_rate_hz, codes=codes, search_phase=stream.asynchronous,
        )  # fmt: skip
    except (ValueError, OverflowError) as error:
        raise MeasurementRejected(f"the sample stream could not be despread: {error}") from error
    if not result.success or result.powers is None or result.sigmas is None:
        raise MeasurementRejected(f"the sample stream could not be despread: {result.reason}")
    if not (
        np.all(np.isfinite(result.powers))
        and np.all(np.isfinite(result.sigmas))
        and np.all(result.sigmas > 0)
    ):
        raise MeasurementRejected(
            "the sample stream carries no usable LED signal (constant, dark or saturated samples): "
            "its despread powers have no finite, positive noise estimate"
        )
    return coded, result.powers, result.sigmas


def locate_from_powers(
    venue: VenueSnapshot,
    options: PdOptions,
    *,
    readings: Sequence[PowerReading] = (),
    stream: SampleStream | None = None,
) -> Fix:
    """The whole photodiode pipeline: per-LED ``readings`` or a raw ``stream`` → a fix (``modality`` "pd").

    A named or coded LED the map describes unusably (:func:`usable_emitter`) is set aside with the
    reason, the rest solved; with no usable LED left the fix is a no-fix.

    Raises
    ------
    UnknownLed, MeasurementRejected
        See :func:`select_readings`, :func:`despread_stream`; also a ``known_height_m`` outside the venue.
    """
    timings: dict[str, float] = {}
    if options.known_height_m is not None and not 0 <= options.known_height_m < venue.size_z_m:
        raise MeasurementRejected(f"known_height_m must lie within the venue's height 0–{venue.size_z_m} m")
    check_solver_options(options)
    start = time.perf_counter()
    sigmas: FloatArray | None
    if stream is not None:
        leds, powers, sigmas = despread_stream(venue, stream)
        timings["despread_ms"] = (time.perf_counter() - start) * 1000
    else:
        leds, powers, sigmas = select_readings(venue, readings)
    built = [usable_emitter(led) for led in leds]
    # a reading the client sent for an unusable LED is set aside with the reason; a coded LED of a
    # stream is despread (its code is on the air) but not solved from
    set_aside_as = "reading set aside: " if stream is None else "not solved from: "
    unusable = {i: set_aside_as + why for i, why in enumerate(built) if isinstance(why, str)}
    usable = [i for i in range(len(leds)) if i not in unusable]
    emitters = [e for e in built if isinstance(e, LedEmitter)]
    if not emitters:
        observed = _observations(leds, powers, sigmas, unusable, {}, usable, success=False)
        return make_fix(
            venue, modality="pd", method=options.solver, success=False, position_m=None, leds=observed,
            reason=f"no usable LED among the {len(leds)} measured: {'; '.join(unusable.values())}",
            timings_ms=timings,
        )  # fmt: skip
    all_powers, all_sigmas = powers, sigmas
    if unusable:
        powers = powers[usable]
        sigmas = None if sigmas is None else sigmas[usable]
    # each LED's model error ε (calibrated, else the venue's default): σ² = σ_noise² + (ε·P)²
    model_error = np.array([venue.model_error_rel_of(leds[i]) for i in usable])
    notes: list[str] = []
    if options.solver != "lsq" and sigmas is not None:
        notes.append(
            f"the {options.solver} solver weighs every LED alike: the measurement sigmas were not used"
        )

    R_world_device = None
    if options.pitch_deg is not None or options.roll_deg is not None:
        # heading does not change the receiver normal (device +z): any heading will do
        R_world_device = geometry.R_world_device_from_attitude(
            0.0, options.pitch_deg or 0.0, options.roll_deg or 0.0
        )
    z_high = min(options.max_height_m or DEFAULT_MAX_RECEIVER_HEIGHT_M, venue.size_z_m)
    start = time.perf_counter()
    result = run_pd_solver(
        options.solver, powers, emitters, options.receiver, sigmas=sigmas, height_m=options.known_height_m,
        R_world_device=R_world_device, room_size_m=venue.size_m, z_range_m=(0.0, z_high), seed=options.seed,
        model_error_rel=model_error, lsq_params=LsqParams(loss=options.loss, consensus=options.consensus),
    )  # fmt: skip
    timings["solve_ms"] = (time.perf_counter() - start) * 1000

    crlb_m = result.crlb_m
    if crlb_m is None and result.success and result.position_m is not None and sigmas is not None:
        bound = position_crlb(result.position_m, emitters, options.receiver, sigmas,
                              known_height=options.known_height_m is not None,
                              R_world_device=R_world_device)  # fmt: skip
        if math.isfinite(bound.rms_m):
            crlb_m = bound.rms_m
    # the solver's indices count the usable LEDs; report every measured LED in the request's order
    set_aside = {usable[i]: why for i, why in result.set_aside.items()}
    observed = _observations(
        leds, all_powers, all_sigmas, unusable, set_aside, usable, success=result.success
    )
    reason = result.reason
    if unusable and not result.success:
        reason = f"{reason}; set aside as unusable: {'; '.join(unusable.values())}"
    return make_fix(
        venue, modality="pd", method=result.method, success=result.success, reason=reason,
        position_m=result.position_m, covariance_m2=result.covariance_m2, crlb_m=crlb_m, residual=result.residual,
        leds=observed, timings_ms=timings, notes=notes, candidates_m=result.candidates_m,
    )  # fmt: skip


def _observations(
    leds: Sequence[MapLed],
    powers: FloatArray,
    sigmas: FloatArray | None,
    unusable: dict[int, str],
    set_aside: dict[int, str],
    usable: Sequence[int],
    *,
    success: bool,
) -> list[ObservedLed]:
    """One :class:`ObservedLed` per measured LED (request order): used, or the reason it was not."""
    observed = []
    for index, led in enumerate(leds):
        reason = unusable.get(index) or set_aside.get(index)
        power = float(powers[index])
        sigma = None if sigmas is None else float(sigmas[index])
        ratio = power / sigma if sigma and sigma > 0 and power > 0 else 0.0  # may under- or overflow
        observed.append(
            ObservedLed(
                led_id=led.id, beacon=led.beacon, used=bool(success and reason is None and index in usable),
                rejected_reason=reason, power=power, power_sigma=sigma,
                snr_db=20 * math.log10(ratio) if 0.0 < ratio < math.inf else None,
            )
        )  # fmt: skip
    return observed
