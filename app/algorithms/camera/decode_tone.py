"""Tone-beacon decoding that survives a lamp's brightness envelope and few stripe periods.

A tone beacon is a square wave of frequency f and duty d (:mod:`app.algorithms.beacons.tone`). Row r of a
rolling-shutter sensor starts exposing at ``t_r = t_0 + r·t_row`` and integrates for ``T_exp``
(docs/physics.md §1.1), so the LED's contribution to the row is the box-filtered square wave (§1.3)

    g_r(f, φ) = (1/c) · [F(u_r + c) − F(u_r)],   u_r = f·t_r + φ,   c = f·T_exp,
    F(u) = ⌊u⌋·d + min(u − ⌊u⌋, d)                    (on-time in cycles up to phase u),

a periodic trapezoid in [0, 1] with period ``1 / (f · t_row)`` rows. What the phone delivers is not
``a·g + b``: behind a diffuser the lamp is peaked (bright centre, dim rim), the centre saturates, and the
ISP applies a tone curve (≈ 255·(x/255)^(1/2.2)) per pixel before the row mean is taken. Row r's mean is
therefore ``H_r(g_r)``: a monotone, saturating response that changes smoothly from row to row.

Model (``_Model``). The response is a polynomial in g whose coefficients are smooth in r:

    y_r ≈ Σ_m c_m(r) · g_r^m,   c_m(r) = Σ_{j < D_m} β_{mj} P_j(x_r),   x_r ∈ [−1, 1] over the lamp,

with P_j Legendre polynomials (orthonormalised on the rows), D_0 small (the dark level: the LED is off) and
D_1 > D_2 > … (the envelope and the curvature of the tone curve / saturation). It is linear in β for fixed
(f, φ, T_exp), so β is eliminated (variable projection) and (f, φ) — and T_exp when not given — are found
by Levenberg–Marquardt on the residual sum. For binary g (short exposure) any H_r is exactly
``c_0(r) + c_1(r)·g``; the higher powers model the exposure ramps seen through H_r. The model orders grow
with the number of row bins (``MODEL_LADDER``/``MODEL_CHOICE``, chosen on development sweeps of the tests' lamp model with
other seeds: fewer terms on small lamps, a cubic-to-quartic response on large ones where the saturation
knee is resolved).

Search. (1) An envelope periodogram ``λ(f) = λ_max(R Rᵀ)``, R the 2 × q matrix of cos/sin transforms of
the envelope-detrended profile times q Legendre envelopes (the best common-envelope sinusoid, one FFT per
envelope term), gives candidates and their phase; (2) with few periods (ν = f·span < ``GRID_SKIP_NU``)
the envelope pulls that peak by several per cent, so the exact square-wave model (quadratic envelope,
g and g² terms) is also evaluated on a (ν, φ[, T_exp]) grid (ν step 0.2 periods, 16 phases; all grid
points at once through their Gram matrices); (3) the best starts, each also shifted by half a period
(bright/dark swapped solutions have their own basin), are refined with a quadratic response (pre-fit);
(4) the best physical pre-fit and its strongest rival at another frequency are refined with the full
model — below ``FEW_PERIODS`` periods also from ±0.15 and ±0.3 periods around the lead, because the
pre-model's optimum can then sit outside the full model's basin.

Folded responses. A non-monotone H (rising then falling) lets a sub-harmonic template reproduce the
stripes. A fit whose quadratic (pre-model) response at its (f, φ, T_exp) folds back over the values the
template takes (its quantiles) in more than ``MAX_FOLDED`` of the rows (amplitude-weighted) is non-physical: a folded pre-fit is
replaced by its half-period twin, a folded fit is never chosen, and if one fits about as well as the best
physical fit the lamp is rejected (the stripes are too smooth to tell the frequency).

Frequency and σ. σ_f is the larger of the Gauss–Newton σ (covariance s²·(JᵀJ)⁻¹ with s² the residual
variance) and a sandwich (Newey–West, Bartlett weights over half a stripe period) that accounts for
residuals being correlated model error rather than white noise. The model's own error (the response's
shape, the envelope trading with the frequency at few periods, sub-row edges at short exposures) is not
in either; a model-sensitivity term — the largest frequency shift when the next leaner and the next
richer model of the ladder are refitted from the same solution — is added in quadrature. f̂ and σ are reported on success and on rejection.

Decision (``decode_tone``), in order:

1. the rows must span at least ``min_periods`` (1.5) stripe periods: ``(f̂ + 2σ)·span·t_row ≥ 1.5``; a
   degenerate fit (σ infinite: the rows do not determine f) is rejected;
2. the nearest codebook tone must lie within ``tolerance`` (relative) of f̂, else "unknown tone";
3. f̂ must lie on that tone's side of the midpoint to the next-nearest tone by ``t·σ``, t the Student-t
   quantile at the two-sided 3σ level for the fit's degrees of freedom — a wrong id is worse than a
   rejection;
4. no rival fit at a clearly different frequency (> ½ period over the span) may fit within a likelihood
   ratio ``LR_MIN`` (ΔRSS / s² < 9), unless it maps to the same tone;
5. the score ``√R²_adj`` must reach ``min_score``: the adjusted R² of the stripe model over an
   envelope-only polynomial of the same flexibility (no constant-amplitude assumption; the per-dof form
   keeps a flexible model on few rows from looking like a fit).

Rows are binned (≤ ``MAX_BINS`` bins, ≥ 6 bins per period at the top of the band) for the least squares;
the template is evaluated at every raw row and averaged per bin, so binning is exact for g (not for its
powers, whose within-bin variation is second order at ≥ 6 bins per period).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.fft
import scipy.stats
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import lapack

from app.algorithms.camera.results import BeaconReading

FloatArray = NDArray[np.float64]

#: fewest profile rows for any decision
MIN_ROWS = 8
#: fewest stripe periods over the lamp for a decision (brief: reject below 1.5)
MIN_PERIODS = 1.5
#: fewest residual degrees of freedom of the fit for a decision (rows − parameters)
MIN_DOF = 15
#: most row bins of the least squares (a 41 MP lamp of thousands of rows is binned)
MAX_BINS = 128
#: row bins of the coarse grid search
COARSE_BINS = 64
#: highest searched frequency: a stripe period of at least this many rows
MIN_ROWS_PER_PERIOD = 3.0
#: fewest bins per stripe period at the top of the band (binning keeps the ramps resolved)
BINS_PER_PERIOD = 6.0
#: the grid search covers ν = f·span ≤ this many periods
GRID_NU_MAX = 12.0
#: grid step in periods over the span: the basin of a square-wave fit is ≳ ½ period wide
GRID_NU_STEP = 0.2
#: grid phases per cycle
GRID_PHASES = 16
#: samples per cycle of the grid's template lookup table
TABLE_SIZE = 256
#: the grid is searched when the periodogram's best peak lies below this many periods over the span
GRID_SKIP_NU = 5.0
#: grid minima kept as starts (more on small lamps, where fits are cheap and basins narrow)
GRID_KEEP = 3
GRID_KEEP_SMALL = 5
#: starts refined (best by their starting cost), more on lamps of fewer than SMALL_BINS bins
N_STARTS = 2
N_STARTS_SMALL = 6
SMALL_BINS = 80
#: model of the grid (terms of c_0, c_1, c_2) and of the pre-fits
COARSE_SPEC = (2, 3, 1)
PRE_SPEC = (2, 3, 2)
#: the model ladder (terms of the polynomials c_0, c_1, c_2, …), leanest first, with the fewest bins each
#: is used from; the rungs either side of the chosen one give the model-sensitivity term of σ
MODEL_LADDER: tuple[tuple[int, tuple[int, ...]], ...] = (
    (0, (1, 3, 2)),
    (0, (1, 4, 2)),
    (24, (2, 4, 2)),
    (24, (2, 5, 3)),
    (40, (2, 7, 3)),
    (60, (2, 7, 5, 4, 3)),
    (100, (2, 9, 7, 5, 3)),
    (160, (2, 9, 7, 6, 4, 3)),
)
#: rungs of MODEL_LADDER used as the model: (fewest bins, rung index)
MODEL_CHOICE = ((100, 6), (60, 5), (40, 4), (24, 3), (0, 1))
#: Levenberg–Marquardt evaluations of the pre-fit, the full fit and the sensitivity refit
PRE_ITER = 4
FULL_ITER = 12
ALT_ITER = 6
#: periodogram oversampling and its Legendre envelope terms
FFT_OVERSAMPLE = 8
FFT_BASIS = 3
#: exposure starts (cycles f·T_exp) when the exposure is not given
EXPOSURE_GRID_CYCLES = (0.15, 0.4, 0.65, 0.9)
#: two-sided tail of the id decision (3 σ of a normal)
TWO_SIDED_P = 0.0027
#: likelihood-ratio margin ΔRSS / s² below which a rival frequency fits "as well" (≈ 3 σ)
LR_MIN = 9.0
#: a fit whose response folds back over more than this amplitude-weighted fraction of rows is non-physical
MAX_FOLDED = 0.2
#: fits closer than this many periods over the span are the same solution
RIVAL_NU = 0.5
#: rivals with a pre-fit residual sum above this multiple of the lead's are not refined
RIVAL_COST_RATIO = 2.0
#: below this many periods over the span the full model is also started ± a fraction of a period away
FEW_PERIODS = 3.0
FEW_PERIODS_OFFSETS = (-0.3, -0.15, 0.15, 0.3)


@dataclass(frozen=True)
class _Rows:
    """The profile binned and whitened (×√rows per bin) for least squares."""

    y: FloatArray  #: (n,) √c_b · bin mean
    sw: FloatArray  #: (n,) √c_b
    starts: NDArray[np.intp]  #: (n,) first raw row of each bin
    counts: FloatArray  #: (n,) raw rows per bin c_b
    t_raw_s: FloatArray  #: (m,) raw rows' exposure starts, relative to the span's centre (s)
    t_bin_s: FloatArray  #: (n,) mean exposure start per bin (s)
    basis: FloatArray  #: (n, nq) whitened orthonormal Legendre basis over the span
    bin_index: NDArray[np.intp]  #: (n,) bin number from the first row
    bin_dt_s: float  #: bin width k·t_row (s)
    span_s: float  #: (last − first + 1)·t_row (s)
    k: int  #: rows per bin


@dataclass(frozen=True)
class _Fit:
    f_hz: float
    phase: float  #: φ (cycles) at the span's centre
    exposure_s: float
    cost: float  #: whitened residual sum of squares
    sigma_f_hz: float  #: max(sandwich, Gauss–Newton) 1-σ of f, Hz (inf if degenerate or not computed)
    dof: int
    folded: float  #: amplitude-weighted fraction of bins whose response folds back


def _bin_rows(profile: FloatArray, rows: FloatArray, row_time_s: float, k: int, nq: int) -> _Rows:
    """Bins of k rows (rows increasing), their whitened means and an nq-term Legendre basis."""
    rel = rows - rows[0]
    b = np.floor(rel / k + 1e-9).astype(np.intp)
    starts = np.flatnonzero(np.concatenate(([True], b[1:] != b[:-1])))
    uniq = b[starts]
    counts = np.diff(np.append(starts, b.size)).astype(np.float64)
    ybar = np.add.reduceat(profile, starts) / counts
    # t_r relative to the span's centre: f and φ decorrelate (docs/physics.md §1.1: t_r = t_0 + r·t_row)
    t_raw = (rows - 0.5 * (rows[0] + rows[-1])) * row_time_s
    t_bin = np.add.reduceat(t_raw, starts) / counts
    span_s = float(rows[-1] - rows[0] + 1.0) * row_time_s
    sw = np.sqrt(counts)
    nq = min(nq, uniq.size)
    # weighted least squares with weights c_b: whiten by √c_b, orthonormalise the Legendre columns
    v = np.polynomial.legendre.legvander(2.0 * t_bin / span_s, nq - 1) * sw[:, None]
    basis, _ = np.linalg.qr(v)
    return _Rows(sw * ybar, sw, starts, counts, t_raw, t_bin, basis, uniq, k * row_time_s, span_s, k)


def _spd_solve(h: FloatArray, b: FloatArray) -> FloatArray:
    """Solve h·x = b for symmetric positive semi-definite h (normal equations), ridge 1e-12·tr(h)/n."""
    h = h.copy()
    h.flat[:: h.shape[0] + 1] += 1e-12 * (np.trace(h) / h.shape[0]) + 1e-300
    _, x, info = lapack.dposv(h, b)
    if info != 0:
        x = np.linalg.lstsq(h, b, rcond=None)[0]
    return np.asarray(x, dtype=np.float64)


def _square_box(u0: FloatArray, c: FloatArray | float, duty: float) -> FloatArray:
    """g = (F(u0 + c) − F(u0)) / c with F(u) = ⌊u⌋·d + min(u − ⌊u⌋, d) (module docstring, §1.3)."""
    u1 = u0 + c
    f0 = np.floor(u0)
    f1 = np.floor(u1)
    return np.asarray(((f1 - f0) * duty + np.minimum(u1 - f1, duty) - np.minimum(u0 - f0, duty)) / c)


class _Model:
    """``y_r ≈ Σ_m c_m(r)·g_r^m`` with ``c_m`` of ``spec[m]`` Legendre terms (module docstring)."""

    def __init__(self, data: _Rows, duty: float, spec: tuple[int, ...], free_e: bool, exp_min_s: float):
        self.d = data
        self.duty = duty
        self.spec = tuple(min(s, data.basis.shape[1]) for s in spec)
        self.free_e = free_e
        self.exp_min_s = exp_min_s
        self.n_lin = sum(self.spec)
        # the design matrix's column (power m, Legendre term j), in the order of β
        self._col_power = np.concatenate([np.full(dm, m, dtype=np.intp) for m, dm in enumerate(self.spec)])
        self._col_term = np.concatenate([np.arange(dm, dtype=np.intp) for dm in self.spec])
        self._m_factor = np.arange(1, len(self.spec), dtype=np.float64)

    def template(
        self, f: float, phase: float, e_s: float, grad: bool
    ) -> tuple[FloatArray, FloatArray | None]:
        """g per bin, shape (n,), and (if grad) ∂g/∂(f, φ[, T_exp]) per bin, shape (2 or 3, n)."""
        d = self.d
        t = d.t_raw_s
        c = f * e_s
        u0 = f * t + phase
        u1 = u0 + c
        fl0 = np.floor(u0)
        fl1 = np.floor(u1)
        fr0 = u0 - fl0
        fr1 = u1 - fl1
        duty = self.duty
        # module docstring: g = (F(u + c) − F(u)) / c, exact at every raw row, then averaged per bin
        g_raw = ((fl1 - fl0) * duty + np.minimum(fr1, duty) - np.minimum(fr0, duty)) / c
        binned = d.y.size != t.size
        g = np.add.reduceat(g_raw, d.starts) / d.counts if binned else g_raw
        if not grad:
            return g, None
        s0 = fr0 < duty
        s1 = fr1 < duty
        ds = (s1.astype(np.float64) - s0) / c
        # ∂g/∂φ = (s(u1) − s(u0))/c; ∂g/∂f = (s(u1)(t + E) − s(u0) t − g E)/c; ∂g/∂E = (s(u1) − g)/E
        rows = [ds * t + (s1 - g_raw) * (e_s / c), ds]
        if self.free_e:
            rows.append((s1 - g_raw) / e_s)
        raw = np.stack(rows)
        if not binned:
            return g, raw
        return g, np.add.reduceat(raw, d.starts, axis=1) / d.counts

    def columns(self, g: FloatArray) -> FloatArray:
        """Whitened design matrix [P_{<D0}, P_{<D1}·g, P_{<D2}·g², …], shape (n, Σ D_m)."""
        # column (m, j) = g^m · P_j: one gather of the powers of g and of the basis, one product
        powers = np.vander(np.clip(g, 0.0, 1.0), len(self.spec), increasing=True)
        return np.asarray(powers[:, self._col_power] * self.d.basis[:, self._col_term])

    def slope(self, coef: FloatArray, g: FloatArray) -> FloatArray:
        """∂H_r/∂g (whitened) at each bin's g: Σ_m m·g^(m−1)·c_m(r), shape (n,)."""
        # c_m(r) for every m at once, then Σ_m m·g^(m−1)·c_m
        cm = self._coef_matrix(coef)  # (n, M)
        dpow = np.vander(np.clip(g, 0.0, 1.0), len(self.spec) - 1, increasing=True) * self._m_factor
        return np.asarray(np.einsum("nm,nm->n", dpow, cm[:, 1:]))

    def _coef_matrix(self, coef: FloatArray) -> FloatArray:
        """c_m(r) per bin and power, shape (n, M): the basis times β scattered into a (nq, M) matrix."""
        beta = np.zeros((self.d.basis.shape[1], len(self.spec)))
        beta[self._col_term, self._col_power] = coef
        return np.asarray(self.d.basis @ beta)

    def solve(self, g: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, float]:
        """Linear least squares for β at a template g: (X, β, residual, residual sum)."""
        x = self.columns(g)
        coef = _spd_solve(x.T @ x, x.T @ self.d.y)
        r = self.d.y - x @ coef
        return x, coef, r, float(r @ r)

    def cost(self, f: float, phase: float, e_s: float) -> float:
        return self.solve(self.template(f, phase, e_s, False)[0])[3]

    def _jac(self, theta: FloatArray) -> tuple[FloatArray, FloatArray, float, FloatArray, FloatArray]:
        g, gr = self.template(float(theta[0]), float(theta[1]), float(theta[2]), True)
        assert gr is not None
        x, coef, r, cost = self.solve(g)
        # ∂y/∂θ = (∂H_r/∂g)·∂g/∂θ for the nonlinear parameters, X for the linear ones
        jn = gr.T * self.slope(coef, g)[:, None]
        return np.concatenate([jn, x], axis=1), r, cost, g, coef

    def refine(self, f0: float, ph0: float, e0: float, max_iter: int, with_sigma: bool, fold: bool) -> _Fit:
        """Levenberg–Marquardt on (f, φ[, T_exp]) with β re-solved at every step (variable projection)."""
        d = self.d
        theta = np.array([f0, ph0, max(e0, self.exp_min_s)])
        nfree = 3 if self.free_e else 2
        dof = d.y.size - nfree - self.n_lin
        j, r, cost, g, coef = self._jac(theta)
        lam = 1e-4
        # at most a quarter period of drift across the span per step: stay in the starting basin
        lim = 0.25 / d.span_s
        fresh = True
        h = gvec = scale = np.zeros(0)
        for _ in range(max_iter):
            if fresh:
                scale = np.linalg.norm(j, axis=0)
                scale[scale == 0] = 1.0
                js = j / scale
                h = js.T @ js
                gvec = js.T @ r
            # damped normal equations on unit-norm columns: (JᵀJ + λI) δ = Jᵀr
            step = _spd_solve(h + (lam + 1e-10) * np.eye(h.shape[0]), gvec) / scale
            dth = np.zeros(3)
            dth[:nfree] = step[:nfree]
            if abs(dth[0]) > lim:
                dth *= lim / abs(dth[0])
            if abs(dth[0]) * d.span_s < 1e-4 and abs(dth[1]) < 1e-4:
                break
            trial = theta + dth
            trial[2] = max(trial[2], self.exp_min_s)
            jt, rt, ct, gt, coeft = self._jac(trial)
            # a change of the residual sum below 0.01·s² moves the fit by ~0.1 σ: converged (the cost has
            # kinks where a stripe edge crosses a row, so Gauss–Newton steps do not shrink to zero there)
            tol = 0.01 * cost / max(dof, 1)
            if ct <= cost * (1.0 + 1e-12):
                done = cost - ct < tol
                theta, j, r, cost, g, coef = trial, jt, rt, ct, gt, coeft
                lam = max(lam / 10.0, 1e-8)
                fresh = True
                if done:
                    break
            else:
                if ct - cost < tol:
                    break
                lam *= 10.0
                fresh = False
        # a known exposure is not a parameter of the fit: its column stays out of f's covariance
        j_free = j if self.free_e else np.delete(j, 2, axis=1)
        sig = (
            _sigma_f(j_free, r, cost, dof, float(theta[0]), d.bin_dt_s, d.span_s) if with_sigma else math.inf
        )
        folded = self.folded(coef, g) if fold else 0.0
        return _Fit(float(theta[0]), float(theta[1] % 1.0), float(theta[2]), cost, sig, dof, folded)

    def folded_at(self, f: float, phase: float, e_s: float) -> float:
        """:meth:`folded` of this model's least-squares response at (f, φ, T_exp)."""
        g, _ = self.template(f, phase, e_s, False)
        return self.folded(self.solve(g)[1], g)

    def folded(self, coef: FloatArray, g: FloatArray) -> float:
        """Amplitude-weighted fraction of bins whose H_r folds back (by > 30 %) over the template's values.

        H_r is evaluated at the template's own 9 quantiles (0, ⅛, …, 1), not on an even grid over its
        range: a sharp, short-exposure template takes two levels almost only, and the least-squares response
        is unconstrained between them (it may bend anywhere there without any row seeing it). On the
        realistic tone set, an even grid rejected lamps at 0.06–0.5 period exposures whose fits sat within
        1 Hz of their tone ("no monotone response"); a sub-harmonic fit that folds does so over template
        values its rows do take (a blurred template), which the quantiles keep.
        """
        cm = self._coef_matrix(coef)
        # H_r(v) = Σ_m v^m c_m(r) at the 9 quantiles of the template values v (clipped to [0, 1])
        # inverted_cdf: each level is a value some bin takes (an interpolated quantile of a two-level template
        # would fall between its levels, where no row constrains H)
        quantiles = np.quantile(np.clip(g, 0.0, 1.0), np.linspace(0.0, 1.0, 9), method="inverted_cdf")
        levels = np.vander(quantiles, len(self.spec), increasing=True) @ cm.T
        top, bottom = levels.max(axis=0), levels.min(axis=0)
        amp = np.maximum(top - bottom, 1e-300)
        fold = np.maximum(top - levels[-1], levels[0] - bottom) / amp
        return float(np.sum(amp * (fold > 0.3)) / np.sum(amp))


