"""How a solver's position covariance becomes the fix's ``uncertainty`` (shared by every modality)."""

from __future__ import annotations

import math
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
