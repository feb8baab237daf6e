"""Camera fix use case: an uploaded frame of ceiling LEDs (+ IMU) → a position fix.

Reads the venue snapshot and the camera profile in one short transaction, decodes the upload, then runs
the pure pipeline :func:`app.algorithms.camera.pipeline.locate_from_frame` (orientation, detect, decode,
match, border policy, solve).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from datetime import UTC, datetime

from sqlalchemy.orm import Session

from app import observability
from app.algorithms.camera.frames import decode_frame
from app.algorithms.camera.pipeline import (
    CameraSpec,
    CentreMethod,
    Decoder,
    ImuReading,
    Solver,
    StatedAccuracy,
    locate_from_frame,
)
from app.algorithms.fix import Fix
from app.errors import InvalidInput
from app.services.cameras import get_camera_profile
from app.services.snapshots import VenueSnapshotCache, as_domain_errors, load_snapshot, read_transaction


@dataclass(frozen=True)
class CameraFixParams:
    """A camera fix request: the camera (stored profile or inline), the IMU and the method choices."""

    camera_profile_id: int | None = None
    camera: CameraSpec | None = None
    imu: ImuReading | None = None
    decoder: Decoder = "robust"
    solver: Solver = "pose"
    centre: CentreMethod = "plain"
    raw_width_px: int | None = None
    raw_height_px: int | None = None
    device_id: str | None = None
    timestamp: datetime | None = None
    accuracy: StatedAccuracy | None = None
    rotation_deg: int | None = None


def locate_from_upload(
    session: Session,
    venue_id: int,
    frame_bytes: bytes,
    params: CameraFixParams,
    *,
    max_pixels: int,
    snapshots: VenueSnapshotCache | None = None,
) -> Fix:
    """Decode the uploaded frame and run the camera pipeline on it (the map from the worker's ``snapshots``)."""
    received_at = datetime.now(UTC)
    clock = time.perf_counter()
    with read_transaction(session):
        venue = load_snapshot(session, venue_id, snapshots)
        if params.camera_profile_id is not None:
            spec = CameraSpec.from_profile(get_camera_profile(session, params.camera_profile_id))
        elif params.camera is not None:
            spec = params.camera
        else:
            raise InvalidInput("give camera_profile_id or an inline camera")
    load_map_ms = (time.perf_counter() - clock) * 1000.0

    with as_domain_errors():
        start = time.perf_counter()
        frame = decode_frame(
            frame_bytes,
            max_pixels=max_pixels,
            raw_width_px=params.raw_width_px,
            raw_height_px=params.raw_height_px,
        )
        decode_image_ms = (time.perf_counter() - start) * 1000.0
        fix = locate_from_frame(
            frame.grey,
            spec,
            venue,
            params.imu,
            decoder=params.decoder,
            solver=params.solver,
            centre=params.centre,
            accuracy=params.accuracy,
            rotation_deg=params.rotation_deg,
        )
    timings = {"load_map_ms": load_map_ms, "decode_image_ms": decode_image_ms, **fix.timings_ms}
    timings["total_ms"] = (time.perf_counter() - clock) * 1000.0
    observability.record_fix("camera", fix.success, timings["total_ms"] - load_map_ms)
    return dataclasses.replace(
        fix, timings_ms=timings, device_id=params.device_id, timestamp=params.timestamp or received_at
    )