#: f's Jacobian column keeping less than this share outside the other columns' span is the sharp-edge case
#: of :func:`_sigma_f` (the response absorbs sub-bin edge shifts; measured 3e-6–1e-5 on realistic frames at
#: exposures of 0.07–0.17 period, against ≥ 1e-2 for fits whose edges span several bins)
SHARP_EDGE_INFO = 1e-4
#: ... and only with at least this many stripe edges (2 periods): with fewer, the envelope trading with the
#: frequency is a real ambiguity that the edge count must not hide. At 6 edges (3 periods) the realistic
#: tone hall lost lamps of 2.5–2.9 periods at 30–50 µs exposures whose fits were within 1 Hz of their
#: 1 kHz tone ("degenerate fit"); at 4 they are read, with no wrong id in 536 realistic lamps (seed 20261221)
SHARP_EDGE_MIN_EDGES = 4.0


def _sigma_f(
    j: FloatArray, r: FloatArray, cost: float, dof: int, f_hz: float, bin_dt_s: float, span_s: float
) -> float:
    """1-σ of f (Hz): max of the Gauss–Newton σ (scaled by s² = RSS/dof) and a Newey–West sandwich.

    Both come from f's influence row a = j_f⊥ / ‖j_f⊥‖², j_f⊥ the part of f's Jacobian column that the
    other columns do not span (the f row of (JᵀJ)⁻¹Jᵀ): Var_GN = s²·‖a‖², Var_HAC = Σ_l w_l Σ_b a_b r_b
    a_(b+l) r_(b+l). The other columns may be collinear among themselves (a sharp, clipped square wave takes
    two levels only, so its g and g² response columns coincide) without touching f.

    When f's column lies in their span, the stripe edges are sharper than a bin: only the bins an edge
    crosses see ∂g/∂f and ∂g/∂φ, and the response's free shape at the intermediate levels of those few bins
    can mimic any sub-bin shift of the edges. The edges are then still located to their bin: with
    n_e = 2·f·span edges each known to ±½ bin (σ_t = Δt_bin/√12), the least-squares slope of edge time
    against edge number gives σ(T/2) = σ_t·√(12 / (n_e (n_e² − 1))) and σ_f = 2 f² σ(T/2) — the
    resolution of a sharp square wave sampled by rows, which is what the fit falls back to — and the
    floor of the σ in every case (a near-binary profile fits its rows almost exactly, so the residual alone
    cannot show how far the edges may move inside their rows).
    """
    scale = np.linalg.norm(j, axis=0)
    if dof < 1 or not scale[0] > 0:
        return math.inf
    jf = j[:, 0] / scale[0]
    others = j[:, 1:] / np.where(scale[1:] > 0, scale[1:], 1.0)
    u, sv, _ = np.linalg.svd(others, full_matrices=False)
    # rank of the other columns: singular values above 1e-7 of the largest (JᵀJ's 1e-14 condition)
    basis = u[:, sv > 1e-7 * sv[0]] if sv.size and sv[0] > 0 else u[:, :0]
    jf_perp = jf - basis @ (basis.T @ jf)
    info = float(jf_perp @ jf_perp)  # ∈ [0, 1]: the share of f's column no other parameter can mimic
    n_edges = 2.0 * f_hz * span_s
    sig_edges = 0.0
    if n_edges >= 3.0:
        sigma_t = bin_dt_s / math.sqrt(12.0)
        sig_edges = 2.0 * f_hz * f_hz * sigma_t * math.sqrt(12.0 / (n_edges * (n_edges**2 - 1.0)))
    if info < SHARP_EDGE_INFO and n_edges >= SHARP_EDGE_MIN_EDGES:
        return sig_edges
    if not info > 1e-12:
        return math.inf
    a = jf_perp / info / scale[0]  # f's influence row, Hz per unit of y
    # Gauss–Newton: Var = s²·‖a‖², s² = RSS / dof
    sig_gn = math.sqrt(float(a @ a) * cost / dof)
    # sandwich with Bartlett weights w_l = 1 − l/(L+1), L = half a stripe period: model error is correlated
    # along the rows, which s²·(JᵀJ)⁻¹ ignores
    lag = max(1, round(0.5 / (f_hz * bin_dt_s)))
    ar = a * r * math.sqrt(r.size / dof)
    var_hac = float(ar @ ar)
    for lag_i in range(1, min(lag, ar.size - 1) + 1):
        var_hac += 2.0 * (1.0 - lag_i / (lag + 1.0)) * float(ar[lag_i:] @ ar[:-lag_i])
    # the row grid's resolution of the edges is a floor: a near-binary profile fits its own rows almost
    # exactly, so the residual-based σ alone came out 0.1–0.5 Hz for errors of 1–2 Hz (test_decode_tone)
    return max(math.sqrt(max(var_hac, 0.0)), sig_gn, sig_edges)


