"""Calibrating a phone camera from photos: rolling-shutter row time and exposure, intrinsics.

**Row time from a known beacon.** A rolling-shutter row ``k`` integrates the LED's drive signal over its
exposure window (docs/physics.md §1.1): with the window centred at ``c_k = φ + s·(v_k − v_mid)·t_row``
(``v_k`` the image row, ``s = ±1`` the readout direction, ``φ`` the lamp's unknown phase),

    I_k = a(v_k) · W(c_k; T_exp) + b(v_k),   W(c; T) = (1/T) ∫_{c−T/2}^{c+T/2} s(t) dt,

a box filter of width ``T_exp`` (§1.3) sampled once per row. ``a`` and ``b`` are low-order polynomial
envelopes in ``v`` (the disc's rim darkening and the ceiling around it). For a tone of frequency ``f`` the
stripes repeat every ``p = 1/(f·t_row)`` rows (§1.1), so the fit is a square-wave fit of ``p`` with an
envelope, ``t_row = 1/(f·p)``; for a Manchester id with a known slot time the same model is the
box-filtered slot pattern. Each lamp is fitted in two stages:

1. **coarse**: a grid over every row time the lamp can resolve (within
   :data:`~app.algorithms.camera.limits.ROW_TIME_RANGE_US`), fine enough that the pattern drifts by at
   most a quarter of its shortest run across the lamp. For each grid value the detrended row profile is
   folded onto the beacon period and correlated with the box-filtered pattern at every phase at once
   (an FFT over phase bins); the normalised correlation is Pearson's ρ;
2. **refine**: the best few grid peaks are refined by least squares on the full model — row time, phase
   and exposure jointly, the envelopes solved linearly at each step (variable projection). Rows whose
   pixels saturate are censored: there the model only has to reach the observed level (a clipped pixel
   is a lower bound of the linear signal).

A fit's σ comes from its Jacobian (``s²·(JᵀJ)⁻¹``), inflated for the residuals' lag-1 autocorrelation
(model misfit is smooth, not white). Frames are combined by inverse-variance weighting; the σ of the
mean is scaled by the Birge ratio ``√(χ²/(n−1))`` when the frames scatter more than their σ say.

**Intrinsics from chessboards** (Zhang's method as OpenCV implements it): ``cv2.findChessboardCorners`` +
``cv2.cornerSubPix`` per photo, then ``cv2.calibrateCameraExtended``, whose ``stdDeviationsIntrinsics``
are the σ of ``fx, fy, cx, cy`` and the distortion; the RMS reprojection error says how well the model
fits. docs/physics.md §3.1 (pinhole + Brown–Conrady distortion).

Pure: numpy, scipy and OpenCV only; frames are 8-bit grey with stripes along rows (the caller turns a
column-readout sensor's frames first).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.signal import find_peaks

from app.algorithms.beacons.waveform import SCHEMES, BeaconWaveform, waveform_for_beacon
from app.algorithms.camera.detect import detect_leds
from app.algorithms.camera.limits import EXPOSURE_RANGE_US, ROW_TIME_RANGE_US
from app.algorithms.camera.results import LedBlob
from app.algorithms.camera.stripes import cyclic_runs_from_slots, mask_mean_profile

FloatArray = NDArray[np.float64]

#: physical row-time range (s): the same bounds as a camera profile's ``row_time_us``
ROW_TIME_RANGE_S = (ROW_TIME_RANGE_US[0] * 1e-6, ROW_TIME_RANGE_US[1] * 1e-6)
#: physical exposure range (s): the same bounds as a camera profile's ``exposure_us``
EXPOSURE_RANGE_S = (EXPOSURE_RANGE_US[0] * 1e-6, EXPOSURE_RANGE_US[1] * 1e-6)
#: the shortest run of the pattern must span at least one row: a tone's period ≥ 2 rows (Nyquist);
#: a longer row time aliases the stripes onto a false period
MIN_ROWS_PER_RUN = 1.0
#: a lamp must show this much of the pattern (in shortest runs) for its row time to be measurable;
#: a tone: 1.5 periods = 3 half-periods, a Manchester id: 12 slots (several transitions of each kind)
MIN_VISIBLE_RUNS_MANCHESTER = 12.0
MIN_VISIBLE_PERIODS_TONE = 1.5
#: rows a lamp's profile needs (chords ≥ :data:`PROFILE_MIN_CHORD` of the widest) to be fitted at all
MIN_PROFILE_ROWS = 24
#: rows whose eroded chord is shorter than this fraction of the widest are left out (the rim is dimmed
#: by blur there and holds few pixels)
PROFILE_MIN_CHORD = 0.4
#: a row is censored (saturated) when at least this fraction of its lamp pixels sit at the frame's top
#: level (≥ :data:`SATURATED_DN`)
SATURATED_ROW_FRACTION = 0.3
SATURATED_DN = 250
#: degree of the gain and offset envelopes a(v), b(v) (Legendre polynomials over the lamp's rows)
ENVELOPE_DEGREE = 2
#: coarse-grid step: the pattern may drift by this fraction of its shortest run across the lamp
GRID_DRIFT_RUNS = 0.25
#: grid peaks refined by least squares per lamp, each first on a finer grid of this many points over ± one step
CANDIDATE_PEAKS = 4
CANDIDATE_MIN_RHO_RATIO = 0.5
FINE_GRID = 33
#: exposures (log-spaced over the physical range) and phases (across ± one coarse phase bin) tried
#: before the joint refinement of each candidate
EXPOSURE_GRID = 16
PHASE_GRID = 9
REFINE_STARTS = 3
#: a lamp's fit must explain this fraction of the profile's variance (R²) to be used
MIN_R_SQUARED = 0.8
#: a lamp's fit whose row-time σ exceeds this fraction of the row time is not used
MAX_RELATIVE_SIGMA = 0.02
#: at most this many of a frame's largest lamps are fitted; the largest that fits is used, unless another
#: fits at a different row time (the frame is then ambiguous)
MAX_LAMPS_PER_FRAME = 3
#: a frame whose row time lies more than this many σ from the others' median is set aside (n ≥ 3)
OUTLIER_SIGMAS = 5.0
#: systematic floor of the exposure estimate, as a fraction of it: the box-filter model ignores the
#: sensor's reset/transfer timing and bloom; used only for the consistency verdict
EXPOSURE_MODEL_FLOOR = 0.15
#: a given exposure is consistent with the estimate when they differ by at most this many σ
EXPOSURE_CHECK_SIGMAS = 3.0
#: exposures above this are not listed as aliases: rolling-shutter OCC fails beyond ~125 µs (Luxapose,
#: docs/physics.md §1.3 [V]); 1 ms is 8× that
MAX_OCC_EXPOSURE_S = 1e-3
#: at least this many usable chessboard views are needed (Zhang's method: ≥ 3 for five intrinsics)
MIN_CHESSBOARD_VIEWS = 3
#: chessboard detection runs on a copy whose long side is at most this many pixels (speed); the
#: corners are then refined at full resolution
DETECT_MAX_SIDE_PX = 1600


# ------------------------------------------------------------------------------------------------
# Beacons and results
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BeaconSpec:
    """A beacon as the service names it: scheme and value (id, or tone frequency in Hz), slot time.

    ``slot_time_s`` applies to the Manchester schemes (None: Paper A's 80 µs); a tone's slots follow
    from its frequency.
    """

    scheme: str
    value: int
    slot_time_s: float | None = None

    def waveform(self) -> BeaconWaveform:
        """The drive waveform (ValueError for an unknown scheme or an out-of-range value)."""
        if self.scheme not in SCHEMES:
            raise ValueError(f"scheme must be one of {SCHEMES}, got {self.scheme!r}")
        if self.scheme == "tone":
            if self.slot_time_s is not None:
                raise ValueError(
                    "a tone's slot time follows from its frequency; give slot_time_s only for ids"
                )
            return waveform_for_beacon("tone", self.value)
        if self.slot_time_s is None:
            return waveform_for_beacon(self.scheme, self.value)
        return waveform_for_beacon(self.scheme, self.value, slot_time_s=self.slot_time_s)


@dataclass(frozen=True)
class LampFit:
    """The row-time fit of one lamp in one frame.

    Attributes
    ----------
    row_time_s, row_time_sigma_s : float
        Fitted row time and its 1-σ (s).
    exposure_s, exposure_sigma_s : float
        Fitted exposure (box-filter width) and its 1-σ (s).
    stripe_period_rows : float
        The beacon period in rows, ``period_s / row_time_s`` (a tone: ``1/(f·t_row)``, §1.1).
    r_squared : float
        Fraction of the profile's variance the model explains (a censored row counts only where the
        model falls below it).
    rows : int
        Rows of the lamp profile fitted.
    censored_rows : int
        Of which saturated (fitted as lower bounds).
    reversed : bool
        The pattern runs bottom-to-top (the frame is upside down relative to the readout).
    centre_u_px, centre_v_px : float
        The lamp's centre in the frame.
    """

    row_time_s: float
    row_time_sigma_s: float
    exposure_s: float
    exposure_sigma_s: float
    stripe_period_rows: float
    r_squared: float
    rows: int
    censored_rows: int
    reversed: bool
    centre_u_px: float
    centre_v_px: float


@dataclass(frozen=True)
class FrameRowTime:
    """One frame's part in a row-time estimate: its lamp fit, or why it was not used."""

    index: int
    used: bool
    fit: LampFit | None = None
    reason: str | None = None


