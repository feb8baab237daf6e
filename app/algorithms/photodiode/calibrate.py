"""Per-LED calibration of the gain K and Lambertian order m from a survey at known positions.

Model (docs/physics.md §2.1 with K absorbing P_t, A, Ts, g and any unit): ``P = K cos^m(φ) cos(ψ) / d²``.
Taking logs makes it linear in (ln K, m)::

    ln P − ln cos ψ + 2 ln d = ln K + m ln cos φ

1. Linear least squares on the usable points of each LED (power > 0, finite, in front of the LED and
   inside the receiver FOV) gives (ln K, m).
2. Refinement: nonlinear least squares (scipy.optimize.least_squares) on the *relative* power residual
   (P_model − P)/P — the maximum-likelihood fit for noise proportional to the power (constant SNR) and
   well scaled whatever the unit.

Refusals (the LED gets NaN and a reason; the result's ``success`` is False): fewer than ``min_points``
usable points, or a spread of ln cos φ below ``min_log_cos_spread`` (all points at nearly the same
irradiance angle — m is then not determined), or a non-physical fit (m ≤ 0), or a numerical failure
("numerical failure: …"): a linear fit that does not converge, a gain K = e^(ln K) beyond the float
range (powers of 1e308), or residuals that are not finite. A refinement that fails numerically keeps
the linear fit when that one is usable. Nothing is ever raised for the survey's numbers.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from app.algorithms.photodiode.channel import LedEmitter, as_positions, receiver_normals
from app.algorithms.photodiode.results import CalibrationResult

FloatArray = NDArray[np.float64]

#: ln of the largest float64 (≈ 709.78): a fitted ln K above it has no finite K
_MAX_LN_FLOAT = math.log(np.finfo(np.float64).max)


def calibrate_leds(
    positions_m: ArrayLike,
    powers: ArrayLike,
    leds: tuple[LedEmitter, ...] | list[LedEmitter],
    *,
    fov_deg: float = 90.0,
    receiver_normal: ArrayLike | None = None,
    R_world_device: ArrayLike | None = None,
    min_points: int = 3,
    min_log_cos_spread: float = 0.01,
) -> CalibrationResult:
    """Fit each LED's K and m from survey powers (module docstring).

    Parameters
    ----------
    positions_m : array of shape (S, 3)
        Known receiver positions (m).
    powers : array of shape (S, L)
        Measured power per point and LED (any consistent unit). NaN marks a missing reading; ≤ 0 is
        "no signal".
    leds : sequence of LedEmitter, length L
        Only ``position_m`` and ``normal`` are used (power/gain/order are what is being fitted).
    fov_deg : float
        Receiver FOV semi-angle (degrees); points outside it are not used.
    receiver_normal : array (3,) or (S, 3), optional / R_world_device : array (3, 3) or (S, 3, 3), optional
        Receiver orientation during the survey (default: horizontal, facing up).
    min_points : int
        Usable points needed per LED (≥ 3: two parameters plus one to check the fit).
    min_log_cos_spread : float
        Minimum range (max − min) of ln cos φ over the usable points.

    Returns
    -------
    CalibrationResult
        Use :func:`calibrated_leds` to turn it into LEDs for the solvers.
    """
    pos = as_positions(positions_m)
    leds = tuple(leds)
    n_leds = len(leds)
    if n_leds == 0:
        raise ValueError("leds must not be empty")
    p = np.asarray(powers, dtype=float)
    if p.shape != (pos.shape[0], n_leds):
        raise ValueError(f"powers must have shape ({pos.shape[0]}, {n_leds})")
    if np.any(np.isinf(p)):
        raise ValueError("powers must not be infinite (use NaN for a missing reading)")
    if min_points < 3:
        raise ValueError("min_points must be ≥ 3")
    if not (math.isfinite(fov_deg) and 0.0 < fov_deg <= 90.0):
        raise ValueError("fov_deg must be in (0, 90]")
    normals_r = receiver_normals(pos.shape[0], receiver_normal, R_world_device)
    cos_fov = math.cos(math.radians(fov_deg))
    gains = np.full(n_leds, np.nan)
    orders = np.full(n_leds, np.nan)
    rms = np.full(n_leds, np.nan)
    rel = np.full(n_leds, np.nan)
    used = np.zeros(n_leds, dtype=np.int64)
    reasons: dict[int, str] = {}
    for i, led in enumerate(leds):
        v = pos - led.position_m  # LED → receiver
        d = np.linalg.norm(v, axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):  # a point at the LED (d = 0) is not usable
            cos_phi = (v @ led.normal) / d  # cos φ = n_L·v / d
            cos_psi = -np.sum(v * normals_r, axis=1) / d  # cos ψ = −n_R·v / d
        y = p[:, i]
        ok = np.isfinite(y) & (y > 0.0) & (cos_phi > 1e-6) & (cos_psi >= max(cos_fov, 1e-6)) & (d > 1e-6)
        used[i] = int(ok.sum())
        if used[i] < min_points:
            reasons[i] = f"{used[i]} usable survey points (need ≥ {min_points} with signal, in view)"
            continue
        lc = np.log(cos_phi[ok])
        if float(lc.max() - lc.min()) < min_log_cos_spread:
            reasons[i] = "survey points all at (nearly) the same irradiance angle: m is not determined"
            continue
        # step 1: ln P − ln cos ψ + 2 ln d = ln K + m ln cos φ  (linear in ln K, m)
        target = np.log(y[ok]) - np.log(cos_psi[ok]) + 2.0 * np.log(d[ok])
        design = np.column_stack([np.ones(lc.size), lc])
        if not np.all(np.isfinite(target)):
            reasons[i] = "numerical failure: ln P − ln cos ψ + 2 ln d is not finite at every usable point"
            continue
        try:
            (ln_k, m), *_ = np.linalg.lstsq(design, target, rcond=None)
        except np.linalg.LinAlgError as error:
            reasons[i] = f"numerical failure: the linear fit of (ln K, m) did not converge ({error})"
            continue

        def residual(theta: FloatArray, lc=lc, cpsi=cos_psi[ok], dd=d[ok], yy=y[ok]) -> FloatArray:
            model = np.exp(theta[0]) * np.exp(theta[1] * lc) * cpsi / dd**2  # P = K cos^m φ cos ψ / d²
            return model / yy - 1.0  # relative residual

        # step 2: refine on the relative power residual (kept only when it succeeds: a start whose
        # residuals overflow — K beyond the float range — or a failed LM keeps the linear fit)
        try:
            with np.errstate(over="ignore", invalid="ignore"):
                sol = least_squares(residual, np.array([ln_k, m]), method="lm")
            refined = bool(sol.success and np.all(np.isfinite(sol.x)))
        except (ValueError, np.linalg.LinAlgError):
            refined = False
        ln_k, m = (float(sol.x[0]), float(sol.x[1])) if refined else (float(ln_k), float(m))
        if not (math.isfinite(m) and m > 0.0 and math.isfinite(ln_k)):
            reasons[i] = f"non-physical fit (m = {m:.3g})"
            continue
        if ln_k > _MAX_LN_FLOAT:
            reasons[i] = (
                f"numerical failure: the fitted gain K = e^{ln_k:.4g} exceeds the float range (powers far "
                "too large for their unit?)"
            )
            continue
        with np.errstate(over="ignore", invalid="ignore"):
            r_rel = residual(np.array([ln_k, m]))
            rel_i = float(np.sqrt(np.mean(r_rel**2)))
            rms_i = float(np.sqrt(np.mean((r_rel * y[ok]) ** 2)))  # P_fit − P = r_rel · P
        gain_i = math.exp(ln_k)
        if not (gain_i > 0.0 and math.isfinite(rel_i) and math.isfinite(rms_i)):
            reasons[i] = (
                f"numerical failure: the fit's gain K = {gain_i:.3g} or its residuals are not finite "
                "positive numbers"
            )
            continue
        gains[i], orders[i] = gain_i, m
        rel[i] = rel_i
        rms[i] = rms_i
    success = not reasons
    reason = None if success else "; ".join(f"LED {i}: {why}" for i, why in sorted(reasons.items()))
    return CalibrationResult(success, reason, gains, orders, rms, rel, used, reasons)


def calibrated_leds(
    leds: tuple[LedEmitter, ...] | list[LedEmitter], result: CalibrationResult
) -> tuple[LedEmitter, ...]:
    """The LEDs with their fitted ``gain_k`` and ``order_m`` (ValueError if any LED failed calibration)."""
    leds = tuple(leds)
    if len(leds) != result.gain_k.shape[0]:
        raise ValueError("leds and result must describe the same LEDs")
    if not result.success:
        raise ValueError(f"result: calibration failed ({result.reason})")
    return tuple(
        LedEmitter(
            position_m=led.position_m,
            normal=led.normal,
            power_w=None,
            order_m=float(m),
            gain_k=float(k),
            code_index=led.code_index,
        )
        for led, k, m in zip(leds, result.gain_k, result.order_m)
    )


#: the smallest model error a calibration states (fraction): what a survey with a level receiver cannot see —
#: a robot's or phone's unknown tilt of ±5° changes cos ψ by ~5 % at 45° incidence, LEDs drift and age
#: between surveys — and the low end of the 5–40 % misfit of real calibrated RSS logs (issue 11)
MIN_MODEL_ERROR_REL = 0.05


def model_error_rel(
    relative_rms: ArrayLike, points_used: ArrayLike, floor: float = MIN_MODEL_ERROR_REL
) -> FloatArray:
    """Each LED's relative model error ε from its calibration fit, shape (L,); NaN with ≤ 2 points.

    The photodiode solvers weigh an LED with σ² = σ_noise² + (ε·P)² (docs/physics.md §2). The fit's relative
    residual (P_fit − P)/P has RMS ``relative_rms`` over n points with two fitted parameters (K, m), so the
    misfit σ is relative_rms·√(n / (n − 2)) (it includes the survey's own noise); ε is that, but at least
    ``floor`` (:data:`MIN_MODEL_ERROR_REL`): on the realistic benchmark a survey-only ε of 0.8–5.7 % weighted
    the LEDs so unevenly that a tilted robot's fixes were 2× worse than equal weights (24 vs 11 cm RMS).

    Parameters
    ----------
    relative_rms : array of shape (L,)
        :attr:`CalibrationResult.relative_rms`.
    points_used : array of shape (L,)
        :attr:`CalibrationResult.points_used`.
    """
    rms = np.asarray(relative_rms, dtype=float)
    n = np.asarray(points_used, dtype=float)
    out = np.full(rms.shape, np.nan)
    enough = n > 2
    out[enough] = np.maximum(rms[enough] * np.sqrt(n[enough] / (n[enough] - 2.0)), floor)
    return out
