"""Our default RSS solver: weighted nonlinear least squares on the received-power model.

Problem
-------
Find the receiver position p (3 unknowns, or (x, y) with a known height) minimising::

    Σ_i ((P_i(p) − y_i) / σ_i)²        P_i(p) = K_i cos^m_i(φ_i) cos(ψ_i) / d_i²   (docs/physics.md §2.1)

with the analytic Jacobian of :func:`~.channel.received_power_and_jacobian` (LED tilt and the receiver
normal from an IMU's ``R_world_device`` included). This is the maximum-likelihood estimator under the
Gaussian noise of Paper C eq. 7, so at high SNR it attains the CRLB of docs/physics.md §6. Without
per-LED sigmas all LEDs get the same weight (1 / max y) and the covariance is scaled by the residual
variance s² = 2·cost / (L − k).

Steps
-----
1. LEDs with power ≤ 0 carry no usable signal and are set aside; ≥ 3 LEDs must remain, not collinear
   seen from above (collinear LEDs leave the mirror image about their line indistinguishable).
2. Starts: the local minima of the closed-form trilateration's height profile
   (:func:`~.solve_trilateration.height_candidates`; with a known height, the trilateration at that
   height). The problem is non-convex in z, and for **four LEDs at the corners of a rectangle** (Paper C's
   room) with a horizontal receiver it has an *exact twin*: by the British-flag theorem
   ρ₁² + ρ₃² = ρ₂² + ρ₄² for any point, so the fourth LED adds no information and two positions (the
   second one higher, e.g. (2, 0.5, 0.25) ↔ (1.647, 1.206, 2.898)) give identical powers. Both minima
   are found and compared. The reflection of a fix about the LED plane is not a candidate: above
   down-facing LEDs the model power is zero (LED back side); z is bounded to [0, LED plane).
3. Each start is refined by Levenberg–Marquardt with the analytic Jacobian and box bounds (room,
   ``z_range_m``), our own ~40-line implementation because scipy's per-call overhead alone exceeds the
   1 ms budget; a robust ``params.loss`` ("soft_l1", "huber", …) switches to
   scipy.optimize.least_squares(method="trf").
4. Consensus: with ≥ k + 2 LEDs (5 for an unknown height, 4 for a known one) and a fit that fails the χ²
   test (p-value < ``params.outlier_p_value``), every leave-one-out subset is refitted; the LED whose
   removal gives the lowest cost is set aside if the remaining fit passes (with sigmas) or its cost drops
   by ``params.no_sigma_improvement`` (without). Its entry in ``set_aside`` says why (residual in σ at
   the consensus fix: blocked, shadowed or reflected light).
5. Failure instead of a garbage fix: no start converged; a second distinct minimum within
   ``params.ambiguity_delta_chi2`` of the best (ambiguous — both positions are named in the reason; a
   height prior ``z_range_m`` or a known ``height_m`` resolves it); a rank-deficient Jacobian at the fix
   (degenerate geometry); or — with sigmas and the plain quadratic loss — a reduced χ² above
   ``params.max_reduced_chi2`` (a robust loss is chosen precisely to live with an outlier); without
   sigmas, an RMS misfit above ``params.max_relative_misfit`` of the strongest power.
6. Numerical failure instead of an exception: an LED whose effective gain K is not a finite number > 0
   (absurd receiver constants), a Jacobian at the fix that is not finite, or an information matrix
   JᵀWJ that cannot be inverted or inverts to non-finite numbers (e.g. powers of 1e308 W: the weighted
   Jacobian underflows) is answered with a reason starting "numerical failure: …".

The covariance is (Jᵀ W J)⁻¹ at the fix; with sigmas, ``crlb_m`` is the CRLB RMS at the fix (:mod:`crlb`).
"""

from __future__ import annotations

