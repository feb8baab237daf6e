"""Cramér–Rao lower bound on an RSS position fix (docs/physics.md §6).

Measurement per LED i: ``y_i = P_i(p) + n_i`` with ``n_i ~ N(0, σ_i²)`` independent (power-domain noise;
for Komine noise use :attr:`~.noise.NoiseBudget.sigma_power_w`). The Fisher information is::

    J(p) = Σ_i ∇P_i(p) ∇P_i(p)ᵀ / σ_i²         (§6; σ_i treated as independent of p)

and any unbiased estimator has ``E‖p̂ − p‖² ≥ tr J⁻¹``. The gradient ∇P_i is the analytic one of
:func:`~.channel.received_power_and_jacobian` (LED and receiver tilt included). With a known height
only the (x, y) block is used (2×2 bound).
"""

from __future__ import annotations

import math
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from app.algorithms.photodiode.channel import (
    LedArrays,
    LedEmitter,
    Receiver,
    as_positions,
    led_arrays,
    received_power_and_jacobian,
    receiver_normals,
)
from app.algorithms.photodiode.results import CrlbResult

FloatArray = NDArray[np.float64]


def fisher_information(jacobian: FloatArray, sigmas: FloatArray) -> FloatArray:
    """J = Σ_i ∇P_i ∇P_iᵀ / σ_i² from a (L, k) Jacobian and (L,) sigmas, shape (k, k) (§6)."""
    w = jacobian / sigmas[:, None]
    return w.T @ w


def bound_from_fisher(fisher: FloatArray) -> CrlbResult:
    """J⁻¹ and sqrt(tr J⁻¹); a singular/ill-conditioned J gives an all-inf bound.

    So does any numerical failure — a non-finite J, an SVD or inverse that fails, a J⁻¹ whose entries
    overflow: the bound is then unknown (inf), never an exception or a NaN.
    """
    k = fisher.shape[0]
    unknown = CrlbResult(np.full((k, k), np.inf), math.inf, fisher)
    if not np.all(np.isfinite(fisher)):
        return unknown
    try:
        if np.linalg.cond(fisher) > 1e12:
            return unknown
        cov = cast(FloatArray, np.linalg.inv(fisher))  # float64 in, float64 out
    except np.linalg.LinAlgError:
        return unknown
    if not np.all(np.isfinite(cov)):
        return unknown
    trace = float(np.trace(cov))
    return CrlbResult(cov, math.sqrt(trace) if trace >= 0 else math.inf, fisher)


def position_crlb(
    position_m: ArrayLike,
    leds: tuple[LedEmitter, ...] | list[LedEmitter] | LedArrays,
    receiver: Receiver,
    sigmas: ArrayLike,
    *,
    known_height: bool = False,
    receiver_normal: ArrayLike | None = None,
    R_world_device: ArrayLike | None = None,
) -> CrlbResult:
    """The CRLB on the receiver position for a geometry and per-LED noise (module docstring).

    Parameters
    ----------
    position_m : array of shape (3,)
        True receiver position (m).
    leds : sequence of LedEmitter (length L) or LedArrays
    receiver : Receiver
    sigmas : array of shape (L,)
        Per-LED power-noise standard deviation, same unit as the received powers. An LED with σ = inf
        (or one out of view, ∇P = 0) contributes no information.
    known_height : bool
        Bound only (x, y) (2×2), the height being known.
    receiver_normal, R_world_device : optional
        Receiver orientation (:func:`~.channel.receiver_normals`).

    Returns
    -------
    CrlbResult
        ``covariance_m2`` (3×3 or 2×2, m²), ``rms_m`` = sqrt(tr), ``fisher``.
    """
    p = as_positions(position_m, "position_m")
    if p.shape[0] != 1:
        raise ValueError("position_m must have shape (3,)")
    arr = led_arrays(leds, receiver)
    s = np.asarray(sigmas, dtype=float).reshape(-1)
    if s.shape != (arr.count,) or np.any(np.isnan(s)) or np.any(s <= 0.0):
        raise ValueError(f"sigmas must have shape ({arr.count},) with every entry > 0")
    normals = receiver_normals(1, receiver_normal, R_world_device)
    _, jac = received_power_and_jacobian(p, arr, receiver.cos_fov, normals)
    assert jac is not None
    g = jac[0][:, :2] if known_height else jac[0]
    return bound_from_fisher(fisher_information(g, s))
