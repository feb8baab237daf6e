"""The tracking filter against simulated truth: a robot's smooth path, noisy fixes with honest covariance,
gaps without fixes, outliers, mirror twins; forward filter and RTS smoother."""

from __future__ import annotations

import numpy as np
import pytest

from app.algorithms.tracking.kalman import TrackerParams, predict, start_track, step, track
from app.simulation.photodiode import robot_trajectory

SIZE_M = (6.0, 6.0, 3.0)
FIX_SIGMA_M = 0.10  #: 1-σ per horizontal axis of each simulated fix (a PD fix with real model error)


def _run(seed: int, n: int = 600, dt_s: float = 0.2):
    """Truth along a robot path at 0.3 m/s (5 Hz fixes), fixes = truth + N(0, σ²I) with that covariance."""
    rng = np.random.default_rng(seed)
    truth, _ = robot_trajectory(rng, SIZE_M, n, 0.31, dt_s=dt_s)
    cov = np.diag([FIX_SIGMA_M**2, FIX_SIGMA_M**2, 0.0])
    fixes = truth + np.column_stack([rng.normal(0, FIX_SIGMA_M, (n, 2)), np.zeros(n)])
    return rng, truth, fixes, cov, np.arange(n) * dt_s


def test_tracking_cuts_the_error_of_a_moving_device():
    # issue 12's target: ≥ 30 % less mean error than the raw fixes (measured 35–38 % filtered, ~58 %
    # smoothed over seeds 1–3 and 8–9 at σ = 10 cm, 5 Hz, 0.3 m/s, default σ_a)
    for seed in (1, 2, 3):
        _, truth, fixes, cov, t = _run(seed)
        result = track(list(t), list(fixes), [cov] * len(t))
        raw = np.linalg.norm(fixes[:, :2] - truth[:, :2], axis=1).mean()
        filt = np.mean([np.linalg.norm(s.s[:2] - p[:2]) for s, p in zip(result.filtered, truth)])
        smooth = np.mean([np.linalg.norm(s.s[:2] - p[:2]) for s, p in zip(result.smoothed, truth)])
        assert filt <= 0.7 * raw and smooth < filt, (seed, raw, filt, smooth)
        # honest fixes pass the gate: p = 1e-3 leaves ~0.6 of 600 out, plus the first epochs while the
        # velocity is still unknown; ≥ 99 % used
        assert np.mean(result.used_fix) >= 0.99


def test_a_three_second_gap_is_bridged_with_an_honest_ellipse():
    # fixes missing for 3 s (15 epochs) every 10 s: while predicting, the truth must lie inside the 95 %
    # ellipse (d² ≤ χ²₂(0.95) = 5.99) ≥ 90 % of the time (issue 12); measured 0.998 over seeds 4–6, 10–11
    inside, total = 0, 0
    for seed in (4, 5, 6):
        _, truth, fixes, cov, t = _run(seed)
        gap = (np.arange(len(t)) % 50) >= 35
        result = track(
            list(t), [None if g else f for g, f in zip(gap, fixes)], [None if g else cov for g in gap]
        )
        for state, p, g in zip(result.filtered, truth, gap):
            if g:
                nu = p[:2] - state.s[:2]
                inside += float(nu @ np.linalg.solve(state.P[:2, :2], nu)) <= 5.991
                total += 1
    assert inside / total >= 0.9, inside / total


def test_an_outlier_is_gated_and_a_mirror_twin_resolved_by_continuity():
    _, truth, fixes, cov, t = _run(7, n=100)
    state = None
    for k in range(60):
        result = step(state, t[k], position_m=fixes[k], covariance_m2=cov)
        state = result.state
    # a fix 2 m off (a mis-identified LED) is rejected, the track carries on predicted
    bad = step(state, t[60], position_m=truth[60] + [2.0, 0.0, 0.0], covariance_m2=cov)
    assert not bad.used_fix and "gate" in bad.note
    assert np.linalg.norm(bad.state.s[:2] - truth[60, :2]) < 0.3
    # an ambiguous no-fix with the truth and its mirror 1.5 m away: the one the track expects is taken
    twin = truth[61] + [0.0, 1.5, 0.0]
    resolved = step(bad.state, t[61], candidates_m=[twin, fixes[61]], candidate_covariance_m2=cov)
    assert resolved.used_fix and "continuity" in resolved.note
    assert np.linalg.norm(resolved.state.s[:2] - truth[61, :2]) < 0.3


def test_a_known_height_sets_z_and_prediction_only_grows_the_covariance():
    state = start_track(0.0, [1.0, 2.0, 0.31], np.diag([0.01, 0.01, 0.0]))
    assert state.z_m == 0.31 and state.z_var_m2 == 0.0
    later = predict(state, 2.0)
    assert np.all(np.linalg.eigvalsh(later.P[:2, :2] - state.P[:2, :2]) > 0)  # the position: more uncertain
    with pytest.raises(ValueError):
        predict(later, 1.0)  # time does not run backwards
    with pytest.raises(ValueError):
        start_track(0.0, [np.nan, 0, 0], np.eye(3))
    with pytest.raises(ValueError):
        TrackerParams(gate_p_value=0.0)


