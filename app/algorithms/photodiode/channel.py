"""Lambertian line-of-sight channel between ceiling LEDs and a photodiode (docs/physics.md §2.1).

Model
-----
For an LED at ``s`` with unit normal ``n_L`` and a receiver at ``r`` with unit normal ``n_R``, let
``v = r − s`` (LED → receiver) and ``d = |v|``. The irradiance angle φ at the LED and the incidence
angle ψ at the photodiode satisfy ``cos φ = n_L·v / d`` and ``cos ψ = −n_R·v / d``. The DC gain is
(Kahn & Barry 1997; Paper C eq. 1; docs/physics.md §2.1)::

    H(0) = (m+1) A / (2π d²) · cos^m(φ) · Ts · g(ψ) · cos(ψ)     for 0 ≤ ψ ≤ Ψc and cos φ > 0
    H(0) = 0                                                      otherwise
    g(ψ) = n² / sin²(Ψc)   (ideal CPC) or 1 without a concentrator
    m    = −ln 2 / ln cos(Φ½)

and the received optical power is ``P_r = H(0) · P_t``. Every LED therefore reduces to an *effective
gain* ``K`` so that::

    P_r = K · cos^m(φ) · cos(ψ) / d²,    K = P_t (m+1) A Ts g / (2π)             (physical LED)

or, for a calibrated LED (``gain_k`` set, see :mod:`calibrate`), ``K`` is the fitted gain in whatever
power unit the survey used and overrides P_t, A, Ts and g. The solvers and the CRLB only ever see
(position, normal, K, m) per LED plus the receiver's normal and FOV.

Paper C's special case (receiver parallel to the ceiling, LEDs facing straight down, θ = φ = ψ,
``cos θ = h/d``): ``P_r = C / d² · cos^(m+1)(θ) · P_t`` with ``C = (m+1) A Ts G / (2π)`` (Paper C eq. 5).

Receiver orientation
--------------------
The photodiode looks along the device +z axis (out of the screen, :mod:`app.algorithms.geometry`), so
its world normal is ``R_world_device[:, 2]``; a phone lying flat, screen up, has ``n_R = (0, 0, 1)``.
Either ``receiver_normal`` (shape (3,) or (N, 3)) or ``R_world_device`` (shape (3, 3) or (N, 3, 3)) may
be given; neither means a horizontal, upward-facing receiver.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

#: the LED normal of a downlight: straight down
DOWN = np.array([0.0, 0.0, -1.0])
#: the receiver normal of a phone lying flat, screen up
UP = np.array([0.0, 0.0, 1.0])


def _unit_vector(value: ArrayLike, name: str) -> FloatArray:
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be three finite numbers")
    norm = float(np.linalg.norm(v))
    if norm < 1e-12:
        raise ValueError(f"{name} must not be the zero vector")
    out = v / norm
    out.setflags(write=False)
    return out


def lambertian_order(half_power_angle_deg: float) -> float:
    """Lambertian order from the LED's half-power semi-angle (Paper C eq. 2).

    ``m = −ln 2 / ln cos(Φ½)``; Φ½ = 60° gives m = 1.

    Raises
    ------
    ValueError
        If ``half_power_angle_deg`` is not in (0, 90), or is so small that cos Φ½ rounds to 1 (below
        ~1e-6°: m would be infinite).
    """
    if not (math.isfinite(half_power_angle_deg) and 0.0 < half_power_angle_deg < 90.0):
        raise ValueError("half_power_angle_deg must be in (0, 90)")
    log_cos = math.log(math.cos(math.radians(half_power_angle_deg)))
    if log_cos == 0.0:
        raise ValueError(
            f"half_power_angle_deg {half_power_angle_deg:g} is too small: cos Φ½ rounds to 1 and m is infinite"
        )
    # Paper C eq. 2: m = −ln2 / ln cos θ½
    return -math.log(2.0) / log_cos


@dataclass(frozen=True, eq=False)
class LedEmitter:
    """One ceiling LED as the channel model sees it.

    Parameters
    ----------
    position_m : array of shape (3,)
        LED centre in the venue frame (m).
    normal : array of shape (3,)
        Direction of peak emission (normalised on construction); a downlight is (0, 0, −1).
    power_w : float or None
        Optical transmit power P_t (W) of the "on" level. Required unless ``gain_k`` is given.
    order_m : float
        Lambertian order m (> 0); see :func:`lambertian_order` and :meth:`from_half_power_angle`.
    gain_k : float or None
        Calibrated gain K (power unit · m²). When set it replaces P_t (m+1) A Ts g / (2π) entirely, and
        powers are in the survey's unit.
    code_index : int or None
        Which CDMA code this LED plays (:mod:`cdma`); None when not used.
    """

    position_m: FloatArray
    normal: FloatArray | tuple[float, float, float] = (0.0, 0.0, -1.0)
    power_w: float | None = None
    order_m: float = 1.0
    gain_k: float | None = None
    code_index: int | None = None

    def __post_init__(self) -> None:
        p = np.asarray(self.position_m, dtype=float).reshape(-1)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError("position_m must be three finite numbers")
        p = p.copy()
        p.setflags(write=False)
        object.__setattr__(self, "position_m", p)
        object.__setattr__(self, "normal", _unit_vector(self.normal, "normal"))
        if not (math.isfinite(self.order_m) and self.order_m > 0.0):
            raise ValueError("order_m must be a finite number > 0")
        if self.gain_k is None and self.power_w is None:
            raise ValueError("power_w or gain_k must be given")
        if self.power_w is not None and not (math.isfinite(self.power_w) and self.power_w > 0.0):
            raise ValueError("power_w must be a finite number > 0")
        if self.gain_k is not None and not (math.isfinite(self.gain_k) and self.gain_k > 0.0):
            raise ValueError("gain_k must be a finite number > 0")
        if self.code_index is not None and self.code_index < 0:
            raise ValueError("code_index must be ≥ 0")

    @classmethod
    def from_half_power_angle(
        cls,
        position_m: ArrayLike,
        power_w: float,
        half_power_angle_deg: float,
        normal: ArrayLike = (0.0, 0.0, -1.0),
        code_index: int | None = None,
    ) -> LedEmitter:
        """A physical LED whose order follows from its half-power semi-angle (Paper C eq. 2)."""
        return cls(
            position_m=np.asarray(position_m, dtype=float),
            normal=np.asarray(normal, dtype=float),
            power_w=power_w,
            order_m=lambertian_order(half_power_angle_deg),
            code_index=code_index,
        )


@dataclass(frozen=True)
class Receiver:
    """The photodiode front end.

    Parameters
    ----------
    area_m2 : float
        Detector area A (m²); Paper C and Komine: 1 cm² = 1e-4 m².
    fov_deg : float
        Field-of-view semi-angle Ψc (degrees, (0, 90]); Paper C: 90°.
    filter_gain : float
        Optical filter transmission Ts (Paper C: 1).
    concentrator_index : float or None
        Refractive index n of an ideal CPC, gain g = n²/sin²Ψc; None means no concentrator (g = 1,
        Paper C's G(φ) = 1).
    responsivity_a_per_w : float
        O/E conversion γ (A/W); Komine: 0.53 (docs/physics.md §2.2). Only the noise model uses it.
    """

    area_m2: float = 1e-4
    fov_deg: float = 90.0
    filter_gain: float = 1.0
    concentrator_index: float | None = None
    responsivity_a_per_w: float = 0.53

    def __post_init__(self) -> None:
        if not (math.isfinite(self.area_m2) and self.area_m2 > 0.0):
            raise ValueError("area_m2 must be a finite number > 0")
        if not (math.isfinite(self.fov_deg) and 0.0 < self.fov_deg <= 90.0):
            raise ValueError("fov_deg must be in (0, 90]")
        if not (math.isfinite(self.filter_gain) and self.filter_gain > 0.0):
            raise ValueError("filter_gain must be a finite number > 0")
        if self.concentrator_index is not None and not (
            math.isfinite(self.concentrator_index) and self.concentrator_index >= 1.0
        ):
            raise ValueError("concentrator_index must be ≥ 1 (or None)")
        if not (math.isfinite(self.responsivity_a_per_w) and self.responsivity_a_per_w > 0.0):
            raise ValueError("responsivity_a_per_w must be a finite number > 0")

    @property
    def concentrator_gain(self) -> float:
        """g(ψ) inside the FOV: n²/sin²Ψc for an ideal CPC, else 1 (docs/physics.md §2.1).

        ``math.inf`` when n²/sin²Ψc exceeds the float range (an index ≳ 1e154 — no material has one;
        the solvers answer "numerical failure" for an LED whose gain K is not finite).
        """
        if self.concentrator_index is None:
            return 1.0
        try:
            # docs/physics.md §2.1: g = n² / sin²(Ψc)
            return self.concentrator_index**2 / math.sin(math.radians(self.fov_deg)) ** 2
        except OverflowError:
            return math.inf

    @property
    def cos_fov(self) -> float:
        return math.cos(math.radians(self.fov_deg))


def effective_gain(led: LedEmitter, receiver: Receiver) -> float:
    """K of one LED: the calibrated ``gain_k`` or P_t (m+1) A Ts g / (2π) (Paper C eq. 5: K = C·P_t)."""
    if led.gain_k is not None:
        return float(led.gain_k)
    # Paper C eq. 5: C = (m+1) A Ts G / (2π); K = C · P_t
    assert led.power_w is not None
    return (
        led.power_w
        * (led.order_m + 1.0)
        * receiver.area_m2
        * receiver.filter_gain
        * receiver.concentrator_gain
        / (2.0 * math.pi)
    )


@dataclass(frozen=True)
class LedArrays:
    """Stacked LED parameters: positions (L, 3) m, normals (L, 3), gains K (L,), orders m (L,)."""

    positions_m: FloatArray
    normals: FloatArray
    gains_k: FloatArray
    orders_m: FloatArray

    @property
    def count(self) -> int:
        return int(self.gains_k.shape[0])

    def subset(self, index: NDArray[np.intp] | list[int]) -> LedArrays:
        idx = np.asarray(index, dtype=int)
        return LedArrays(self.positions_m[idx], self.normals[idx], self.gains_k[idx], self.orders_m[idx])


def unusable_gain(arr: LedArrays) -> str | None:
    """Why the stacked LEDs cannot be solved from — an effective gain K that is not a finite number > 0
    (receiver constants or a calibrated K beyond the float range) — or None when every K is usable.

    The solvers return this as a no-fix reason ("numerical failure: …") instead of computing with an
    infinite or zero K.
    """
    bad = np.flatnonzero(~(np.isfinite(arr.gains_k) & (arr.gains_k > 0.0)))
    if bad.size == 0:
        return None
    shown = ", ".join(f"{int(i)} (K = {arr.gains_k[i]:g})" for i in bad[:5])
    return (
        f"numerical failure: the effective gain K = P_t (m+1) A Ts g / 2π of LED index {shown} is not a "
        "finite number > 0 (receiver area, filter gain or concentrator index out of any physical range?)"
    )


def led_arrays(leds: tuple[LedEmitter, ...] | list[LedEmitter] | LedArrays, receiver: Receiver) -> LedArrays:
    """Stack a sequence of :class:`LedEmitter` into :class:`LedArrays` (K per :func:`effective_gain`).

    K may come out infinite (or 0) for absurd receiver constants; :func:`unusable_gain` says so.
    """
    if isinstance(leds, LedArrays):
        return leds
    leds = tuple(leds)
    if len(leds) == 0:
        raise ValueError("leds must not be empty")
    for led in leds:
        if not isinstance(led, LedEmitter):
            raise ValueError("leds must be LedEmitter instances")
    return LedArrays(
        positions_m=np.stack([led.position_m for led in leds]),
        normals=np.stack([led.normal for led in leds]),
        gains_k=np.array([effective_gain(led, receiver) for led in leds]),
        orders_m=np.array([led.order_m for led in leds]),
    )


def as_positions(positions_m: ArrayLike, name: str = "positions_m") -> FloatArray:
    """Receiver positions as a float (N, 3) array; ValueError naming ``name`` when malformed."""
    p = np.asarray(positions_m, dtype=float)
    if p.ndim == 1:
        p = p.reshape(1, -1)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name} must have shape (3,) or (N, 3)")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name} must be finite")
    return p


def receiver_normals(
    count: int, receiver_normal: ArrayLike | None = None, R_world_device: ArrayLike | None = None
) -> FloatArray:
    """World-frame receiver normals, shape (N, 3), from a normal or a device attitude (module docstring).

    Raises
    ------
    ValueError
        If both are given, or a shape does not match, or a normal has zero length.
    """
    if receiver_normal is not None and R_world_device is not None:
        raise ValueError("give receiver_normal or R_world_device, not both")
    if R_world_device is not None:
        R = np.asarray(R_world_device, dtype=float)
        if R.shape == (3, 3):
            n = R[:, 2].reshape(1, 3)  # PD looks along device +z: n_R = R_world_device · ẑ
        elif R.ndim == 3 and R.shape[1:] == (3, 3) and R.shape[0] == count:
            n = R[:, :, 2]
        else:
            raise ValueError("R_world_device must have shape (3, 3) or (N, 3, 3)")
    elif receiver_normal is not None:
        n = np.asarray(receiver_normal, dtype=float)
        if n.shape == (3,):
            n = n.reshape(1, 3)
        elif not (n.ndim == 2 and n.shape == (count, 3)):
            raise ValueError("receiver_normal must have shape (3,) or (N, 3)")
    else:
        n = UP.reshape(1, 3)
    if not np.all(np.isfinite(n)):
        raise ValueError("receiver orientation must be finite")
    norms = np.linalg.norm(n, axis=1, keepdims=True)
    if np.any(norms < 1e-12):
        raise ValueError("receiver_normal must not be the zero vector")
    return np.broadcast_to(n / norms, (count, 3))


def received_power_and_jacobian(
    positions_m: ArrayLike,
    leds: LedArrays,
    cos_fov: float,
    normals_r: FloatArray,
    *,
    with_jacobian: bool = True,
) -> tuple[FloatArray, FloatArray | None]:
    """Received power P (N, L) and its gradient ∂P/∂r (N, L, 3) with respect to the receiver position.

    Parameters
    ----------
    positions_m : array of shape (N, 3)
        Receiver positions (m).
    leds : LedArrays
        Stacked LED parameters (:func:`led_arrays`).
    cos_fov : float
        cos Ψc of the receiver.
    normals_r : array of shape (N, 3)
        Unit receiver normals (:func:`receiver_normals`).

    Returns
    -------
    power : ndarray of shape (N, L)
        ``K cos^m φ cos ψ / d²`` inside the FOV and in front of the LED, else 0 (unit of K per m²).
    jacobian : ndarray of shape (N, L, 3) or None
        ``∂P/∂r = P · [m n_L/(n_L·v) + n_R/(n_R·v) − (m+3) v/d²]`` (derivative of
        ln P = ln K + m ln(n_L·v) + ln(−n_R·v) − (m+3) ln d), zero where P = 0.
    """
    r = np.asarray(positions_m, dtype=float)
    v = r[:, None, :] - leds.positions_m[None, :, :]  # (N, L, 3): v = r − s
    d2 = np.maximum((v * v).sum(axis=2), 1e-18)
    d = np.sqrt(d2)
    a = (v * leds.normals[None, :, :]).sum(axis=2)  # n_L·v = d cos φ
    b = -(v * normals_r[:, None, :]).sum(axis=2)  # −n_R·v = d cos ψ
    m = leds.orders_m[None, :]
    visible = (a > 0.0) & (b > 0.0) & (b >= cos_fov * d - 1e-15)  # cos φ > 0, 0 ≤ ψ ≤ Ψc
    if not visible.all():
        a = np.where(visible, a, 1.0)
        b = np.where(visible, b, 1.0)
    # §2.1: P = K cos^m φ cos ψ / d² = K a^m b / d^(m+3)
    power = leds.gains_k[None, :] * a**m * b / d ** (m + 3.0)
    if not visible.all():
        power = np.where(visible, power, 0.0)
    if not with_jacobian:
        return power, None
    # ∇ ln P = m n_L/a − n_R/b − (m+3) v/d²   (b = −n_R·v, so ∂ln b/∂r = −n_R/b)
    grad_ln = (
        (m / a)[:, :, None] * leds.normals[None, :, :]
        - (1.0 / b)[:, :, None] * normals_r[:, None, :]
        - ((m + 3.0) / d2)[:, :, None] * v
    )
    return power, power[:, :, None] * grad_ln


def led_rows(leds: LedArrays) -> list[tuple[float, ...]]:
    """The stacked LEDs as plain-float rows (sx, sy, sz, nx, ny, nz, K, m) for :func:`power_and_gradient_at`."""
    return [
        (*map(float, p), *map(float, n), float(k), float(m))
        for p, n, k, m in zip(leds.positions_m, leds.normals, leds.gains_k, leds.orders_m, strict=True)
    ]


def power_and_gradient_at(
    position_m: tuple[float, float, float],
    rows: list[tuple[float, ...]],
    cos_fov: float,
    normal_r: tuple[float, float, float],
) -> tuple[list[float], list[tuple[float, float, float]]]:
    """:func:`received_power_and_jacobian` at ONE receiver position, in plain floats.

    The same model term by term (a test checks they agree); solvers call it in their inner loop, where
    numpy's per-call overhead on (1, L, 3) arrays costs more than the arithmetic.

    Returns per LED the power P and its gradient ∂P/∂r (three floats), zero outside the FOV / behind the LED.
    """
    px, py, pz = position_m
    nrx, nry, nrz = normal_r
    powers: list[float] = []
    grads: list[tuple[float, float, float]] = []
    for sx, sy, sz, nx, ny, nz, k, m in rows:
        vx, vy, vz = px - sx, py - sy, pz - sz  # v = r − s
        d2 = max(vx * vx + vy * vy + vz * vz, 1e-18)
        d = math.sqrt(d2)
        a = vx * nx + vy * ny + vz * nz  # n_L·v = d cos φ
        b = -(vx * nrx + vy * nry + vz * nrz)  # −n_R·v = d cos ψ
        if not (a > 0.0 and b > 0.0 and b >= cos_fov * d - 1e-15):
            powers.append(0.0)
            grads.append((0.0, 0.0, 0.0))
            continue
        # §2.1: P = K a^m b / d^(m+3); ∇ ln P = m n_L/a − n_R/b − (m+3) v/d²
        power = k * a**m * b / d ** (m + 3.0)
        ca, cb, cd = m / a, 1.0 / b, (m + 3.0) / d2
        powers.append(power)
        grads.append(
            (
                power * (ca * nx - cb * nrx - cd * vx),
                power * (ca * ny - cb * nry - cd * vy),
                power * (ca * nz - cb * nrz - cd * vz),
            )
        )
    return powers, grads


def received_power(
    positions_m: ArrayLike,
    leds: tuple[LedEmitter, ...] | list[LedEmitter] | LedArrays,
    receiver: Receiver,
    *,
    receiver_normal: ArrayLike | None = None,
    R_world_device: ArrayLike | None = None,
) -> FloatArray:
    """Received optical power from every LED at every receiver position (docs/physics.md §2.1).

    Parameters
    ----------
    positions_m : array of shape (3,) or (N, 3)
        Receiver positions in the venue frame (m).
    leds : sequence of LedEmitter (length L) or LedArrays
    receiver : Receiver
    receiver_normal : array of shape (3,) or (N, 3), optional
        Receiver normal(s) in the venue frame; default (0, 0, 1).
    R_world_device : array of shape (3, 3) or (N, 3, 3), optional
        Device attitude instead of a normal (the PD looks along device +z).

    Returns
    -------
    ndarray of shape (N, L)
        P_r in W for physical LEDs (P_t in W), or in the calibration's unit for calibrated LEDs.
    """
    p = as_positions(positions_m)
    arrays = led_arrays(leds, receiver)
    normals_r = receiver_normals(p.shape[0], receiver_normal, R_world_device)
    power, _ = received_power_and_jacobian(p, arrays, receiver.cos_fov, normals_r, with_jacobian=False)
    return power


def channel_gain(
    positions_m: ArrayLike,
    leds: tuple[LedEmitter, ...] | list[LedEmitter],
    receiver: Receiver,
    *,
    receiver_normal: ArrayLike | None = None,
    R_world_device: ArrayLike | None = None,
) -> FloatArray:
    """DC gain H(0) = P_r / P_t per LED and position, shape (N, L) (Paper C eq. 1; dimensionless).

    Raises
    ------
    ValueError
        If an LED has no physical ``power_w`` or carries a calibrated ``gain_k`` (H(0) is then undefined).
    """
    leds = tuple(leds)
    for i, led in enumerate(leds):
        if led.gain_k is not None or led.power_w is None:
            raise ValueError(f"leds[{i}]: channel_gain needs physical LEDs (power_w set, gain_k None)")
    power = received_power(
        positions_m, leds, receiver, receiver_normal=receiver_normal, R_world_device=R_world_device
    )
    pt = np.array([led.power_w for led in leds], dtype=float)
    return power / pt[None, :]  # Paper C eq. 3: P_r = H(0) · P_t
