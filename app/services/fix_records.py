"""The fix record every modality returns (``FixRead``-shaped dicts) and how a covariance becomes its uncertainty."""

from __future__ import annotations

import math
from datetime import datetime
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

#: χ²(2 dof) 95 % quantile: the 95 % circle of a 2-D Gaussian has radius sqrt(5.991 λ_max) (conservative)
CHI2_2DOF_95 = 5.991


def uncertainty_from_covariance(covariance_m2: ArrayLike) -> dict[str, Any]:
    """``covariance_m2`` (3×3, m²) and ``accuracy_m``: the 95 % radius of the horizontal ellipse's larger axis."""
    cov = np.asarray(covariance_m2, dtype=float)
    horizontal_max = float(np.max(np.linalg.eigvalsh(cov[:2, :2])))
    return {"covariance_m2": cov.tolist(), "accuracy_m": math.sqrt(max(horizontal_max, 0.0) * CHI2_2DOF_95)}


def fix_record(
    *,
    venue: Any,
    modality: str,
    method: str,
    success: bool,
    reason: str | None,
    position_m: ArrayLike | None,
    uncertainty: dict[str, Any] | None,
    residual: float | None,
    leds: list[dict[str, Any]],
    timings_ms: dict[str, float],
    timestamp: datetime,
    device_id: str | None,
    decoder: str | None = None,
    heading_deg: float | None = None,
) -> dict[str, Any]:
    """One fix, or a no-fix (``position`` None and the reason), in the shape of the API's ``FixRead``."""
    position = None
    if success and position_m is not None:
        x, y, z = (float(v) for v in position_m)
        position = {"x_m": x, "y_m": y, "z_m": z}
    return {
        "venue_id": venue.id,
        "map_version": venue.map_version,
        "modality": modality,
        "method": method,
        "decoder": decoder,
        "device_id": device_id,
        "position": position,
        "heading_deg": heading_deg if success else None,
        "uncertainty": (uncertainty or None) if position is not None else None,
        "residual": residual,
        "leds": leds,
        "no_fix_reason": None if success else (reason or "no fix"),
        "timings_ms": {k: round(v, 3) for k, v in timings_ms.items()},
        "timestamp": timestamp,
    }
