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

Real-log realism (second half of the module): a five-LED hall (:func:`five_led_hall`), a *true
installation* that differs from the nominal map the solver is given (:func:`draw_pd_installation`,
:func:`true_received_power`), a robot path with an unknown slowly varying receiver tilt
(:func:`robot_trajectory`), runs of blocked LEDs (:func:`blockage_runs`), a noisy run
(:func:`simulate_pd_run`) and a calibration survey (:func:`survey_powers`). The ranges are our
assumption [U], tied to what the RSS logs of a real robot show (one upward photodiode at ~0.31 m, five
calibrated ceiling LEDs, 1 Hz): measured / model-at-truth − 1 spreading 5–40 % per LED with biases up to
+35 % after calibration, against 0.2–1.3 % noise at rest, and shadowed LEDs reading 5–30 % of the model
for runs of epochs, often two of five at once.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from app.algorithms.geometry import R_world_device_from_attitude, heading_of_direction_deg
from app.algorithms.photodiode.cdma import drive_waveform, spreading_codes
from app.algorithms.photodiode.channel import (
    LedArrays,
    LedEmitter,
    Receiver,
    as_positions,
    led_arrays,
    received_power,
    received_power_and_jacobian,
    receiver_normals,
)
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


# ---------------------------------------------------------------------------------------------------------
# Real-log realism: a five-LED hall, a true installation unlike its map, a robot run, blockage, a survey
# ---------------------------------------------------------------------------------------------------------

#: the five-LED hall: x × y × ceiling height (m)
FIVE_LED_HALL_SIZE_M = (4.0, 4.0, 3.0)
#: LED centres on the ceiling (x, y in m): an irregular pentagon, neighbours 1.36–1.76 m apart, no rectangle
FIVE_LED_HALL_LED_XY_M = ((0.95, 1.00), (2.70, 0.85), (3.25, 2.45), (1.95, 3.20), (0.75, 2.55))
#: the robot's upward photodiode height above the floor (m), as in the real logs
FIVE_LED_HALL_ROBOT_HEIGHT_M = 0.31


def five_led_hall() -> tuple[LedEmitter, ...]:
    """The nominal map of a 4 × 4 × 3 m hall (:data:`FIVE_LED_HALL_SIZE_M`) with five downlights.

    The LEDs sit on the ceiling (z = 3 m) at :data:`FIVE_LED_HALL_LED_XY_M`, face straight down and are
    Paper C's fixtures: P_t = 5 W, θ½ = 60° (m = 1), CDMA codes 0–4. Use :func:`paper_c_receiver` for the
    photodiode (A = 1 cm², FOV 90°: from anywhere 0.3 m off the walls at the robot height every LED is
    seen ≤ 56° off the vertical, well inside the FOV, so no other receiver is needed).

    Returns
    -------
    tuple of 5 LedEmitter
        Physical LEDs (``power_w`` set); this is the *map* a solver is given, not the truth
        (:func:`draw_pd_installation`).
    """
    ceiling_m = FIVE_LED_HALL_SIZE_M[2]
    return tuple(
        LedEmitter.from_half_power_angle((x, y, ceiling_m), 5.0, 60.0, code_index=i)
        for i, (x, y) in enumerate(FIVE_LED_HALL_LED_XY_M)
    )


