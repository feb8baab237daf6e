"""CRLB: agreement with the closed-form gradient of docs/physics.md §6, scaling, known height."""

from __future__ import annotations

import numpy as np
import pytest

from app.algorithms.photodiode.channel import received_power
from app.algorithms.photodiode.crlb import position_crlb
from app.algorithms.photodiode.noise import komine_noise
from app.simulation.photodiode import paper_c_leds, paper_c_receiver


def test_fisher_matches_reference_log_gradient():
    leds, rx = paper_c_leds(), paper_c_receiver()
    p = np.array([1.2, 0.8, 1.1])
    power = received_power(p, leds, rx)[0]
    sig = 0.01 * power
    out = position_crlb(p, leds, rx, sig)
    fisher = np.zeros((3, 3))
    for led, pw, s in zip(leds, power, sig):
        d2 = np.sum((p - led.position_m) ** 2)
        h = led.position_m[2] - p[2]
        # §6: ∂lnH/∂x = −(m+3)(x−x_i)/d², ∂lnH/∂z = −(m+1)/h + (m+3) h/d²  (m = 1)
        g = pw * np.array(
            [-4 * (p[0] - led.position_m[0]) / d2, -4 * (p[1] - led.position_m[1]) / d2, -2 / h + 4 * h / d2]
        )
        fisher += np.outer(g, g) / s**2
    np.testing.assert_allclose(out.fisher, fisher, rtol=1e-10)
    assert out.rms_m == pytest.approx(np.sqrt(np.trace(np.linalg.inv(fisher))), rel=1e-10)


def test_bound_scales_with_noise_and_known_height_helps():
    leds, rx = paper_c_leds(), paper_c_receiver()
    p = np.array([1.5, 1.5, 1.0])
    sig = 1e-8 * np.ones(4)
    a = position_crlb(p, leds, rx, sig)
    b = position_crlb(p, leds, rx, 2 * sig)
    assert b.rms_m == pytest.approx(2 * a.rms_m)  # J ∝ 1/σ²
    k = position_crlb(p, leds, rx, sig, known_height=True)
    assert k.covariance_m2.shape == (2, 2) and k.rms_m <= a.rms_m


def test_komine_bound_magnitude_paper_c_room():
    """Paper C room at B = 1 MHz: the bound the ~cm metaheuristic results correspond to (§6 'typical')."""
    leds, rx = paper_c_leds(), paper_c_receiver()
    p = np.array([1.5, 1.5, 1.0])
    budget = komine_noise(received_power(p, leds, rx)[0], rx, bandwidth_hz=1e6)
    out = position_crlb(p, leds, rx, budget.sigma_power_w)
    print(f"CRLB at (1.5, 1.5, 1.0), Komine, B = 1 MHz, 5 W: {out.rms_m * 100:.3f} cm")
    # measured 2.0 cm: background-shot-limited (I_bg = 5.1 mA), corner LEDs 2.5–3.5 m away, no concentrator;
    # §6 quotes 2 cm for 1 W with a 1.5-index concentrator and closer LEDs — same order, as it should be
    assert 0.005 < out.rms_m < 0.05


def test_unidentifiable_geometry_gives_infinite_bound():
    leds, rx = paper_c_leds(), paper_c_receiver()
    out = position_crlb([1.5, 1.5, 1.0], leds[:2], rx, [1e-8, 1e-8])  # 2 LEDs, 3 unknowns
    assert out.rms_m == np.inf
    with pytest.raises(ValueError, match="sigmas"):
        position_crlb([1.5, 1.5, 1.0], leds, rx, [1e-8, 0.0, 1e-8, 1e-8])
