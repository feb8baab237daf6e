"""The typed result of every positioning pipeline: a :class:`Fix`, or a no-fix that says why.

Every modality (camera, stereo, photodiode) returns this one type; the API maps it to its ``FixRead``
schema in one place. Conventions (README "Conventions"): positions in the venue frame (right-handed,
metres, z up); ``heading_deg`` clockwise from venue +y seen from above, in [0, 360); covariances in m².

A no-fix has ``position_m`` None and ``no_fix_reason`` set; it carries no heading and no uncertainty.

Every number a :class:`Fix` carries is finite: :func:`make_fix` turns a solver "success" whose position,
covariance or heading is not finite (an overflow, a 0/0) into a no-fix whose reason starts with
:data:`NUMERICAL_FAILURE`, and drops any other non-finite number (a bound, a residual, a per-LED value)
to None. A response therefore never shows ``x_m: null`` or an infinite accuracy.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from app.algorithms import geometry
from app.algorithms.venue import VenueSnapshot

FloatArray = NDArray[np.float64]
Modality = Literal["camera", "stereo", "pd"]

#: how the reason of a no-fix made from a non-finite solver result begins
NUMERICAL_FAILURE = "numerical failure"

#: χ²(2 dof) 95 % quantile: the 95 % circle of a 2-D Gaussian has radius sqrt(5.991 λ_max) (conservative)
CHI2_2DOF_95 = 5.991


def horizontal_radius_95_m(covariance_m2: ArrayLike) -> float:
    """Radius (m) of the circle around the fix holding the true horizontal position with ≥ 95 % probability.

    The larger axis of the horizontal 95 % error ellipse: r = sqrt(χ²₂(0.95) · λ_max(Σ_xy)) with Σ_xy the
    upper-left 2×2 block of the (3, 3) position covariance in m² (a circle of the larger axis holds at
    least the ellipse's 95 %).
    """
    cov = np.asarray(covariance_m2, dtype=float)
    a, b, c = float(cov[0, 0]), float(cov[1, 0]), float(cov[1, 1])
    # larger eigenvalue of the symmetric 2×2 block (lower triangle, as numpy's eigvalsh reads it), closed form:
    # λ_max = (a + c)/2 + √(((a − c)/2)² + b²) — no cancellation, and ~20× cheaper than eigvalsh per fix
    horizontal_max = 0.5 * (a + c) + math.hypot(0.5 * (a - c), b)
    return math.sqrt(max(horizontal_max, 0.0) * CHI2_2DOF_95)


def horizontal_positive_definite(covariance_m2: ArrayLike) -> bool:
    """Whether the horizontal 2×2 block of a covariance (its lower triangle) is positive definite.

    Sylvester's criterion: Σ_xx > 0 and det Σ_xy > 0 (what the tracker's gate and update need to invert it).
    """
    cov = np.asarray(covariance_m2, dtype=float)
    a, b, c = float(cov[0, 0]), float(cov[1, 0]), float(cov[1, 1])
    return a > 0.0 and a * c - b * b > 0.0


def _finite_or_none(value: float | None) -> float | None:
    """``value`` as a float when it is a finite number, else None (a non-finite number reports nothing)."""
    if value is None:
        return None
    number = float(value)
    return number if math.isfinite(number) else None


#: the float fields of :class:`ObservedLed` that :func:`make_fix` keeps finite
_OBSERVED_FLOAT_FIELDS = (
    "confidence", "pixel_u_px", "pixel_v_px", "diameter_px", "right_pixel_u_px", "right_pixel_v_px",
    "power", "power_sigma", "snr_db", "residual", "frequency_hz", "frequency_sigma_hz",
)  # fmt: skip


def _finite_observation(led: ObservedLed) -> ObservedLed:
    """The observation with every non-finite float field set to None (unchanged when all are finite)."""
    bad: dict[str, Any] = {
        name: None
        for name in _OBSERVED_FLOAT_FIELDS
        if getattr(led, name) is not None and not math.isfinite(float(getattr(led, name)))
    }
    return dataclasses.replace(led, **bad) if bad else led


def _numerical_problem(
    position: FloatArray, covariance: FloatArray | None, heading_deg: float | None
) -> str | None:
    """Why a solver's success is not a usable fix (a non-finite number), or None when it is."""
    if not np.all(np.isfinite(position)):
        shown = ", ".join(f"{v:g}" for v in position)
        return f"{NUMERICAL_FAILURE}: the solver's position ({shown}) is not finite"
    if covariance is not None and (covariance.shape != (3, 3) or not np.all(np.isfinite(covariance))):
        return f"{NUMERICAL_FAILURE}: the solver's position covariance is not a finite 3×3 matrix"
    if heading_deg is not None and not math.isfinite(float(heading_deg)):
        return f"{NUMERICAL_FAILURE}: the solver's heading ({float(heading_deg):g}°) is not finite"
    return None


