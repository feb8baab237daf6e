"""A per-device tracking filter in the venue frame: constant velocity, fixes with their covariance, IMU speed.

State (venue frame, metres and m/s)::

    s = (x, y, vₓ, v_y)        covariance P (4 × 4)        and the height z with its variance (a random walk)

Motion (white-acceleration model, Bar-Shalom et al. 2001 §6.3.2): over Δt,

    s' = F s,   F = [[I, Δt I], [0, I]],   Q = q [[Δt³/3 I, Δt²/2 I], [Δt²/2 I, Δt I]],   q = σ_a²

or, by default, with the velocity damped over τ = :attr:`TrackerParams.velocity_time_constant_s` (5 s: a
robot or cart holds its velocity for a few seconds) — an Ornstein–Uhlenbeck velocity driven by the same q
(Singer 1970's model one derivative down): F = [[I, τ(1 − a) I], [0, a I]], a = e^(−Δt/τ), with the
exact Q of :func:`_transition`. A gap without fixes is then bridged by a move of at most ~τ·v rather than
a straight-line extrapolation: on the realistic robot runs a wrong fix's velocity, extrapolated through a
gap, had carried tracks 3–9 m off; on the 5 Hz synthetic runs below, τ = 5 s gains 36–39 % (35–38 %
without) with the same gap coverage.

with σ_a the horizontal acceleration noise (:attr:`TrackerParams.accel_sigma_m_s2`, default 0.2 m/s²: a robot
or cart at 0.3 m/s turning at 10–20°/s accelerates by ~0.1 m/s²; a walker is nearer 0.5–1 m/s² and should
say so). On simulated robot runs (5 Hz fixes of 10 cm σ) 0.2 m/s² cut the mean error by 35–38 % and held the
truth inside the 95 % ellipse through 3 s gaps 99.8 % of the time; 0.5 m/s² cut it by 26–28 %, 0.1 m/s²
covered gaps only 93 % of the time. The height follows z' = z with variance growing by
σ_z,rate²·Δt (a receiver's height rarely changes, a fix at a known height pins it).

Measurements:

* a **fix** — position p (3,) with covariance R (3 × 3), as every pipeline reports it
  (:class:`app.algorithms.fix.Fix`): the horizontal part updates s with H = [I 0] (Kalman 1960), the
  vertical part updates z (a z variance of 0 — a known height — sets z). A fix whose normalised innovation
  squared d² = νᵀ S⁻¹ ν exceeds the χ²(2) quantile at :attr:`TrackerParams.gate_p_value` is rejected as an
  outlier (Mahalanobis gate) and the track carries on predicted;
* **candidates** of an ambiguous no-fix (a mirror twin): the one inside the gate and closest in d² is used,
  if exactly one is inside it — continuity resolves the twin; otherwise none is;
* a **velocity** from the IMU (heading and speed, e.g. wheel odometry or step detection): v = speed ·
  (sin h, cos h), h clockwise from venue +y (the service's heading convention), with its σ per axis.

An epoch without any measurement only predicts: the covariance grows honestly (Q), so a bridged gap keeps
the truth inside the 95 % ellipse. After :attr:`TrackerParams.max_gap_s` without an accepted fix the track
restarts from the next fix; after :attr:`TrackerParams.max_rejected_in_row` rejected fixes it restarts from
the next fix that agrees with the last rejected one (scattered wrong fixes never restart it).

The same filter smooths a whole trajectory: :func:`track` runs it forward and then the Rauch–Tung–Striebel
smoother backward (Rauch, Tung & Striebel 1965): sₖ|N = sₖ|ₖ + Cₖ (sₖ₊₁|N − sₖ₊₁|ₖ), Cₖ = Pₖ|ₖ Fᵀ Pₖ₊₁|ₖ⁻¹.
Pure numpy, no I/O.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from app.algorithms.fix import horizontal_positive_definite, horizontal_radius_95_m

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class TrackerParams:
    """Tuning of the filter (module docstring)."""

    accel_sigma_m_s2: float = 0.2  #: σ_a of the white-acceleration model (m/s²)
    height_rate_sigma_m: float = 0.05  #: z random walk: variance grows by this² per second
    gate_p_value: float = 1e-3  #: a fix whose d² has a χ²(2) p-value below this is an outlier
    #: after this many gated fixes in a row the track may be wrong (a turn the motion model did not foresee,
    #: a bad fix it followed): it restarts from the next fix *that agrees with the last rejected one* (two
    #: fixes a plausible move apart, so the rejected ones are the truth and the track the outlier), instead
    #: of rejecting fixes until max_gap_s; a run of scattered wrong fixes restarts nothing
    max_rejected_in_row: int = 3
    #: fastest plausible move between two agreeing rejected fixes (m/s), for the restart test above
    restart_speed_m_s: float = 2.0
    max_gap_s: float = 30.0  #: without an accepted fix for longer, the track restarts
    initial_speed_sigma_m_s: float = 1.0  #: σ of each velocity component at a new track
    #: τ of a damped velocity (s): the velocity an Ornstein–Uhlenbeck process forgetting itself over τ, so a
    #: gap is bridged by a move of at most ~τ·v instead of a straight extrapolation; None = white acceleration
    velocity_time_constant_s: float | None = 5.0
    #: a fix whose 95 % horizontal radius exceeds this (m) is treated as no fix: it cannot start or move a track
    max_fix_radius_m: float = 25.0

    def __post_init__(self) -> None:
        if not (
            self.accel_sigma_m_s2 > 0 and self.height_rate_sigma_m >= 0 and self.initial_speed_sigma_m_s > 0
        ):
            raise ValueError(
                "accel_sigma_m_s2 and initial_speed_sigma_m_s must be > 0, height_rate_sigma_m ≥ 0"
            )
        if not 0.0 < self.gate_p_value < 1.0:
            raise ValueError("gate_p_value must be in (0, 1)")
        if not self.max_gap_s > 0:
            raise ValueError("max_gap_s must be > 0")
        if self.velocity_time_constant_s is not None and not self.velocity_time_constant_s > 0:
            raise ValueError("velocity_time_constant_s must be > 0 (or None for a constant velocity)")
        if not self.max_fix_radius_m > 0:
            raise ValueError("max_fix_radius_m must be > 0")

    @property
    def gate_d2(self) -> float:
        """The Mahalanobis gate on d² (χ²(2) quantile at 1 − ``gate_p_value``)."""
        # χ²(2) survival function: P(d² > g) = exp(−g/2), so the quantile is g = −2 ln p (closed form; the
        # generic scipy.stats quantile cost ~half of a tracked stream fix's filter time)
        return -2.0 * math.log(self.gate_p_value)


@dataclass(frozen=True)
class TrackState:
    """The filter's estimate at ``t_s``: horizontal state s = (x, y, vₓ, v_y) with P, and the height."""

    t_s: float
    s: FloatArray  #: (4,) venue frame: x_m, y_m, vx_m_s, vy_m_s
    P: FloatArray  #: (4, 4)
    z_m: float
    z_var_m2: float
    last_fix_t_s: float
    updates: int = 0  #: fixes accepted so far
    rejected: int = 0  #: fixes rejected by the gate so far
    rejected_run: int = 0  #: fixes rejected in a row (the track, not the fixes, may be wrong)
    #: the last fix the gate rejected: (t_s, position (3,), covariance (3, 3)), for the restart test
    last_rejected: tuple[float, FloatArray, FloatArray] | None = field(default=None, repr=False)

    @property
    def position_m(self) -> FloatArray:
        """(3,) venue-frame position."""
        return np.array([self.s[0], self.s[1], self.z_m])

    @property
    def velocity_m_s(self) -> FloatArray:
        """(2,) horizontal velocity."""
        return self.s[2:].copy()

    @property
    def covariance_m2(self) -> FloatArray:
        """(3, 3) position covariance (x, y from P; z from its own variance)."""
        cov = np.zeros((3, 3))
        cov[:2, :2] = self.P[:2, :2]
        cov[2, 2] = self.z_var_m2
        return cov


