"""Closed-form RSS baseline: Lambertian distance inversion + linear trilateration (+ 1-D height search).

Assumptions: the receiver is horizontal (normal +z) and every LED faces straight down, so
``cos φ = cos ψ = h/d`` with ``h = z_LED − z`` and (docs/physics.md §2.1, Paper C eq. 5)::

    P = K h^(m+1) / d^(m+3)   ⇒   d = (K h^(m+1) / P)^(1/(m+3))      (m = 1: d⁴ = C h² P_t / P, eq. 11)

Known height z: each LED gives a horizontal range ``ρ_n² = d_n² − h_n²`` (clipped at 0), and
``ρ_n² = (x − x_n)² + (y − y_n)²`` is linear in (x, y, R = x² + y²)::

    [−2 x_n, −2 y_n, 1] · (x, y, R)ᵀ = ρ_n² − x_n² − y_n²

solved by linear least squares (≥ 3 non-collinear LEDs). Unknown height: the same solve is done for
every candidate z on a grid between the floor and just below the lowest LED, scoring each candidate by
the distance residual Σ(|p(z) − s_n| − d_n(z))²; the best grid cell is refined by bounded Brent search
(scipy.optimize.minimize_scalar). The problem is non-convex in z (for a single LED, P(h) rises then
falls), which is why the search is global over a grid rather than an iteration from one guess.
LED tilt and receiver tilt are ignored here; :mod:`solve_lsq` models both.

No made-up fix: the Lambertian distances must be finite (powers of 1e-320 make them overflow, and the
linear solve then returns NaN), the chosen position and its cost must be finite, and the fit must
explain the ranges — an RMS distance residual above :data:`MAX_RELATIVE_RESIDUAL` of the mean distance
to the LEDs (e.g. powers of 1e308 W, which put the receiver "at" every LED at once) is a no-fix saying
so, not a position.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize_scalar

from app.algorithms.photodiode.channel import LedArrays, LedEmitter, Receiver, led_arrays, unusable_gain
from app.algorithms.photodiode.results import RssSolverResult

FloatArray = NDArray[np.float64]
METHOD = "trilateration"

#: a candidate height must stay this far below the LED plane (h → 0 makes d → 0 and the model singular)
_MIN_VERTICAL_M = 1e-3
_Z_GRID_POINTS = 128
#: an RMS distance residual above this fraction of the mean receiver–LED distance means no position
#: explains the ranges (noisy fixes and the exact twin of a rectangle stay orders of magnitude below it)
MAX_RELATIVE_RESIDUAL = 0.5


def lambertian_distance(
    power: FloatArray, gains_k: FloatArray, orders_m: FloatArray, height_m: FloatArray
) -> FloatArray:
    """d = (K h^(m+1) / P)^(1/(m+3)) for a horizontal receiver under a downward LED (module docstring)."""
    return (gains_k * height_m ** (orders_m + 1.0) / power) ** (1.0 / (orders_m + 3.0))


def validate_powers(powers: ArrayLike, n_leds: int) -> FloatArray:
    """Powers as a finite (L,) float array; ValueError naming ``powers`` otherwise."""
    p = np.asarray(powers, dtype=float)
    if p.shape != (n_leds,):
        raise ValueError(f"powers must have shape ({n_leds},), one per LED")
    if not np.all(np.isfinite(p)):
        raise ValueError("powers must be finite")
    return p


def _trilateration_matrix(arr: LedArrays) -> FloatArray:
    """Pseudo-inverse of [−2 x_n, −2 y_n, 1], shape (3, L): it does not depend on the height."""
    xs, ys = arr.positions_m[:, 0], arr.positions_m[:, 1]
    return np.linalg.pinv(np.stack([-2.0 * xs, -2.0 * ys, np.ones_like(xs)], axis=1))


def height_profile(arr: LedArrays, p: FloatArray, z_m: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Trilaterated position and distance-residual cost for each candidate height, vectorised over z.

    Returns positions (G, 3) and costs Σ_n (|p(z) − s_n| − d_n(z))² (G,) in m².
    """
    z = np.asarray(z_m, dtype=float).reshape(-1)
    h = arr.positions_m[None, :, 2] - z[:, None]  # (G, L): h = z_LED − z
    d = lambertian_distance(p[None, :], arr.gains_k[None, :], arr.orders_m[None, :], h)
    rho2 = np.maximum(d**2 - h**2, 0.0)  # ρ² = d² − h²
    xs, ys = arr.positions_m[:, 0], arr.positions_m[:, 1]
    b = rho2 - (xs**2 + ys**2)[None, :]
    sol = b @ _trilateration_matrix(arr).T  # linear LS in (x, y, R) for every z at once
    pos = np.column_stack([sol[:, 0], sol[:, 1], z])
    dist = np.linalg.norm(pos[:, None, :] - arr.positions_m[None, :, :], axis=2)
    return pos, np.sum((dist - d) ** 2, axis=1)  # distance residual Σ(|p − s_n| − d_n)²


