"""The search box of the RSS solvers: the room (if given) and a height prior, validated once."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray


def search_bounds(
    room_size_m: tuple[float, float, float] | None, z_range_m: tuple[float, float] | None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Lower and upper bounds (3,) on the receiver position (m).

    Without a room: only the floor, z ≥ 0. With ``room_size_m`` (L_x, L_y, L_z): [0, L_x] × [0, L_y] ×
    [0, L_z]. ``z_range_m`` (low, high) narrows z further; the result may be empty (lo[2] ≥ hi[2]) —
    each solver reports that its own way.

    Raises
    ------
    ValueError
        If ``room_size_m`` is not three finite numbers > 0, or ``z_range_m`` not a finite low < high.
    """
    lo = np.full(3, -np.inf)
    hi = np.full(3, np.inf)
    lo[2] = 0.0  # venue floor z = 0
    if room_size_m is not None:
        size = np.asarray(room_size_m, dtype=float)
        if size.shape != (3,) or not np.all(np.isfinite(size)) or np.any(size <= 0.0):
            raise ValueError("room_size_m must be three finite numbers > 0")
        lo, hi = np.zeros(3), size.copy()
    if z_range_m is not None:
        z_lo, z_hi = (float(v) for v in z_range_m)
        if not (math.isfinite(z_lo) and math.isfinite(z_hi) and z_lo < z_hi):
            raise ValueError("z_range_m must be a finite (low, high) with low < high")
        lo[2], hi[2] = max(lo[2], z_lo), min(hi[2], z_hi)
    return lo, hi
