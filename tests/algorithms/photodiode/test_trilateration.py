"""Closed-form baseline: exact on noise-free data, height search, failures."""

from __future__ import annotations

import numpy as np
import pytest

from app.algorithms.photodiode.channel import LedEmitter, received_power
from app.algorithms.photodiode.solve_trilateration import lambertian_distance, solve_trilateration
from app.simulation.photodiode import paper_c_leds, paper_c_receiver, paper_c_test_grid, simulate_powers


def test_lambertian_inversion_m1_is_paper_c_eq11():
    c, pt, h, d = 3.18e-5, 5.0, 2.0, 2.6
    p = c * pt * h**2 / d**4  # eq. 5 with cos θ = h/d, m = 1
    assert lambertian_distance(np.array(p), np.array(c * pt), np.array(1.0), np.array(h)) == pytest.approx(d)


def test_known_height_is_exact_without_noise():
    leds, rx = paper_c_leds(), paper_c_receiver()
    grid = paper_c_test_grid()
    power = received_power(grid, leds, rx)
    for p, truth in zip(power[::7], grid[::7]):
        fix = solve_trilateration(p, leds, rx, height_m=truth[2])
        np.testing.assert_allclose(fix.position_m, truth, atol=1e-9)  # linear solve of exact ranges


def test_unknown_height_search_under_a_prior():
    leds, rx = paper_c_leds(), paper_c_receiver()
    grid = paper_c_test_grid()
    grid = grid[grid[:, 2] <= 1.25]
    power = received_power(grid, leds, rx)
    for p, truth in zip(power[::5], grid[::5]):
        fix = solve_trilateration(p, leds, rx, z_range_m=(0.0, 2.0))
        np.testing.assert_allclose(fix.position_m, truth, atol=1e-4)  # Brent's xtol ≈ 1e-5 m on z


def test_noisy_baseline_error_is_measured():
    rng = np.random.default_rng(8)
    leds, rx = paper_c_leds(), paper_c_receiver()
    grid = paper_c_test_grid()
    grid = grid[grid[:, 2] <= 1.25]
    s = simulate_powers(grid, leds, rx, rng, snr_db=40.0)
    errs = [
        np.linalg.norm(solve_trilateration(p, leds, rx, z_range_m=(0.0, 2.0)).position_m - t)
        for p, t in zip(s.measured, grid)
    ]
    print(
        f"trilateration at 40 dB, heights ≤ 1.25 m: mean {np.mean(errs) * 100:.2f} cm, max {np.max(errs) * 100:.2f} cm"
    )
    assert np.mean(errs) < 0.10  # a baseline: a few cm expected at 40 dB; 10 cm flags a broken inversion


def test_failures():
    rx = paper_c_receiver()
    line = [LedEmitter(position_m=(x, 0.0, 4.0), power_w=5.0) for x in (0.0, 1.0, 3.0)]
    p = received_power([1.0, 1.0, 1.0], line, rx)[0]
    assert "collinear" in solve_trilateration(p, line, rx).reason
    leds = paper_c_leds()
    p = received_power([1.0, 1.0, 1.0], leds, rx)[0]
    p[:2] = 0.0
    fix = solve_trilateration(p, leds, rx)
    assert not fix.success and set(fix.set_aside) == {0, 1}
    with pytest.raises(ValueError, match="powers"):
        solve_trilateration(p[:3], leds, rx)