@dataclass(frozen=True)
class StepResult:
    """One epoch of the filter: the new state, whether a fix was used, its d², and why not when not."""

    state: TrackState
    used_fix: bool
    mahalanobis2: float | None = None
    note: str | None = None


def _transition(dt: float, q: float, tau_s: float | None = None) -> tuple[FloatArray, FloatArray]:
    """F and Q over dt (module docstring): white acceleration of spectral density q (m²/s³), or with
    ``tau_s`` the velocity an Ornstein–Uhlenbeck process that forgets itself over τ."""
    f = np.eye(4)
    if tau_s is None:
        f[0, 2] = f[1, 3] = dt
        q11, q12, q22 = dt**3 / 3.0, dt**2 / 2.0, dt
        qm = q * np.array([[q11, 0, q12, 0], [0, q11, 0, q12], [q12, 0, q22, 0], [0, q12, 0, q22]])
        return f, qm
    # integrated OU velocity (Singer 1970's model one order down): v' = a v, x' = x + τ(1 − a) v, a = e^(−Δt/τ);
    # exact Q with the same q, i.e. a stationary speed variance σ_v² = q τ / 2 per axis:
    # Q_vv = σ_v²(1 − a²), Q_xv = σ_v² τ (1 − a)², Q_xx = σ_v² τ² (2Δt/τ − 3 + 4a − a²); τ → ∞ gives the above
    x = dt / tau_s
    a, one_minus_a = math.exp(-x), -math.expm1(-x)
    f[0, 2] = f[1, 3] = tau_s * one_minus_a
    f[2, 2] = f[3, 3] = a
    var_v = 0.5 * q * tau_s
    # 2x − 3 + 4a − a² cancels to (2/3)x³ for small x: its series there, (2/3)x³ − x⁴/2 + 7x⁵/30 − x⁶/12 (the
    # next term, 31x⁷/1260, is 4e-10 of the sum at the switch x = 0.01)
    g = (
        (2.0 * x - 3.0 + 4.0 * a - a * a)
        if x > 0.01
        else x**3 * (2.0 / 3.0 - x / 2.0 + 7.0 * x * x / 30.0 - x**3 / 12.0)
    )
    q11 = var_v * tau_s * tau_s * g
    q12 = var_v * tau_s * one_minus_a**2
    q22 = var_v * -math.expm1(-2.0 * x)
    qm = np.array([[q11, 0, q12, 0], [0, q11, 0, q12], [q12, 0, q22, 0], [0, q12, 0, q22]])
    return f, qm