@dataclass(frozen=True)
class ExposureCheck:
    """A stated exposure against the one the stripes show.

    ``consistent`` when they differ by at most :data:`EXPOSURE_CHECK_SIGMAS` σ, the σ including the
    model's systematic floor :data:`EXPOSURE_MODEL_FLOOR`.
    """

    given_s: float
    estimate_s: float
    sigma_s: float
    consistent: bool
    detail: str


@dataclass(frozen=True)
class RowTimeEstimate:
    """Row time (and exposure) of a camera from frames of one known beacon.

    ``success`` False: ``reason`` says why and the numbers are None; ``frames`` always lists every
    frame with its fit or its reason.
    """

    success: bool
    reason: str | None
    row_time_s: float | None
    row_time_sigma_s: float | None
    exposure_s: float | None
    exposure_sigma_s: float | None
    exposure_check: ExposureCheck | None
    frames: tuple[FrameRowTime, ...]
    #: √(χ²/(n−1)) of the used frames about their weighted mean (None with one frame)
    birge_ratio: float | None = None
    #: other exposures the stripes cannot tell from ``exposure_s`` (n·P ± T), up to
    #: :data:`MAX_OCC_EXPOSURE_S`, increasing (s)
    exposure_aliases_s: tuple[float, ...] = ()

    @property
    def frames_used(self) -> int:
        return sum(1 for f in self.frames if f.used)


# ------------------------------------------------------------------------------------------------
# Row time
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Profile:
    """A lamp's row profile: centred rows, values, censored flags."""

    v_c: FloatArray  #: row minus the middle row, shape (n,)
    y: FloatArray  #: mean grey per row, shape (n,)
    censored: NDArray[np.bool_]  #: saturated rows, shape (n,)
    basis: FloatArray  #: Legendre envelope basis, shape (n, ENVELOPE_DEGREE + 1)

    @property
    def span_rows(self) -> float:
        return float(self.v_c[-1] - self.v_c[0])


