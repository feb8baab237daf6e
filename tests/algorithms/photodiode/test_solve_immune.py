"""Paper C's immune algorithm with its Table 1 parameters: single point, the error-vs-height shape,
comparison with our lsq on the same measurements, failures, determinism, timing; a known receiver
height (2-D solve) and the opt-in relative acceptance under model misfit."""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np
import pytest

from app.algorithms.photodiode.channel import LedEmitter, received_power
from app.algorithms.photodiode.solve_immune import ImmuneParams, solve_immune
from app.algorithms.photodiode.solve_lsq import solve_lsq
from app.simulation.photodiode import (
    PAPER_C_ROOM_SIZE_M,
    paper_c_leds,
    paper_c_receiver,
    paper_c_test_grid,
    simulate_powers,
)

ROOM = PAPER_C_ROOM_SIZE_M
PRIOR = (0.0, 2.25)  #: the same height prior for both solvers (the rectangle twin, see solve_lsq)


def test_table1_parameters_are_the_defaults():
    p = ImmuneParams()
    assert (p.population, p.chromosome_bits, p.vaccine_pool, p.max_generations) == (100, 8, 15, 100)
    assert (p.crossover_prob, p.mutation_prob, p.similarity_threshold, p.fitness_tolerance_m) == (
        0.5,
        0.2,
        0.5,
        1e-4,
    )


def test_single_point_and_timing():
    leds, rx = paper_c_leds(), paper_c_receiver()
    truth = np.array([1.5, 1.0, 1.0])
    p = received_power(truth, leds, rx)[0]
    t0 = time.perf_counter()
    fix = solve_immune(p, leds, rx, room_size_m=ROOM, rng=np.random.default_rng(1), z_range_m=PRIOR)
    elapsed_ms = (time.perf_counter() - t0) * 1e3
    assert fix.success, fix.reason
    err = np.linalg.norm(fix.position_m - truth)
    print(
        f"immune single fix: {elapsed_ms:.0f} ms, {fix.iterations} generations, {fix.function_evaluations} "
        f"evaluations, error {err * 100:.2f} cm, fitness {fix.residual:.1e} m"
    )
    assert err < 0.10  # 8-bit grid + ±0.5 % correction slack: a few cm; 10 cm would be a broken search
    again = solve_immune(p, leds, rx, room_size_m=ROOM, rng=np.random.default_rng(1), z_range_m=PRIOR)
    np.testing.assert_array_equal(again.position_m, fix.position_m)  # all randomness from the Generator


def test_error_grows_with_height_and_lsq_beats_it():
    """Paper C Fig. 5/6 shape on a seeded subset; lsq ≤ ½ the immune error on the same measurements."""
    rng = np.random.default_rng(77)
    leds, rx = paper_c_leds(), paper_c_receiver()
    grid = paper_c_test_grid()
    pick = [0, 6, 12, 18, 24]  # five points per height across the 5 × 5 grid
    low = grid[np.isclose(grid[:, 2], 0.5)][pick]
    high = grid[np.isclose(grid[:, 2], 2.0)][pick]
    errors = {}
    for name, pts in (("low", low), ("high", high)):
        s = simulate_powers(pts, leds, rx, rng, snr_db=50.0)
        imm, lsq = [], []
        for p, sig, truth in zip(s.measured, s.sigmas, pts):
            a = solve_immune(p, leds, rx, room_size_m=ROOM, rng=rng, z_range_m=PRIOR)
            imm.append(np.linalg.norm(a.position_m - truth) if a.success else np.inf)
            b = solve_lsq(p, leds, rx, sigmas=sig, room_size_m=ROOM, z_range_m=PRIOR)
            if b.success:
                lsq.append(np.linalg.norm(b.position_m - truth))
        errors[name] = (np.array(imm), np.array(lsq))
    imm_low, lsq_low = errors["low"]
    imm_high, _ = errors["high"]
    print(
        f"immune mean error at 0.5 m {imm_low.mean() * 100:.2f} cm, at 2.0 m {imm_high.mean() * 100:.2f} cm; "
        f"lsq at 0.5 m {lsq_low.mean() * 100:.3f} cm"
    )
    assert np.median(imm_high) > np.median(imm_low)  # Paper C: error grows with height
    assert lsq_low.size == low.shape[0]
    assert lsq_low.mean() <= 0.5 * imm_low.mean()