def start_track(
    t_s: float, position_m: ArrayLike, covariance_m2: ArrayLike, params: TrackerParams = TrackerParams()
) -> TrackState:
    """A new track at a fix: position from the fix, velocity 0 ± ``initial_speed_sigma_m_s``."""
    p, r = _check_fix(position_m, covariance_m2)
    P = np.zeros((4, 4))
    P[:2, :2] = r[:2, :2]
    P[2, 2] = P[3, 3] = params.initial_speed_sigma_m_s**2
    return TrackState(
        float(t_s), np.array([p[0], p[1], 0.0, 0.0]), P, float(p[2]), float(r[2, 2]), float(t_s), 1
    )


def predict(state: TrackState, t_s: float, params: TrackerParams = TrackerParams()) -> TrackState:
    """The state carried to ``t_s`` ≥ its time: s ← F s, P ← F P Fᵀ + Q; z's variance grows (random walk)."""
    dt = float(t_s) - state.t_s
    if not math.isfinite(dt) or dt < 0:
        raise ValueError(f"t_s must not precede the state's time ({t_s} < {state.t_s})")
    if dt == 0:
        return state
    f, q = _transition(dt, params.accel_sigma_m_s2**2, params.velocity_time_constant_s)
    P = f @ state.P @ f.T + q
    return replace(
        state, t_s=float(t_s), s=f @ state.s, P=0.5 * (P + P.T),
        z_var_m2=state.z_var_m2 + params.height_rate_sigma_m**2 * dt,
    )  # fmt: skip