def _grid_candidates(
    data: _Rows, f_lo: float, f_hi: float, exposure_s: float | None, duty: float, row_time_s: float
) -> list[tuple[float, float, float, float]]:
    """The coarse model on a (ν, φ[, T_exp]) grid: the local minima over ν, [(cost, f, φ, T_exp)], best first.

    With the baseline Q_b projected out, the least-squares reduction of the stripe columns
    Z = [P_i·g (i < 3), P_0·g²] is ``rhsᵀ S⁻¹ rhs`` with ``S = ZᵀZ − (Q_bᵀZ)ᵀ(Q_bᵀZ)`` and ``rhs = Zᵀy⊥``;
    every entry is a sum over bins of a power of g times a fixed product of basis columns, so all grid
    points are done with four matrix products ``G^p @ W_p``.
    """
    nu = np.arange(f_lo * data.span_s, f_hi * data.span_s + 1e-9, GRID_NU_STEP)
    if nu.size == 0:
        return []
    f = nu / data.span_s
    e_extra = (data.k - 1) * row_time_s
    if exposure_s is None:
        e_s = np.asarray(EXPOSURE_GRID_CYCLES)[None, :] / f[:, None]
    else:
        e_s = np.full((f.size, 1), float(exposure_s))
    ne = e_s.shape[1]
    # one box of T_exp + (k − 1)·t_row from the bin's first row stands in for its k rows' windows (§1.3)
    c = np.maximum(f[:, None] * (e_s + e_extra), 1e-3)
    t_start = data.t_bin_s - 0.5 * e_extra
    n = t_start.size
    # g over one cycle for each (f, T_exp), looked up at the row phase + the grid phase
    table = _square_box(np.arange(TABLE_SIZE)[None, None, :] / TABLE_SIZE, c[:, :, None], duty)
    base_idx = np.floor((f[:, None] * t_start[None, :]) % 1.0 * TABLE_SIZE).astype(np.intp)
    ph_idx = (np.arange(GRID_PHASES) * TABLE_SIZE) // GRID_PHASES
    idx = (base_idx[:, None, :] + ph_idx[None, :, None]) % TABLE_SIZE
    g = np.take_along_axis(table[:, :, None, :], idx[:, None, :, :], axis=3).reshape(-1, n)
    qb, qe, qk = COARSE_SPEC
    q = data.basis
    qbase = q[:, :qb]
    yperp = data.y - qbase @ (qbase.T @ data.y)
    base = float(yperp @ yperp)
    cols = [(1, i) for i in range(qe)] + [(2, i) for i in range(qk)]
    m = len(cols)
    powers = {1: g, 2: g * g}
    powers[3] = powers[2] * g
    powers[4] = powers[2] * powers[2]
    zz = np.empty((g.shape[0], m, m))
    by_power: dict[int, list[tuple[int, int, FloatArray]]] = {}
    for a, (pa, ia) in enumerate(cols):
        for b_, (pb, ib) in enumerate(cols[a:], start=a):
            by_power.setdefault(pa + pb, []).append((a, b_, q[:, ia] * q[:, ib]))
    for p, items in by_power.items():
        vals = powers[p] @ np.stack([w for _, _, w in items], axis=1)
        for col, (a, b_, _) in enumerate(items):
            zz[:, a, b_] = vals[:, col]
            zz[:, b_, a] = vals[:, col]
    qz = np.empty((g.shape[0], qb, m))
    rhs = np.empty((g.shape[0], m))
    for a, (pa, ia) in enumerate(cols):
        w = np.stack([q[:, ia] * qbase[:, j] for j in range(qb)] + [q[:, ia] * yperp], axis=1)
        vals = powers[pa] @ w
        qz[:, :, a] = vals[:, :qb]
        rhs[:, a] = vals[:, qb]
    s = zz - np.swapaxes(qz, 1, 2) @ qz
    s[:, np.arange(m), np.arange(m)] += 1e-9 * np.trace(s, axis1=1, axis2=2)[:, None] + 1e-300
    sol = np.linalg.solve(s, rhs[:, :, None])[:, :, 0]
    cost = (base - np.einsum("ki,ki->k", rhs, sol)).reshape(f.size, ne * GRID_PHASES)
    j = np.argmin(cost, axis=1)
    cmin = cost[np.arange(f.size), j]
    out = []
    for i in range(f.size):
        left = cmin[i - 1] if i > 0 else np.inf
        right = cmin[i + 1] if i < f.size - 1 else np.inf
        if cmin[i] <= left and cmin[i] < right:
            ie, ip = divmod(int(j[i]), GRID_PHASES)
            out.append((float(cmin[i]), float(f[i]), float(ph_idx[ip]) / TABLE_SIZE, float(e_s[i, ie])))
    out.sort()
    return out