def height_candidates(
    arr: LedArrays, p: FloatArray, z_lo: float, z_hi: float, *, n_grid: int = 96, max_candidates: int = 3
) -> FloatArray:
    """Local minima of :func:`height_profile` over [z_lo, z_hi], best first, shape (≤ max_candidates, 3).

    For Paper C's rectangle of four LEDs and a horizontal receiver the profile has two exact zeros (two
    positions give identical powers), so more than one candidate is the rule, not the exception.
    """
    grid = np.linspace(z_lo, z_hi, n_grid)
    pos, cost = height_profile(arr, p, grid)
    interior = np.flatnonzero((cost[1:-1] <= cost[:-2]) & (cost[1:-1] <= cost[2:])) + 1
    # np.intp and int indices mixed: numpy's index stubs accept a list of either but not of both
    idx: list[Any] = list(interior)
    if cost[0] < cost[1]:
        idx.append(0)
    if cost[-1] < cost[-2]:
        idx.append(n_grid - 1)
    idx = sorted(set(idx), key=lambda i: cost[i])[:max_candidates]
    if not idx:
        idx = [int(np.argmin(cost))]
    return pos[idx]


def solve_trilateration(
    powers: ArrayLike,
    leds: tuple[LedEmitter, ...] | list[LedEmitter],
    receiver: Receiver,
    *,
    height_m: float | None = None,
    z_range_m: tuple[float, float] | None = None,
) -> RssSolverResult:
    """Closed-form RSS fix for a horizontal receiver (module docstring).

    Parameters
    ----------
    powers : array of shape (L,)
        Received power per LED, same unit as the LEDs' K (W for physical LEDs). Non-positive entries mean
        "no signal": that LED is set aside.
    leds : sequence of LedEmitter, length L
    receiver : Receiver
    height_m : float, optional
        Known receiver height z (m); None searches z.
    z_range_m : (float, float), optional
        Search interval for z; default from 0 to just below the lowest LED.

    Returns
    -------
    RssSolverResult
        ``method="trilateration"``, ``residual`` = RMS distance residual (m).
    """
    arr_all = led_arrays(leds, receiver)
    p_all = validate_powers(powers, arr_all.count)
    set_aside = {int(i): "no signal (power ≤ 0)" for i in np.flatnonzero(p_all <= 0.0)}
    gain_problem = unusable_gain(arr_all)
    if gain_problem is not None:
        return RssSolverResult(False, METHOD, gain_problem, set_aside=set_aside)
    use = np.flatnonzero(p_all > 0.0)
    if use.size < 3:
        return RssSolverResult(
            False, METHOD, f"{use.size} LEDs with signal; trilateration needs ≥ 3", set_aside=set_aside
        )
    arr = arr_all.subset(use)
    p = p_all[use]
    xy1 = np.column_stack([arr.positions_m[:, :2], np.ones(use.size)])
    if np.linalg.matrix_rank(xy1, tol=1e-6) < 3:
        return RssSolverResult(
            False,
            METHOD,
            "LEDs with signal are collinear (seen from above): position ambiguous",
            set_aside=set_aside,
        )
    z_top = float(arr.positions_m[:, 2].min()) - _MIN_VERTICAL_M
    if height_m is not None:
        if not math.isfinite(height_m):
            raise ValueError("height_m must be finite")
        if height_m > z_top:
            return RssSolverResult(
                False, METHOD, "height_m is at or above the LED plane", set_aside=set_aside
            )
        pos_g, cost_g = height_profile(arr, p, np.array([float(height_m)]))
        pos, cost = pos_g[0], float(cost_g[0])
        evaluations = 1
    else:
        lo, hi = (0.0, z_top) if z_range_m is None else (float(z_range_m[0]), min(float(z_range_m[1]), z_top))
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError("z_range_m must be a finite (low, high) below the LED plane")
        if not lo < hi:
            return RssSolverResult(
                False,
                METHOD,
                "empty z range: no candidate height lies below the LED plane",
                set_aside=set_aside,
            )
        grid = np.linspace(lo, hi, _Z_GRID_POINTS)
        _, costs = height_profile(arr, p, grid)
        finite = np.isfinite(costs)
        if not finite.any():
            return _numerical_failure(arr, p, use, float(grid[0]), set_aside)
        if not finite.all():  # never pick a NaN cost (np.argmin would: NaN compares as the minimum)
            costs = np.where(finite, costs, np.inf)
        k = int(np.argmin(costs))
        a, b = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]

        def cost_at(z: float) -> float:
            return float(height_profile(arr, p, np.array([z]))[1][0])

        refined = minimize_scalar(cost_at, bounds=(a, b), method="bounded")
        z_best = float(refined.x) if refined.fun <= costs[k] else float(grid[k])
        pos_g, cost_g = height_profile(arr, p, np.array([z_best]))
        pos, cost = pos_g[0], float(cost_g[0])
        evaluations = grid.size + int(refined.nfev) + 1
    if not (np.all(np.isfinite(pos)) and math.isfinite(cost)):
        return _numerical_failure(arr, p, use, float(pos[2]), set_aside)
    residual = math.sqrt(cost / use.size)
    mean_distance = float(np.mean(np.linalg.norm(arr.positions_m - pos, axis=1)))
    if residual > MAX_RELATIVE_RESIDUAL * mean_distance:
        return RssSolverResult(
            False,
            METHOD,
            f"the powers imply ranges no position fits: RMS distance residual {residual:.3g} m at the best "
            f"position, against a mean distance of {mean_distance:.3g} m to the LEDs (powers in the wrong "
            "unit, or LEDs' gains wrong?)",
            residual=residual,
            iterations=1,
            function_evaluations=evaluations,
            set_aside=set_aside,
        )
    return RssSolverResult(
        success=True,
        method=METHOD,
        position_m=pos,
        residual=residual,
        iterations=1,
        function_evaluations=evaluations,
        set_aside=set_aside,
    )


def _numerical_failure(
    arr: LedArrays, p: FloatArray, use: NDArray[np.intp], z_m: float, set_aside: dict[int, str]
) -> RssSolverResult:
    """The no-fix for non-finite Lambertian distances or positions, naming the LEDs whose range failed.

    ``arr`` and ``p`` are the LEDs with signal; ``use`` maps them back to the caller's LED indices.
    """
    h = arr.positions_m[:, 2] - z_m
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        d = lambertian_distance(p, arr.gains_k, arr.orders_m, h)
    bad = np.flatnonzero(~np.isfinite(d))
    which = (
        f"the Lambertian distance (K h^(m+1) / P)^(1/(m+3)) of LED index {', '.join(str(int(use[i])) for i in bad)} "
        "is not finite (power too small for its gain)"
        if bad.size
        else "the linear trilateration gave a non-finite position"
    )
    return RssSolverResult(False, METHOD, f"numerical failure: {which}", set_aside=set_aside)