def _read_only(a: FloatArray) -> FloatArray:
    out = np.array(a, dtype=float)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class PdInstallation:
    """How a venue's LEDs really behave, against the nominal map ``leds`` a solver is given.

    Per LED i (arrays of length L, or (L, J) / (L, J, 2) for the J multipath modes)::

        K_true   = K_map · (1 + gain_bias)                       (on-axis power error, K_map with m_map)
        m_true   = m_map · order_factor
        P_los    = K_true cos^m_true(φ) cos ψ / d² · (1 + asymmetry · sin φ cos(α − asymmetry_azimuth))
        P_floor  = multipath_level · K_true / h² · s(x, y),  s = 1 + Σ_j A_j cos(k_j·(x, y) + ϕ_j)
        P        = P_los + P_floor

    α is the azimuth of the LED → receiver ray around the LED normal, measured in the LED's tangent basis
    (e₁ = x̂ projected off the normal, e₂ = e₁ × n_L: for a downlight α is the venue azimuth,
    counter-clockwise from +x). h = z_LED − z_receiver, so ``K_true / h²`` is the LOS power directly below
    the LED at the receiver's height.
    """

    leds: tuple[LedEmitter, ...]  #: the nominal map (positions, normals, P_t or K, m_map)
    gain_bias: FloatArray  #: (L,) relative error of the on-axis gain
    order_factor: FloatArray  #: (L,) m_true / m_map
    asymmetry: FloatArray  #: (L,) amplitude a of the first azimuthal harmonic of the pattern
    asymmetry_azimuth_rad: FloatArray  #: (L,) θ₀, azimuth of the brightest side (rad)
    multipath_level: FloatArray  #: (L,) diffuse floor / LOS power directly below the LED
    multipath_wavevector_rad_m: FloatArray  #: (L, J, 2) k_j of the floor's spatial modes (rad/m)
    multipath_phase_rad: FloatArray  #: (L, J) ϕ_j
    multipath_amplitude: FloatArray  #: (L, J) A_j (Σ_j A_j < 1 keeps the floor positive)

    def __post_init__(self) -> None:
        n = len(self.leds)
        j = self.multipath_amplitude.shape[1] if self.multipath_amplitude.ndim == 2 else -1
        per_led = (self.gain_bias, self.order_factor, self.asymmetry, self.asymmetry_azimuth_rad)
        if (
            n == 0
            or any(np.shape(a) != (n,) for a in (*per_led, self.multipath_level))
            or np.shape(self.multipath_amplitude) != (n, j)
            or np.shape(self.multipath_phase_rad) != (n, j)
            or np.shape(self.multipath_wavevector_rad_m) != (n, j, 2)
        ):
            raise ValueError("PdInstallation arrays must have shapes (L,), (L, J) and (L, J, 2)")
        if np.any(self.gain_bias <= -1.0) or np.any(self.order_factor <= 0.0):
            raise ValueError("gain_bias must be > −1 and order_factor > 0")

    @property
    def count(self) -> int:
        """Number of LEDs L."""
        return len(self.leds)

    @property
    def true_orders_m(self) -> FloatArray:
        """m_true = m_map · order_factor, shape (L,)."""
        return np.array([led.order_m for led in self.leds]) * self.order_factor

    def true_gains_k(self, receiver: Receiver) -> FloatArray:
        """K_true = K_map · (1 + gain_bias), shape (L,), in the unit of K_map (W·m² for physical LEDs)."""
        return led_arrays(self.leds, receiver).gains_k * (1.0 + self.gain_bias)


def ideal_pd_installation(leds: tuple[LedEmitter, ...] | list[LedEmitter]) -> PdInstallation:
    """An installation that is exactly its map: no gain or order error, no asymmetry, no multipath."""
    leds = tuple(leds)
    n = len(leds)
    return PdInstallation(
        leds=leds,
        gain_bias=_read_only(np.zeros(n)),
        order_factor=_read_only(np.ones(n)),
        asymmetry=_read_only(np.zeros(n)),
        asymmetry_azimuth_rad=_read_only(np.zeros(n)),
        multipath_level=_read_only(np.zeros(n)),
        multipath_wavevector_rad_m=_read_only(np.zeros((n, 1, 2))),
        multipath_phase_rad=_read_only(np.zeros((n, 1))),
        multipath_amplitude=_read_only(np.zeros((n, 1))),
    )


def _check_range(name: str, value: tuple[float, float], lower: float, upper: float = math.inf) -> None:
    lo, hi = value
    if not (math.isfinite(lo) and math.isfinite(hi) and lower <= lo <= hi <= upper):
        raise ValueError(f"{name} must be (low, high) with {lower:g} ≤ low ≤ high ≤ {upper:g}")