def _fft_candidates(
    data: _Rows, f_lo: float, f_hi: float, max_peaks: int
) -> list[tuple[float, float, float]]:
    """Envelope-periodogram peaks in [f_lo, f_hi]: [(−λ, f, α)], α the fundamental's phase (rad) at t = 0.

    y⊥ = the profile minus its Legendre trend; for each envelope term P_j, Z_j(f) = Σ_b y⊥_b P_j(b) e^{−2πi f τ_b}
    (one FFT, τ_b = b·k·t_row); the best sinusoid with a common envelope e(r) = Σ_j a_j P_j(r) has power
    λ_max of the 2×2 matrix R Rᵀ, R = [Re Z; −Im Z] (2 × q), and phase from its eigenvector.
    """
    q = data.basis[:, :FFT_BASIS]
    p_perp = data.y - q @ (q.T @ data.y)
    n_span = int(data.bin_index[-1]) + 1
    nfft = scipy.fft.next_fast_len(FFT_OVERSAMPLE * n_span)
    z = np.zeros((q.shape[1], nfft))
    z[:, data.bin_index] = (p_perp[:, None] * q).T
    spec = scipy.fft.rfft(z, axis=1)
    df = 1.0 / (nfft * data.bin_dt_s)
    m_lo = max(1, math.ceil(f_lo / df))
    m_hi = min(spec.shape[1] - 2, math.floor(f_hi / df))
    if m_hi <= m_lo:
        return []
    re = spec.real[:, m_lo - 1 : m_hi + 2]
    im = spec.imag[:, m_lo - 1 : m_hi + 2]
    a = np.sum(re * re, axis=0)
    c = np.sum(im * im, axis=0)
    b = np.sum(re * im, axis=0)
    # λ_max of [[a, b], [b, c]]
    lam = 0.5 * (a + c) + np.sqrt(0.25 * (a - c) ** 2 + b * b)
    inner = lam[1:-1]
    peaks = np.flatnonzero((inner >= lam[:-2]) & (inner > lam[2:])) + 1
    peaks = peaks[np.argsort(-lam[peaks])][:max_peaks]
    # the FFT's times τ_b = b·k·t_row; the bins' centred times are t_b = τ_b + shift
    shift = float(np.mean(data.t_bin_s - data.bin_index * data.bin_dt_s))
    out = []
    for i in peaks:
        den = lam[i - 1] - 2 * lam[i] + lam[i + 1]
        # parabolic peak: offset (λ₋ − λ₊) / (2 (λ₋ − 2λ₀ + λ₊)) bins
        off = 0.5 * (lam[i - 1] - lam[i + 1]) / den if den < 0 else 0.0
        f = (m_lo - 1 + i + off) * df
        rc, rs = re[:, i], -im[:, i]
        _, v = np.linalg.eigh(np.array([[rc @ rc, rc @ rs], [rc @ rs, rs @ rs]]))
        # e·cos(2π f τ − α) = e·cos(2π f t − (α + 2π f·shift))
        alpha = math.atan2(v[1, 1], v[0, 1])
        out.append((-float(lam[i]), f, alpha + 2 * math.pi * f * shift))
    return out


