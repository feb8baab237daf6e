"""Lambertian channel: Paper C's special case, orientation, FOV, calibrated gains, Jacobian."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.algorithms import geometry
from app.algorithms.photodiode.channel import (
    LedEmitter,
    Receiver,
    channel_gain,
    lambertian_order,
    led_arrays,
    received_power,
    received_power_and_jacobian,
    receiver_normals,
)
from app.simulation.photodiode import paper_c_leds, paper_c_receiver


def test_lambertian_order_from_half_power_angle():
    assert lambertian_order(60.0) == pytest.approx(1.0, abs=1e-12)  # Paper C Table 1: θ½ = 60° → m = 1
    assert lambertian_order(70.0) == pytest.approx(0.6461, abs=1e-4)  # docs/physics.md §2.1 (Komine)
    with pytest.raises(ValueError, match="half_power_angle_deg"):
        lambertian_order(90.0)


def test_paper_c_special_case_matches_eq5():
    leds, rx = paper_c_leds(), paper_c_receiver()
    pts = np.array([[1.5, 1.5, 2.0], [0.5, 2.5, 0.25], [2.2, 0.7, 1.3]])
    power = received_power(pts, leds, rx)
    assert power.shape == (3, 4)
    c = (1 + 1) * 1e-4 * 1.0 * 1.0 / (2 * math.pi)  # Paper C: C = (m+1) A Ts G / (2π)
    for i, p in enumerate(pts):
        for j, led in enumerate(leds):
            d = np.linalg.norm(p - led.position_m)
            cos_t = (led.position_m[2] - p[2]) / d
            expected = c / d**2 * cos_t**2 * 5.0  # eq. 5: P_r = C/d² cos^(m+1)θ P_t
            assert power[i, j] == pytest.approx(expected, rel=1e-12)  # same formula, float rounding only
    gain = channel_gain(pts, leds, rx)
    np.testing.assert_allclose(gain * 5.0, power, rtol=1e-12)


def test_calibrated_gain_equals_physical_constants():
    rx = paper_c_receiver()
    phys = LedEmitter(position_m=(1.0, 2.0, 3.0), power_w=2.0, order_m=1.5)
    k = 2.0 * 2.5 * 1e-4 / (2 * math.pi)  # K = P_t (m+1) A Ts g / 2π
    cal = LedEmitter(position_m=(1.0, 2.0, 3.0), gain_k=k * 1e6, order_m=1.5)  # µW units
    pts = np.random.default_rng(0).uniform([0, 0, 0], [3, 3, 2], size=(20, 3))
    np.testing.assert_allclose(
        received_power(pts, [cal], rx), 1e6 * received_power(pts, [phys], rx), rtol=1e-12
    )


def test_fov_and_led_back_side_give_zero():
    led = LedEmitter(position_m=(0.0, 0.0, 3.0), power_w=1.0)
    narrow = Receiver(fov_deg=30.0)
    inside = received_power([[0.5, 0.0, 0.0]], [led], narrow)  # ψ = atan(0.5/3) ≈ 9.5°
    outside = received_power([[3.0, 0.0, 0.0]], [led], narrow)  # ψ = 45°
    above = received_power([[0.0, 0.0, 3.5]], [led], Receiver())  # behind a downlight
    assert inside[0, 0] > 0 and outside[0, 0] == 0.0 and above[0, 0] == 0.0


def test_tilted_receiver_via_R_world_device():
    led = LedEmitter(position_m=(0.0, 0.0, 3.0), power_w=1.0)
    rx = Receiver()
    R = geometry.R_world_device_from_attitude(0.0, pitch_deg=20.0, roll_deg=0.0)
    p = np.array([[0.5, -0.3, 1.0]])
    tilted = received_power(p, [led], rx, R_world_device=R)
    via_normal = received_power(p, [led], rx, receiver_normal=R[:, 2])
    assert tilted[0, 0] == pytest.approx(via_normal[0, 0], rel=1e-12)
    v = p[0] - led.position_m
    d = np.linalg.norm(v)
    expected = (2 / (2 * math.pi)) * 1e-4 * (-v[2] / d) * (-(v @ R[:, 2]) / d) / d**2  # m = 1
    assert tilted[0, 0] == pytest.approx(expected, rel=1e-12)


def test_jacobian_matches_finite_differences():
    rx = Receiver(fov_deg=80.0, concentrator_index=1.5)
    leds = [
        LedEmitter(position_m=(0.3, 0.2, 3.0), normal=(0.1, 0.0, -1.0), power_w=1.0, order_m=1.3),
        LedEmitter(position_m=(2.5, 0.4, 3.1), power_w=2.0, order_m=0.8),
        LedEmitter(position_m=(1.2, 2.8, 2.9), normal=(0.0, -0.2, -1.0), power_w=1.5, order_m=2.0),
    ]
    arr = led_arrays(leds, rx)
    n = receiver_normals(1, (0.1, -0.05, 1.0))
    p = np.array([[1.1, 1.4, 0.9]])
    _, jac = received_power_and_jacobian(p, arr, rx.cos_fov, n)
    h = 1e-6
    for axis in range(3):
        dp = np.zeros((1, 3))
        dp[0, axis] = h
        fp, _ = received_power_and_jacobian(p + dp, arr, rx.cos_fov, n, with_jacobian=False)
        fm, _ = received_power_and_jacobian(p - dp, arr, rx.cos_fov, n, with_jacobian=False)
        # central differences: truncation O(h²) ≈ 1e-12 relative; 1e-6 leaves room for rounding
        np.testing.assert_allclose(jac[0, :, axis], (fp - fm)[0] / (2 * h), rtol=1e-6)


def test_concentrator_gain():
    assert Receiver(fov_deg=60.0, concentrator_index=1.5).concentrator_gain == pytest.approx(1.5**2 / 0.75)
    assert Receiver().concentrator_gain == 1.0


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"position_m": (0, 0), "power_w": 1.0}, "position_m"),
        ({"position_m": (0, 0, 3), "power_w": -1.0}, "power_w"),
        ({"position_m": (0, 0, 3)}, "power_w or gain_k"),
        ({"position_m": (0, 0, 3), "power_w": 1.0, "normal": (0, 0, 0)}, "normal"),
        ({"position_m": (0, 0, 3), "power_w": 1.0, "order_m": 0.0}, "order_m"),
    ],
)
def test_led_emitter_rejects_malformed_input(kwargs, name):
    with pytest.raises(ValueError, match=name):
        LedEmitter(**kwargs)


def test_received_power_rejects_malformed_positions():
    with pytest.raises(ValueError, match="positions_m"):
        received_power([[0.0, np.nan, 1.0]], paper_c_leds(), paper_c_receiver())
    with pytest.raises(ValueError, match="positions_m"):
        received_power([[0.0, 1.0]], paper_c_leds(), paper_c_receiver())


def test_scalar_power_and_gradient_match_the_vectorised_model() -> None:
    """The solvers' inner-loop scalar copy of the channel model must equal the vectorised one."""
    from app.algorithms.photodiode.channel import (
        led_arrays,
        led_rows,
        power_and_gradient_at,
        received_power_and_jacobian,
    )
    from app.simulation.photodiode import paper_c_leds, paper_c_receiver

    rng = np.random.default_rng(99)
    receiver = paper_c_receiver()
    arr = led_arrays(paper_c_leds(), receiver)
    rows = led_rows(arr)
    for _ in range(50):
        position = rng.uniform([0, 0, 0], [3, 3, 3.9])
        normal = rng.normal(size=3) * 0.2 + [0, 0, 1]
        normal /= np.linalg.norm(normal)
        power, jac = received_power_and_jacobian(position[None], arr, receiver.cos_fov, normal[None])
        p_list, g_list = power_and_gradient_at(tuple(position), rows, receiver.cos_fov, tuple(normal))
        # same float64 formulas, different operation order: agreement to 1e-12 relative is round-off
        np.testing.assert_allclose(p_list, power[0], rtol=1e-12, atol=0)
        np.testing.assert_allclose(np.array(g_list), jac[0], rtol=1e-10, atol=1e-300)