def _check_fix(position_m: ArrayLike, covariance_m2: ArrayLike) -> tuple[FloatArray, FloatArray]:
    p = np.asarray(position_m, dtype=float).reshape(-1)
    r = np.asarray(covariance_m2, dtype=float)
    if p.shape != (3,) or r.shape != (3, 3) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(r))):
        raise ValueError("a fix needs a finite position (3,) and covariance (3, 3)")
    if not (horizontal_positive_definite(r) and r[2, 2] >= 0):
        raise ValueError("a fix's horizontal covariance must be positive definite and its z variance ≥ 0")
    return p, r


def innovation_d2(state: TrackState, position_m: ArrayLike, covariance_m2: ArrayLike) -> float:
    """Normalised innovation squared d² = νᵀ S⁻¹ ν of a fix against the (predicted) state, horizontal."""
    p, r = _check_fix(position_m, covariance_m2)
    nu = p[:2] - state.s[:2]
    S = state.P[:2, :2] + r[:2, :2]
    return float(nu @ np.linalg.solve(S, nu))


def update_fix(state: TrackState, position_m: ArrayLike, covariance_m2: ArrayLike, t_s: float) -> TrackState:
    """Kalman update with a fix at the state's time: H = [I 0] horizontally, a scalar update of z."""
    p, r = _check_fix(position_m, covariance_m2)
    H = np.zeros((2, 4))
    H[0, 0] = H[1, 1] = 1.0
    S = H @ state.P @ H.T + r[:2, :2]
    K = np.linalg.solve(S, H @ state.P).T  # P Hᵀ S⁻¹ (S symmetric)
    s = state.s + K @ (p[:2] - H @ state.s)
    ikh = np.eye(4) - K @ H
    P = ikh @ state.P @ ikh.T + K @ r[:2, :2] @ K.T  # Joseph form: stays symmetric positive definite
    if r[2, 2] == 0.0:
        z, z_var = float(p[2]), 0.0  # a known height sets it
    else:
        gain = state.z_var_m2 / (state.z_var_m2 + r[2, 2])
        z, z_var = state.z_m + gain * (p[2] - state.z_m), (1.0 - gain) * state.z_var_m2
    return replace(state, s=s, P=0.5 * (P + P.T), z_m=z, z_var_m2=z_var, last_fix_t_s=float(t_s),
                   updates=state.updates + 1)  # fmt: skip


def update_velocity(state: TrackState, heading_deg: float, speed_m_s: float, sigma_m_s: float) -> TrackState:
    """Kalman update with an IMU velocity: v = speed · (sin h, cos h), h clockwise from venue +y, σ per axis."""
    if not (math.isfinite(heading_deg) and math.isfinite(speed_m_s) and sigma_m_s > 0 and speed_m_s >= 0):
        raise ValueError("heading_deg and speed_m_s must be finite, speed ≥ 0 and sigma_m_s > 0")
    h = math.radians(heading_deg)
    v = speed_m_s * np.array([math.sin(h), math.cos(h)])
    H = np.zeros((2, 4))
    H[0, 2] = H[1, 3] = 1.0
    R = np.eye(2) * sigma_m_s**2
    S = H @ state.P @ H.T + R
    K = np.linalg.solve(S, H @ state.P).T
    s = state.s + K @ (v - H @ state.s)
    ikh = np.eye(4) - K @ H
    P = ikh @ state.P @ ikh.T + K @ R @ K.T
    return replace(state, s=s, P=0.5 * (P + P.T))