@lru_cache(maxsize=256)
def _z_for(dof: int) -> float:
    """Student-t quantile at the two-sided 3-σ level (p = 0.0027) for ``dof`` degrees of freedom."""
    return float(scipy.stats.t.ppf(1.0 - 0.5 * TWO_SIDED_P, max(dof, 1)))


def _ladder_for(n_bins: int) -> tuple[tuple[int, ...], list[tuple[int, ...]]]:
    """(model, neighbouring models for the sensitivity term) of ``MODEL_LADDER`` for ``n_bins`` bins."""
    rung = next(i for n_min, i in MODEL_CHOICE if n_bins >= n_min)
    neighbours = [
        MODEL_LADDER[j][1]
        for j in (rung - 1, rung + 1)
        if 0 <= j < len(MODEL_LADDER) and n_bins - sum(MODEL_LADDER[j][1]) - 3 >= MIN_DOF
    ]
    return MODEL_LADDER[rung][1], neighbours


def _check(
    profile_rows: ArrayLike,
    rows: ArrayLike,
    row_time_s: float,
    exposure_s: float | None,
    tones_hz: Sequence[float],
    tolerance: float,
    min_score: float,
    duty: float,
    min_periods: float,
    span_rows: float | None,
) -> tuple[FloatArray, FloatArray, list[float]]:
    y = np.asarray(profile_rows, dtype=np.float64)
    r = np.asarray(rows, dtype=np.float64)
    if y.ndim != 1 or r.shape != y.shape:
        raise ValueError(f"profile_rows and rows must be 1-D of one length, got {y.shape} and {r.shape}")
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(r))):
        raise ValueError("profile_rows and rows must be finite")
    if r.size > 1 and not np.all(np.diff(r) > 0):
        raise ValueError("rows must be strictly increasing")
    for name, val in (("row_time_s", row_time_s), ("min_periods", min_periods)):
        if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
            raise ValueError(f"{name} must be a positive finite number, got {val!r}")
    if exposure_s is not None and not (math.isfinite(exposure_s) and exposure_s >= 0):
        raise ValueError(f"exposure_s must be ≥ 0 or None, got {exposure_s!r}")
    if span_rows is not None and not (math.isfinite(span_rows) and span_rows > 0):
        raise ValueError(f"span_rows must be positive or None, got {span_rows!r}")
    if not 0.0 < tolerance < 0.5:
        raise ValueError(f"tolerance must be in (0, 0.5), got {tolerance}")
    if not 0.0 <= min_score <= 1.0:
        raise ValueError(f"min_score must be in [0, 1], got {min_score}")
    if not 0.0 < duty < 1.0:
        raise ValueError(f"duty must be in (0, 1), got {duty}")
    try:
        tones = sorted(float(t) for t in tones_hz)
    except (TypeError, ValueError):
        raise ValueError("tones_hz must be a sequence of frequencies (Hz)") from None
    if not tones or not all(math.isfinite(t) and t > 0 for t in tones):
        raise ValueError(f"tones_hz must be non-empty, positive and finite, got {tones_hz!r}")
    return y, r, tones