def _lamp_profile(blob: LedBlob) -> _Profile | None:
    profile, rows = mask_mean_profile(blob, min_fraction=PROFILE_MIN_CHORD)
    if profile.size < MIN_PROFILE_ROWS:
        return None
    grey = np.asarray(blob.sub_image)
    mask = np.asarray(blob.mask, dtype=bool)
    top = int(grey[mask].max()) if mask.any() else 0
    censored = np.zeros(rows.size, dtype=bool)
    if top >= SATURATED_DN:
        at_top = (grey >= top - 2) & mask
        counts = np.maximum(mask[rows].sum(axis=1), 1)
        censored = at_top[rows].sum(axis=1) >= SATURATED_ROW_FRACTION * counts
    v = blob.bbox[1] + rows.astype(float)
    v_mid = 0.5 * (v[0] + v[-1])
    half = max(0.5 * (v[-1] - v[0]), 1.0)
    # envelope basis: Legendre polynomials P_0..P_d of the row scaled to [−1, 1]
    basis = np.polynomial.legendre.legvander((v - v_mid) / half, ENVELOPE_DEGREE)
    return _Profile(v - v_mid, profile.astype(float), censored, basis)


def _shortest_run_s(waveform: BeaconWaveform) -> float:
    return min(n for _, n in cyclic_runs_from_slots(waveform.slots)) * waveform.slot_time_s


def _row_time_range(
    profile: _Profile, waveform: BeaconWaveform, is_tone: bool, guess_s: float | None
) -> tuple[float, float]:
    """The row times this lamp can resolve: enough pattern in view, no aliasing, within the physical range."""
    run_s = _shortest_run_s(waveform)
    span = max(profile.span_rows, 1.0)
    visible_s = (
        MIN_VISIBLE_PERIODS_TONE * waveform.period_s if is_tone else MIN_VISIBLE_RUNS_MANCHESTER * run_s
    )
    # the lamp's rows span span·t_row of time: at least visible_s; a run spans run_s/t_row ≥ 1 row
    lo = max(ROW_TIME_RANGE_S[0], visible_s / span)
    hi = min(ROW_TIME_RANGE_S[1], run_s / MIN_ROWS_PER_RUN)
    if guess_s is not None:
        lo, hi = max(lo, guess_s / 1.5), min(hi, guess_s * 1.5)
    return lo, hi


def _template(waveform: BeaconWaveform, exposure_s: float, n_bins: int) -> FloatArray:
    """The box-filtered pattern W(c; T) at the centres of ``n_bins`` phase bins over one period."""
    delta = waveform.period_s / n_bins
    centres = (np.arange(n_bins) + 0.5) * delta
    # §1.3: a row integrates the waveform over its exposure window [c − T/2, c + T/2]
    return waveform.mean_level(centres - exposure_s / 2, centres + exposure_s / 2)


def _phase_bins(waveform: BeaconWaveform) -> int:
    """Phase bins per period of the coarse scan: 8 per slot (at least 32)."""
    return max(32, 8 * waveform.n_slots)