import math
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

    def __post_init__(self) -> None:
        if not (0.0 < self.outlier_p_value < 1.0):
            raise ValueError("outlier_p_value must be in (0, 1)")
        if not (self.f_scale > 0.0 and self.no_sigma_improvement > 1.0 and self.max_reduced_chi2 > 0.0):
            raise ValueError("f_scale, no_sigma_improvement (> 1) and max_reduced_chi2 must be positive")
        if not self.max_relative_misfit > 0.0:
            raise ValueError("max_relative_misfit must be positive")
        if self.max_nfev < 1:
            raise ValueError("max_nfev must be ≥ 1")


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
        Per-LED 1-σ noise of ``powers`` (same unit). Enables weighting, the χ² tests and ``crlb_m``.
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
    if height_m is not None and not math.isfinite(height_m):
        raise ValueError("height_m must be finite")
    normal = receiver_normals(1, receiver_normal, R_world_device)[0]
    k = 2 if height_m is not None else 3
    lo, hi = search_bounds(room_size_m, z_range_m)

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
    xy1 = np.column_stack([arr_all.positions_m[use, :2], np.ones(use.size)])
    collinear = use.size < 3 or np.linalg.matrix_rank(xy1, tol=1e-6) < 3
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
    w_all = 1.0 / s_all if s_all is not None else np.full(n_all, 1.0 / float(y_all[use].max()))
    counters = {"nfev": 0, "iterations": 0}

    def consistent(fit: _Fit, n: int) -> bool:
        if s_all is None or n - k < 1:
            return True
        return 2.0 * fit.cost <= _chi2_threshold(n - k, params.outlier_p_value)

    def fits_for(idx: NDArray[np.intp], extra_starts: list[FloatArray]) -> list[_Fit]:
        """Converged fits of one LED subset from every start, best first, duplicates merged."""
        sub = arr_all.subset(idx)
        problem = _Problem(sub, y_all[idx], w_all[idx], receiver.cos_fov, normal, height_m)
        if height_m is not None:
            if collinear:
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
            fit = _fit(problem, np.asarray(x0, dtype=float), bounds, params)
            counters["nfev"] += fit.nfev
            counters["iterations"] += fit.njev
            if not fit.ok:
                continue
            if any(np.linalg.norm(fit.x - f.x) < params.distinct_m for f in fits):
                continue
            fits.append(fit)
        return sorted(fits, key=lambda f: f.cost)

    def failure(reason: str) -> RssSolverResult:
        return RssSolverResult(
            False,
            METHOD,
            reason,
            set_aside=set_aside,
            function_evaluations=counters["nfev"],
            iterations=counters["iterations"],
        )

    fits = fits_for(use, [])
    if not fits:
        return failure("least squares did not converge from any start")
    used = use
    # step 4: consensus over leave-one-out subsets
    if params.consensus and use.size >= k + 2:
        fit = fits[0]
        needs = (not consistent(fit, use.size)) if s_all is not None else True
        if needs:
            best_sub: tuple[int, list[_Fit]] | None = None
            for j in range(use.size):
                sub_fits = fits_for(np.delete(use, j), [fit.x])
                if sub_fits and (best_sub is None or sub_fits[0].cost < best_sub[1][0].cost):
                    best_sub = (int(use[j]), sub_fits)
            if best_sub is not None:
                led, sub_fits = best_sub
                if s_all is not None:
                    accept = consistent(sub_fits[0], use.size - 1)
                else:
                    accept = sub_fits[0].cost * params.no_sigma_improvement < fit.cost
                if accept:
                    pos = _Problem(arr_all, y_all, w_all, receiver.cos_fov, normal, height_m).position(
                        sub_fits[0].x
                    )
                    p_led, _ = received_power_and_jacobian(
                        pos.reshape(1, 3),
                        arr_all.subset([led]),
                        receiver.cos_fov,
                        normal.reshape(1, 3),
                        with_jacobian=False,
                    )
                    resid = (y_all[led] - p_led[0, 0]) * w_all[led]
                    unit = "σ" if s_all is not None else "× the strongest power"
                    set_aside[led] = (
                        f"inconsistent with the other LEDs: measured − predicted = {resid:+.1f} {unit} at the "
                        f"consensus fix (blocked, shadowed or reflected light)"
                    )
                    fits = sub_fits
                    used = use[use != led]
    fit = fits[0]
    n_used = used.size
    dof = n_used - k
    # step 5a: ambiguity — a distinct second minimum that explains the data (almost) as well
    if len(fits) > 1:
        if s_all is not None:
            scale = 1.0
        else:
            scale = max(2.0 * fit.cost / dof, 1e-12) if dof >= 1 else 1e-12  # s² (relative floor 1e-6)
        delta_chi2 = 2.0 * (fits[1].cost - fit.cost) / scale
        if delta_chi2 < params.ambiguity_delta_chi2:
            problem_all = _Problem(arr_all, y_all, w_all, receiver.cos_fov, normal, height_m)
            a_pos, b_pos = problem_all.position(fit.x), problem_all.position(fits[1].x)
            remedy = (
                "add an LED off the line through these LEDs (its mirror image fits equally well)"
                if height_m is not None
                else "give height_m or a narrower z_range_m, or use LEDs that are not the four corners of a rectangle"
            )
            return failure(
                f"ambiguous: {np.round(a_pos, 3).tolist()} and {np.round(b_pos, 3).tolist()} explain the powers "
                f"equally well (Δχ² = {delta_chi2:.2g}); {remedy}"
            )
    # step 5b: degenerate geometry, inconsistent data
    jac = fit.jac
    if not np.all(np.isfinite(jac)):
        return failure("numerical failure: the power model's Jacobian at the fix is not finite")
    sv = np.linalg.svd(jac, compute_uv=False)
    if sv.size < k or sv[-1] <= 0.0 or sv[0] / sv[-1] > params.max_condition:
        return failure("degenerate geometry: the power model's Jacobian is rank-deficient at the fix")
    if (
        s_all is not None
        and dof >= 1
        and params.loss == "linear"
        and 2.0 * fit.cost / dof > params.max_reduced_chi2
    ):
        return failure(
            f"measurements inconsistent with the channel model (reduced χ² = {2 * fit.cost / dof:.0f})"
        )
    misfit = math.sqrt(2.0 * fit.cost / n_used)  # without sigmas: RMS misfit / strongest power
    if s_all is None and params.loss == "linear" and misfit > params.max_relative_misfit:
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
    cov_k: FloatArray | None = inv_jtj
    if s_all is None:
        # scale by the residual variance s² = 2 cost / (L − k); undefined without redundancy
        cov_k = inv_jtj * (2.0 * fit.cost / dof) if dof >= 1 else None
    covariance = None
    if cov_k is not None:
        covariance = np.zeros((3, 3))
        covariance[:k, :k] = cov_k
    position = _Problem(arr_all, y_all, w_all, receiver.cos_fov, normal, height_m).position(fit.x)
    crlb_m = None
    if s_all is not None:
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
