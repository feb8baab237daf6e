"""Photodiode receiver noise after Komine & Nakagawa (IEEE T-CE 50(1), 2004) and SNR-targeted noise.

Komine's model (docs/physics.md §2.2), currents in A, variances in A²::

    σ²_shot    = 2 q γ P_total B + 2 q I_bg I2 B
    σ²_thermal = (8π k T / G) η A I2 B² + (16π² k T Γ / g_m) η² A² I3 B³
    SNR        = (γ P_r)² / (σ²_shot + σ²_thermal)

``P_total`` is the optical power of *all* LEDs falling on the photodiode (every LED's light produces
shot noise in the one detector, whichever code it carries); ``shot_power="own"`` uses each LED's own
power instead, as Komine's single-link formula does. ISI is not modelled (P_rISI = 0).

Bandwidth choice
----------------
For an RSS measurement the relevant bandwidth is the post-correlation (post-integration) one, not the
communication bandwidth: an integrate-and-dump over ``T_int`` has a noise-equivalent bandwidth of
``B = 1/(2 T_int)`` (docs/physics.md §2.2 and §2.3), e.g. T_int = 1 ms → B = 500 Hz. Komine's own
examples use B = 100 MHz; pass ``bandwidth_hz`` explicitly to reproduce them.

SNR convention (Paper C eq. 8)
------------------------------
Paper C writes SNR = 10 lg(P_r/N) with N the noise variance — dimensionally a ratio of electrical
signal power to noise power. We read it as Komine's electrical SNR, so a target SNR of X dB means a
per-LED power noise σ_P = P_r · 10^(−X/20) (``definition="electrical"``, the default). The alternative
``definition="optical"`` takes P_r/σ_P = 10^(X/10). Benchmarks state which one they use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from app.algorithms.photodiode.channel import Receiver

FloatArray = NDArray[np.float64]

ELECTRON_CHARGE_C = 1.602176634e-19
BOLTZMANN_J_PER_K = 1.380649e-23


@dataclass(frozen=True)
class KomineNoiseParams:
    """Komine & Nakagawa (2004) receiver noise parameters; defaults from docs/physics.md §2.2 / §7.

    The responsivity γ and the detector area A come from :class:`~.channel.Receiver`.
    """

    background_current_a: float = 5100e-6  #: I_bg, background photocurrent (worst case, Moreira 1997)
    temperature_k: float = 295.0  #: T
    open_loop_gain: float = 10.0  #: G_ol, open-loop voltage gain
    capacitance_per_area_f_per_m2: float = 112e-12 / 1e-4  #: η = 112 pF/cm²
    fet_channel_noise_factor: float = 1.5  #: Γ
    fet_transconductance_s: float = 30e-3  #: g_m = 30 mS
    noise_bandwidth_factor_i2: float = 0.562  #: I2
    noise_bandwidth_factor_i3: float = 0.0868  #: I3
    electron_charge_c: float = ELECTRON_CHARGE_C  #: q
    boltzmann_j_per_k: float = BOLTZMANN_J_PER_K  #: k

    def __post_init__(self) -> None:
        for name in (
            "temperature_k",
            "open_loop_gain",
            "capacitance_per_area_f_per_m2",
            "fet_channel_noise_factor",
            "fet_transconductance_s",
            "noise_bandwidth_factor_i2",
            "noise_bandwidth_factor_i3",
            "electron_charge_c",
            "boltzmann_j_per_k",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a finite number > 0")
        if not (math.isfinite(self.background_current_a) and self.background_current_a >= 0.0):
            raise ValueError("background_current_a must be a finite number ≥ 0")


@dataclass(frozen=True)
class NoiseBudget:
    """Per-LED noise at given received powers; arrays share the shape of the powers (…, L)."""

    variance_a2: FloatArray  #: σ²_shot + σ²_thermal, A²
    shot_variance_a2: FloatArray
    thermal_variance_a2: FloatArray
    sigma_power_w: FloatArray  #: the same noise referred to optical power: σ_I / γ, W
    snr_db: FloatArray  #: 10 lg((γ P_r)² / σ²); −inf where P_r = 0
    bandwidth_hz: float


def noise_bandwidth_hz(integration_time_s: float) -> float:
    """Noise-equivalent bandwidth of an integrate-and-dump over ``integration_time_s``: B = 1/(2 T_int)."""
    if not (math.isfinite(integration_time_s) and integration_time_s > 0.0):
        raise ValueError("integration_time_s must be a finite number > 0")
    return 1.0 / (2.0 * integration_time_s)  # §2.2: B ≈ 1/(2 T_int)


def komine_noise(
    received_power_w: ArrayLike,
    receiver: Receiver,
    *,
    bandwidth_hz: float | None = None,
    integration_time_s: float | None = None,
    params: KomineNoiseParams = KomineNoiseParams(),
    shot_power: str = "total",
) -> NoiseBudget:
    """Shot + thermal noise per LED after Komine & Nakagawa 2004 (docs/physics.md §2.2).

    Parameters
    ----------
    received_power_w : array of shape (L,) or (N, L)
        Optical power from each LED at the detector (W).
    receiver : Receiver
        Supplies γ (``responsivity_a_per_w``) and A (``area_m2``).
    bandwidth_hz, integration_time_s : float
        Exactly one: the noise bandwidth B, or T_int with B = 1/(2 T_int).
    params : KomineNoiseParams
    shot_power : {"total", "own"}
        Signal shot noise from the sum over the last axis (all LEDs on one PD) or each LED's own power.

    Returns
    -------
    NoiseBudget
    """
    p = np.asarray(received_power_w, dtype=float)
    if p.ndim == 0 or not np.all(np.isfinite(p)) or np.any(p < 0.0):
        raise ValueError("received_power_w must be a non-empty array of finite numbers ≥ 0")
    if (bandwidth_hz is None) == (integration_time_s is None):
        raise ValueError("give exactly one of bandwidth_hz and integration_time_s")
    if bandwidth_hz is None:
        assert integration_time_s is not None
        bandwidth_hz = noise_bandwidth_hz(integration_time_s)
    if not (math.isfinite(bandwidth_hz) and bandwidth_hz > 0.0):
        raise ValueError("bandwidth_hz must be a finite number > 0")
    if shot_power not in ("total", "own"):
        raise ValueError("shot_power must be 'total' or 'own'")
    q, k, t = params.electron_charge_c, params.boltzmann_j_per_k, params.temperature_k
    gamma, area = receiver.responsivity_a_per_w, receiver.area_m2
    i2, i3, b = params.noise_bandwidth_factor_i2, params.noise_bandwidth_factor_i3, bandwidth_hz
    eta = params.capacitance_per_area_f_per_m2
    p_shot = np.broadcast_to(p.sum(axis=-1, keepdims=True), p.shape) if shot_power == "total" else p
    # §2.2: σ²_shot = 2 q γ P B + 2 q I_bg I2 B
    shot = 2.0 * q * gamma * p_shot * b + 2.0 * q * params.background_current_a * i2 * b
    # §2.2: σ²_thermal = (8π k T / G) η A I2 B² + (16π² k T Γ / g_m) η² A² I3 B³
    thermal = (8.0 * math.pi * k * t / params.open_loop_gain) * eta * area * i2 * b**2 + (
        16.0 * math.pi**2 * k * t * params.fet_channel_noise_factor / params.fet_transconductance_s
    ) * eta**2 * area**2 * i3 * b**3
    thermal_arr = np.full(p.shape, thermal)
    variance = shot + thermal_arr
    with np.errstate(divide="ignore"):
        # §2.2: SNR = (γ P_r)² / σ²
        snr_db = 10.0 * np.log10((gamma * p) ** 2 / variance)
    return NoiseBudget(
        variance_a2=variance,
        shot_variance_a2=np.asarray(shot, dtype=float),
        thermal_variance_a2=thermal_arr,
        sigma_power_w=np.sqrt(variance) / gamma,  # refer σ_I to optical power: σ_P = σ_I / γ
        snr_db=snr_db,
        bandwidth_hz=float(bandwidth_hz),
    )


def sigma_for_snr(received_power: ArrayLike, snr_db: float, *, definition: str = "electrical") -> FloatArray:
    """Per-LED power noise σ_P that gives each LED the SNR ``snr_db`` (module docstring: SNR convention).

    ``electrical``: SNR = 10 lg(P_r²/σ_P²) → σ_P = P_r 10^(−SNR/20);
    ``optical``: SNR = 10 lg(P_r/σ_P) → σ_P = P_r 10^(−SNR/10). Same unit and shape as the powers.
    """
    p = np.asarray(received_power, dtype=float)
    if not np.all(np.isfinite(p)) or np.any(p < 0.0):
        raise ValueError("received_power must be finite and ≥ 0")
    if not math.isfinite(snr_db):
        raise ValueError("snr_db must be finite")
    if definition == "electrical":
        return p * 10.0 ** (-snr_db / 20.0)  # Paper C eq. 8 read as (P_r/σ)² in dB
    if definition == "optical":
        return p * 10.0 ** (-snr_db / 10.0)  # Paper C eq. 8 read literally as P_r/σ in dB
    raise ValueError("definition must be 'electrical' or 'optical'")


def noisy_powers(
    received_power: ArrayLike,
    rng: np.random.Generator,
    *,
    snr_db: float | None = None,
    sigma: ArrayLike | None = None,
    definition: str = "electrical",
) -> tuple[FloatArray, FloatArray]:
    """Draw Gaussian-noisy power measurements (Paper C eq. 7: the total noise is Gaussian).

    Parameters
    ----------
    received_power : array of shape (L,) or (N, L)
        Noise-free powers.
    rng : numpy.random.Generator
    snr_db : float, optional
        Target per-LED SNR (see :func:`sigma_for_snr`); or
    sigma : array broadcastable to the powers, optional
        Explicit noise standard deviations (e.g. :attr:`NoiseBudget.sigma_power_w`).

    Returns
    -------
    measured : ndarray, shape of the powers
        ``P + N(0, σ²)`` (may be negative for very weak LEDs, as a real correlator output can be).
    sigma : ndarray, shape of the powers
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator")
    p = np.asarray(received_power, dtype=float)
    if (snr_db is None) == (sigma is None):
        raise ValueError("give exactly one of snr_db and sigma")
    if snr_db is not None:
        s = sigma_for_snr(p, snr_db, definition=definition)
    else:
        s = np.broadcast_to(np.asarray(sigma, dtype=float), p.shape).copy()
        if not np.all(np.isfinite(s)) or np.any(s < 0.0):
            raise ValueError("sigma must be finite and ≥ 0")
    return p + s * rng.standard_normal(p.shape), s
