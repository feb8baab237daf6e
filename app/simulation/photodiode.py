"""Photodiode RSS test data: Paper C's scene and test grid, noisy powers, raw CDMA sample streams.

Paper C (Wang et al., AOS 2018, Table 1): a 3 × 3 × 4 m room, LEDs at (0,0,4), (3,0,4), (3,3,4),
(0,3,4) facing down, P_t = 5 W, θ½ = 60° → m = 1; PD FOV 90°, A = 1 cm², Ts = G = 1, receiver
horizontal. Its multi-point test (§3.3): 8 heights 0.25 … 2.0 m in 0.25 m steps, 25 points per height at
0.5 m resolution — the paper does not list them; we take x, y ∈ {0.5, 1.0, 1.5, 2.0, 2.5} (the 5 × 5
interior points of the 0.5 m grid, which excludes the walls), 200 points in all.

Noise: either a per-LED SNR (Paper C eq. 8, read as in :mod:`app.algorithms.photodiode.noise`) or the
Komine model at a stated bandwidth. Impairments: a blocked LED (its power scaled by
``blocked_fraction``, 0 = fully shadowed) and a multipath bias (a relative increase of one LED's power,
e.g. 0.2 for a reflection adding 20 %).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from app.algorithms.photodiode.cdma import drive_waveform, spreading_codes
from app.algorithms.photodiode.channel import LedEmitter, Receiver, received_power
from app.algorithms.photodiode.noise import KomineNoiseParams, komine_noise, noisy_powers
from app.simulation.scenes import paper_c_room

FloatArray = NDArray[np.float64]

PAPER_C_ROOM_SIZE_M = (3.0, 3.0, 4.0)
PAPER_C_GRID_HEIGHTS_M = tuple(0.25 * k for k in range(1, 9))
PAPER_C_GRID_XY_M = (0.5, 1.0, 1.5, 2.0, 2.5)


def paper_c_leds() -> tuple[LedEmitter, ...]:
    """Paper C's four 5 W, θ½ = 60° downlights (from :func:`app.simulation.scenes.paper_c_room`)."""
    leds = []
    for led in paper_c_room().leds:
        assert led.tx_power_w is not None and led.half_power_angle_deg is not None
        leds.append(
            LedEmitter.from_half_power_angle(
                (led.x_m, led.y_m, led.z_m),
                led.tx_power_w,
                led.half_power_angle_deg,
                code_index=led.cdma_code_index,
            )
        )
    return tuple(leds)


def paper_c_receiver() -> Receiver:
    """Paper C's PD: A = 1 cm², FOV 90°, Ts = 1, no concentrator (G = 1); γ = 0.53 A/W (Komine)."""
    return Receiver(
        area_m2=1e-4, fov_deg=90.0, filter_gain=1.0, concentrator_index=None, responsivity_a_per_w=0.53
    )


def paper_c_test_grid() -> FloatArray:
    """The 200 test points of Paper C §3.3, shape (200, 3), ordered by height, then y, then x."""
    pts = [(x, y, z) for z in PAPER_C_GRID_HEIGHTS_M for y in PAPER_C_GRID_XY_M for x in PAPER_C_GRID_XY_M]
    return np.array(pts, dtype=float)


@dataclass(frozen=True)
class PowerSamples:
    """Simulated RSS readings at N positions from L LEDs; arrays (N, L)."""

    true_powers: FloatArray  #: noise-free model powers (before impairments)
    measured: FloatArray  #: what the receiver reports
    sigmas: FloatArray  #: the noise standard deviation used per reading


def simulate_powers(
    positions_m: ArrayLike,
    leds: tuple[LedEmitter, ...],
    receiver: Receiver,
    rng: np.random.Generator,
    *,
    snr_db: float | None = None,
    snr_definition: str = "electrical",
    komine: KomineNoiseParams | None = None,
    bandwidth_hz: float | None = None,
    blocked_led: int | None = None,
    blocked_fraction: float = 0.0,
    reflection_led: int | None = None,
    reflection_bias: float = 0.0,
    receiver_normal: ArrayLike | None = None,
    R_world_device: ArrayLike | None = None,
) -> PowerSamples:
    """Noisy per-LED powers at the given positions.

    Noise: ``snr_db`` (per-LED SNR of the noise-free power), or ``komine`` with ``bandwidth_hz``
    (Komine shot + thermal, σ referred to optical power), or neither (noise-free). Impairments are applied
    to the signal before the noise; ``sigmas`` are those a receiver would believe (of the unimpaired
    powers when an SNR is targeted, from the detected total power with Komine).
    """
    truth = received_power(
        positions_m, leds, receiver, receiver_normal=receiver_normal, R_world_device=R_world_device
    )
    impaired = truth.copy()
    n_leds = truth.shape[1]
    if blocked_led is not None:
        if not (0 <= blocked_led < n_leds) or not (0.0 <= blocked_fraction <= 1.0):
            raise ValueError("blocked_led must index an LED and blocked_fraction lie in [0, 1]")
        impaired[:, blocked_led] *= blocked_fraction
    if reflection_led is not None:
        if not (0 <= reflection_led < n_leds) or reflection_bias < -1.0:
            raise ValueError("reflection_led must index an LED and reflection_bias be ≥ −1")
        impaired[:, reflection_led] *= 1.0 + reflection_bias  # NLOS adds light: P → P (1 + bias)
    if snr_db is not None and komine is not None:
        raise ValueError("give snr_db or komine, not both")
    if snr_db is not None:
        _, sigmas = noisy_powers(truth, rng, snr_db=snr_db, definition=snr_definition)
        measured = impaired + sigmas * rng.standard_normal(truth.shape)
    elif komine is not None:
        if bandwidth_hz is None:
            raise ValueError("bandwidth_hz is required with komine")
        sigmas = komine_noise(impaired, receiver, bandwidth_hz=bandwidth_hz, params=komine).sigma_power_w
        measured = impaired + sigmas * rng.standard_normal(truth.shape)
    else:
        sigmas = np.zeros_like(truth)
        measured = impaired
    return PowerSamples(truth, measured, sigmas)


