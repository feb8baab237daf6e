"""Photodiode RSS VLP: Lambertian channel, Komine noise, CDMA despreading and position solvers (Paper C and ours).

Modules
-------
channel           Lambertian LOS model P = K cos^m(φ) cos(ψ) / d² (physical or calibrated LEDs), its Jacobian.
noise             Komine & Nakagawa (2004) shot + thermal noise; noisy powers at a stated SNR.
cdma              Walsh / Gold spreading codes, LED drive waveforms, joint least-squares despreader.
solve_lsq         ours, the default: weighted nonlinear least squares with multi-start and LED consensus.
solve_immune      Paper C's immune algorithm (§2.2, Table 1), generalised to L ≥ 3 LEDs.
solve_trilateration  closed-form baseline (Lambertian inversion + linear trilateration, 1-D height search).
crlb              Cramér–Rao lower bound on position.
calibrate         per-LED K and m from a survey at known positions.
results           result dataclasses.
"""

from app.algorithms.photodiode.channel import (
    LedEmitter,
    Receiver,
    channel_gain,
    lambertian_order,
    received_power,
    received_power_and_jacobian,
)
from app.algorithms.photodiode.results import (
    CalibrationResult,
    CrlbResult,
    DespreadResult,
    RssSolverResult,
)

__all__ = [
    "CalibrationResult",
    "CrlbResult",
    "DespreadResult",
    "LedEmitter",
    "Receiver",
    "RssSolverResult",
    "channel_gain",
    "lambertian_order",
    "received_power",
    "received_power_and_jacobian",
]
