"""Live positioning: a tracking filter per device, omlox-style location updates, batch trajectory smoothing.

Every fix a device reports (REST or its stream) passes through its track
(:mod:`app.algorithms.tracking.kalman`, kept per ``(venue_id, device_id)`` in this worker's memory) and is
published as one location update (:func:`location_update`) — an omlox ``Location`` (``position`` GeoJSON
point in the venue's local frame, ``crs`` "local", ``accuracy`` the 95 % horizontal radius,
``provider_id`` the device, ``timestamp_generated``) whose ``properties`` carry the raw fix and the
tracked state. Fixes without a ``device_id`` are published but not tracked.
"""

from __future__ import annotations

import itertools
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

import numpy as np

from app.algorithms.fix import Fix, horizontal_positive_definite, horizontal_radius_95_m
from app.algorithms.tracking.kalman import (
    StepResult,
    TrackerParams,
    TrackState,
    predict,
    step,
    track,
    update_velocity,
)
from app.errors import InvalidInput

#: the covariance given to an ambiguous fix's candidates (they carry none): a 95 % radius of ~0.5 m
CANDIDATE_SIGMA_M = 0.2


@dataclass(frozen=True)
class Tracked:
    """A fix after its device's track: the step's outcome (None for a device without a track)."""

    fix: Fix
    step: StepResult | None


class DeviceTracks:
    """Per-device tracks of this worker (thread-safe: route handlers run in a thread pool)."""

    def __init__(self, params: TrackerParams | None = None) -> None:
        self.params = params or TrackerParams()
        self._tracks: dict[tuple[int, str], TrackState] = {}
        self._lock = threading.Lock()

    def observe(self, venue_id: int, device_id: str | None, fix: Fix, t_s: float) -> Tracked:
        """Run one fix through its device's track; a no-fix predicts (or resolves a twin by continuity)."""
        if not device_id:
            return Tracked(fix, None)
        key = (venue_id, device_id)
        with self._lock:
            state = self._tracks.get(key)
            if state is not None and t_s < state.t_s:
                t_s = state.t_s  # out-of-order report: treated as simultaneous with the last
            position = (
                fix.position_m if fix.position_m is not None and fix.covariance_m2 is not None else None
            )
            cov = _usable_covariance(fix.covariance_m2) if position is not None else None
            if position is None or cov is None:
                position = None
            candidates = list(fix.candidates_m) if position is None else []
            result = step(
                state, t_s, position_m=position, covariance_m2=cov, candidates_m=candidates,
                candidate_covariance_m2=np.diag([CANDIDATE_SIGMA_M**2] * 2 + [CANDIDATE_SIGMA_M**2]),
                params=self.params,
            )  # fmt: skip
            if result is not None:
                self._tracks[key] = result.state
            return Tracked(fix, result)

    def observe_velocity(
        self, venue_id: int, device_id: str, heading_deg: float, speed_m_s: float, sigma_m_s: float
    ) -> TrackState | None:
        """Fuse an IMU velocity (heading clockwise from venue +y, speed) into the device's track, now.

        Raises ValueError for a non-finite heading or speed, a negative speed or σ ≤ 0."""
        key = (venue_id, device_id)
        with self._lock:
            state = self._tracks.get(key)
            if state is None:
                return None
            now = max(datetime.now(UTC).timestamp(), state.t_s)
            state = update_velocity(predict(state, now, self.params), heading_deg, speed_m_s, sigma_m_s)
            self._tracks[key] = state
            return state

    def forget(self, venue_id: int, device_id: str) -> None:
        with self._lock:
            self._tracks.pop((venue_id, device_id), None)


def _usable_covariance(covariance: Any) -> np.ndarray | None:
    if covariance is None:
        return None
    cov = np.array(covariance, dtype=float)
    if cov.shape != (3, 3) or not np.all(np.isfinite(cov)):
        return None
    cov = 0.5 * (cov + cov.T)
    if not horizontal_positive_definite(cov):
        return None
    cov[2, 2] = max(cov[2, 2], 0.0)
    return cov