def decode_tone(
    profile_rows: ArrayLike,
    rows: ArrayLike,
    *,
    row_time_s: float,
    exposure_s: float | None,
    tones_hz: Sequence[float],
    tolerance: float = 0.04,
    min_score: float = 0.8,
    duty: float = 0.5,
    min_periods: float = MIN_PERIODS,
    span_rows: float | None = None,
) -> BeaconReading:
    """Identify a lamp's tone from its row profile, robust to a peaked envelope and to few periods.

    Parameters
    ----------
    profile_rows : array_like of shape (n,)
        Mean grey (any scale) of the lamp's pixels in each row, e.g. :func:`mask_mean_profile`.
    rows : array_like of shape (n,)
        The rows' indices (strictly increasing; gaps allowed), in rows of ``row_time_s``.
    row_time_s : float
        Rolling-shutter row time t_row (s).
    exposure_s : float or None
        Exposure T_exp (s); None fits it (starts at 0.15–0.9 cycles).
    tones_hz : sequence of float
        The venue's tone frequencies (Hz).
    tolerance : float
        Largest relative distance between the measured frequency and the codebook tone, in (0, 0.5).
    min_score : float
        Smallest accepted score √R²_adj, in [0, 1] (module docstring, decision 5).
    duty : float
        Duty cycle of the tones, in (0, 1).
    min_periods : float
        Fewest stripe periods over ``span_rows`` for a decision.
    span_rows : float, optional
        Rows the lamp covers (for the period count); default ``rows[-1] − rows[0] + 1``.

    Returns
    -------
    BeaconReading
        ``scheme`` "tone", ``value`` the codebook frequency (Hz) or None with ``reason``;
        ``frequency_hz`` and ``frequency_sigma_hz`` (1-σ, Hz) whenever a fit was made, accepted or not.

    Raises
    ------
    ValueError
        For malformed inputs (named in the message).
    """
    y, r, tones = _check(
        profile_rows,
        rows,
        row_time_s,
        exposure_s,
        tones_hz,
        tolerance,
        min_score,
        duty,
        min_periods,
        span_rows,
    )
    reading, _ = _decode(
        y, r, float(row_time_s), exposure_s, tones, tolerance, min_score, duty, min_periods, span_rows
    )
    return reading