def test_failures_and_malformed_input():
    rx = paper_c_receiver()
    line = [LedEmitter(position_m=(x, 1.5, 4.0), power_w=5.0) for x in (0.0, 1.5, 3.0)]
    p = received_power([1.0, 1.0, 1.0], line, rx)[0]
    fix = solve_immune(p, line, rx, room_size_m=ROOM, rng=np.random.default_rng(0))
    assert not fix.success and "collinear" in fix.reason
    leds = paper_c_leds()
    zero = solve_immune(np.zeros(4), leds, rx, room_size_m=ROOM, rng=np.random.default_rng(0))
    assert not zero.success and set(zero.set_aside) == {0, 1, 2, 3}
    with pytest.raises(ValueError, match="powers"):
        solve_immune([1e-6, np.nan, 1e-6, 1e-6], leds, rx, room_size_m=ROOM, rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="rng"):
        solve_immune(np.ones(4) * 1e-6, leds, rx, room_size_m=ROOM, rng=None)
    # inconsistent powers: the best fitness stays far above the acceptance threshold
    bad = solve_immune(
        np.array([1e-4, 1e-9, 1e-4, 1e-9]),
        leds,
        rx,
        room_size_m=ROOM,
        rng=np.random.default_rng(0),
        params=ImmuneParams(max_generations=10),
    )
    assert not bad.success and "no convergence" in bad.reason


# --- known receiver height (2-D solve) ----------------------------------------------------------------


def test_known_height_fixes_z_exactly_and_xy_against_truth():
    """Simulate at 40 dB on Paper C's grid → solve with the true height → z exact, xy close to the truth."""
    leds, rx = paper_c_leds(), paper_c_receiver()
    grid = paper_c_test_grid()
    pts = grid[::23]  # 9 points spread over all eight heights and the 5 × 5 xy grid
    s = simulate_powers(pts, leds, rx, np.random.default_rng(2024), snr_db=40.0)
    xy_err, err_3d = [], []
    for i, (p, truth) in enumerate(zip(s.measured, pts)):
        fix = solve_immune(
            p, leds, rx, room_size_m=ROOM, rng=np.random.default_rng(i), height_m=float(truth[2])
        )
        assert fix.success, fix.reason
        assert fix.position_m[2] == truth[2]  # exactly the given height, not a decoded grid value
        xy_err.append(np.linalg.norm(fix.position_m[:2] - truth[:2]))
        free = solve_immune(p, leds, rx, room_size_m=ROOM, rng=np.random.default_rng(i), z_range_m=PRIOR)
        err_3d.append(np.linalg.norm(free.position_m[:2] - truth[:2]) if free.success else np.inf)
    xy_err = np.array(xy_err)
    print(
        f"immune known height, 40 dB: xy error mean {xy_err.mean() * 100:.2f} cm, max {xy_err.max() * 100:.2f} cm"
    )
    # on all 200 grid points at 40 dB we measured mean 2.2 cm, max 5.6 cm (8-bit grid 1.2 cm, the ±0.5 %
    # correction slack and the noise); 8 cm per point / 4 cm mean leave margin, while a search that still
    # moved z or used the wrong h in eq. 12 is off by decimetres
    assert xy_err.max() < 0.08
    assert xy_err.mean() < 0.04
    # knowing the height must not make the horizontal fix worse than searching z as well
    assert xy_err.mean() <= np.mean(err_3d)


def test_known_height_two_leds_on_a_wall():
    """Two LEDs on the y = 0 wall: their mirror image about the wall is outside the room, so 2 suffice."""
    leds, rx = paper_c_leds(), paper_c_receiver()
    truth = np.array([1.2, 1.8, 0.31])
    s = simulate_powers(truth[None], leds, rx, np.random.default_rng(8), snr_db=40.0)
    p = s.measured[0].copy()
    p[2:] = 0.0  # LEDs (3, 3, 4) and (0, 3, 4) not seen: only (0, 0, 4) and (3, 0, 4) remain
    fix = solve_immune(p, leds, rx, room_size_m=ROOM, rng=np.random.default_rng(0), height_m=0.31)
    assert fix.success, fix.reason
    assert set(fix.set_aside) == {2, 3}
    assert fix.position_m[2] == 0.31
    # two range circles and no redundancy: over 12 seeded runs at four points we measured 0.6–6.9 cm;
    # the mirror image (y → −y) or a wrong circle intersection would be ≥ 1 m off
    assert np.linalg.norm(fix.position_m[:2] - truth[:2]) < 0.10
    # without the height, two LEDs are too few
    free = solve_immune(p, leds, rx, room_size_m=ROOM, rng=np.random.default_rng(0))
    assert not free.success and "need ≥ 3" in free.reason


def test_known_height_two_diagonal_leds_are_ambiguous():
    """Two diagonal LEDs: the mirror image about the diagonal is inside the room and fits exactly as well."""
    leds, rx = paper_c_leds(), paper_c_receiver()
    truth = np.array([1.2, 1.8, 0.31])
    p = received_power(truth, leds, rx)[0]
    p[[1, 3]] = 0.0  # keep (0, 0, 4) and (3, 3, 4)
    fix = solve_immune(p, leds, rx, room_size_m=ROOM, rng=np.random.default_rng(0), height_m=0.31)
    assert not fix.success and fix.position_m is None
    assert "ambiguous" in fix.reason and "off the line" in fix.reason
    one = received_power(truth, leds, rx)[0]
    one[1:] = 0.0
    fix = solve_immune(one, leds, rx, room_size_m=ROOM, rng=np.random.default_rng(0), height_m=0.31)
    assert not fix.success and "need ≥ 2 (known height)" in fix.reason


