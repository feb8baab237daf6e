"""Our default RSS solver: weighted nonlinear least squares on the received-power model, with model error,
a consensus that sets blocked LEDs aside, and no-fixes instead of twins and fixes on the venue's walls.

Problem
-------
Find the receiver position p (3 unknowns, or (x, y) with a known height) minimising::

    Σ_i ((P_i(p) − y_i) / σ_i)²        P_i(p) = K_i cos^m_i(φ_i) cos(ψ_i) / d_i²   (docs/physics.md §2.1)
    σ_i² = σ_noise,i² + (ε_i · P_i(p))²                                           (docs/physics.md §2.5)

with the analytic Jacobian of :func:`~.channel.received_power_and_jacobian` (LED tilt and the receiver
normal from an IMU's ``R_world_device`` included). ε_i is the LED's relative *model error* — the misfit
of the calibrated model that the noise does not explain (5–40 % on real robot logs against 0.2–1.3 %
noise). With noise alone this is the maximum-likelihood estimator under Paper C eq. 7's Gaussian noise and
attains the CRLB of docs/physics.md §6; the model-error term keeps a real misfit from being read as a
many-σ outlier and weights the LEDs by how well the model describes them. With neither σ nor ε all LEDs
get the same weight (1 / max y) and the covariance is scaled by the residual variance s² = 2·cost / (L − k).

Steps
-----
1. LEDs with power ≤ 0 carry no usable signal and are set aside; ≥ 3 LEDs must remain (2 with a known
   height), not collinear seen from above without a known height.
1b. The weights depend on the fit (σ ∝ P(p)): they are evaluated at the start and once more at the fit
   (iteratively reweighted least squares, :data:`MODEL_ERROR_REWEIGHTS`).
2. Starts: the local minima of the closed-form trilateration's height profile
   (:func:`~.solve_trilateration.height_candidates`; with a known height, the trilateration at that
   height, or both intersections of the two strongest range circles for LEDs on a line). The problem is
   non-convex in z, and for **four LEDs at the corners of a rectangle** (Paper C's room) with a horizontal
   receiver it has an *exact twin*: by the British-flag theorem ρ₁² + ρ₃² = ρ₂² + ρ₄² for any point, so
   two positions (e.g. (2, 0.5, 0.25) ↔ (1.647, 1.206, 2.898)) give identical powers. Both minima are
   found and compared. z is bounded to [0, LED plane).
3. Each start is refined by Levenberg–Marquardt with the analytic Jacobian and box bounds (room,
   ``z_range_m``), our own ~40-line implementation because scipy's per-call overhead alone exceeds the
   1 ms budget; a robust ``params.loss`` ("soft_l1", "huber", "cauchy", "arctan") switches to
   scipy.optimize.least_squares(method="trf").
4. Consensus (:func:`_consensus`), when the all-LED fit fails the χ² test (p < ``params.outlier_p_value``)
   and some LED reads ≥ :data:`SUSPECT_LOSS_REL` below its model there: LED subsets from n − 1 down to the
   minimal set are refitted; a subset is accepted when its fit passes the χ² test and every LED left out
   reads like a blocked or shadowed one — ≥ 3 σ *and* ≥ :data:`BLOCKED_LOSS_REL` below the model (blocking
   only removes light; a smaller or upward misfit is model error, kept). The largest accepted subset wins;
   two accepted fits of that size apart by > 3 σ and within ``params.ambiguity_delta_chi2`` answer
   "ambiguous" with both candidates. Each LED left out gets its reason in ``set_aside``. Without any σ, the
   one LED whose removal cuts the cost by ``params.no_sigma_improvement`` is set aside instead.
5. Failure instead of a garbage fix: no start converged; (a) a second minimum > 3 σ away within
   ``params.ambiguity_delta_chi2`` of the best, not ruled out by a blocked LED reading more than that
   minimum allows nor by the search box (ambiguous — both positions in the reason and in
   ``candidates_m``); a rank-deficient Jacobian at the fix (degenerate geometry); with the plain loss, a
   reduced χ² above ``params.max_reduced_chi2``; without σ, an RMS misfit above
   ``params.max_relative_misfit`` of the strongest power; (c) a fit on the search box whose unconstrained
   minimum lies > ``params.bound_sigma`` σ beyond it — and, before any consensus, an all-LED fit that
   explains every LED from outside the box (that needs no blocked LED) — is a no-fix "outside the venue"
   with the pinned point (and the outside one) as candidates, never a success with a small accuracy.
6. Numerical failure instead of an exception: an LED whose effective gain K is not a finite number > 0
   (absurd receiver constants), a Jacobian at the fix that is not finite, or an information matrix
   JᵀWJ that cannot be inverted or inverts to non-finite numbers (e.g. powers of 1e308 W: the weighted
   Jacobian underflows) is answered with a reason starting "numerical failure: …".

The covariance is (Jᵀ W J)⁻¹ at the fix, multiplied by the reduced χ² when that exceeds 1 (the LEDs
scatter more than σ says: an understated ε, an unknown tilt); it is what a tracking filter should weigh
the fix with. With σ or ε, ``crlb_m`` is the CRLB RMS at the fix with the same σ (:mod:`crlb`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares
from scipy.stats import chi2

from app.algorithms.photodiode.bounds import search_bounds
from app.algorithms.photodiode.channel import (
    LedArrays,
    LedEmitter,
    Receiver,
    led_arrays,
    led_rows,
    power_and_gradient_at,
    received_power_and_jacobian,
    receiver_normals,
    unusable_gain,
)
from app.algorithms.photodiode.crlb import bound_from_fisher, fisher_information
from app.algorithms.photodiode.results import RssSolverResult
from app.algorithms.photodiode.solve_trilateration import (
    height_candidates,
    height_profile,
    lambertian_distance,
    validate_powers,
)

FloatArray = NDArray[np.float64]
METHOD = "lsq"
#: IRLS rounds that re-evaluate σᵢ(p) = √(σ_noise² + (εᵢ Pᵢ(p))²) at the fit (step 1b). The first weights
#: come from the start (the closed-form trilateration, within ~10 cm); one round at the fit moves them by
#: ε·ΔP/P ≲ 1 %, which changed no fix by more than 0.1 mm on the realistic benchmark (two rounds: +35 % time)
MODEL_ERROR_REWEIGHTS = 1
#: a left-out LED must read this many σ off the model to count as an outlier (step 4)
BLOCKED_SIGMA = 3.0
#: the least share of its modelled power a left-out LED must have lost to be set aside as blocked (step 4):
#: real blockages read 0–30 % of the model (issue 11's logs), while model error after calibration reaches
#: 5–40 % either way — a reading within 30 % of the model is kept as model error, not set aside
BLOCKED_LOSS_REL = 0.3
#: the consensus runs only when an LED reads this share or more below its model at the all-LED fit (step 4);
#: half of BLOCKED_LOSS_REL, because a blocked LED pulls the all-LED fit towards itself
SUSPECT_LOSS_REL = 0.15
#: the most light (fraction of its line-of-sight power) a reflection can add to an LED's reading: diffuse
#: walls and ceilings add a few to tens of per cent (docs/physics.md §2); an LED reading more than 1.5× its
#: model at a solution rules that solution out (step 4)
MAX_ADDED_LIGHT_REL = 0.5
#: two accepted consensus fits closer than this (m) are the same answer, whatever their σ
DISTINCT_CANDIDATES_M = 0.05
#: how far beyond the search box (m) the outside-the-venue test looks for the unconstrained minimum (step 5c)
OUTSIDE_SEARCH_M = 5.0
#: a coordinate within this (m) of a bound of the search box is on it (step 5c)
BOUND_TOLERANCE_M = 1e-6


@dataclass(frozen=True)
class LsqParams:
    """Tuning of :func:`solve_lsq` (module docstring, steps 2–5)."""

    loss: str = "linear"  #: scipy least_squares loss; non-linear losses force method "trf"
    f_scale: float = 3.0  #: soft-threshold (in weighted-residual units, i.e. σ) of a robust loss
    consensus: bool = True  #: leave-one-out consensus when enough LEDs
    outlier_p_value: float = 1e-3  #: χ² p-value below which the fit is "inconsistent"
    no_sigma_improvement: float = 25.0  #: without sigmas: cost ratio that justifies setting an LED aside
    max_reduced_chi2: float = 100.0  #: with sigmas: above this reduced χ² the fix is reported as failed
    #: without sigmas: an RMS misfit above this fraction of the strongest measured power means no position
    #: explains the powers (noise and multipath stay at a few %; a wrong unit or gain is ~100 %)
    max_relative_misfit: float = 0.5
    max_starts: int = 3  #: starts from the local minima of the trilateration height profile
    distinct_m: float = 1e-3  #: converged fits closer than this are the same minimum
    ambiguity_delta_chi2: float = 9.0  #: a second minimum within this Δχ² makes the fix ambiguous
    max_nfev: int = 100
    max_condition: float = 1e7  #: Jacobian condition number above which the geometry is degenerate
    #: most LEDs the consensus may set aside (None: down to the minimal set, 2 with a known height, 3 without)
    max_set_aside: int | None = None
    #: a fit on the search box whose unconstrained minimum lies more than this many σ beyond it is a no-fix
    bound_sigma: float = 3.0

    def __post_init__(self) -> None:
        if not (0.0 < self.outlier_p_value < 1.0):
            raise ValueError("outlier_p_value must be in (0, 1)")
        if not (self.f_scale > 0.0 and self.no_sigma_improvement > 1.0 and self.max_reduced_chi2 > 0.0):
            raise ValueError("f_scale, no_sigma_improvement (> 1) and max_reduced_chi2 must be positive")
        if not self.max_relative_misfit > 0.0:
            raise ValueError("max_relative_misfit must be positive")
        if self.max_nfev < 1:
            raise ValueError("max_nfev must be ≥ 1")
        if self.max_set_aside is not None and self.max_set_aside < 0:
            raise ValueError("max_set_aside must be ≥ 0")
        if not self.bound_sigma > 0.0:
            raise ValueError("bound_sigma must be positive")


@lru_cache(maxsize=64)
def _chi2_threshold(dof: int, p_value: float) -> float:
    return float(chi2.isf(p_value, dof))


@dataclass
class _Fit:
    x: FloatArray
    cost: float  #: ½ Σ weighted residual²
    nfev: int
    njev: int
    jac: FloatArray  #: weighted Jacobian at x, (L, k)
    residuals: FloatArray  #: weighted residuals at x, (L,)
    ok: bool
    problem: _Problem | None = None  #: the weighted problem this is a fit of


class _Problem:
    """Weighted residuals and Jacobian of one LED subset, for 3 or 2 unknowns."""

    def __init__(
        self,
        arr: LedArrays,
        y: FloatArray,
        w: FloatArray,
        cos_fov: float,
        normal: FloatArray,
        height_m: float | None,
    ) -> None:
        self.arr, self.y, self.w, self.cos_fov = arr, y, w, cos_fov
        self.normal = normal.reshape(1, 3)
        self.height_m = height_m
        # plain-float copies for the inner loop (channel.power_and_gradient_at)
        self._rows = led_rows(arr)
        self._normal_t = cast("tuple[float, float, float]", tuple(float(v) for v in normal.reshape(3)))
        self._y_list = [float(v) for v in y]
        self._w_list = [float(v) for v in w]
        self._cache_x: FloatArray | None = None
        self._cache: tuple[FloatArray, FloatArray] | None = None

    def position(self, x: FloatArray) -> FloatArray:
        return np.array([x[0], x[1], self.height_m]) if self.height_m is not None else x

    def evaluate(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Weighted residuals r_i = (P_i − y_i)/σ_i (L,) and Jacobian (L, k) at x."""
        if self.height_m is not None:
            position = (float(x[0]), float(x[1]), float(self.height_m))
        else:
            position = (float(x[0]), float(x[1]), float(x[2]))
        powers, grads = power_and_gradient_at(position, self._rows, self.cos_fov, self._normal_t)
        k = 2 if self.height_m is not None else 3
        r = [(p - yi) * wi for p, yi, wi in zip(powers, self._y_list, self._w_list)]
        jac = [g[:k] for g in grads]
        w = self._w_list
        return np.array(r), np.array(jac).reshape(len(r), k) * np.array(w)[:, None]

    def evaluate_lists(self, x: list[float]) -> tuple[list[float], list[tuple[float, ...]]]:
        """:meth:`evaluate` in plain floats: residuals (L,) and Jacobian rows (L × k) — for :func:`_lm`."""
        k = len(x)
        position = (x[0], x[1], float(self.height_m)) if self.height_m is not None else (x[0], x[1], x[2])
        powers, grads = power_and_gradient_at(position, self._rows, self.cos_fov, self._normal_t)
        r = [(p - yi) * wi for p, yi, wi in zip(powers, self._y_list, self._w_list)]
        rows = [tuple(g[j] * wi for j in range(k)) for g, wi in zip(grads, self._w_list)]
        return r, rows

    def _eval(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        if self._cache_x is None or not np.array_equal(x, self._cache_x):
            self._cache = self.evaluate(x)
            self._cache_x = np.array(x, dtype=float)
        assert self._cache is not None
        return self._cache

    def fun(self, x: FloatArray) -> FloatArray:
        return self._eval(x)[0]

    def jac(self, x: FloatArray) -> FloatArray:
        return self._eval(x)[1]


def _cholesky_solve(a: list[list[float]], b: list[float]) -> list[float]:
    """Solve A x = b for a small symmetric positive-definite A (lists of floats) by Cholesky, A = L Lᵀ.

    Raises LinAlgError when A is not positive definite (the caller then raises λ).
    """
    k = len(b)
    L = [[0.0] * k for _ in range(k)]
    for i in range(k):
        for j in range(i + 1):
            acc = a[i][j] - sum(L[i][q] * L[j][q] for q in range(j))
            if i == j:
                if not acc > 0.0:
                    raise np.linalg.LinAlgError("matrix not positive definite")
                L[i][i] = math.sqrt(acc)
            else:
                L[i][j] = acc / L[j][j]
    y = [0.0] * k  # L y = b
    for i in range(k):
        y[i] = (b[i] - sum(L[i][q] * y[q] for q in range(i))) / L[i][i]
    x = [0.0] * k  # Lᵀ x = y
    for i in reversed(range(k)):
        x[i] = (y[i] - sum(L[q][i] * x[q] for q in range(i + 1, k))) / L[i][i]
    return x


def _lm(problem: _Problem, x0: FloatArray, lo: FloatArray, hi: FloatArray, params: LsqParams) -> _Fit:
    """Levenberg–Marquardt with box bounds (projection + active set; Marquardt's diagonal scaling).

    Step: (JᵀJ + λ diag(JᵀJ)) δ = −Jᵀr; accept if the cost drops (λ /= 3), else λ *= 4. Stops when the
    (projected) step is below 0.1 µm (10⁻⁴ of the best CRLB here), the relative cost change below 1e-10,
    or λ exceeds 1e8.
    """
    k = int(np.asarray(x0).size)
    lo_l, hi_l = [float(v) for v in lo], [float(v) for v in hi]
    x = [min(max(float(v), a), b) for v, a, b in zip(np.asarray(x0, dtype=float), lo_l, hi_l)]
    r, rows = problem.evaluate_lists(x)
    cost = 0.5 * sum(v * v for v in r)
    lam = 1e-3
    nfev, njev = 1, 1
    for _ in range(params.max_nfev):
        # g = Jᵀ r, H = Jᵀ J (k ≤ 3: plain floats; numpy's call overhead would dominate)
        g = [sum(row[a] * rv for row, rv in zip(rows, r)) for a in range(k)]
        h = [[sum(row[a] * row[b] for row in rows) for b in range(k)] for a in range(k)]
        # active set: a variable on a bound whose descent direction −g points outwards stays fixed
        free = [not ((x[a] <= lo_l[a] and g[a] > 0.0) or (x[a] >= hi_l[a] and g[a] < 0.0)) for a in range(k)]
        idx = [a for a in range(k) if free[a]]
        if not idx:
            break
        # H + λ diag(H) on the free variables
        hf = [[h[a][b] * (1.0 + lam) if a == b else h[a][b] for b in idx] for a in idx]
        try:
            sub = _cholesky_solve(hf, [-g[a] for a in idx])
        except np.linalg.LinAlgError:
            lam *= 4.0
            continue
        step = [0.0] * k
        for a, value in zip(idx, sub):
            step[a] = value
        x_new = [min(max(x[a] + step[a], lo_l[a]), hi_l[a]) for a in range(k)]
        moved = max(abs(x_new[a] - x[a]) for a in range(k))
        if moved < 1e-7:  # converged (or pinned on a bound): the next step moves < 0.1 µm
            break
        r_new, rows_new = problem.evaluate_lists(x_new)
        nfev += 1
        cost_new = 0.5 * sum(v * v for v in r_new)
        if cost_new <= cost:
            rel = (cost - cost_new) / max(cost, 1e-300)
            x, r, rows, cost = x_new, r_new, rows_new, cost_new
            njev += 1
            lam = max(lam / 3.0, 1e-12)
            # 1e-10, not looser: the twin (ambiguity) test compares two minima's costs, and near the
            # ridge where they merge a looser stop turned "ambiguous" into confident fixes 10–17 cm off
            if rel < 1e-10:
                break
        else:
            lam *= 4.0
            if lam > 1e8:
                break
    x_arr = np.array(x)
    jac = np.array(rows).reshape(len(r), k)
    return _Fit(
        x_arr, cost, nfev, njev, jac, np.array(r), bool(np.all(np.isfinite(x_arr)) and math.isfinite(cost))
    )


def _fit(problem: _Problem, x0: FloatArray, bounds: tuple[FloatArray, FloatArray], params: LsqParams) -> _Fit:
    fit = _fit_unlabelled(problem, x0, bounds, params)
    fit.problem = problem
    return fit


def _fit_unlabelled(
    problem: _Problem, x0: FloatArray, bounds: tuple[FloatArray, FloatArray], params: LsqParams
) -> _Fit:
    lo, hi = bounds
    if params.loss == "linear":
        return _lm(problem, x0, lo, hi, params)
    x0 = np.clip(x0, lo + 1e-9, hi - 1e-9)
    finite = np.isfinite(lo) | np.isfinite(hi)
    try:
        res = least_squares(
            problem.fun,
            x0,
            jac=problem.jac,
            method="trf",
            loss=params.loss,
            f_scale=params.f_scale,
            bounds=(lo, hi) if finite.any() else (-np.inf, np.inf),
            max_nfev=params.max_nfev,
        )
    except (ValueError, np.linalg.LinAlgError):
        return _Fit(
            x0, math.inf, 0, 0, np.zeros((problem.y.size, x0.size)), np.full(problem.y.size, np.inf), False
        )
    r = problem.fun(res.x)
    cost = 0.5 * float(r @ r)  # plain (non-robust) cost, so starts/subsets compare on one scale
    ok = bool(res.status > 0 and np.all(np.isfinite(res.x)))
    return _Fit(res.x, cost, int(res.nfev), int(res.njev or 0), problem.jac(res.x), r, ok)


def _circle_starts(arr: LedArrays, y: FloatArray, height_m: float) -> list[FloatArray]:
    """Both intersections (x, y) of the horizontal range circles of the two strongest LEDs at a known height.

    Range: the Lambertian distance d at the known height (solve_trilateration), ρ² = d² − h². With the
    circles centred at s_a, s_b (distance D apart) the intersections lie at s_a + a·e ± q·e⊥ with
    a = (ρ_a² − ρ_b² + D²)/(2D), q = √max(ρ_a² − a², 0) (tangent circles give one point twice).
    """
    order = np.argsort(-y)[:2]
    s_xy = arr.positions_m[order, :2]
    h = arr.positions_m[order, 2] - height_m
    d = lambertian_distance(y[order], arr.gains_k[order], arr.orders_m[order], h)
    rho2 = np.maximum(d**2 - h**2, 0.0)
    delta = s_xy[1] - s_xy[0]
    D = float(np.hypot(*delta))
    if D < 1e-9:
        return [s_xy[0].copy()]
    e = delta / D
    a = (rho2[0] - rho2[1] + D * D) / (2.0 * D)
    q = math.sqrt(max(rho2[0] - a * a, 0.0))
    base = s_xy[0] + a * e
    perp = np.array([-e[1], e[0]])
    return [base + q * perp, base - q * perp]


def solve_lsq(
    powers: ArrayLike,
    leds: tuple[LedEmitter, ...] | list[LedEmitter],
    receiver: Receiver,
    *,
    sigmas: ArrayLike | None = None,
    model_error_rel: ArrayLike | None = None,
    height_m: float | None = None,
    receiver_normal: ArrayLike | None = None,
    R_world_device: ArrayLike | None = None,
    room_size_m: tuple[float, float, float] | None = None,
    z_range_m: tuple[float, float] | None = None,
    params: LsqParams = LsqParams(),
) -> RssSolverResult:
    """Weighted nonlinear least-squares RSS fix (module docstring).

    Parameters
    ----------
    powers : array of shape (L,)
        Received power per LED, in the unit of the LEDs' K (W for physical LEDs; any consistent unit
        for calibrated ``gain_k`` LEDs). Non-finite values raise; values ≤ 0 are "no signal".
    leds : sequence of LedEmitter, length L
    receiver : Receiver
    sigmas : array of shape (L,), optional
        Per-LED 1-σ measurement noise of ``powers`` (same unit).
    model_error_rel : array of shape (L,), optional
        Per-LED relative model error ε ≥ 0 (the calibrated model's misfit that the noise does not
        explain): σᵢ² = σ_noise,ᵢ² + (εᵢ·Pᵢ(p))² with Pᵢ(p) the model power at the fix (step 1b).
        With ``sigmas`` or a positive ε the fit is weighted, tested (χ²) and its covariance is
        (JᵀWJ)⁻¹; with neither, all LEDs weigh the same and the covariance is scaled by the residual.
    height_m : float, optional
        Known receiver height (m): solve (x, y) only.
    receiver_normal : array of shape (3,), optional
        Receiver normal in the venue frame (default +z), or
    R_world_device : array of shape (3, 3), optional
        IMU attitude; the PD looks along device +z.
    room_size_m : (L_x, L_y, L_z), optional
        Bounds the solution to [0, L_x] × [0, L_y] × [0, L_z] (default: only 0 ≤ z < LED plane).
    z_range_m : (z_low, z_high), optional
        A height prior (e.g. "handheld: 0–2.25 m"); intersected with the room. It is what resolves the
        exact twin solution of four LEDs at the corners of a rectangle (module docstring).
    params : LsqParams

    Returns
    -------
    RssSolverResult
        ``method="lsq"``; ``residual`` = RMS weighted residual; ``covariance_m2`` (3, 3).
    """
    arr_all = led_arrays(leds, receiver)
    y_all = validate_powers(powers, arr_all.count)
    n_all = arr_all.count
    s_all: FloatArray | None = None
    if sigmas is not None:
        s_all = np.asarray(sigmas, dtype=float).reshape(-1)
        if s_all.shape != (n_all,) or not np.all(np.isfinite(s_all)) or np.any(s_all <= 0.0):
            raise ValueError(f"sigmas must have shape ({n_all},) with finite entries > 0")
    eps_all: FloatArray | None = None
    if model_error_rel is not None:
        eps_all = np.asarray(model_error_rel, dtype=float).reshape(-1)
        if eps_all.shape != (n_all,) or not np.all(np.isfinite(eps_all)) or np.any(eps_all < 0.0):
            raise ValueError(f"model_error_rel must have shape ({n_all},) with finite entries ≥ 0")
        if not np.any(eps_all > 0.0):
            eps_all = None
    if height_m is not None and not math.isfinite(height_m):
        raise ValueError("height_m must be finite")
    normal = receiver_normals(1, receiver_normal, R_world_device)[0]
    k = 2 if height_m is not None else 3
    lo, hi = search_bounds(room_size_m, z_range_m)
    #: the fit is weighted by known σ (noise and/or model error): χ² tests and (JᵀWJ)⁻¹ apply
    weighted = s_all is not None or eps_all is not None

    set_aside = {int(i): "no signal (power ≤ 0)" for i in np.flatnonzero(y_all <= 0.0)}
    gain_problem = unusable_gain(arr_all)
    if gain_problem is not None:
        return RssSolverResult(False, METHOD, gain_problem, set_aside=set_aside)
    use = np.flatnonzero(y_all > 0.0)
    if use.size < k:
        need = "3 (unknown height)" if k == 3 else "2 (known height)"
        return RssSolverResult(
            False, METHOD, f"{use.size} LED(s) with signal; need ≥ {need}", set_aside=set_aside
        )
    collinear = _collinear(arr_all, use)
    if collinear and height_m is None:
        return RssSolverResult(
            False,
            METHOD,
            "LEDs with signal are collinear seen from above: the mirror image about their line "
            "fits equally well",
            set_aside=set_aside,
        )
    hi[2] = min(hi[2], float(arr_all.positions_m[use, 2].min()) - 1e-3)  # stay below the LED plane
    if height_m is not None and not (lo[2] <= height_m <= hi[2]):
        return RssSolverResult(
            False, METHOD, "height_m is outside the allowed z range / above the LEDs", set_aside=set_aside
        )
    if lo[2] >= hi[2]:
        return RssSolverResult(False, METHOD, "empty z range below the LEDs", set_aside=set_aside)
    bounds = (lo[:k], hi[:k])
    w_flat = 1.0 / s_all if s_all is not None else np.full(n_all, 1.0 / float(y_all[use].max()))
    counters = {"nfev": 0, "iterations": 0}
    problem_all = _Problem(arr_all, y_all, w_flat, receiver.cos_fov, normal, height_m)
    floor = 1e-9 * float(y_all[use].max())

    def model_powers(x: FloatArray, idx: NDArray[np.intp]) -> FloatArray:
        """Model power of LEDs ``idx`` at the solution x, shape (len(idx),)."""
        p_led, _ = received_power_and_jacobian(
            problem_all.position(x).reshape(1, 3), arr_all.subset(idx), receiver.cos_fov,
            normal.reshape(1, 3), with_jacobian=False,
        )  # fmt: skip
        return cast(FloatArray, p_led[0])

    def sigma_at(x: FloatArray, idx: NDArray[np.intp]) -> FloatArray:
        """σᵢ² = σ_noise,ᵢ² + (εᵢ·Pᵢ(x))² (step 1b) of LEDs ``idx`` at x, shape (len(idx),)."""
        noise = s_all[idx] if s_all is not None else np.zeros(idx.size)
        if eps_all is None:
            return noise
        model = eps_all[idx] * model_powers(x, idx)
        return np.maximum(np.sqrt(noise**2 + model**2), floor)

    def consistent(fit: _Fit, n: int) -> bool:
        if not weighted or n - k < 1:
            return True
        return 2.0 * fit.cost <= _chi2_threshold(n - k, params.outlier_p_value)

    def fits_for(idx: NDArray[np.intp], extra_starts: list[FloatArray]) -> list[_Fit]:
        """Converged fits of one LED subset from every start, best first, duplicates merged."""
        sub = arr_all.subset(idx)
        w_start = w_flat[idx]
        if height_m is not None:
            if _collinear(arr_all, idx):
                # two unknowns but LEDs on one line (e.g. only two LEDs): the two intersections of the
                # strongest LEDs' range circles, one per side of the line; bounds and the ambiguity test
                # below decide between them
                starts = _circle_starts(sub, y_all[idx], height_m)
            else:
                starts = [height_profile(sub, y_all[idx], np.array([height_m]))[0][0][:2]]
        else:
            starts = list(
                height_candidates(
                    sub, y_all[idx], float(lo[2]), float(hi[2]), max_candidates=params.max_starts
                )
            )
        starts += [x[:k] for x in extra_starts]
        fits: list[_Fit] = []
        for x0 in starts:
            x0 = np.asarray(x0, dtype=float)
            if eps_all is not None:
                w_start = 1.0 / sigma_at(np.clip(x0, bounds[0], bounds[1]), idx)
            fit = _fit(
                _Problem(sub, y_all[idx], w_start, receiver.cos_fov, normal, height_m), x0, bounds, params
            )
            counters["nfev"] += fit.nfev
            counters["iterations"] += fit.njev
            for _ in range(MODEL_ERROR_REWEIGHTS if eps_all is not None and fit.ok else 0):
                # step 1b: σ depends on the model power at the fix; refit with the weights there
                w_fit = 1.0 / sigma_at(fit.x, idx)
                fit = _fit(_Problem(sub, y_all[idx], w_fit, receiver.cos_fov, normal, height_m), fit.x, bounds,
                           params)  # fmt: skip
                counters["nfev"] += fit.nfev
                counters["iterations"] += fit.njev
            if not fit.ok:
                continue
            if any(np.linalg.norm(fit.x - f.x) < params.distinct_m for f in fits):
                continue
            fits.append(fit)
        return sorted(fits, key=lambda f: f.cost)

    def failure(reason: str, candidates: list[FloatArray] | None = None) -> RssSolverResult:
        return RssSolverResult(
            False,
            METHOD,
            reason,
            set_aside=set_aside,
            function_evaluations=counters["nfev"],
            iterations=counters["iterations"],
            candidates_m=[np.asarray(c, dtype=float) for c in candidates or []],
        )

    fits = fits_for(use, [])
    if not fits:
        return failure("least squares did not converge from any start")
    used = use
    inflate = 1.0
    # step 5c first: every LED may be explained from outside the search box — that needs no blocked LED, so
    # it is preferred to a consensus that would explain the same powers by blockage from inside it
    outside = _outside_the_box(fits[0], bounds, weighted, params, consistent, use.size) if weighted else None
    if outside is not None:
        pinned_at, beyond_at = problem_all.position(outside[0]), problem_all.position(outside[1])
        return failure(
            f"outside the venue: every LED's power fits a receiver at {np.round(beyond_at, 2).tolist()}, beyond the "
            f"search box (the best point inside it, {np.round(pinned_at, 3).tolist()}, lies on its boundary) — "
            "the receiver is outside the venue or the height prior, or the LED map does not describe these powers",
            [pinned_at, beyond_at],
        )
    # step 4: consensus
    if params.consensus and weighted and use.size > k and not consistent(fits[0], use.size):
        outcome = _consensus(
            use, fits[0], k, params, fits_for, consistent, lambda x, idx: model_powers(x, idx),
            sigma_at, y_all, problem_all.position, lambda idx: _collinear(arr_all, idx),
        )  # fmt: skip
        if isinstance(outcome, _Ambiguous):
            set_aside.update(outcome.set_aside)
            return failure(outcome.reason, outcome.positions)
        if outcome is not None:
            fits, used = outcome.fits, outcome.used
            set_aside.update(outcome.set_aside)
    elif params.consensus and not weighted and use.size >= k + 2:
        fits, used = _leave_one_out(use, fits, params, fits_for, y_all, w_flat, model_powers, set_aside)
    fit = fits[0]
    n_used = used.size
    dof = n_used - k
    # step 5a: ambiguity — a distinct second minimum that explains the data (almost) as well
    if len(fits) > 1:
        if weighted:
            scale = 1.0
        else:
            scale = max(2.0 * fit.cost / dof, 1e-12) if dof >= 1 else 1e-12  # s² (relative floor 1e-6)
        delta_chi2 = 2.0 * (fits[1].cost - fit.cost) / scale
        plausible = _one_sided_ok(fits[1].x, use, used, model_powers, sigma_at, y_all)
        # two minima within DISTINCT_CANDIDATES_M are one answer found twice (the reweighted refits of one
        # start land a millimetre or two apart); further apart they are two answers, however wide their σ —
        # near the ridge where a rectangle's twins merge, "within 3 σ" let fixes 26 cm off through
        apart = float(np.linalg.norm(fits[1].x - fit.x)) > DISTINCT_CANDIDATES_M
        # a rival pinned on the search box, its own minimum beyond it, is ruled out by the box (step 5c)
        rival_cov = _inverse_or_none(fits[1].jac) if weighted else None
        inside = rival_cov is None or _pinned_on_bound(fits[1], bounds, rival_cov, params) is None
        if delta_chi2 < params.ambiguity_delta_chi2 and plausible and apart and inside:
            a_pos, b_pos = problem_all.position(fit.x), problem_all.position(fits[1].x)
            remedy = (
                "add an LED off the line through these LEDs (its mirror image fits equally well)"
                if height_m is not None
                else "give height_m or a narrower z_range_m, or use LEDs that are not the four corners of a rectangle"
            )
            return failure(
                f"ambiguous: {np.round(a_pos, 3).tolist()} and {np.round(b_pos, 3).tolist()} explain the powers "
                f"equally well (Δχ² = {delta_chi2:.2g}); {remedy}",
                [a_pos, b_pos],
            )
    # step 5b: degenerate geometry, inconsistent data
    jac = fit.jac
    if not np.all(np.isfinite(jac)):
        return failure("numerical failure: the power model's Jacobian at the fix is not finite")
    sv = np.linalg.svd(jac, compute_uv=False)
    if sv.size < k or sv[-1] <= 0.0 or sv[0] / sv[-1] > params.max_condition:
        return failure("degenerate geometry: the power model's Jacobian is rank-deficient at the fix")
    reduced_chi2 = 2.0 * fit.cost / dof if dof >= 1 else 0.0
    if weighted and dof >= 1 and params.loss == "linear" and reduced_chi2 > params.max_reduced_chi2:
        return failure(f"measurements inconsistent with the channel model (reduced χ² = {reduced_chi2:.0f})")
    if weighted and dof >= 1 and reduced_chi2 > 1.0:
        # the data scatter more than σ says (a stated model error too small, an unknown tilt): widen the
        # covariance by the reduced χ² (Birge ratio²) rather than report the σ-only precision; never narrow it
        inflate = reduced_chi2
    misfit = math.sqrt(2.0 * fit.cost / n_used)  # without sigmas: RMS misfit / strongest power
    if not weighted and params.loss == "linear" and misfit > params.max_relative_misfit:
        return failure(
            f"measurements inconsistent with the channel model: RMS misfit {misfit:.2g} × the strongest "
            "power at the best position (powers in the wrong unit, or the LEDs' gains wrong?)"
        )
    # (Jᵀ W J)⁻¹ with W = diag(1/σ²); float64 in, float64 out
    try:
        inv_jtj = cast(FloatArray, np.linalg.inv(jac.T @ jac))
    except np.linalg.LinAlgError:
        inv_jtj = np.full((k, k), np.nan)
    if not np.all(np.isfinite(inv_jtj)):
        return failure(
            "numerical failure: the information matrix JᵀWJ at the fix cannot be inverted (its entries "
            "under- or overflow: measured powers far outside what the LEDs' gains can produce?)"
        )
    cov_k: FloatArray | None = inv_jtj * inflate
    if not weighted:
        # scale by the residual variance s² = 2 cost / (L − k); undefined without redundancy
        cov_k = inv_jtj * (2.0 * fit.cost / dof) if dof >= 1 else None
    # step 5c: a minimum pinned on the search box is not a fix inside the venue
    pinned = _pinned_on_bound(fit, bounds, cov_k, params)
    if pinned is not None:
        axis, bound_value, beyond_m = pinned
        names = ("x", "y", "z")
        where = "the height prior's limit" if axis == 2 else "the venue's boundary"
        return failure(
            f"outside the venue: the best fit lies on {where} ({names[axis]} = {bound_value:.3f} m) and the "
            f"unconstrained minimum is {abs(beyond_m):.2f} m beyond it — the receiver is outside the search "
            "box, or the LED map or gains do not describe these powers",
            [problem_all.position(fit.x)],
        )
    covariance = None
    if cov_k is not None:
        covariance = np.zeros((3, 3))
        covariance[:k, :k] = cov_k
    position = problem_all.position(fit.x)
    crlb_m = None
    if weighted:
        crlb_m = bound_from_fisher(fisher_information(jac, np.ones(n_used))).rms_m  # jac is already /σ
    return RssSolverResult(
        success=True,
        method=METHOD,
        position_m=position,
        residual=math.sqrt(2.0 * fit.cost / n_used),
        covariance_m2=covariance,
        iterations=counters["iterations"],
        function_evaluations=counters["nfev"],
        set_aside=set_aside,
        crlb_m=crlb_m,
    )


def _collinear(arr: LedArrays, idx: NDArray[np.intp]) -> bool:
    """True when the LEDs ``idx`` lie on one line seen from above (or are fewer than three)."""
    if idx.size < 3:
        return True
    xy1 = np.column_stack([arr.positions_m[idx, :2], np.ones(idx.size)])
    return bool(np.linalg.matrix_rank(xy1, tol=1e-6) < 3)


@dataclass(frozen=True)
class _Consensus:
    fits: list[_Fit]
    used: NDArray[np.intp]
    set_aside: dict[int, str]


@dataclass(frozen=True)
class _Ambiguous:
    reason: str
    positions: list[FloatArray]
    set_aside: dict[int, str]


def _one_sided_ok(
    x: FloatArray,
    use: NDArray[np.intp],
    used: NDArray[np.intp],
    model_powers: Callable[[FloatArray, NDArray[np.intp]], FloatArray],
    sigma_at: Callable[[FloatArray, NDArray[np.intp]], FloatArray],
    y_all: FloatArray,
) -> bool:
    """Can the LEDs set aside be explained at the solution x? Blocking removes any amount of light, a
    reflection adds at most :data:`MAX_ADDED_LIGHT_REL`: an LED reading more than that (+ 3 σ) above the
    model rules the solution out (step 4)."""
    out = np.setdiff1d(use, used)
    if out.size == 0:
        return True
    sigma = sigma_at(x, out)
    model = model_powers(x, out)
    return bool(np.all(y_all[out] <= model * (1.0 + MAX_ADDED_LIGHT_REL) + BLOCKED_SIGMA * sigma))


def _consensus(
    use: NDArray[np.intp],
    full_fit: _Fit,
    k: int,
    params: LsqParams,
    fits_for: Callable[[NDArray[np.intp], list[FloatArray]], list[_Fit]],
    consistent: Callable[[_Fit, int], bool],
    model_powers: Callable[[FloatArray, NDArray[np.intp]], FloatArray],
    sigma_at: Callable[[FloatArray, NDArray[np.intp]], FloatArray],
    y_all: FloatArray,
    position: Callable[[FloatArray], FloatArray],
    is_collinear: Callable[[NDArray[np.intp]], bool],
) -> _Consensus | _Ambiguous | None:
    """Step 4: the largest LED subset that the model explains, the rest set aside as blocked.

    Subsets are tried from n − 1 LEDs down to the minimal k (2 with a known height, 3 without), at most
    ``params.max_set_aside`` LEDs out. A subset is accepted when its own fit passes the χ² test and every
    LED left out is an outlier there (≥ :data:`BLOCKED_SIGMA` σ off: one that reads as predicted belongs in
    the subset) of a kind that happens: blocked or shadowed light removes power (any amount), a reflection
    adds at most :data:`MAX_ADDED_LIGHT_REL` of it — a left-out LED reading more rules the solution out,
    which is what separates the mirror twin of two LEDs (the twin predicts far less light than a left-out
    LED delivers). The first subset size with an accepted fit wins; if two accepted fits lie apart (more than 3 σ and
    :data:`DISTINCT_CANDIDATES_M`) and fit about as well (Δχ² < ``params.ambiguity_delta_chi2``), the
    answer is ambiguous. None: no subset qualifies (the caller keeps the full fit, covariance inflated).
    """
    n = use.size
    smallest = max(k, n - params.max_set_aside) if params.max_set_aside is not None else k
    # a consensus is looked for only when some LED already reads far below its model at the all-LED fit (a
    # blocked LED pulls that fit towards it but stays low there); a misfit without such an LED is model error,
    # answered by widening the covariance, not by setting LEDs aside. The search then covers every subset, so
    # that a second explanation (another LED blocked instead) is found and reported as ambiguous
    full_model = model_powers(full_fit.x, use)
    if not np.any(y_all[use] <= (1.0 - SUSPECT_LOSS_REL) * full_model):
        return None
    for size in range(n - 1, smallest - 1, -1):
        accepted: list[tuple[float, _Fit, NDArray[np.intp]]] = []  # (χ², fit, subset)
        for subset in itertools.combinations(use.tolist(), size):
            idx = np.array(subset, dtype=np.intp)
            if k == 3 and is_collinear(idx):
                continue  # the mirror image about their line fits equally well
            for fit in fits_for(idx, [full_fit.x]):
                if not consistent(fit, size):
                    continue
                out = np.setdiff1d(use, idx)
                sigma = np.maximum(sigma_at(fit.x, out), 1e-300)
                model = model_powers(fit.x, out)
                excess = (y_all[out] - model) / sigma
                # every LED left out must read as a blocked or shadowed LED does: far below the model, by
                # ≥ 3 σ and by ≥ BLOCKED_LOSS_REL of its power (less is model error: kept, and the covariance
                # widened by the misfit; more light than the model is never "blocked")
                blocked = (excess <= -BLOCKED_SIGMA) & (y_all[out] <= (1.0 - BLOCKED_LOSS_REL) * model)
                if np.all(blocked):
                    accepted.append((2.0 * fit.cost, fit, idx))
        if not accepted:
            continue
        accepted.sort(key=lambda a: a[0])
        chi2_best, best, idx_best = accepted[0]
        spread = _position_sigma(best)
        for chi2_other, other, idx_other in accepted[1:]:
            apart = float(np.linalg.norm(position(other.x) - position(best.x)))
            if (
                apart > max(DISTINCT_CANDIDATES_M, 3.0 * spread)
                and chi2_other - chi2_best < params.ambiguity_delta_chi2
            ):
                a_pos, b_pos = position(best.x), position(other.x)
                return _Ambiguous(
                    f"ambiguous: with {n - size} LED(s) set aside, {np.round(a_pos, 3).tolist()} and "
                    f"{np.round(b_pos, 3).tolist()} explain the remaining powers equally well (Δχ² = "
                    f"{chi2_other - chi2_best:.2g}); wait for the blocked LEDs to clear, or add LEDs",
                    [a_pos, b_pos],
                    {
                        int(i): "set aside by both candidate solutions (an outlier at each)"
                        for i in np.setdiff1d(use, np.union1d(idx_best, idx_other)).tolist()
                    },
                )
        out = np.setdiff1d(use, idx_best)
        model = model_powers(best.x, out)
        sigma = sigma_at(best.x, out)
        reasons = {
            int(i): _set_aside_reason(float(y_all[i]), float(m_i), float(s_i))
            for i, m_i, s_i in zip(out.tolist(), model, sigma)
        }
        # the fits of the chosen subset, best first (a second minimum of it stays for the ambiguity test)
        same = [f for c, f, i in accepted if np.array_equal(i, idx_best)]
        return _Consensus(same, idx_best, reasons)
    return None


def _set_aside_reason(measured: float, model: float, sigma: float) -> str:
    """Why the consensus left an LED out, in the words of what it measured against the model."""
    if model <= 0.0:
        return "inconsistent with the other LEDs: the model predicts no light from it at the consensus fix"
    z = (measured - model) / sigma
    if z < 0:
        return (
            f"blocked or shadowed: measured {measured / model:.0%} of the model power at the consensus fix "
            f"({z:+.1f} σ)"
        )
    return (
        f"inconsistent with the other LEDs: measured {measured / model:.0%} of the model power at the consensus "
        f"fix ({z:+.1f} σ): reflected light, or a wrong gain"
    )


def _inverse_or_none(jac: FloatArray) -> FloatArray | None:
    """(JᵀJ)⁻¹ of a weighted Jacobian (the fit's covariance, m²), or None when it is singular or not finite."""
    try:
        inv = np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        return None
    return cast(FloatArray, inv) if np.all(np.isfinite(inv)) else None


def _position_sigma(fit: _Fit) -> float:
    """RMS position σ (m) of a weighted fit, sqrt(tr (JᵀJ)⁻¹); inf when singular."""
    try:
        cov = np.linalg.inv(fit.jac.T @ fit.jac)
    except np.linalg.LinAlgError:
        return math.inf
    trace = float(np.trace(cov))
    return math.sqrt(trace) if math.isfinite(trace) and trace >= 0 else math.inf


def _leave_one_out(
    use: NDArray[np.intp],
    fits: list[_Fit],
    params: LsqParams,
    fits_for: Callable[[NDArray[np.intp], list[FloatArray]], list[_Fit]],
    y_all: FloatArray,
    w_flat: FloatArray,
    model_powers: Callable[[FloatArray, NDArray[np.intp]], FloatArray],
    set_aside: dict[int, str],
) -> tuple[list[_Fit], NDArray[np.intp]]:
    """Step 4 without any σ: set aside the one LED whose removal cuts the cost by
    ``params.no_sigma_improvement`` (all LEDs weigh the same, so no χ² test is possible)."""
    fit = fits[0]
    best_sub: tuple[int, list[_Fit]] | None = None
    for j in range(use.size):
        sub_fits = fits_for(np.delete(use, j), [fit.x])
        if sub_fits and (best_sub is None or sub_fits[0].cost < best_sub[1][0].cost):
            best_sub = (int(use[j]), sub_fits)
    if best_sub is None:
        return fits, use
    led, sub_fits = best_sub
    if not sub_fits[0].cost * params.no_sigma_improvement < fit.cost:
        return fits, use
    resid = (y_all[led] - model_powers(sub_fits[0].x, np.array([led]))[0]) * w_flat[led]
    set_aside[led] = (
        f"inconsistent with the other LEDs: measured − predicted = {resid:+.1f} × the strongest power at the "
        "consensus fix (blocked, shadowed or reflected light)"
    )
    return sub_fits, use[use != led]


def _outside_the_box(
    fit: _Fit,
    bounds: tuple[FloatArray, FloatArray],
    weighted: bool,
    params: LsqParams,
    consistent: Callable[[_Fit, int], bool],
    n: int,
) -> tuple[FloatArray, FloatArray] | None:
    """(pinned fit, unconstrained fit) when ``fit`` sits on the search box, the unconstrained minimum lies more
    than ``params.bound_sigma`` σ beyond it and explains every LED (χ² test); else None (step 5c)."""
    cov = _inverse_or_none(fit.jac) if weighted else None
    if cov is None or _pinned_on_bound(fit, bounds, cov, params) is None:
        return None
    lo, hi = bounds
    reach = OUTSIDE_SEARCH_M
    wide = (lo - reach, hi + reach)
    if fit.x.size == 3:
        wide[1][2] = hi[2]  # never above the LEDs' plane (the model there is their back side)
    if fit.problem is None:
        return None
    free = _fit(fit.problem, fit.x, wide, params)
    if not free.ok or not consistent(free, n):
        return None
    if np.all((free.x >= lo - BOUND_TOLERANCE_M) & (free.x <= hi + BOUND_TOLERANCE_M)):
        return None
    return fit.x, free.x


def _pinned_on_bound(
    fit: _Fit, bounds: tuple[FloatArray, FloatArray], cov: FloatArray | None, params: LsqParams
) -> tuple[int, float, float] | None:
    """(axis, bound, distance beyond it) when the fit sits on a bound of the search box and the
    unconstrained minimum lies more than ``params.bound_sigma`` σ beyond it; else None (step 5c).

    The unconstrained minimum is one Gauss–Newton step from the fit, δ = −(JᵀJ)⁻¹ Jᵀ r (J, r weighted).
    """
    lo, hi = bounds
    on_lo = fit.x <= lo + BOUND_TOLERANCE_M
    on_hi = fit.x >= hi - BOUND_TOLERANCE_M
    if not (on_lo.any() or on_hi.any()):
        return None
    try:
        step = -np.linalg.solve(fit.jac.T @ fit.jac, fit.jac.T @ fit.residuals)
    except np.linalg.LinAlgError:
        return None
    for axis in range(fit.x.size):
        outward = (on_lo[axis] and step[axis] < 0) or (on_hi[axis] and step[axis] > 0)
        if not outward:
            continue
        sigma = math.sqrt(cov[axis, axis]) if cov is not None and cov[axis, axis] > 0 else 0.0
        if abs(step[axis]) > max(params.bound_sigma * sigma, BOUND_TOLERANCE_M):
            bound = lo[axis] if on_lo[axis] else hi[axis]
            return axis, float(bound), float(step[axis])
    return None