def _agrees_with_last_rejected(
    state: TrackState, t_s: float, position_m: ArrayLike, covariance_m2: ArrayLike, params: TrackerParams
) -> bool:
    """A new fix and the last rejected one are one place (d² within the gate), allowing a move of up to
    ``restart_speed_m_s`` between them: then the rejected run is the truth and the track is restarted."""
    if state.last_rejected is None:
        return False
    t_prev, p_prev, cov_prev = state.last_rejected
    # a move of restart_speed · Δt alone reaches the gate: the allowance's σ is that move over √gate
    move_var = (params.restart_speed_m_s * max(float(t_s) - t_prev, 0.0)) ** 2 / params.gate_d2
    S = np.asarray(covariance_m2, float)[:2, :2] + cov_prev[:2, :2] + move_var * np.eye(2)
    r = np.asarray(position_m, float)[:2] - p_prev[:2]
    try:
        return float(r @ np.linalg.solve(S, r)) <= params.gate_d2
    except np.linalg.LinAlgError:
        return False


def step(
    state: TrackState | None,
    t_s: float,
    *,
    position_m: ArrayLike | None = None,
    covariance_m2: ArrayLike | None = None,
    candidates_m: Sequence[ArrayLike] = (),
    candidate_covariance_m2: ArrayLike | None = None,
    params: TrackerParams = TrackerParams(),
) -> StepResult | None:
    """One epoch: predict to ``t_s``, then use the fix (gated), or one candidate of an ambiguous no-fix.

    Returns None when there is no track yet and nothing to start one from. A track idle for longer than
    ``params.max_gap_s`` restarts from the next fix. ``candidate_covariance_m2`` is the covariance given to a
    candidate (ambiguous no-fixes carry none; the caller states one, e.g. from the pipeline's accuracy).
    """
    have_fix = position_m is not None and covariance_m2 is not None
    vague_note = None
    if have_fix:
        _check_fix(position_m, covariance_m2)  # type: ignore[arg-type]  # malformed input: ValueError first
        radius_m = horizontal_radius_95_m(covariance_m2)  # type: ignore[arg-type]
        if radius_m > params.max_fix_radius_m:
            # a fix this vague says nothing a track can use (a solver's near-singular covariance, σ of 10⁵ m
            # along a line of LEDs, once started a track whose state then ran off by kilometres): a no-fix here
            have_fix = False
            position_m = covariance_m2 = None
            vague_note = (
                f"fix too vague to use (95 % radius {radius_m:.3g} m > {params.max_fix_radius_m:g} m)"
            )
    stale = state is not None and (
        float(t_s) - state.last_fix_t_s > params.max_gap_s
        or (
            state.rejected_run >= params.max_rejected_in_row
            and have_fix
            and _agrees_with_last_rejected(state, t_s, position_m, covariance_m2, params)  # type: ignore[arg-type]
        )
    )
    if state is None or (have_fix and stale):
        if not have_fix:
            return None
        return StepResult(start_track(t_s, position_m, covariance_m2, params), True, None, "track started")  # type: ignore[arg-type]
    predicted = predict(state, t_s, params)
    gate = params.gate_d2
    if have_fix:
        d2 = innovation_d2(predicted, position_m, covariance_m2)  # type: ignore[arg-type]
        if d2 <= gate:
            updated = update_fix(predicted, position_m, covariance_m2, t_s)  # type: ignore[arg-type]
            return StepResult(replace(updated, rejected_run=0), True, d2)
        last = (float(t_s), np.asarray(position_m, float), np.asarray(covariance_m2, float))
        return StepResult(replace(predicted, rejected=predicted.rejected + 1, rejected_run=predicted.rejected_run + 1,
                                  last_rejected=last),
                          False, d2, f"fix rejected by the gate (d² = {d2:.1f} > {gate:.1f})")  # fmt: skip
    if candidates_m and candidate_covariance_m2 is not None:
        scored = [
            (innovation_d2(predicted, c, candidate_covariance_m2), np.asarray(c, float)) for c in candidates_m
        ]
        inside = [(d2, c) for d2, c in scored if d2 <= gate]
        if len(inside) == 1:
            d2, c = inside[0]
            return StepResult(update_fix(predicted, c, candidate_covariance_m2, t_s), True, d2,
                              "ambiguous fix resolved by continuity")  # fmt: skip
        return StepResult(
            predicted, False, None, f"{len(inside)} of {len(scored)} candidates inside the gate"
        )
    return StepResult(predicted, False, None, vague_note)


