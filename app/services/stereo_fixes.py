"""Stereo fix use case: a left and a right frame of ceiling LEDs (+ IMU) from a stored rig → a position fix.

Reads the venue snapshot and the rig (with its two camera profiles) in one short transaction, checks the
pair against the rig (sizes, synchronisation), decodes both uploads, then runs the pure pipeline
:func:`app.algorithms.stereo.pipeline.locate_stereo`.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from datetime import UTC, datetime

import numpy as np
from sqlalchemy.orm import Session

from app import observability
from app.algorithms.camera.frames import decode_frame
from app.algorithms.camera.intrinsics import CameraIntrinsics
from app.algorithms.camera.pipeline import ImuReading, venue_attitude
from app.algorithms.fix import Fix
from app.algorithms.stereo.pipeline import CentreMethod, StereoMethod, StereoOptions, locate_stereo
from app.algorithms.stereo.rig import StereoRigModel
from app.errors import InvalidInput
from app.persistence.models import CameraProfile, StereoRig
from app.services.cameras import get_stereo_rig
from app.services.snapshots import VenueSnapshotCache, as_domain_errors, load_snapshot, read_transaction


@dataclass(frozen=True)
class StereoFixParams:
    stereo_rig_id: int
    imu: ImuReading
    heading_sigma_deg: float | None = None
    tilt_sigma_deg: float | None = None
    heard_beacons: tuple[tuple[str, int], ...] | None = None
    method: StereoMethod = "ours"
    centre: CentreMethod = "plain"
    pixel_sigma_px: float | None = None
    left_timestamp_s: float | None = None
    right_timestamp_s: float | None = None
    device_id: str | None = None


def _intrinsics(profile: CameraProfile) -> CameraIntrinsics:
    return CameraIntrinsics.from_pinhole(
        profile.fx_px, profile.fy_px, profile.cx_px, profile.cy_px, width_px=profile.width_px,
        height_px=profile.height_px, distortion=np.asarray(profile.distortion, dtype=float), R_device_cam=np.eye(3),
    )  # fmt: skip


def rig_model(rig: StereoRig) -> StereoRigModel:
    """The pipeline's rig from a stored rig and its two camera profiles."""
    return StereoRigModel(
        left=_intrinsics(rig.left_camera), right=_intrinsics(rig.right_camera),
        R_right_left=np.asarray(rig.R_right_left, dtype=float), t_right_left_m=np.asarray(rig.t_right_left_m, dtype=float),
        R_imu_rig=np.asarray(rig.R_imu_rig, dtype=float),
    )  # fmt: skip


def locate_from_pair(
    session: Session,
    venue_id: int,
    left_bytes: bytes,
    right_bytes: bytes,
    params: StereoFixParams,
    *,
    max_pixels: int,
    snapshots: VenueSnapshotCache | None = None,
) -> Fix:
    """Check and decode the uploaded pair and run the stereo pipeline on it (the map from ``snapshots``)."""
    received_at = datetime.now(UTC)
    clock = time.perf_counter()
    with read_transaction(session):
        venue = load_snapshot(session, venue_id, snapshots)
        stored = get_stereo_rig(session, params.stereo_rig_id)
        with as_domain_errors():
            try:
                rig = rig_model(stored)
            except ValueError as error:
                raise InvalidInput(f"stereo rig {stored.id} cannot be used: {error}") from None
        max_skew_ms = stored.max_sync_skew_ms
        row_time_s = stored.left_camera.row_time_us * 1e-6
        exposure_s = None if stored.left_camera.exposure_us is None else stored.left_camera.exposure_us * 1e-6
        left_readout, right_readout = stored.left_camera.readout_axis, stored.right_camera.readout_axis
    load_map_ms = (time.perf_counter() - clock) * 1000.0

    if params.left_timestamp_s is not None and params.right_timestamp_s is not None:
        skew_ms = abs(params.left_timestamp_s - params.right_timestamp_s) * 1e3
        if skew_ms > max_skew_ms:
            raise InvalidInput(
                f"the left and right frames were captured {skew_ms:.1f} ms apart; stereo rig {stored.id} allows "
                f"{max_skew_ms:g} ms (max_sync_skew_ms): not one stereo pair",
                field="right_timestamp_s",
            )
    with as_domain_errors():
        start = time.perf_counter()
        left = decode_frame(left_bytes, max_pixels=max_pixels).grey
        right = decode_frame(right_bytes, max_pixels=max_pixels).grey
        decode_image_ms = (time.perf_counter() - start) * 1000.0
        if left.shape != right.shape:
            raise InvalidInput(
                f"the left frame is {left.shape[1]}×{left.shape[0]} px and the right {right.shape[1]}×{right.shape[0]}: "
                "a stereo pair's frames have the sizes of the rig's cameras"
            )
        for side, image, camera in (("left", left, rig.left), ("right", right, rig.right)):
            if image.shape != (camera.height_px, camera.width_px):
                raise InvalidInput(
                    f"the {side} frame is {image.shape[1]}×{image.shape[0]} px; stereo rig {stored.id}'s {side} camera "
                    f"is calibrated at {camera.width_px}×{camera.height_px}"
                )
        attitude = venue_attitude(params.imu, venue.y_axis_azimuth_deg)
        assert attitude is not None
        options = StereoOptions(
            method=params.method, centre=params.centre,
            sigma_px=params.pixel_sigma_px or StereoOptions.sigma_px,
            heading_sigma_deg=params.heading_sigma_deg or StereoOptions.heading_sigma_deg,
            tilt_sigma_deg=params.tilt_sigma_deg or StereoOptions.tilt_sigma_deg,
            heard_beacons=params.heard_beacons,
            # stripes run along rows only when both cameras read out rows (the detector's convention)
            row_time_s=row_time_s if left_readout == right_readout == "rows" else None,
            exposure_s=exposure_s,
        )  # fmt: skip
        fix = locate_stereo(left, right, rig, venue, attitude, options)
    timings = {"load_map_ms": load_map_ms, "decode_image_ms": decode_image_ms, **fix.timings_ms}
    timings["total_ms"] = (time.perf_counter() - clock) * 1000.0
    observability.record_fix("stereo", fix.success, timings["total_ms"] - load_map_ms)
    return dataclasses.replace(fix, timings_ms=timings, device_id=params.device_id, timestamp=received_at)
