"""Paper C's immune algorithm with its Table 1 parameters: single point, the error-vs-height shape,
comparison with our lsq on the same measurements, failures, determinism, timing."""

from __future__ import annotations

import time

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
