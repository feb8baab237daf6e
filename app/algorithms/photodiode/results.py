"""Result types of the photodiode RSS pipeline (despreading, solvers, CRLB, calibration).

Positions are venue-frame metres (right-handed, z up, floor z = 0; :mod:`app.algorithms.geometry`).
Every result that can fail carries ``success`` and, when False, a human-readable ``reason``; a failed
result never carries a position.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RssSolverResult:
    """A photodiode RSS fix, or a reported failure (``success`` False, ``reason`` set, no position).

    ``residual`` is the solver's own cost at the fix, in the solver's own unit:

    * ``lsq``: RMS of the weighted power residuals (in σ when per-LED sigmas were given, else relative
      to the strongest measured power);
    * ``immune``: Paper C eq. 15 fitness f = sqrt(Σ (d_L − d_c)²) in metres;
    * ``trilateration``: RMS of the distance residuals |p − s_n| − d_n in metres.
    """

    success: bool
    method: str  #: "lsq", "immune" or "trilateration"
    reason: str | None = None  #: why it failed, or a caveat on a success (e.g. generation limit reached)
    position_m: FloatArray | None = None  #: shape (3,), venue frame
    residual: float | None = None
    covariance_m2: FloatArray | None = None  #: shape (3, 3) (known height: z row/column zero)
    iterations: int = 0  #: solver iterations (immune: generations)
    function_evaluations: int = 0  #: model evaluations (immune: individuals evaluated)
    set_aside: dict[int, str] = field(default_factory=dict)  #: LED index → why it was not used
    crlb_m: float | None = None  #: RMS position bound sqrt(tr CRLB) at the fix, when sigmas are known
    #: a no-fix's candidate positions, each (3,): both answers of an ambiguous geometry, or the pinned
    #: minimum of a fix outside the venue
    candidates_m: list[FloatArray] = field(default_factory=list)


@dataclass(frozen=True)
class CalibrationResult:
    """Per-LED calibrated gain K and Lambertian order m (RSS = K cos^m φ cos ψ / d²).

    Arrays have shape (L,). An LED that could not be calibrated has NaN in ``gain_k``/``order_m`` and a
    reason in ``led_reasons``; ``success`` is True only when every LED was calibrated.
    """

    success: bool
    reason: str | None
    gain_k: FloatArray  #: (L,) in (power unit)·m²
    order_m: FloatArray  #: (L,) Lambertian order, dimensionless
    rms_residual: FloatArray  #: (L,) RMS of P_fit − P_meas over the LED's usable points (power unit)
    relative_rms: FloatArray  #: (L,) RMS of (P_fit − P_meas)/P_meas
    points_used: NDArray[np.int64]  #: (L,) survey points used per LED
    led_reasons: dict[int, str] = field(default_factory=dict)  #: LED index → why it was not calibrated


@dataclass(frozen=True)
class CrlbResult:
    """Cramér–Rao lower bound on the position (docs/physics.md §6).

    ``covariance_m2`` is J⁻¹ (3×3, or 2×2 for a known height); ``rms_m`` = sqrt(tr J⁻¹). A singular
    Fisher matrix (position not identifiable) gives ``rms_m = inf`` and an all-inf bound.
    """

    covariance_m2: FloatArray
    rms_m: float
    fisher: FloatArray  #: Fisher information J, 1/m²


@dataclass(frozen=True)
class DespreadResult:
    """Per-LED received power recovered from a raw photodiode sample stream by CDMA despreading.

    ``powers`` are the received on–off swings h_i·(P_on − P_off) in the stream's unit, shape (L,);
    ``sigmas`` their 1-σ noise estimates from the least-squares residual, shape (L,).
    """

    success: bool
    reason: str | None
    powers: FloatArray | None = None
    sigmas: FloatArray | None = None
    ambient: float | None = None  #: DC level (ambient plus off-level light) in the stream's unit
    phases_samples: NDArray[np.int64] | None = None  #: code phase used per LED, in samples
    residual_rms: float | None = None  #: RMS of the fit residual per sample