def location_update(
    venue_id: int, device_id: str | None, tracked: Tracked, generated_at: datetime
) -> dict[str, Any]:
    """The omlox-style ``Location`` of one tracked fix (module docstring)."""
    fix, outcome = tracked.fix, tracked.step
    state = outcome.state if outcome is not None else None
    accuracy: float | None
    if state is not None:
        where = [float(v) for v in state.position_m]
        accuracy = horizontal_radius_95_m(state.covariance_m2)
        speed = float(np.hypot(*state.velocity_m_s))
        course = math.degrees(math.atan2(state.s[2], state.s[3])) % 360.0  # clockwise from venue +y
    elif fix.position_m is not None:
        where = [float(v) for v in fix.position_m]
        accuracy, speed, course = fix.accuracy_m, None, None
    else:
        where, accuracy, speed, course = None, None, None, None
    raw = None
    if fix.position_m is not None:
        raw = {"x_m": float(fix.position_m[0]), "y_m": float(fix.position_m[1]), "z_m": float(fix.position_m[2]),
               "accuracy_m": fix.accuracy_m}  # fmt: skip
    return {
        "position": None if where is None else {"type": "Point", "coordinates": where},
        "crs": "local",
        "source": str(venue_id),
        "provider_type": "vlp",
        "provider_id": device_id or "",
        "timestamp_generated": generated_at.isoformat(),
        "timestamp_sent": datetime.now(UTC).isoformat(),
        "accuracy": accuracy,
        "speed": speed,
        "course": course,
        "properties": {
            "venue_id": venue_id,
            "modality": fix.modality,
            "method": fix.method,
            "heading_deg": fix.heading_deg,
            "raw": raw,
            "no_fix_reason": fix.no_fix_reason,
            "tracked": state is not None,
            "used_fix": None if outcome is None else outcome.used_fix,
            "track_note": None if outcome is None else outcome.note,
            "covariance_m2": None if state is None else state.covariance_m2.tolist(),
        },
    }


# --- batch: a trajectory posted at once -------------------------------------------------------------------


@dataclass(frozen=True)
class TrackPoint:
    """One epoch of a posted trajectory: its time and, unless the epoch had no fix, a position and covariance."""

    t_s: float
    position_m: tuple[float, float, float] | None
    covariance_m2: tuple[tuple[float, ...], ...] | None


@dataclass(frozen=True)
class SmoothedPoint:
    t_s: float
    filtered_m: tuple[float, float, float]
    smoothed_m: tuple[float, float, float]
    smoothed_covariance_m2: list[list[float]]
    accuracy_m: float
    used_fix: bool


def smooth_track(points: Sequence[TrackPoint], params: TrackerParams | None = None) -> list[SmoothedPoint]:
    """Forward filter + RTS smoother over a posted trajectory (epochs before the first fix are left out).

    Raises
    ------
    InvalidInput
        Times that go backwards, or a fix whose covariance is not a 3×3 positive-definite matrix.
    """
    times = [p.t_s for p in points]
    if any(b < a for a, b in itertools.pairwise(times)):
        raise InvalidInput("points must be in time order (t_s non-decreasing)")
    positions = []
    covariances = []
    for i, p in enumerate(points):
        if (p.position_m is None) != (p.covariance_m2 is None):
            raise InvalidInput(
                f"points[{i}]: give both position and covariance_m2, or neither (an epoch without a fix)"
            )
        cov = _usable_covariance(p.covariance_m2) if p.covariance_m2 is not None else None
        if p.covariance_m2 is not None and cov is None:
            raise InvalidInput(
                f"points[{i}]: covariance_m2 must be a finite 3×3 matrix, positive definite in x, y"
            )
        positions.append(None if p.position_m is None else np.asarray(p.position_m, dtype=float))
        covariances.append(cov)
    result = track(times, positions, covariances, params or TrackerParams())
    return [
        SmoothedPoint(
            t_s=f.t_s,
            filtered_m=tuple(float(v) for v in f.position_m),  # type: ignore[arg-type]
            smoothed_m=tuple(float(v) for v in s.position_m),  # type: ignore[arg-type]
            smoothed_covariance_m2=s.covariance_m2.tolist(),
            accuracy_m=horizontal_radius_95_m(s.covariance_m2),
            used_fix=u,
        )
        for f, s, u in zip(result.filtered, result.smoothed, result.used_fix, strict=True)
    ]


def publish_fix(broker: Any, tracks: DeviceTracks, venue_id: int, fix: Fix) -> dict[str, Any]:
    """Track one fix (by its ``device_id``) and publish its location update; returns the update."""
    generated = fix.timestamp or datetime.now(UTC)
    tracked = tracks.observe(venue_id, fix.device_id, fix, generated.timestamp())
    message = location_update(venue_id, fix.device_id, tracked, generated)
    broker.publish(venue_id, message)
    return message