def draw_pd_installation(
    leds: tuple[LedEmitter, ...] | list[LedEmitter],
    rng: np.random.Generator,
    *,
    gain_bias_range: tuple[float, float] = (-0.15, 0.35),
    order_factor_range: tuple[float, float] = (0.75, 1.3),
    asymmetry_range: tuple[float, float] = (0.03, 0.25),
    multipath_level_range: tuple[float, float] = (0.01, 0.04),
    multipath_wavelength_range_m: tuple[float, float] = (2.0, 6.0),
    multipath_variation: float = 0.5,
    n_multipath_modes: int = 3,
) -> PdInstallation:
    """Draw a true installation for the nominal map ``leds`` (model in :class:`PdInstallation`).

    Every range is our assumption [U], chosen so that the simulated logs look like a real robot's (module
    docstring: 5–40 % spread and up to +35 % bias of measured / model − 1 per LED after calibration, with
    0.2–1.3 % noise):

    * ``gain_bias_range`` U(−0.15, +0.35): binning of LED flux (±10 % is a datasheet tolerance), driver
      current, ageing and dirt on the diffuser; skewed upwards because the real logs' biases reach +35 %
      and a map built from datasheet values tends to be conservative. Calibration absorbs it.
    * ``order_factor_range`` m_true = m_map · U(0.75, 1.3): a real beam is not the catalogue θ½ (secondary
      optics, diffuser, housing; θ½ = 60° ± ~8°). Calibration absorbs most of it.
    * ``asymmetry_range`` a ∈ U(0.03, 0.25), θ₀ ∈ U(0, 2π): a fixture is not rotationally symmetric
      (off-centre die, tilted mounting, a reflector or housing shading one side); the factor
      1 + a sin φ cos(α − θ₀) is 1 below the LED and 1 ± a·sin φ (up to ±20 % at the hall's φ ≈ 55°).
      A rotationally symmetric (K, m) cannot absorb it: it is the main residual after calibration.
    * ``multipath_level_range`` U(0.01, 0.04) of the LOS power directly below the LED: diffuse first
      reflections off walls, floor, furniture (ρ ≈ 0.3–0.8) add a floor that varies slowly over the room;
      relative to the LOS power it grows from 1–4 % below the LED to 10–40 % at the far edge (where the
      LOS power is ~10 % of the power below). A fitted m absorbs most of that radial growth (it comes out
      lower than m_true); its non-radial variation remains. Its shape s(x, y) has ``n_multipath_modes`` plane-wave modes of wavelength U(2, 6) m in random
      directions with amplitudes summing to ``multipath_variation`` (s ∈ [0.5, 1.5] by default).

    Pass (0, 0) / (1, 1) ranges to switch an effect off (:func:`ideal_pd_installation` switches all off).

    Parameters
    ----------
    leds : sequence of LedEmitter, length L
        The nominal map.
    rng : numpy.random.Generator
        The only source of randomness.

    Returns
    -------
    PdInstallation
    """
    leds = tuple(leds)
    if len(leds) == 0:
        raise ValueError("leds must not be empty")
    _check_range("gain_bias_range", gain_bias_range, -0.99)
    _check_range("order_factor_range", order_factor_range, 1e-3)
    _check_range("asymmetry_range", asymmetry_range, 0.0, 0.99)
    _check_range("multipath_level_range", multipath_level_range, 0.0)
    _check_range("multipath_wavelength_range_m", multipath_wavelength_range_m, 1e-3)
    if not (0.0 <= multipath_variation < 1.0):
        raise ValueError("multipath_variation must be in [0, 1) (the floor must stay positive)")
    if n_multipath_modes < 1:
        raise ValueError("n_multipath_modes must be ≥ 1")
    n, j = len(leds), n_multipath_modes
    gain_bias = rng.uniform(*gain_bias_range, size=n)
    order_factor = rng.uniform(*order_factor_range, size=n)
    asymmetry = rng.uniform(*asymmetry_range, size=n)
    asymmetry_azimuth = rng.uniform(0.0, 2.0 * math.pi, size=n)
    level = rng.uniform(*multipath_level_range, size=n)
    wavelength_m = rng.uniform(*multipath_wavelength_range_m, size=(n, j))
    direction = rng.uniform(0.0, 2.0 * math.pi, size=(n, j))
    # k_j = 2π/λ_j · (cos β_j, sin β_j)
    wavevector = (2.0 * math.pi / wavelength_m)[:, :, None] * np.stack(
        [np.cos(direction), np.sin(direction)], axis=2
    )
    phase = rng.uniform(0.0, 2.0 * math.pi, size=(n, j))
    weights = rng.uniform(0.5, 1.0, size=(n, j))
    amplitude = multipath_variation * weights / weights.sum(axis=1, keepdims=True)  # Σ_j A_j = variation
    return PdInstallation(
        leds=leds,
        gain_bias=_read_only(gain_bias),
        order_factor=_read_only(order_factor),
        asymmetry=_read_only(asymmetry),
        asymmetry_azimuth_rad=_read_only(asymmetry_azimuth),
        multipath_level=_read_only(level),
        multipath_wavevector_rad_m=_read_only(wavevector),
        multipath_phase_rad=_read_only(phase),
        multipath_amplitude=_read_only(amplitude),
    )