def _decode(
    y: FloatArray,
    r: FloatArray,
    row_time_s: float,
    exposure_s: float | None,
    tones: list[float],
    tolerance: float,
    min_score: float,
    duty: float,
    min_periods: float,
    span_rows: float | None,
) -> tuple[BeaconReading, dict[str, object]]:
    """:func:`decode_tone` on checked inputs; also returns the fits (for diagnostics)."""
    diag: dict[str, object] = {}
    if y.size < MIN_ROWS:
        return BeaconReading("tone", None, 0.0, f"too few rows in the lamp ({y.size})"), diag
    if float(np.ptp(y)) <= 1e-9 * max(1.0, float(np.max(np.abs(y)))):
        return BeaconReading("tone", None, 0.0, "no stripes: the lamp is evenly lit"), diag
    span = float(r[-1] - r[0] + 1.0)
    span_lamp = span if span_rows is None else float(span_rows)
    span_s = span * row_time_s
    # band: ½ of the lowest tone (at least one period over the span) to 1.5× the highest (≥ 3 rows a period)
    f_lo = max(0.5 * tones[0], 1.0 / span_s)
    f_hi = min(1.5 * tones[-1], 1.0 / (MIN_ROWS_PER_PERIOD * row_time_s))
    if f_hi <= f_lo:
        return BeaconReading(
            "tone", None, 0.0, "no codebook tone fits between 1 period and 3 rows a period"
        ), diag
    k = max(1, min(math.ceil(span / MAX_BINS), math.floor(1.0 / (BINS_PER_PERIOD * f_hi * row_time_s))))
    data = _bin_rows(y, r, row_time_s, k, max(max(spec) for _, spec in MODEL_LADDER))
    exp_min_s = 0.3 * row_time_s
    starts: list[tuple[float, float, float]] = []
    peaks = _fft_candidates(data, f_lo, f_hi, 2)
    for _, f0, alpha in peaks:
        for cyc in EXPOSURE_GRID_CYCLES if exposure_s is None else (f0 * exposure_s,):
            # the fundamental of the box-filtered pulse peaks where f·t + φ + c/2 = d/2
            ph0 = duty / 2 - cyc / 2 - alpha / (2 * math.pi)
            starts += [(f0, ph0, cyc / f0), (f0, ph0 + 0.5, cyc / f0)]
    f_grid_hi = min(f_hi, GRID_NU_MAX / span_s)
    if f_grid_hi > f_lo and (not peaks or peaks[0][1] * span_s < GRID_SKIP_NU):
        kc = max(1, min(math.ceil(span / COARSE_BINS), math.floor(1.0 / (4.0 * f_grid_hi * row_time_s))))
        cdata = _bin_rows(y, r, row_time_s, kc, max(COARSE_SPEC))
        keep = GRID_KEEP if data.y.size >= SMALL_BINS else GRID_KEEP_SMALL
        for _, f0, ph0, e0 in _grid_candidates(cdata, f_lo, f_grid_hi, exposure_s, duty, row_time_s)[:keep]:
            starts += [(f0, ph0, e0), (f0, ph0 + 0.5, e0)]
    if not starts:
        return BeaconReading("tone", None, 0.0, "no stripe frequency found in the codebook's band"), diag
    free_e = exposure_s is None
    pre_model = _Model(data, duty, PRE_SPEC, free_e, exp_min_s)
    ranked = sorted((pre_model.cost(*s_), s_) for s_ in starts)
    pres: list[_Fit] = []
    for _, (f0, ph0, e0) in ranked[: N_STARTS if data.y.size >= SMALL_BINS else N_STARTS_SMALL]:
        pre = pre_model.refine(f0, ph0, e0, PRE_ITER, False, True)
        if pre.folded > MAX_FOLDED:
            # a falling response is the bright/dark-swapped solution: its physical twin is half a period away
            twin = pre_model.refine(pre.f_hz, pre.phase + 0.5, pre.exposure_s, PRE_ITER, False, True)
            if twin.folded <= MAX_FOLDED or twin.cost < pre.cost:
                pre = twin
        same = [
            i
            for i, o in enumerate(pres)
            if abs(pre.f_hz - o.f_hz) * span_s < 0.15 and abs(((pre.phase - o.phase + 0.5) % 1.0) - 0.5) < 0.1
        ]
        if not same:
            pres.append(pre)
        elif pre.cost < pres[same[0]].cost:
            pres[same[0]] = pre
    spec, alt_specs = _ladder_for(data.y.size)
    model = _Model(data, duty, spec, free_e, exp_min_s)
    # full fits: the best physical pre-fit and its strongest rival at a clearly different frequency
    physical = sorted((p for p in pres if p.folded <= MAX_FOLDED), key=lambda ft: ft.cost)
    lead = physical[0] if physical else min(pres, key=lambda ft: ft.cost)
    # a rival whose pre-fit residual is over RIVAL_COST_RATIO × the lead's cannot come within the likelihood
    # margin after refining (the full model lowers both): not refined
    rivals = sorted(
        (
            p
            for p in pres
            if abs(p.f_hz - lead.f_hz) * span_s > RIVAL_NU and p.cost < RIVAL_COST_RATIO * lead.cost
        ),
        key=lambda ft: ft.cost,
    )
    full_starts = [(p.f_hz, p.phase, p.exposure_s) for p in [lead, *rivals[:1]]]
    if lead.f_hz * span_s < FEW_PERIODS:
        # few periods: the pre-model's optimum can sit a fraction of a period off the full model's basin
        full_starts += [
            (lead.f_hz + dnu / span_s, lead.phase, lead.exposure_s) for dnu in FEW_PERIODS_OFFSETS
        ]
    fits: list[_Fit] = []
    for f0, ph0, e0 in full_starts:
        ft = model.refine(f0, ph0, e0, FULL_ITER, True, False)
        if any(abs(ft.f_hz - o.f_hz) * span_s < 0.05 and ft.cost >= o.cost for o in fits):
            continue
        # the fold test is the quadratic pre-model's at the fit's (f, φ, T_exp): the richer polynomial may
        # wiggle where a saturating response flattens without the response being folded
        fits.append(dataclasses.replace(ft, folded=pre_model.folded_at(ft.f_hz, ft.phase, ft.exposure_s)))
    diag.update(pres=pres, fits=fits, k=k, spec=spec)
    valid = sorted((ft for ft in fits if ft.folded <= MAX_FOLDED), key=lambda ft: ft.cost)
    if not valid:
        ft = fits[0]
        return (
            BeaconReading("tone", None, 0.0, "no monotone response fits the stripes", ft.f_hz, ft.sigma_f_hz),
            diag,
        )
    best = valid[0]
    f_est = best.f_hz
    # model sensitivity: the model's own error (shape of the response, envelope trading with the frequency at
    # few periods, sub-row edges of short exposures) is not in the residual covariance; its size is
    # estimated as the largest frequency shift when the neighbouring models are refitted from the same solution
    sig_model = 0.0
    for alt_spec in alt_specs:
        alt = _Model(data, duty, alt_spec, free_e, exp_min_s).refine(
            best.f_hz, best.phase, best.exposure_s, ALT_ITER, False, False
        )
        sig_model = max(sig_model, abs(alt.f_hz - best.f_hz))
    sig = math.hypot(best.sigma_f_hz, sig_model)
    # score: adjusted R² of the stripes over an envelope-only polynomial with the model's envelope terms
    qe = data.basis[:, : spec[1]]
    env_res = data.y - qe @ (qe.T @ data.y)
    env_cost = float(env_res @ env_res)
    env_dof = max(data.y.size - qe.shape[1], 1)
    r2 = 1.0 - (best.cost / max(best.dof, 1)) / (env_cost / env_dof) if env_cost > 0 else 0.0
    score = math.sqrt(max(r2, 0.0))
    diag.update(score=score, best=best, sigma_model_hz=sig_model)

    def reject(reason: str) -> tuple[BeaconReading, dict[str, object]]:
        return BeaconReading("tone", None, 0.0, reason, f_est, sig), diag

    # decision 1: enough periods inside the lamp (allowing 2 σ of the frequency)
    periods = f_est * span_lamp * row_time_s
    allowance = 2.0 * sig if math.isfinite(sig) else 0.0
    if (f_est + allowance) * span_lamp * row_time_s < min_periods:
        return reject(f"fewer than {min_periods:g} stripe periods inside the lamp ({periods:.2f})")
    if not math.isfinite(sig):
        return reject("the rows do not determine the stripe frequency (degenerate fit)")
    if best.dof < MIN_DOF:
        # the residual variance, the sandwich and the rival tests need more rows than parameters
        return reject(f"too few rows for the stripe model ({best.dof} degrees of freedom, {MIN_DOF} needed)")
    # decision 2: a codebook tone within the tolerance
    order = sorted(tones, key=lambda t: abs(t - f_est))
    nearest = order[0]
    if abs(nearest - f_est) > tolerance * nearest:
        return reject(f"stripe frequency {f_est:.0f} Hz matches no codebook tone within {tolerance:.0%}")
    # decision 3: clearly on the nearest tone's side of the midpoint to the next one (Student-t, 3 σ)
    if len(order) > 1:
        margin = 0.5 * (abs(order[1] - f_est) - abs(nearest - f_est))
        if not margin >= _z_for(best.dof) * sig:
            return reject(
                f"ambiguous: {f_est:.0f} ± {sig:.0f} Hz does not tell {nearest:.0f} from {order[1]:.0f} Hz"
            )
    # decision 4: no rival frequency that fits as well (or a folded response that does)
    s2 = best.cost / max(best.dof, 1)
    for other in fits:
        if (
            other is best
            or abs(other.f_hz - f_est) * span_s <= RIVAL_NU
            or (other.cost - best.cost) / s2 >= LR_MIN
        ):
            continue
        if other.folded > MAX_FOLDED:
            return reject(f"stripes too smooth: a folded response at {other.f_hz:.0f} Hz fits as well")
        near_o = min(tones, key=lambda t: abs(t - other.f_hz))
        if near_o != nearest or abs(near_o - other.f_hz) > tolerance * near_o:
            return reject(f"ambiguous: {f_est:.0f} Hz and {other.f_hz:.0f} Hz fit the stripes equally well")
    # decision 5: the stripes explain the profile beyond a smooth envelope
    if score < min_score:
        return reject(f"the stripes do not fit a square wave (score {score:.2f})")
    # confidence: the score times the closeness to the tone (1 at the tone, 0 at the tolerance edge)
    conf = score * (1.0 - abs(nearest - f_est) / (tolerance * nearest))
    return BeaconReading("tone", round(nearest), float(conf), None, f_est, sig), diag