@dataclass(frozen=True)
class ObservedLed:
    """One LED (or lamp) as the receiver saw it, and whether the solver used it.

    Camera observations carry pixels (of the frame as uploaded) and the decoder's confidence; photodiode
    observations carry the received power (W, or the LED's calibrated unit) and its 1-σ noise.
    """

    used: bool
    led_id: int | None = None  #: the map LED it matched; None when undecoded or not in the map
    beacon: tuple[str, int] | None = None  #: (scheme, value) decoded or named
    confidence: float | None = None  #: decoder confidence, 0..1
    rejected_reason: str | None = None
    pixel_u_px: float | None = None
    pixel_v_px: float | None = None
    diameter_px: float | None = None
    right_pixel_u_px: float | None = None
    right_pixel_v_px: float | None = None
    power: float | None = None
    power_sigma: float | None = None
    snr_db: float | None = None
    residual: float | None = None
    frequency_hz: float | None = None  #: measured stripe (tone) frequency of a camera lamp, Hz
    frequency_sigma_hz: float | None = None  #: its 1-σ, Hz


@dataclass(frozen=True)
class Fix:
    """A position fix, or a reported no-fix, from any modality.

    ``timings_ms`` names each pipeline stage (``detect_ms``, ``solve_ms``, …); services add their own
    stages (loading the map, decoding the upload, ``total_ms``). ``device_id`` and ``timestamp`` are the
    request's, filled in by the service.
    """

    venue_id: int
    map_version: int
    modality: Modality
    method: str
    position_m: FloatArray | None  #: (3,) venue frame, m; None for a no-fix
    heading_deg: float | None = None
    covariance_m2: FloatArray | None = None  #: (3, 3), m²
    accuracy_m: float | None = None  #: :func:`horizontal_radius_95_m` of the covariance
    crlb_m: float | None = None  #: Cramér–Rao bound on the 3-D RMS error at the fix, m
    heading_sigma_deg: float | None = None
    residual: float | None = None  #: solver misfit, in the method's unit
    leds: tuple[ObservedLed, ...] = ()
    no_fix_reason: str | None = None
    decoder: str | None = None
    timings_ms: Mapping[str, float] = field(default_factory=dict)
    device_id: str | None = None
    timestamp: datetime | None = None
    notes: tuple[str, ...] = ()  #: remarks on how the fix was made (a prior dropped, a fallback taken, …)
    #: on an "ambiguous" no-fix: every position (3,) m that explains the measurements equally well
    candidates_m: tuple[FloatArray, ...] = ()

    @property
    def success(self) -> bool:
        return self.position_m is not None

    @property
    def has_uncertainty(self) -> bool:
        return self.success and any(
            v is not None for v in (self.covariance_m2, self.accuracy_m, self.crlb_m, self.heading_sigma_deg)
        )


def make_fix(
    venue: VenueSnapshot,
    *,
    modality: Modality,
    method: str,
    success: bool,
    reason: str | None,
    position_m: ArrayLike | None,
    leds: Sequence[ObservedLed],
    timings_ms: Mapping[str, float],
    covariance_m2: ArrayLike | None = None,
    crlb_m: float | None = None,
    heading_deg: float | None = None,
    residual: float | None = None,
    decoder: str | None = None,
    heading_sigma_deg: float | None = None,
    notes: Sequence[str] = (),
    candidates_m: Sequence[ArrayLike] = (),
) -> Fix:
    """A :class:`Fix` from a solver's outcome; a failure (or a success without a position) is a no-fix.

    The 95 % radius comes from the covariance (:func:`horizontal_radius_95_m`); the heading is wrapped
    into [0, 360). A no-fix keeps the per-LED observations and the residual but no heading, covariance
    or bound.

    A success whose position, covariance or heading is not finite becomes a no-fix with a reason starting
    "numerical failure: …" (module docstring; no LED is then marked used); non-finite bounds, residuals
    and per-LED numbers become None. Finite results pass through unchanged.
    """
    observed = tuple(_finite_observation(led) for led in leds)
    residual = _finite_or_none(residual)
    notes = tuple(str(n) for n in notes)
    candidates = tuple(
        c for c in (np.asarray(c, dtype=float).reshape(3) for c in candidates_m) if np.all(np.isfinite(c))
    )
    problem: str | None = None
    position: FloatArray | None = None
    covariance: FloatArray | None = None
    if success and position_m is not None:
        position = np.asarray(position_m, dtype=float).reshape(3)
        covariance = None if covariance_m2 is None else np.asarray(covariance_m2, dtype=float)
        problem = _numerical_problem(position, covariance, heading_deg)
    if position is None or problem is not None:
        if problem is not None:  # the solver's "used" marks belong to a fix that is not given
            observed = tuple(dataclasses.replace(led, used=False) if led.used else led for led in observed)
        return Fix(
            venue_id=venue.id, map_version=venue.map_version, modality=modality, method=method,
            position_m=None, residual=residual, leds=observed, decoder=decoder, timings_ms=dict(timings_ms),
            no_fix_reason=problem or reason or "no fix", notes=notes, candidates_m=candidates,
        )  # fmt: skip
    return Fix(
        venue_id=venue.id, map_version=venue.map_version, modality=modality, method=method,
        position_m=position,
        heading_deg=None if heading_deg is None else geometry.wrap_deg(float(heading_deg)),
        covariance_m2=covariance,
        accuracy_m=None if covariance is None else _finite_or_none(horizontal_radius_95_m(covariance)),
        crlb_m=_finite_or_none(crlb_m), residual=residual, leds=observed, decoder=decoder,
        timings_ms=dict(timings_ms), heading_sigma_deg=_finite_or_none(heading_sigma_deg), notes=notes,
    )  # fmt: skip
