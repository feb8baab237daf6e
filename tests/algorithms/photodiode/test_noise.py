"""Komine & Nakagawa noise: magnitudes against docs/physics.md §2.2, bandwidth, SNR-targeted noise."""

from __future__ import annotations

import numpy as np
import pytest

from app.algorithms.photodiode.channel import Receiver
from app.algorithms.photodiode.noise import komine_noise, noise_bandwidth_hz, noisy_powers, sigma_for_snr


@pytest.mark.parametrize("bandwidth_hz, sigma_na", [(100e6, 365.0), (1e6, 30.3), (10e3, 3.03), (1e3, 0.96)])
def test_dark_noise_matches_reference_table(bandwidth_hz, sigma_na):
    rx = Receiver(responsivity_a_per_w=0.54)  # the table's γ
    budget = komine_noise(np.array([0.0]), rx, bandwidth_hz=bandwidth_hz)
    # the table quotes 3 significant figures → 1 % tolerance (0.96 nA is rounded to 2 figures: 1.5 %)
    assert np.sqrt(budget.variance_a2[0]) * 1e9 == pytest.approx(sigma_na, rel=0.015)


def test_shot_noise_from_total_power_and_snr():
    rx = Receiver()
    p = np.array([7e-6, 3e-6, 1e-6])
    total = komine_noise(p, rx, bandwidth_hz=1e6)
    own = komine_noise(p, rx, bandwidth_hz=1e6, shot_power="own")
    assert np.all(total.variance_a2 >= own.variance_a2)
    assert np.ptp(total.variance_a2) == pytest.approx(0.0, abs=1e-30)  # one detector: same σ for all codes
    snr = 10 * np.log10((rx.responsivity_a_per_w * p) ** 2 / total.variance_a2)
    np.testing.assert_allclose(total.snr_db, snr)
    np.testing.assert_allclose(total.sigma_power_w, np.sqrt(total.variance_a2) / rx.responsivity_a_per_w)


def test_bandwidth_from_integration_time():
    assert noise_bandwidth_hz(1e-3) == pytest.approx(500.0)  # B = 1/(2 T_int)
    a = komine_noise(np.array([1e-6]), Receiver(), integration_time_s=1e-3)
    b = komine_noise(np.array([1e-6]), Receiver(), bandwidth_hz=500.0)
    assert a.variance_a2[0] == b.variance_a2[0]
    with pytest.raises(ValueError, match="exactly one"):
        komine_noise(np.array([1e-6]), Receiver(), integration_time_s=1e-3, bandwidth_hz=500.0)


def test_noisy_powers_hit_target_snr():
    rng = np.random.default_rng(42)
    p = np.full(20000, 2e-6)
    measured, sigma = noisy_powers(p, rng, snr_db=30.0)
    assert sigma[0] == pytest.approx(2e-6 * 10 ** (-1.5))  # electrical SNR: σ = P 10^(−SNR/20)
    # 20000 draws: the sample std is within ~1 % (1/sqrt(2N) = 0.5 %) of σ
    assert np.std(measured - p) == pytest.approx(sigma[0], rel=0.02)
    assert sigma_for_snr(p[:1], 30.0, definition="optical")[0] == pytest.approx(2e-9)  # P/σ = 10^3


def test_noise_rejects_malformed_input():
    with pytest.raises(ValueError, match="received_power_w"):
        komine_noise(np.array([-1.0]), Receiver(), bandwidth_hz=1e3)
    with pytest.raises(ValueError, match="rng"):
        noisy_powers(np.ones(3), np.random, snr_db=10.0)  # the global RNG is not accepted
    with pytest.raises(ValueError, match="definition"):
        sigma_for_snr(np.ones(3), 10.0, definition="dbm")