def test_impossible_known_height_is_a_failure_not_an_exception():
    leds, rx = paper_c_leds(), paper_c_receiver()
    p = received_power([1.5, 1.5, 1.0], leds, rx)[0]
    for height, prior in ((4.5, None), (4.0, None), (-0.1, None), (1e308, None), (2.5, PRIOR)):
        fix = solve_immune(
            p, leds, rx, room_size_m=ROOM, rng=np.random.default_rng(0), height_m=height, z_range_m=prior
        )
        assert not fix.success and fix.position_m is None
        assert "outside the allowed z range / above the LEDs" in fix.reason
    for bad in (math.nan, math.inf, -math.inf, "high"):
        with pytest.raises(ValueError, match="height_m"):
            solve_immune(p, leds, rx, room_size_m=ROOM, rng=np.random.default_rng(0), height_m=bad)


def test_three_d_search_unchanged():
    """Pinned from the implementation before ``height_m`` existed: same random stream, same genome, same
    decoding → the same 8-bit grid cell, generations and evaluations (numpy and the venv are pinned)."""
    leds, rx = paper_c_leds(), paper_c_receiver()
    pts = np.array([[0.5, 2.0, 0.75], [2.5, 1.5, 1.75]])
    s = simulate_powers(pts, leds, rx, np.random.default_rng(3), snr_db=40.0)
    step = np.array([3.0, 3.0, 2.25]) / 255.0  # eq. 13 grid on the room's x, y and the prior's z
    expected = (((44, 169, 83), 100, 18600), ((215, 127, 191), 52, 9720))
    for p, (cell, generations, evaluations) in zip(s.measured, expected):
        fix = solve_immune(p, leds, rx, room_size_m=ROOM, rng=np.random.default_rng(42), z_range_m=PRIOR)
        assert fix.success
        np.testing.assert_allclose(fix.position_m / step, cell, atol=1e-9)
        assert (fix.iterations, fix.function_evaluations) == (generations, evaluations)


# --- acceptance under model misfit ----------------------------------------------------------------------


def test_relative_acceptance_keeps_fixes_that_gain_errors_refuse():
    """Per-LED gain errors of 10–15 %: f at the fix is ~0.23 m, so Paper C's 0.1 m refuses; the relative
    test accepts, the fix is good, and a grossly wrong LED (×3) is still refused."""
    leds, rx = paper_c_leds(), paper_c_receiver()
    gain = np.array([1.12, 0.90, 1.15, 0.88])  # the map's P_t is off by these factors
    true_leds = tuple(replace(led, power_w=led.power_w * g) for led, g in zip(leds, gain))
    pts = np.array([[0.5, 0.5, 0.31], [1.5, 1.5, 0.31], [2.0, 2.0, 0.31]])
    s = simulate_powers(pts, true_leds, rx, np.random.default_rng(21), snr_db=40.0)
    relative = ImmuneParams(max_accept_relative_fitness=0.05)
    for i, (p, truth) in enumerate(zip(s.measured, pts)):
        strict = solve_immune(p, leds, rx, room_size_m=ROOM, rng=np.random.default_rng(i), height_m=0.31)
        assert not strict.success and "no convergence" in strict.reason
        fix = solve_immune(
            p, leds, rx, room_size_m=ROOM, rng=np.random.default_rng(i), height_m=0.31, params=relative
        )
        assert fix.success, fix.reason
        assert fix.residual > 0.1  # the same fitness the default refused
        # a 10–15 % gain error moves each d_c by ≈ d·δ/4 ≈ 10–15 cm at d ≈ 4 m; we measured 3–8 cm xy error
        # here (lsq on the same powers: 4–50 cm), so 15 cm is what these gains allow, not a broken search
        assert np.linalg.norm(fix.position_m[:2] - truth[:2]) < 0.15
        wrong = p.copy()
        wrong[i] *= 3.0  # one LED reads 3 × too much (reflection, wrong LED): f/‖d_L‖ measured 0.08–0.11
        bad = solve_immune(
            wrong, leds, rx, room_size_m=ROOM, rng=np.random.default_rng(i), height_m=0.31, params=relative
        )
        assert not bad.success and "× the LED distances" in bad.reason


def test_new_params_are_validated():
    with pytest.raises(ValueError, match="max_accept_relative_fitness"):
        ImmuneParams(max_accept_relative_fitness=0.0)
    with pytest.raises(ValueError, match="twin_distinct_m"):
        ImmuneParams(twin_distinct_m=-1.0)