def _coarse_scan(
    profile: _Profile, waveform: BeaconWaveform, grid_s: FloatArray, exposure_s: float, direction: int
) -> tuple[FloatArray, FloatArray]:
    """Pearson ρ of the folded profile with the template, best phase, for every grid row time.

    Returns
    -------
    rho : ndarray of shape (J,)
    phase_s : ndarray of shape (J,)
        The window-centre time of the middle row at the best shift.
    """
    n_bins = _phase_bins(waveform)
    period = waveform.period_s
    delta = period / n_bins
    W = _template(waveform, exposure_s, n_bins)
    Wf = np.fft.rfft(W)
    W2f = np.fft.rfft(W * W)
    # detrend: the envelope's offset and slope are not the pattern
    trend = profile.basis @ np.linalg.lstsq(profile.basis, profile.y, rcond=None)[0]
    z = profile.y - trend
    zz = float(z @ z)
    n = z.size
    rho = np.zeros(grid_s.size)
    phase = np.zeros(grid_s.size)
    chunk = max(1, 2_000_000 // max(n, 1))
    for start in range(0, grid_s.size, chunk):
        t = grid_s[start : start + chunk]
        # §1.1: the middle-relative time of row k is s·v_k·t_row; fold it onto one period
        tau = np.mod(direction * profile.v_c[None, :] * t[:, None], period)
        bins = np.minimum((tau / delta).astype(np.int64), n_bins - 1)
        flat = bins + n_bins * np.arange(t.size)[:, None]
        h = np.bincount(
            flat.ravel(), weights=np.broadcast_to(z, bins.shape).ravel(), minlength=t.size * n_bins
        )
        counts = np.bincount(flat.ravel(), minlength=t.size * n_bins).astype(float)
        H = np.fft.rfft(h.reshape(t.size, n_bins), axis=1)
        C = np.fft.rfft(counts.reshape(t.size, n_bins), axis=1)
        # circular cross-correlation over phase shifts j: Σ_m h_m W_{m+j} = IFFT(conj(H)·FFT(W))_j
        cov = np.fft.irfft(np.conj(H) * Wf, n=n_bins, axis=1)
        sum_w = np.fft.irfft(np.conj(C) * Wf, n=n_bins, axis=1)
        sum_w2 = np.fft.irfft(np.conj(C) * W2f, n=n_bins, axis=1)
        var_w = sum_w2 - sum_w * sum_w / n
        with np.errstate(invalid="ignore", divide="ignore"):
            r = np.where(var_w > 1e-12 * n, cov / np.sqrt(zz * np.maximum(var_w, 1e-300)), 0.0)
        best = np.argmax(r, axis=1)
        rho[start : start + t.size] = r[np.arange(t.size), best]
        # a row folded into bin m is modelled by W at bin m + j: the window centre is shifted by j·δ
        phase[start : start + t.size] = best * delta
    return rho, phase


@dataclass(frozen=True)
class _Solution:
    rss: float
    residuals: FloatArray
    coefficients: FloatArray


def _solve_envelopes(
    profile: _Profile,
    waveform: BeaconWaveform,
    row_time_s: float,
    phase_s: float,
    exposure_s: float,
    direction: int,
) -> _Solution:
    """Variable projection: for fixed (t_row, φ, T) the envelopes a(v), b(v) are linear least squares."""
    # §1.1 with the window centred: c_k = φ + s·(v_k − v_mid)·t_row, window [c_k − T/2, c_k + T/2]
    centre = phase_s + direction * profile.v_c * row_time_s
    level = waveform.mean_level(centre - exposure_s / 2, centre + exposure_s / 2)
    # I_k = a(v_k)·W_k + b(v_k), a and b Legendre series (the envelope)
    design = np.hstack([profile.basis * level[:, None], profile.basis])
    free = ~profile.censored
    coefficients = np.asarray(np.linalg.lstsq(design[free], profile.y[free], rcond=None)[0], dtype=np.float64)
    predicted = design @ coefficients
    residuals = predicted - profile.y
    # censored rows: the clipped observation is a lower bound; only a prediction below it is an error
    residuals[profile.censored] = np.minimum(residuals[profile.censored], 0.0)
    return _Solution(float(residuals @ residuals), residuals, coefficients)


def _exposure_bounds(waveform: BeaconWaveform) -> tuple[float, float]:
    # §1.3 box filter of a P-periodic signal: a window of width T and its complement in the period
    # (width P − T) hold S − each other's integral (S the on-time per period), so W_{P−T}(c) is an affine
    # function of W_T(c + P/2), and W_{T+P} of W_T: with free gain, offset and phase the stripes fix
    # the exposure only modulo P and up to T ↔ P − T. The search keeps the representative in (0, P/2].
    return EXPOSURE_RANGE_S[0], min(EXPOSURE_RANGE_S[1], 0.5 * waveform.period_s)


def exposure_aliases(exposure_s: float, period_s: float, *, up_to_s: float) -> tuple[float, ...]:
    """The exposures the stripes of a ``period_s``-periodic beacon cannot tell from ``exposure_s``.

    ``n·P ± T`` for n ≥ 1 (see :func:`_exposure_bounds`), those up to ``up_to_s``, increasing (s).
    """
    aliases = []
    n = 1
    while n * period_s - exposure_s <= up_to_s:
        for alias in (n * period_s - exposure_s, n * period_s + exposure_s):
            if alias <= up_to_s and not math.isclose(alias, exposure_s):
                aliases.append(alias)
        n += 1
    return tuple(sorted(aliases))


def fold_exposure(exposure_s: float, period_s: float) -> float:
    """The representative in [0, P/2] of an exposure modulo the beacon period and T ↔ P − T (s)."""
    folded = math.fmod(exposure_s, period_s)
    return period_s - folded if folded > period_s / 2 else folded


def _refine(
    profile: _Profile,
    waveform: BeaconWaveform,
    row_time_s: float,
    phase_s: float,
    direction: int,
    step_s: float,
    bounds_s: tuple[float, float],
    exposure_guess_s: float | None,
) -> tuple[FloatArray, _Solution, FloatArray] | None:
    """Least squares over (t_row, φ, T) from a grid peak; returns (x, solution, covariance of x)."""
    t_lo_ex, t_hi_ex = _exposure_bounds(waveform)
    if not t_hi_ex > t_lo_ex:
        return None
    run_s = _shortest_run_s(waveform)
    exposures = np.geomspace(t_lo_ex, t_hi_ex, EXPOSURE_GRID)
    if exposure_guess_s is not None:
        exposures = np.append(exposures, np.clip(exposure_guess_s, t_lo_ex, t_hi_ex))
    # the coarse phase is good to half a phase bin; a short exposure makes the model step-like in φ, so
    # phase and exposure are scanned jointly before the local refinement
    bin_s = waveform.period_s / _phase_bins(waveform)
    phases = phase_s + np.linspace(-bin_s, bin_s, PHASE_GRID)
    grid = sorted(
        (_solve_envelopes(profile, waveform, row_time_s, phase, T, direction).rss, phase, T)
        for phase in phases
        for T in exposures
    )
    # scaled unknowns: x = (t_row / t_peak, φ / run, T / run), each of order one
    scale = np.array([row_time_s, run_s, run_s])
    centre_phase = grid[0][1]
    lo = np.array([max(bounds_s[0], row_time_s - 4 * step_s), centre_phase - 2 * run_s, t_lo_ex]) / scale
    hi = np.array([min(bounds_s[1], row_time_s + 4 * step_s), centre_phase + 2 * run_s, t_hi_ex]) / scale

    def residuals(x: FloatArray) -> FloatArray:
        t_row, phase, exposure = x * scale
        return _solve_envelopes(profile, waveform, t_row, phase, exposure, direction).residuals

    # a step-like model (exposure under a row time) has local minima a row's drift apart: refine from the
    # best grid points of REFINE_STARTS different exposures and keep the least-squares best
    starts: list[tuple[float, float]] = []
    for _, phase, T in grid:
        if all(not math.isclose(T, other) for _, other in starts):
            starts.append((phase, T))
        if len(starts) == REFINE_STARTS:
            break
    x = np.zeros(3)
    solution: _Solution | None = None
    for phase, T in starts:
        x0 = np.clip(np.array([row_time_s, phase, T]) / scale, lo, hi)
        result = least_squares(residuals, x0, bounds=(lo, hi), method="trf", x_scale="jac", max_nfev=200)
        fitted = result.x * scale
        candidate = _solve_envelopes(profile, waveform, fitted[0], fitted[1], fitted[2], direction)
        if solution is None or candidate.rss < solution.rss:
            x, solution = fitted, candidate
    assert solution is not None
    free_parameters = 3 + 2 * (ENVELOPE_DEGREE + 1)
    dof = max(profile.y.size - free_parameters, 1)
    s2 = solution.rss / dof
    # the Jacobian by central differences over a tenth of a row's duration (the row time: a tenth of a row's
    # drift across the lamp): with an exposure near or below a row time the model is step-like at finer
    # scales, where an infinitesimal difference sees only the few rows on an edge and loses the rank
    span = max(profile.span_rows, 1.0)
    steps = np.array([0.1 * x[0] / span, 0.1 * x[0], 0.1 * x[0]])
    columns = []
    for i, h in enumerate(steps):
        up, down = x.copy(), x.copy()
        up[i] += h
        down[i] = max(down[i] - h, 1e-12) if i != 1 else down[i] - h
        width = up[i] - down[i]
        r_up = _solve_envelopes(profile, waveform, up[0], up[1], up[2], direction).residuals
        r_down = _solve_envelopes(profile, waveform, down[0], down[1], down[2], direction).residuals
        columns.append((r_up - r_down) / width)
    jac = np.column_stack(columns)
    try:
        cov = s2 * np.linalg.pinv(jac.T @ jac)
    except np.linalg.LinAlgError:
        return None
    # residual autocorrelation (smooth misfit): variance × (1 + ρ₁)/(1 − ρ₁), the AR(1) effective-sample factor
    r = solution.residuals
    rho1 = float(np.clip((r[:-1] @ r[1:]) / max(float(r @ r), 1e-300), 0.0, 0.95))
    return x, solution, cov * (1 + rho1) / (1 - rho1)


def _fit_lamp(
    blob: LedBlob,
    waveform: BeaconWaveform,
    *,
    is_tone: bool,
    row_time_guess_s: float | None,
    exposure_s: float | None,
) -> LampFit | str:
    """Fit one lamp's row profile; a :class:`LampFit`, or the reason it cannot be used."""
    profile = _lamp_profile(blob)
    if profile is None:
        return f"the lamp shows fewer than {MIN_PROFILE_ROWS} usable rows (too small or too far)"
    if int((~profile.censored).sum()) < MIN_PROFILE_ROWS:
        return "the lamp is saturated in almost every row: shorten the exposure or lower the ISO"
    lo, hi = _row_time_range(profile, waveform, is_tone, row_time_guess_s)
    if not hi > lo:
        return (
            f"the lamp spans {profile.span_rows:.0f} rows: too few to see enough of the beacon at any row time "
            f"in {ROW_TIME_RANGE_US[0]:g}–{ROW_TIME_RANGE_US[1]:g} µs (come closer)"
        )
    run_s = _shortest_run_s(waveform)
    # the pattern drifts by span·Δt across the lamp between grid neighbours: ≤ GRID_DRIFT_RUNS runs
    step = GRID_DRIFT_RUNS * run_s / max(profile.span_rows, 1.0)
    grid = np.arange(lo, hi + step, step)
    grid = grid[grid <= hi] if grid.size > 1 else np.array([lo])
    t_lo_ex, t_hi_ex = _exposure_bounds(waveform)
    # the scans correlate with a smooth template (half a run of box filter): its correlation varies
    # smoothly with the row time whatever the true exposure, and its peak sits at the true row time
    coarse_exposure = float(np.clip(0.5 * run_s, t_lo_ex, t_hi_ex))
    directions = (1,) if is_tone else (1, -1)  # a square wave reads the same either way in time
    peaks: list[tuple[float, float, float, int]] = []
    for direction in directions:
        rho, phase = _coarse_scan(profile, waveform, grid, coarse_exposure, direction)
        index, _ = find_peaks(np.concatenate([[-np.inf], rho, [-np.inf]]))
        index = index - 1
        peaks += [(float(rho[i]), float(grid[i]), float(phase[i]), direction) for i in index]
    peaks.sort(reverse=True)
    # a grid peak far below the best one is a harmonic or a partial match, not worth a refinement
    peaks = [p for p in peaks if p[0] >= CANDIDATE_MIN_RHO_RATIO * peaks[0][0]] if peaks else []
    best: tuple[float, FloatArray, _Solution, FloatArray, int] | None = None
    for _, t_peak, phase_peak, direction in peaks[:CANDIDATE_PEAKS]:
        # a finer scan around the peak: the pattern then drifts by ≤ 1/16 of a run across the lamp
        fine = np.clip(t_peak + step * np.linspace(-1.0, 1.0, FINE_GRID), lo, hi)
        rho_fine, phase_fine = _coarse_scan(profile, waveform, fine, coarse_exposure, direction)
        j = int(np.argmax(rho_fine))
        t_peak, phase_peak = float(fine[j]), float(phase_fine[j])
        refined = _refine(profile, waveform, t_peak, phase_peak, direction, step, (lo, hi), exposure_s)
        if refined is None:
            continue
        x, solution, cov = refined
        if best is None or solution.rss < best[0]:
            best = (solution.rss, x, solution, cov, direction)
    if best is None:
        return "no row time in the searched range fits the beacon's pattern"
    rss, x, solution, cov, direction = best
    # R² over every row (a censored row's residual counts only when the model stays below it)
    tss = float(((profile.y - profile.y.mean()) ** 2).sum())
    r_squared = 1.0 - rss / tss if tss > 0 else 0.0
    row_time, _, exposure = (float(v) for v in x)
    sigma_t = math.sqrt(max(float(cov[0, 0]), 0.0))
    sigma_e = math.sqrt(max(float(cov[2, 2]), 0.0))
    amplitude = float(solution.coefficients[0])  # a(v) at P_0: the mean stripe contrast (DN)
    if amplitude <= 0:
        return "the stripes are inverted relative to the beacon (not this beacon?)"
    if r_squared < MIN_R_SQUARED:
        return (
            f"the beacon's pattern explains only {max(r_squared, 0.0):.0%} of the stripes (needs {MIN_R_SQUARED:.0%}): "
            "another beacon, motion blur or too little contrast"
        )
    if not sigma_t <= MAX_RELATIVE_SIGMA * row_time:
        return f"the row time is poorly determined (σ {sigma_t / row_time:.1%} of it)"
    edge = 0.5 * step
    if row_time <= lo + edge or row_time >= hi - edge:
        return (
            f"the best fit ({row_time * 1e6:.3g} µs) lies at the edge of the searchable range "
            f"{lo * 1e6:.3g}–{hi * 1e6:.3g} µs"
        )
    return LampFit(
        row_time_s=row_time,
        row_time_sigma_s=sigma_t,
        exposure_s=exposure,
        exposure_sigma_s=sigma_e,
        stripe_period_rows=waveform.period_s / row_time,
        r_squared=r_squared,
        rows=int(profile.y.size),
        censored_rows=int(profile.censored.sum()),
        reversed=direction < 0,
        centre_u_px=float(blob.centre_u_px),
        centre_v_px=float(blob.centre_v_px),
    )


def _fit_frame(
    index: int,
    grey: NDArray[np.uint8],
    waveform: BeaconWaveform,
    *,
    is_tone: bool,
    row_time_guess_s: float | None,
    exposure_s: float | None,
) -> FrameRowTime:
    blobs = detect_leds(grey)
    if not blobs:
        return FrameRowTime(index, False, reason="no lamp found in the frame")
    reasons = []
    fits: list[LampFit] = []
    for blob in blobs[:MAX_LAMPS_PER_FRAME]:
        fit = _fit_lamp(
            blob, waveform, is_tone=is_tone, row_time_guess_s=row_time_guess_s, exposure_s=exposure_s
        )
        if isinstance(fit, LampFit):
            fits.append(fit)
        else:
            where = f"lamp at ({blob.centre_u_px:.0f}, {blob.centre_v_px:.0f}) px"
            reasons.append(fit if len(blobs) == 1 else f"{where}: {fit}")
    if not fits:
        return FrameRowTime(index, False, reason="; ".join(reasons))
    largest = fits[0]
    for other in fits[1:]:
        # two lamps that both fit the beacon at different row times: a tone fits any tone lamp (at a
        # scaled row time), so the frame cannot say which lamp is the known one
        if abs(other.row_time_s - largest.row_time_s) > OUTLIER_SIGMAS * math.hypot(
            other.row_time_sigma_s, largest.row_time_sigma_s
        ):
            return FrameRowTime(
                index,
                False,
                fit=largest,
                reason=(
                    f"lamps at ({largest.centre_u_px:.0f}, {largest.centre_v_px:.0f}) and ({other.centre_u_px:.0f}, "
                    f"{other.centre_v_px:.0f}) px both fit the beacon, at {largest.row_time_s * 1e6:.4g} and "
                    f"{other.row_time_s * 1e6:.4g} µs: photograph the known lamp alone"
                ),
            )
    return FrameRowTime(index, True, fit=largest)


def _weighted_mean(values: FloatArray, sigmas: FloatArray) -> tuple[float, float, float | None]:
    """Inverse-variance mean, its σ (× the Birge ratio when > 1) and the Birge ratio (None for n = 1)."""
    w = 1.0 / np.maximum(sigmas, 1e-300) ** 2
    mean = float((w * values).sum() / w.sum())
    sigma = math.sqrt(1.0 / float(w.sum()))
    if values.size < 2:
        return mean, sigma, None
    # Birge ratio √(χ²/(n−1)): the scatter between frames against their stated σ
    birge = math.sqrt(float((w * (values - mean) ** 2).sum()) / (values.size - 1))
    return mean, sigma * max(1.0, birge), birge


def estimate_row_time(
    frames_grey: Iterable[NDArray[np.uint8]],
    beacon: BeaconWaveform | BeaconSpec,
    *,
    row_time_guess_s: float | None = None,
    exposure_s: float | None = None,
) -> RowTimeEstimate:
    """Row time (and exposure) of a rolling-shutter camera from frames of one known beacon.

    Parameters
    ----------
    frames_grey : iterable of ndarray of shape (H, W), uint8
        Frames (all the same size) of the known beacon, best alone in view, stripes along rows
        (turn a column-readout sensor's frames first). Consumed once, one frame at a time.
    beacon : BeaconWaveform or BeaconSpec
        What the lamp plays: its waveform, or its scheme and value (and slot time).
    row_time_guess_s : float, optional
        Search only within ×/÷ 1.5 of this row time (s); default: every row time the lamp resolves
        within :data:`ROW_TIME_RANGE_S`.
    exposure_s : float, optional
        The exposure the camera was set to (s): a starting value, and checked against the estimate.

    Returns
    -------
    RowTimeEstimate
        The inverse-variance mean over the frames used, with σ from the fits and the frames' scatter;
        every frame with its fit or the reason it was not used.

    Raises
    ------
    ValueError
        A frame is not a 2-D uint8 image, the frames differ in size, or the beacon is invalid.
    """
    waveform = beacon.waveform() if isinstance(beacon, BeaconSpec) else beacon
    if not isinstance(waveform, BeaconWaveform):
        raise ValueError("beacon must be a BeaconWaveform or a BeaconSpec")
    is_tone = isinstance(beacon, BeaconSpec) and beacon.scheme == "tone"
    if not is_tone:
        runs = cyclic_runs_from_slots(waveform.slots)
        is_tone = len(runs) == 2  # one high and one low run per period: a square wave
    for name, value in (("row_time_guess_s", row_time_guess_s), ("exposure_s", exposure_s)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be positive and finite, got {value!r}")
    results: list[FrameRowTime] = []
    size: tuple[int, ...] | None = None
    for index, grey in enumerate(frames_grey):
        arr = np.asarray(grey)
        if arr.ndim != 2 or arr.dtype != np.uint8 or arr.size == 0:
            raise ValueError(
                f"frame {index} must be a non-empty 2-D uint8 image, got {arr.dtype} {arr.shape}"
            )
        if size is not None and arr.shape != size:
            raise ValueError(
                f"frame {index} is {arr.shape[1]}×{arr.shape[0]} px, the first {size[1]}×{size[0]} px"
            )
        size = arr.shape
        results.append(
            _fit_frame(
                index,
                arr,
                waveform,
                is_tone=is_tone,
                row_time_guess_s=row_time_guess_s,
                exposure_s=exposure_s,
            )
        )
    results = _set_aside_outliers(results)
    used = [r.fit for r in results if r.used and r.fit is not None]
    if not used:
        reason = "no frames given" if not results else "no frame shows the beacon clearly enough"
        return RowTimeEstimate(False, reason, None, None, None, None, None, tuple(results))
    t, sigma_t, birge = _weighted_mean(
        np.array([f.row_time_s for f in used]), np.array([f.row_time_sigma_s for f in used])
    )
    exposure, sigma_e, _ = _weighted_mean(
        np.array([f.exposure_s for f in used]), np.array([max(f.exposure_sigma_s, 1e-12) for f in used])
    )
    period = waveform.period_s
    check = None if exposure_s is None else _check_exposure(exposure_s, exposure, sigma_e, period)
    aliases = exposure_aliases(exposure, period, up_to_s=MAX_OCC_EXPOSURE_S)
    return RowTimeEstimate(True, None, t, sigma_t, exposure, sigma_e, check, tuple(results), birge, aliases)


def _set_aside_outliers(results: list[FrameRowTime]) -> list[FrameRowTime]:
    """With ≥ 3 fitted frames, set aside those far from the median (a false lock, another lamp)."""
    fitted = [r for r in results if r.used and r.fit is not None]
    if len(fitted) < 3:
        return results
    values = np.array([r.fit.row_time_s for r in fitted if r.fit is not None])
    sigmas = np.array([r.fit.row_time_sigma_s for r in fitted if r.fit is not None])
    median = float(np.median(values))
    # robust spread: 1.4826·MAD (σ of a normal sample), floored by the typical fit σ
    spread = max(1.4826 * float(np.median(np.abs(values - median))), float(np.median(sigmas)))
    out = []
    for r in results:
        if r.used and r.fit is not None:
            distance = abs(r.fit.row_time_s - median) / math.hypot(spread, r.fit.row_time_sigma_s)
            if distance > OUTLIER_SIGMAS:
                r = FrameRowTime(
                    r.index,
                    False,
                    fit=r.fit,
                    reason=(
                        f"its row time {r.fit.row_time_s * 1e6:.4g} µs is {distance:.0f} σ from the other frames' "
                        f"median {median * 1e6:.4g} µs (another lamp, or a false lock)"
                    ),
                )
        out.append(r)
    return out


def _check_exposure(given_s: float, estimate_s: float, sigma_s: float, period_s: float) -> ExposureCheck:
    # the stripes show the exposure modulo the period and T ↔ P − T: compare the given one's representative
    folded = fold_exposure(given_s, period_s)
    # the fit's σ and the model's systematic floor, added in quadrature
    total = math.hypot(sigma_s, EXPOSURE_MODEL_FLOOR * estimate_s)
    difference = (folded - estimate_s) / total
    consistent = abs(difference) <= EXPOSURE_CHECK_SIGMAS
    seen_as = "" if math.isclose(folded, given_s) else f" (which these stripes show as {folded * 1e6:.3g} µs)"
    detail = (
        f"the stripes show an exposure of {estimate_s * 1e6:.3g} ± {total * 1e6:.2g} µs; the given "
        f"{given_s * 1e6:.3g} µs{seen_as} is {abs(difference):.1f} σ away"
        + ("" if consistent else " (the camera was not at the stated exposure, or auto-exposure is on)")
    )
    return ExposureCheck(given_s, estimate_s, total, consistent, detail)


# ------------------------------------------------------------------------------------------------
# Intrinsics
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ChessboardView:
    """One chessboard photo: used or not (and why), and its RMS reprojection error (px)."""

    index: int
    used: bool
    reason: str | None = None
    rms_px: float | None = None


@dataclass(frozen=True)
class IntrinsicsEstimate:
    """Pinhole intrinsics and Brown–Conrady distortion (k1, k2, p1, p2, k3) with their 1-σ.

    Pixels of the photos as given (``width_px`` × ``height_px``). ``success`` False: ``reason`` says why
    and the numbers are None.
    """

    success: bool
    reason: str | None
    width_px: int | None
    height_px: int | None
    views: tuple[ChessboardView, ...]
    fx_px: float | None = None
    fy_px: float | None = None
    cx_px: float | None = None
    cy_px: float | None = None
    fx_sigma_px: float | None = None
    fy_sigma_px: float | None = None
    cx_sigma_px: float | None = None
    cy_sigma_px: float | None = None
    distortion: tuple[float, ...] = field(default=())
    distortion_sigma: tuple[float, ...] = field(default=())
    rms_px: float | None = None

    @property
    def views_used(self) -> int:
        return sum(1 for v in self.views if v.used)


def find_chessboard(grey: NDArray[np.uint8], pattern_size: tuple[int, int]) -> FloatArray | None:
    """The inner corners of a chessboard, refined to sub-pixel accuracy, or None if not found.

    Parameters
    ----------
    grey : ndarray of shape (H, W), uint8
    pattern_size : (columns, rows)
        Inner corners per board row and per board column (squares − 1 each way).

    Returns
    -------
    ndarray of shape (columns·rows, 2) or None
        Corner pixels (u, v) in OpenCV's order (row by row).
    """
    height, width = grey.shape
    scale = min(1.0, DETECT_MAX_SIDE_PX / max(height, width))
    small = grey
    if scale < 1.0:
        size = (max(1, round(width * scale)), max(1, round(height * scale)))
        small = cast("NDArray[np.uint8]", cv2.resize(grey, size, interpolation=cv2.INTER_AREA))
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
    found, corners = cv2.findChessboardCorners(small, pattern_size, flags=flags)
    if not found or corners is None:
        return None
    points = corners.reshape(-1, 2).astype(np.float32) / np.float32(scale)
    # the sub-pixel window must stay inside one square: a third of the smallest corner spacing
    grid = points.reshape(pattern_size[1], pattern_size[0], 2)
    spacing = min(
        float(np.linalg.norm(np.diff(grid, axis=1), axis=2).min()) if pattern_size[0] > 1 else np.inf,
        float(np.linalg.norm(np.diff(grid, axis=0), axis=2).min()) if pattern_size[1] > 1 else np.inf,
    )
    half_window = int(np.clip(spacing / 3.0, 2, 11))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-3)
    refined = cv2.cornerSubPix(grey, points.reshape(-1, 1, 2), (half_window, half_window), (-1, -1), criteria)
    return np.asarray(refined, dtype=float).reshape(-1, 2)


def calibrate_intrinsics(
    chessboard_greys: Iterable[NDArray[np.uint8]],
    pattern_size: tuple[int, int],
    square_size_m: float,
    *,
    fix_k3: bool = False,
) -> IntrinsicsEstimate:
    """Intrinsics (K, distortion) and their σ from photos of a flat chessboard (Zhang's method).

    Parameters
    ----------
    chessboard_greys : iterable of ndarray of shape (H, W), uint8
        Photos of one board (all the same size), from different angles (tilt the board 20–45° between
        them; fronto-parallel views do not fix the focal length). Consumed once, one photo at a time.
    pattern_size : (columns, rows)
        Inner corners per board row and per board column (squares − 1 each way), each ≥ 2.
    square_size_m : float
        Side of one square (m); sets the scale of the (unused) extrinsics only.
    fix_k3 : bool
        Keep k3 at 0 (few views, or a narrow lens).

    Returns
    -------
    IntrinsicsEstimate
        Refused (``success`` False) with fewer than :data:`MIN_CHESSBOARD_VIEWS` views in which the
        board was found, or when the calibration is ill-conditioned.

    Raises
    ------
    ValueError
        A photo is not a 2-D uint8 image, the photos differ in size, or the pattern is invalid.
    """
    columns, rows = (int(v) for v in pattern_size)
    if columns < 2 or rows < 2:
        raise ValueError(f"pattern_size needs at least 2 inner corners each way, got {pattern_size}")
    if not (math.isfinite(square_size_m) and square_size_m > 0):
        raise ValueError(f"square_size_m must be positive, got {square_size_m!r}")
    # board corners in the board's plane (Z = 0), metres, row by row as OpenCV orders them
    grid = np.mgrid[0:columns, 0:rows].T.reshape(-1, 2)
    board = np.hstack([grid * square_size_m, np.zeros((grid.shape[0], 1))]).astype(np.float32)
    object_points: list[NDArray[np.float32]] = []
    image_points: list[NDArray[np.float32]] = []
    used_index: list[int] = []
    views: list[ChessboardView] = []
    size: tuple[int, int] | None = None
    for index, grey in enumerate(chessboard_greys):
        arr = np.asarray(grey)
        if arr.ndim != 2 or arr.dtype != np.uint8 or arr.size == 0:
            raise ValueError(
                f"photo {index} must be a non-empty 2-D uint8 image, got {arr.dtype} {arr.shape}"
            )
        if size is not None and arr.shape != size:
            raise ValueError(
                f"photo {index} is {arr.shape[1]}×{arr.shape[0]} px, the first {size[1]}×{size[0]} px"
            )
        size = (arr.shape[0], arr.shape[1])
        corners = find_chessboard(arr, (columns, rows))
        if corners is None:
            views.append(
                ChessboardView(
                    index,
                    False,
                    f"no chessboard of {columns}×{rows} inner corners found (count corners, not squares)",
                )
            )
            continue
        object_points.append(board)
        image_points.append(corners.astype(np.float32).reshape(-1, 1, 2))
        used_index.append(index)
        views.append(ChessboardView(index, True))
    height, width = size if size is not None else (None, None)
    if len(object_points) < MIN_CHESSBOARD_VIEWS:
        reason = f"the board was found in {len(object_points)} photo(s); at least {MIN_CHESSBOARD_VIEWS} are needed"
        return IntrinsicsEstimate(False, reason, width, height, tuple(views))
    assert width is not None and height is not None
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-10)
    try:
        rms, K, dist, _, _, std_intrinsics, _, per_view = cv2.calibrateCameraExtended(
            object_points,
            image_points,
            (width, height),
            np.eye(3),
            np.zeros(5),
            flags=flags,
            criteria=criteria,
        )
    except cv2.error as error:
        return IntrinsicsEstimate(False, f"the calibration failed: {error.msg}", width, height, tuple(views))
    K = np.asarray(K, dtype=float)
    dist = np.asarray(dist, dtype=float).reshape(-1)[:5]
    std = np.asarray(std_intrinsics, dtype=float).reshape(-1)
    per_view_px = np.asarray(per_view, dtype=float).reshape(-1)
    by_index = dict(zip(used_index, per_view_px, strict=True))
    views = [
        ChessboardView(v.index, v.used, v.reason, float(by_index[v.index]) if v.index in by_index else None)
        for v in views
    ]
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    finite = bool(np.all(np.isfinite(K)) and np.all(np.isfinite(dist)) and np.all(np.isfinite(std[:9])))
    if not (finite and fx > 0 and fy > 0 and 0 <= cx <= width and 0 <= cy <= height):
        return IntrinsicsEstimate(
            False,
            "the calibration is ill-conditioned: photograph the board at more angles, filling more of the frame",
            width,
            height,
            tuple(views),
        )
    return IntrinsicsEstimate(
        success=True,
        reason=None,
        width_px=width,
        height_px=height,
        views=tuple(views),
        fx_px=fx,
        fy_px=fy,
        cx_px=cx,
        cy_px=cy,
        fx_sigma_px=float(std[0]),
        fy_sigma_px=float(std[1]),
        cx_sigma_px=float(std[2]),
        cy_sigma_px=float(std[3]),
        # OpenCV's order: fx fy cx cy k1 k2 p1 p2 k3 …
        distortion=tuple(float(v) for v in dist),
        distortion_sigma=tuple(float(v) for v in std[4:9]),
        rms_px=float(rms),
    )