def test_scattered_wrong_fixes_never_restart_the_track_but_agreeing_ones_do():
    """After 3 rejected fixes the track restarts only from a fix that agrees with the last rejected one.

    5 Hz fixes with 10 cm σ of a device standing at (1, 1): over 0.2 s the track's own uncertainty stays at
    centimetres, so fixes metres away are rejected by the gate whatever the rule for restarts is.
    """
    cov = np.diag([0.01, 0.01, 0.01])
    state = None
    for k in range(10):
        state = step(state, 0.2 * k, position_m=[1.0, 1.0, 0.3], covariance_m2=cov).state
    # five confident wrong fixes, each somewhere else (mis-identified LEDs): the old rule restarted on the 4th
    wrongs = ([3.5, 0.2, 0.3], [0.1, 3.8, 0.3], [3.9, 3.9, 0.3], [2.8, 0.1, 0.3], [0.2, 2.0, 0.3])
    for k, wrong in enumerate(wrongs, start=10):
        result = step(state, 0.2 * k, position_m=wrong, covariance_m2=cov)
        assert not result.used_fix, k
        state = result.state
    assert np.linalg.norm(state.position_m[:2] - [1.0, 1.0]) < 0.05
    # the device really was carried elsewhere: the rejected fixes agree with each other, so the track
    # restarts on the second of them and follows
    for k in range(15, 20):
        state = step(state, 0.2 * k, position_m=[2.0, 2.5, 0.3], covariance_m2=cov).state
    assert np.linalg.norm(state.position_m[:2] - [2.0, 2.5]) < 0.05


def test_a_fix_too_vague_to_locate_anything_neither_starts_nor_moves_a_track():
    # a solver's near-singular covariance (σ ≈ 10⁵ m along a line of LEDs, seen on the realistic robot
    # runs) once started a track whose state then ran off by kilometres: it is a no-fix to the tracker
    vague = np.diag([1e10, 1e9, 0.0])
    assert step(None, 0.0, position_m=[2.7, 0.9, 0.3], covariance_m2=vague) is None
    state = step(None, 0.0, position_m=[1.0, 1.0, 0.3], covariance_m2=np.diag([0.01, 0.01, 0.0])).state
    result = step(state, 1.0, position_m=[2.7, 0.9, 0.3], covariance_m2=vague)
    assert not result.used_fix and np.linalg.norm(result.state.s[:2] - [1.0, 1.0]) < 1e-9


def test_a_damped_velocity_bridges_a_long_gap_with_a_bounded_move():
    """5 Hz fixes of a device at 0.5 m/s along x for 10 s, then 20 s without any (it stopped, unseen).

    A constant-velocity track extrapolates the whole gap (10 m); damped over τ = 5 s it moves at most
    τ·v = 2.5 m past the last fix, and the truth stays inside its 95 % ellipse either way (honest P).
    """
    cov = np.diag([0.01, 0.01, 0.0])
    rng = np.random.default_rng(12)
    for tau, most_m in ((5.0, 2.6), (None, 11.0)):
        params = TrackerParams(velocity_time_constant_s=tau)
        state = None
        for k in range(51):
            truth = [0.5 * 0.2 * k, 0.0, 0.3]
            noisy = np.add(truth, [*rng.normal(0.0, 0.1, 2), 0.0])
            state = step(state, 0.2 * k, position_m=noisy, covariance_m2=cov, params=params).state
        assert state is not None
        later = predict(state, 30.0, params)
        moved = float(later.s[0] - state.s[0])
        assert 0.0 < moved <= most_m, (tau, moved)
        stopped_at = np.array([5.0, 0.0])
        nu = stopped_at - later.s[:2]
        assert float(nu @ np.linalg.solve(later.P[:2, :2], nu)) <= 5.991, tau
    # τ → ∞ is the white-acceleration model
    white = predict(state, 31.0, TrackerParams(velocity_time_constant_s=None))
    long_tau = predict(state, 31.0, TrackerParams(velocity_time_constant_s=1e9))
    assert np.allclose(white.s, long_tau.s, atol=1e-6) and np.allclose(white.P, long_tau.P, rtol=1e-5)


@pytest.mark.parametrize("dt_s", [0.001, 0.0199, 0.0201, 0.2, 1.0, 30.0])
def test_the_damped_transition_matches_van_loans_matrix_exponential(dt_s: float):
    # Van Loan (1978): for ẋ = A x + w, E[w wᵀ] = Q_c δ, expm([[−A, Q_c], [0, Aᵀ]]·Δt) = [[·, G₁₂], [0, G₂₂]]
    # gives F = G₂₂ᵀ and Q = F G₁₂. Per axis x = (position, velocity), A = [[0, 1], [0, −1/τ]], Q_c = diag(0, q).
    # Δt on both sides of the closed form's switch to its series (x = Δt/τ = 0.01 at τ = 2 s)
    from scipy.linalg import expm

    from app.algorithms.tracking.kalman import _transition

    tau, q = 2.0, 0.04
    A = np.array([[0.0, 1.0], [0.0, -1.0 / tau]])
    M = np.zeros((4, 4))
    M[:2, :2], M[:2, 2:], M[2:, 2:] = -A, np.diag([0.0, q]), A.T
    G = expm(M * dt_s)
    F_ref = G[2:, 2:].T
    Q_ref = F_ref @ G[:2, 2:]
    F, Q = _transition(dt_s, q, tau)
    axis = [0, 2]  # x and vₓ of the (x, y, vₓ, v_y) state
    assert np.allclose(F[np.ix_(axis, axis)], F_ref, rtol=1e-9, atol=1e-15)
    # relative to each entry: Q_xx is ~Δt³ small at the shortest step
    assert np.allclose(Q[np.ix_(axis, axis)], Q_ref, rtol=1e-6, atol=0.0), (Q[np.ix_(axis, axis)], Q_ref)