def _tangent_basis(normal: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(e₁, e₂) ⊥ n: e₁ = x̂ (or ŷ when n ∥ x̂) projected off n, e₂ = e₁ × n (for n = −ẑ: x̂, ŷ)."""
    ref = np.array([1.0, 0.0, 0.0]) if abs(float(normal[0])) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = ref - float(ref @ normal) * normal  # Gram–Schmidt: remove the normal component
    e1 = e1 / float(np.linalg.norm(e1))
    return e1, np.cross(e1, normal)


def true_received_power(
    installation: PdInstallation,
    positions_m: ArrayLike,
    receiver: Receiver,
    R_world_device: ArrayLike | None = None,
) -> FloatArray:
    """Powers the real installation produces (model in :class:`PdInstallation`), noise- and blockage-free.

    Parameters
    ----------
    installation : PdInstallation
    positions_m : array of shape (3,) or (N, 3)
        Receiver positions in the venue frame (m).
    receiver : Receiver
    R_world_device : array of shape (3, 3) or (N, 3, 3), optional
        Receiver attitude (the PD looks along device +z); None means horizontal, facing up. It tilts the
        LOS term (cos ψ and the FOV); the diffuse floor is taken as tilt-independent (light from the
        whole upper hemisphere: a ±5° tilt changes it by < 0.4 %).

    Returns
    -------
    ndarray of shape (N, L)
        Received power in the unit of the map's K (W for physical LEDs). With
        :func:`ideal_pd_installation` it equals :func:`~app.algorithms.photodiode.channel.received_power`
        of the map exactly.
    """
    p = as_positions(positions_m)
    nominal = led_arrays(installation.leds, receiver)
    true_leds = LedArrays(
        positions_m=nominal.positions_m,
        normals=nominal.normals,
        gains_k=nominal.gains_k * (1.0 + installation.gain_bias),  # K_true = K_map (1 + b)
        orders_m=nominal.orders_m * installation.order_factor,  # m_true = m_map · f
    )
    normals_r = receiver_normals(p.shape[0], None, R_world_device)
    # LOS: K_true cos^m_true φ cos ψ / d² (0 outside the FOV or behind the LED)
    power, _ = received_power_and_jacobian(p, true_leds, receiver.cos_fov, normals_r, with_jacobian=False)
    v = p[:, None, :] - nominal.positions_m[None, :, :]  # (N, L, 3): LED → receiver
    d = np.maximum(np.linalg.norm(v, axis=2), 1e-9)
    for i in range(installation.count):
        a = float(installation.asymmetry[i])
        if a != 0.0:
            e1, e2 = _tangent_basis(nominal.normals[i])
            theta0 = float(installation.asymmetry_azimuth_rad[i])
            u0 = math.cos(theta0) * e1 + math.sin(theta0) * e2  # unit tangent towards the brightest side
            # v̂·u₀ = sin φ cos(α − θ₀) since u₀ ⊥ n_L; factor 1 + a sin φ cos(α − θ₀)
            power[:, i] *= 1.0 + a * (v[:, i, :] @ u0) / d[:, i]
    height_m = np.maximum(nominal.positions_m[None, :, 2] - p[:, 2:3], 0.1)  # (N, L): h = z_LED − z
    below_w = true_leds.gains_k[None, :] / height_m**2  # LOS power directly below: K_true / h²
    xy = p[:, :2]
    for i in range(installation.count):
        level = float(installation.multipath_level[i])
        if level == 0.0:
            continue
        k = installation.multipath_wavevector_rad_m[i]  # (J, 2)
        # s(x, y) = 1 + Σ_j A_j cos(k_j·(x, y) + ϕ_j)
        shape = (
            1.0
            + np.cos(xy @ k.T + installation.multipath_phase_rad[i][None, :])
            @ (installation.multipath_amplitude[i])
        )
        power[:, i] += level * below_w[:, i] * shape  # diffuse floor: level · K_true/h² · s
    return power


def robot_trajectory(
    rng: np.random.Generator,
    size_m: Sequence[float],
    n_epochs: int,
    height_m: float,
    speed_m_s: float = 0.3,
    dt_s: float = 1.0,
    margin_m: float = 0.3,
    *,
    turn_rate_sigma_deg_s: float = 12.0,
    turn_rate_tau_s: float = 4.0,
    tilt_sigma_deg: float = 2.0,
    tilt_tau_s: float = 20.0,
    max_tilt_deg: float = 5.0,
) -> tuple[FloatArray, FloatArray]:
    """A smooth robot path inside the venue and the unknown receiver attitude at each epoch.

    Path: constant speed; the travel direction turns at a rate that is an Ornstein–Uhlenbeck process
    (std ``turn_rate_sigma_deg_s``, correlation time ``turn_rate_tau_s``: curves of ~1–2 m radius at
    0.3 m/s), integrated in 20 sub-steps per epoch, and the robot bounces (mirror reflection) off the box
    [margin, size − margin]². z = ``height_m`` throughout.

    Attitude: heading along the travel direction (device +y forward); pitch and roll each an independent
    Ornstein–Uhlenbeck process (stationary std ``tilt_sigma_deg``, correlation time ``tilt_tau_s``),
    clipped to ±``max_tilt_deg`` — floor unevenness, acceleration and a mast that is not quite vertical
    [U]; a solver that assumes a horizontal receiver does not know it.

    Parameters
    ----------
    rng : numpy.random.Generator
    size_m : sequence of 2 or 3 floats
        Venue x and y extent (m); a third (height) entry is ignored.
    n_epochs : int
        Number of epochs N (≥ 1).
    height_m : float
        Receiver height above the floor (m).
    speed_m_s, dt_s, margin_m : float
        Speed (m/s), epoch interval (s), keep-out distance from the walls (m).

    Returns
    -------
    positions_m : ndarray of shape (N, 3)
        Venue frame, metres.
    R_world_device : ndarray of shape (N, 3, 3)
        :func:`app.algorithms.geometry.R_world_device_from_attitude` (heading, pitch, roll) per epoch.
    """
    size = [float(s) for s in size_m]
    if len(size) not in (2, 3):
        raise ValueError("size_m must have 2 or 3 entries")
    lo = np.array([margin_m, margin_m])
    hi = np.array([size[0] - margin_m, size[1] - margin_m])
    if n_epochs < 1:
        raise ValueError("n_epochs must be ≥ 1")
    if not (speed_m_s >= 0.0 and dt_s > 0.0 and margin_m >= 0.0 and max_tilt_deg >= 0.0):
        raise ValueError("speed_m_s, margin_m, max_tilt_deg must be ≥ 0 and dt_s > 0")
    n_sub = 20
    h_s = dt_s / n_sub
    if np.any(hi - lo <= speed_m_s * h_s):
        raise ValueError("the venue minus its margin leaves no room to move")
    xy = lo + (hi - lo) * rng.uniform(size=2)
    direction = rng.uniform(0.0, 2.0 * math.pi)  # math angle, counter-clockwise from +x
    turn_sigma = math.radians(turn_rate_sigma_deg_s)
    turn_rate = turn_sigma * rng.standard_normal()
    # exact OU step: x ← x e^{−h/τ} + σ √(1 − e^{−2h/τ}) ξ
    turn_decay = math.exp(-h_s / turn_rate_tau_s)
    turn_kick = turn_sigma * math.sqrt(1.0 - turn_decay**2)
    positions = np.empty((n_epochs, 3))
    directions = np.empty(n_epochs)
    for k in range(n_epochs):
        positions[k] = (xy[0], xy[1], height_m)
        directions[k] = direction
        for _ in range(n_sub):
            turn_rate = turn_rate * turn_decay + turn_kick * rng.standard_normal()
            direction += turn_rate * h_s
            xy = xy + speed_m_s * h_s * np.array([math.cos(direction), math.sin(direction)])
            for axis in (0, 1):  # bounce: mirror the position and the velocity component at the margin
                if xy[axis] < lo[axis] or xy[axis] > hi[axis]:
                    edge = lo[axis] if xy[axis] < lo[axis] else hi[axis]
                    xy[axis] = 2.0 * edge - xy[axis]
                    direction = math.pi - direction if axis == 0 else -direction
    tilt_decay = math.exp(-dt_s / tilt_tau_s)
    tilt_kick = tilt_sigma_deg * math.sqrt(1.0 - tilt_decay**2)
    tilt = np.empty((n_epochs, 2))  # (pitch, roll) in degrees
    tilt[0] = tilt_sigma_deg * rng.standard_normal(2)  # start in the stationary distribution
    for k in range(1, n_epochs):
        tilt[k] = tilt[k - 1] * tilt_decay + tilt_kick * rng.standard_normal(2)
    tilt = np.clip(tilt, -max_tilt_deg, max_tilt_deg)
    R = np.stack(
        [
            R_world_device_from_attitude(
                heading_of_direction_deg(math.cos(a), math.sin(a)), float(pitch), float(roll)
            )
            for a, (pitch, roll) in zip(directions, tilt, strict=True)
        ]
    )
    return positions, R


def blockage_runs(
    rng: np.random.Generator,
    n_epochs: int,
    n_leds: int,
    blocked_epoch_fraction: float = 0.2,
    max_blocked: int = 2,
    *,
    run_length_range: tuple[int, int] = (3, 15),
    factor_range: tuple[float, float] = (0.0, 0.3),
) -> FloatArray:
    """Attenuation factors (N, L) of LEDs shadowed by a person, a shelf or the robot's own mast.

    1 everywhere except in runs of consecutive epochs (lengths uniform in ``run_length_range``,
    inclusive) in which 1 … ``max_blocked`` LEDs (count uniform, LEDs drawn without replacement) read a
    fraction U(``factor_range``) of their power, one factor per LED and run. The runs cover
    round(``blocked_epoch_fraction`` · N) epochs exactly (the last run is shortened to fit) and are
    separated by gaps of ≥ 1 unblocked epoch placed at random (uniform composition of the free epochs).
    Real logs: 5–30 % of the model for runs of epochs, often two of five LEDs at once.

    Parameters
    ----------
    rng : numpy.random.Generator
    n_epochs, n_leds : int
        N ≥ 1 and L ≥ 1.
    blocked_epoch_fraction : float
        Fraction of epochs with ≥ 1 blocked LED, in [0, 1).
    max_blocked : int
        Most LEDs blocked at once, 1 ≤ max_blocked ≤ L (e.g. 3).

    Returns
    -------
    ndarray of shape (N, L)
        Multiplicative factors in [0, 1].
    """
    if n_epochs < 1 or n_leds < 1:
        raise ValueError("n_epochs and n_leds must be ≥ 1")
    if not (0.0 <= blocked_epoch_fraction < 1.0):
        raise ValueError("blocked_epoch_fraction must be in [0, 1)")
    if not (1 <= max_blocked <= n_leds):
        raise ValueError("max_blocked must be in [1, n_leds]")
    shortest, longest = run_length_range
    if not (1 <= shortest <= longest):
        raise ValueError("run_length_range must be (low, high) with 1 ≤ low ≤ high")
    _check_range("factor_range", factor_range, 0.0, 1.0)
    attenuation = np.ones((n_epochs, n_leds))
    target = round(blocked_epoch_fraction * n_epochs)
    lengths: list[int] = []
    while sum(lengths) < target:
        lengths.append(int(rng.integers(shortest, longest + 1)))
    if lengths:
        lengths[-1] -= sum(lengths) - target  # trim the last run so the runs cover `target` epochs
    free = n_epochs - target
    n_runs = len(lengths)
    # gaps g_0 … g_R (before, between, after the runs): interior gaps ≥ 1 when there is room
    interior_min = 1 if free >= n_runs - 1 else 0
    spare = free - interior_min * max(n_runs - 1, 0)
    # uniform composition of `spare` into n_runs + 1 non-negative parts (stars and bars)
    cuts = np.sort(rng.integers(0, spare + 1, size=n_runs))
    gaps = np.diff(np.concatenate([[0], cuts, [spare]]))
    start = 0
    for r, length in enumerate(lengths):
        start += int(gaps[r]) + (interior_min if r > 0 else 0)
        k = int(rng.integers(1, max_blocked + 1))
        chosen = rng.choice(n_leds, size=k, replace=False)
        attenuation[start : start + length, chosen] = rng.uniform(*factor_range, size=k)[None, :]
        start += length
    return attenuation


@dataclass(frozen=True, eq=False)
class PdRun:
    """A simulated robot run: readings and truth per epoch; arrays (N, L) unless stated."""

    measured: FloatArray  #: what the receiver reports (unit of the map's K; W for physical LEDs)
    sigmas: FloatArray  #: the noise σ a receiver would believe at rest (noise_rel · unattenuated power)
    positions_m: FloatArray  #: (N, 3) true receiver positions
    attenuation: FloatArray  #: blockage factors applied (1 = clear)
    true_powers: FloatArray  #: :func:`true_received_power` before blockage and noise
    noise_rel: FloatArray  #: (L,) relative noise σ/P drawn per LED
    R_world_device: FloatArray | None  #: (N, 3, 3) true receiver attitude, None = horizontal


def _noise_rel(rng: np.random.Generator, n_leds: int, noise_rel_range: tuple[float, float]) -> FloatArray:
    _check_range("noise_rel_range", noise_rel_range, 0.0)
    return rng.uniform(*noise_rel_range, size=n_leds)


def simulate_pd_run(
    installation: PdInstallation,
    positions_m: ArrayLike,
    receiver: Receiver,
    rng: np.random.Generator,
    *,
    R_world_device: ArrayLike | None = None,
    attenuation: ArrayLike | None = None,
    noise_rel_range: tuple[float, float] = (0.002, 0.013),
) -> PdRun:
    """Noisy readings of a run: P_meas = P_true · attenuation + σ ξ, σ = noise_rel · P_true, ξ ~ N(0, 1).

    ``noise_rel`` is drawn per LED from U(``noise_rel_range``) (real logs at rest: 0.2–1.3 %). σ is of
    the *unattenuated* power — what a receiver that estimated its noise at rest would believe — and is
    returned as ``sigmas``. Readings are not clipped at 0 (a fully shadowed LED can read slightly < 0).

    Parameters
    ----------
    installation : PdInstallation
    positions_m : array of shape (N, 3)
        True receiver positions (m).
    receiver : Receiver
    rng : numpy.random.Generator
    R_world_device : array of shape (3, 3) or (N, 3, 3), optional
        True receiver attitude (e.g. from :func:`robot_trajectory`); None = horizontal.
    attenuation : array of shape (N, L), optional
        Blockage factors (e.g. :func:`blockage_runs`); None = nothing blocked.
    noise_rel_range : (float, float)
        Range of the relative noise σ/P per LED.

    Returns
    -------
    PdRun
    """
    p = as_positions(positions_m)
    truth = true_received_power(installation, p, receiver, R_world_device)
    if attenuation is None:
        factors = np.ones_like(truth)
    else:
        factors = np.asarray(attenuation, dtype=float)
        if factors.shape != truth.shape or not np.all((factors >= 0.0) & (factors <= 1.0)):
            raise ValueError(f"attenuation must have shape {truth.shape} with values in [0, 1]")
    noise_rel = _noise_rel(rng, truth.shape[1], noise_rel_range)
    sigmas = noise_rel[None, :] * truth  # σ = noise_rel · P_true (unattenuated)
    measured = truth * factors + sigmas * rng.standard_normal(truth.shape)
    R = None if R_world_device is None else np.asarray(R_world_device, dtype=float).copy()
    return PdRun(measured, sigmas, p.copy(), factors.copy(), truth, noise_rel, R)


def survey_powers(
    installation: PdInstallation,
    rng: np.random.Generator,
    positions_m: ArrayLike,
    receiver: Receiver,
    noise_rel_range: tuple[float, float] = (0.002, 0.013),
) -> FloatArray:
    """What a calibration survey at known positions measures: receiver horizontal, nothing blocked.

    P = :func:`true_received_power` · (1 + noise_rel ξ), noise_rel ~ U(``noise_rel_range``) per LED,
    ξ ~ N(0, 1). Feed it to :func:`app.algorithms.photodiode.calibrate.calibrate_leds` with the map's
    LEDs to get the (K, m) and the residual the venue would state.

    Parameters
    ----------
    installation : PdInstallation
    rng : numpy.random.Generator
    positions_m : array of shape (S, 3)
        Survey points (m).
    receiver : Receiver
    noise_rel_range : (float, float)
        Range of the relative noise σ/P per LED (a survey averaging n readings per point may pass a
        range √n smaller).

    Returns
    -------
    ndarray of shape (S, L)
    """
    truth = true_received_power(installation, positions_m, receiver)
    noise_rel = _noise_rel(rng, truth.shape[1], noise_rel_range)
    return truth * (1.0 + noise_rel[None, :] * rng.standard_normal(truth.shape))  # P (1 + σ_rel ξ)