@dataclass(frozen=True)
class TrackResult:
    """A trajectory through :func:`track`: per epoch the filtered and the smoothed state, and the flags."""

    filtered: list[TrackState]
    smoothed: list[TrackState]
    used_fix: list[bool]
    notes: list[str | None] = field(default_factory=list)


def track(
    times_s: Sequence[float],
    positions_m: Sequence[ArrayLike | None],
    covariances_m2: Sequence[ArrayLike | None],
    params: TrackerParams = TrackerParams(),
) -> TrackResult:
    """Forward filter and RTS smoother over a trajectory (module docstring).

    Parameters
    ----------
    times_s : sequence of float, length N, non-decreasing
    positions_m : sequence of (3,) or None, length N
        The fixes; None marks an epoch without one (blocked LEDs, an ambiguous geometry).
    covariances_m2 : sequence of (3, 3) or None, length N
    params : TrackerParams

    Returns
    -------
    TrackResult
        Epochs before the first fix are left out (the lists start at the first fix).
    """
    if not (len(times_s) == len(positions_m) == len(covariances_m2)):
        raise ValueError("times_s, positions_m and covariances_m2 must have the same length")
    if any(b < a for a, b in itertools.pairwise(times_s)):
        raise ValueError("times_s must be non-decreasing")
    filtered: list[TrackState] = []
    predicted: list[TrackState] = []
    used: list[bool] = []
    notes: list[str | None] = []
    state: TrackState | None = None
    for t, p, r in zip(times_s, positions_m, covariances_m2):
        prior = None if state is None else predict(state, t, params)
        result = step(state, t, position_m=p, covariance_m2=r, params=params)
        if result is None:
            continue
        if prior is None or result.note == "track started":
            prior = result.state  # a (re)start: nothing to smooth across
        state = result.state
        filtered.append(state)
        predicted.append(prior)
        used.append(result.used_fix)
        notes.append(result.note)
    return TrackResult(filtered, rts_smooth(filtered, predicted, params), used, notes)


def rts_smooth(
    filtered: list[TrackState], predicted: list[TrackState], params: TrackerParams
) -> list[TrackState]:
    """Rauch–Tung–Striebel backward pass; ``predicted[k]`` is the prior of epoch k (its own state at a restart)."""
    if not filtered:
        return []
    out = [filtered[-1]]
    for k in range(len(filtered) - 2, -1, -1):
        cur, nxt_prior, nxt_smooth = filtered[k], predicted[k + 1], out[0]
        if nxt_prior is filtered[k + 1] and nxt_prior.updates == 1:
            out.insert(0, cur)  # the next epoch restarted the track: no smoothing across it
            continue
        dt = nxt_prior.t_s - cur.t_s
        f, _ = _transition(dt, params.accel_sigma_m_s2**2, params.velocity_time_constant_s)
        C = cur.P @ f.T @ np.linalg.inv(nxt_prior.P)
        s = cur.s + C @ (nxt_smooth.s - nxt_prior.s)
        P = cur.P + C @ (nxt_smooth.P - nxt_prior.P) @ C.T
        # height: the same backward gain for the scalar random walk
        cz = cur.z_var_m2 / nxt_prior.z_var_m2 if nxt_prior.z_var_m2 > 0 else 0.0
        z = cur.z_m + cz * (nxt_smooth.z_m - nxt_prior.z_m)
        z_var = cur.z_var_m2 + cz * cz * (nxt_smooth.z_var_m2 - nxt_prior.z_var_m2)
        out.insert(0, replace(cur, s=s, P=0.5 * (P + P.T), z_m=z, z_var_m2=max(z_var, 0.0)))
    return out