@dataclass(frozen=True)
class CdmaStream:
    """A raw photodiode sample stream and what generated it."""

    samples: FloatArray  #: (S,) optical power at the detector per sample (W)
    codes: NDArray[np.int8]  #: (L, N) bipolar codes
    phases_samples: NDArray[np.int64]  #: (L,) code phase of each LED
    received_swing_w: FloatArray  #: (L,) truth: h_i (P_on − P_off)
    ambient_w: float  #: DC ambient (W)
    sigma_sample_w: float  #: per-sample noise σ (W)
    sample_rate_hz: float
    chip_rate_hz: float


def simulate_cdma_stream(
    position_m: ArrayLike,
    leds: tuple[LedEmitter, ...],
    receiver: Receiver,
    rng: np.random.Generator,
    *,
    scheme: str = "walsh",
    code_length: int = 8,
    chip_rate_hz: float = 10e3,
    samples_per_chip: int = 4,
    n_periods: int = 40,
    ambient_w: float = 0.0,
    sigma_sample_w: float | None = None,
    komine: KomineNoiseParams | None = None,
    asynchronous: bool = False,
    off_level_fraction: float = 0.0,
    blocked_led: int | None = None,
    blocked_fraction: float = 0.0,
) -> CdmaStream:
    """Sum of every LED's drive waveform × its channel gain + ambient + Gaussian noise (docs/physics.md §2.3).

    Each LED plays the code of its ``code_index`` (or its position in ``leds`` when None). Noise per
    sample: ``sigma_sample_w`` or, with ``komine``, the Komine σ at the sample bandwidth B = f_s / 2 with
    the shot noise of the mean detected power. ``asynchronous`` draws a random code phase per LED (use
    Gold codes). ``off_level_fraction`` sets P_off = fraction · P_on.
    """
    pos = np.asarray(position_m, dtype=float).reshape(1, 3)
    gains = received_power(pos, leds, receiver)[0]  # h_i · P_on,i (W), P_on = power_w
    if blocked_led is not None:
        gains[blocked_led] *= blocked_fraction
    indices = [led.code_index if led.code_index is not None else i for i, led in enumerate(leds)]
    codes = spreading_codes(scheme, code_length, indices)
    n_chips = codes.shape[1]
    period = n_chips * samples_per_chip
    sample_rate_hz = chip_rate_hz * samples_per_chip
    phases = (
        rng.integers(0, period, size=len(leds)).astype(np.int64)
        if asynchronous
        else np.zeros(len(leds), np.int64)
    )
    total = np.full(n_periods * period, float(ambient_w))
    for i in range(len(leds)):
        wave = drive_waveform(
            codes[i],
            chip_rate_hz=chip_rate_hz,
            sample_rate_hz=sample_rate_hz,
            n_periods=n_periods,
            on_level_w=1.0,
            off_level_w=off_level_fraction,
            phase_samples=int(phases[i]),
        )
        total += gains[i] * wave  # r[n] = Σ h_i x_i[n] + b
    if komine is not None:
        mean_power = np.array([float(total.mean())])
        sigma = float(
            komine_noise(
                mean_power, receiver, bandwidth_hz=sample_rate_hz / 2.0, params=komine
            ).sigma_power_w[0]
        )
    else:
        sigma = float(sigma_sample_w or 0.0)
    samples = total + sigma * rng.standard_normal(total.shape)
    swing = gains * (1.0 - off_level_fraction)
    return CdmaStream(samples, codes, phases, swing, float(ambient_w), sigma, sample_rate_hz, chip_rate_hz)
