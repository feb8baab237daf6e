"""Camera fix use case: an uploaded frame of ceiling LEDs (+ IMU) → a position fix.

Steps (each timed): decode the upload → un-mirror / rotate so the shutter reads rows → detect lamps →
decode each lamp's beacon (classic | fwr | robust) → match beacons to the venue's LED map → solve
(pose | dual | dual_legacy | single) → one fix dict in the shape of the API's ``FixRead``.

Pixel coordinates reported back are those of the frame as uploaded.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any, Literal

import cv2
import numpy as np
from sqlalchemy.orm import Session

from app.algorithms import geometry
from app.algorithms.camera.decode_classic import decode_classic
from app.algorithms.camera.decode_fwr import decode_fwr
from app.algorithms.camera.decode_robust import decode_robust
from app.algorithms.camera.detect import detect_leds
from app.algorithms.camera.intrinsics import CameraIntrinsics, ImuAttitude
from app.algorithms.camera.results import BeaconReading, LedBlob, LedObservation, PoseEstimate
from app.algorithms.camera.solve_joint import solve_camera_fix
from app.errors import InvalidInput
from app.persistence.models import Led, Venue
from app.services.cameras import get_camera_profile
from app.services.fix_records import fix_record, uncertainty_from_covariance
from app.services.frames import decode_frame
from app.services.leds import get_led_map

Decoder = Literal["robust", "fwr", "classic"]
Solver = Literal["pose", "dual", "dual_legacy", "single"]
CentreMethod = Literal["plain", "weighted"]


@dataclass(frozen=True)
class MapLed:
    """What the pipeline needs of one LED of the venue map (decoupled from the ORM row)."""

    id: int
    beacon_scheme: str
    beacon_value: int
    x_m: float
    y_m: float
    z_m: float
    diameter_m: float

    @classmethod
    def from_row(cls, led: Led) -> MapLed:
        return cls(led.id, led.beacon_scheme, led.beacon_value, led.x_m, led.y_m, led.z_m, led.diameter_m)


@dataclass(frozen=True)
class CameraSpec:
    """Everything the pipeline needs to know about the camera, in SI units."""

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    distortion: tuple[float, ...]
    row_time_s: float
    exposure_s: float | None
    R_device_cam: tuple[tuple[float, ...], ...]
    mirrored: bool = False
    readout_axis: str = "rows"


@dataclass(frozen=True)
class ImuReading:
    """The IMU as the client sent it: compass heading (clockwise from magnetic north) and tilt."""

    heading_deg: float | None = None
    pitch_deg: float | None = None
    roll_deg: float | None = None
    gravity: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class CameraFixParams:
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
    options: dict[str, Any] = field(default_factory=dict)


def camera_spec_from(camera: Any) -> CameraSpec:
    """A CameraSpec (SI units) from anything with the camera-profile fields: a stored profile or an inline camera."""
    return CameraSpec(
        width_px=camera.width_px,
        height_px=camera.height_px,
        fx_px=camera.fx_px,
        fy_px=camera.fy_px,
        cx_px=camera.cx_px,
        cy_px=camera.cy_px,
        distortion=tuple(camera.distortion),
        row_time_s=camera.row_time_us * 1e-6,
        exposure_s=None if camera.exposure_us is None else camera.exposure_us * 1e-6,
        R_device_cam=tuple(tuple(row) for row in camera.R_device_cam),
        mirrored=camera.mirrored,
        readout_axis=camera.readout_axis,
    )


def locate_from_frame(
    session: Session, venue_id: int, frame_bytes: bytes, params: CameraFixParams, *, max_pixels: int
) -> dict[str, Any]:
    """Run the whole camera pipeline; returns the fix as a dict (``FixRead`` fields)."""
    received_at = datetime.now(UTC)
    timings: dict[str, float] = {}
    clock = time.perf_counter()

    venue, rows = get_led_map(session, venue_id)
    leds = [MapLed.from_row(row) for row in rows]
    if params.camera_profile_id is not None:
        spec = camera_spec_from(get_camera_profile(session, params.camera_profile_id))
    elif params.camera is not None:
        spec = params.camera
    else:
        raise InvalidInput("give camera_profile_id or an inline camera")
    session.close()  # nothing more to read: free the connection before the CPU work
    timings["load_map_ms"] = (time.perf_counter() - clock) * 1000.0

    start = time.perf_counter()
    frame = decode_frame(
        frame_bytes,
        max_pixels=max_pixels,
        raw_width_px=params.raw_width_px,
        raw_height_px=params.raw_height_px,
    )
    timings["decode_image_ms"] = (time.perf_counter() - start) * 1000.0
    start = time.perf_counter()
    grey, camera, to_upload_px = prepare_frame(frame.grey, spec)
    imu = venue_attitude(params.imu, venue)
    timings["prepare_ms"] = (time.perf_counter() - start) * 1000.0

    estimate, observed, stage_ms = run_camera_pipeline(
        grey, camera, spec.row_time_s, spec.exposure_s, leds, imu,
        decoder=params.decoder, solver=params.solver, centre=params.centre,
    )  # fmt: skip
    timings.update(stage_ms)
    timings["total_ms"] = (time.perf_counter() - clock) * 1000.0

    for entry in observed:  # report pixels in the uploaded frame's coordinates
        if entry.get("pixel_u_px") is not None:
            entry["pixel_u_px"], entry["pixel_v_px"] = to_upload_px(entry["pixel_u_px"], entry["pixel_v_px"])
    return fix_from_estimate(
        estimate, venue=venue, observed=observed, method=params.solver, decoder=params.decoder,
        timings=timings, timestamp=params.timestamp or received_at, device_id=params.device_id,
    )  # fmt: skip


def prepare_frame(grey: np.ndarray, spec: CameraSpec):  # type: ignore[no-untyped-def]
    """Make the frame a plain pinhole image whose shutter reads rows; adapt the intrinsics to match.

    * Mirrored (front-camera) frames are flipped back left-right: u ← W − 1 − u. The profile's intrinsics
      describe the un-mirrored image.
    * A sensor that reads columns is rotated 90° clockwise so stripes run along rows. A rotation (not a
      transpose, which is a reflection) keeps the camera frame right-handed: the new camera frame is the
      old one turned by +90° about the optical axis, so u' = H − 1 − v, v' = u, f'x = fy, f'y = fx,
      c'x = H − 1 − cy, c'y = cx, and R_device_cam' = R_device_cam · Rz(−90°).
    * A frame whose size differs from the profile's but has the same aspect ratio (a downscaled photo)
      scales the intrinsics by the same factor.

    Returns the prepared grey image, the CameraIntrinsics for it, and a function mapping its pixels back
    to the uploaded frame's.
    """
    height, width = grey.shape
    scale = _scale_to_profile(width, height, spec)
    fx, fy, cx, cy = spec.fx_px * scale, spec.fy_px * scale, spec.cx_px * scale, spec.cy_px * scale
    R_device_cam = np.asarray(spec.R_device_cam, dtype=float)
    distortion = np.asarray(spec.distortion, dtype=float)
    mirrored = spec.mirrored
    if mirrored:
        grey = cv2.flip(grey, 1)
    rotated = spec.readout_axis == "columns"
    if rotated:
        grey = cv2.rotate(grey, cv2.ROTATE_90_CLOCKWISE)
        fx, fy, cx, cy = fy, fx, (height - 1) - cy, cx
        # p_new = Rz(+90°) p_old (x' = −y, y' = x), so R_device_new = R_device_cam · Rz(+90°)ᵀ
        R_device_cam = R_device_cam @ geometry.rot_z(-math.pi / 2)
        if distortion.size > 8:
            raise InvalidInput("column-readout cameras support distortion models of up to 8 coefficients")
        if distortion.size >= 4:  # Brown tangential terms in the rotated axes: p1' = p2, p2' = −p1
            distortion = distortion.copy()
            distortion[2], distortion[3] = distortion[3], -distortion[2]
    camera = CameraIntrinsics.from_pinhole(
        fx, fy, cx, cy, width_px=grey.shape[1], height_px=grey.shape[0], distortion=distortion,
        R_device_cam=R_device_cam,
    )  # fmt: skip

    def to_upload_px(u: float, v: float) -> tuple[float, float]:
        if rotated:  # invert u' = H − 1 − v, v' = u
            u, v = v, (height - 1) - u
        if mirrored:
            u = (width - 1) - u
        return float(u), float(v)

    return np.ascontiguousarray(grey), camera, to_upload_px


def _scale_to_profile(width: int, height: int, spec: CameraSpec) -> float:
    if (width, height) == (spec.width_px, spec.height_px):
        return 1.0
    scale_w, scale_h = width / spec.width_px, height / spec.height_px
    if abs(scale_w - scale_h) > 0.01 * max(scale_w, scale_h):
        raise InvalidInput(
            f"the frame is {width}×{height} px but the camera profile is {spec.width_px}×{spec.height_px} px "
            "with another aspect ratio (rotated or cropped?); send frames as the camera delivers them"
        )
    return (scale_w + scale_h) / 2.0


def venue_attitude(reading: ImuReading | None, venue: Venue) -> ImuAttitude | None:
    """Turn the client's IMU reading into venue-frame attitude.

    The compass heading is clockwise from magnetic north; the venue's +y axis has compass heading
    ``y_axis_azimuth_deg``, so venue heading = compass heading − y_axis_azimuth_deg.
    """
    if reading is None:
        return None
    if reading.gravity is not None:
        try:
            pitch_deg, roll_deg = geometry.tilt_from_gravity(reading.gravity)
        except ValueError as error:
            raise InvalidInput(f"imu.gravity: {error}") from error
    else:
        pitch_deg, roll_deg = reading.pitch_deg or 0.0, reading.roll_deg or 0.0
    heading = None
    if reading.heading_deg is not None:
        heading = geometry.wrap_deg(reading.heading_deg - venue.y_axis_azimuth_deg)
    return ImuAttitude(heading_deg=heading, pitch_deg=pitch_deg, roll_deg=roll_deg)


def decode_blob(
    blob: LedBlob,
    decoder: Decoder,
    *,
    row_time_s: float,
    exposure_s: float | None,
    codebook: Sequence[tuple[str, int]],
) -> BeaconReading:
    """One blob through the chosen decoder. Paper A's decoders read only 8-bit Manchester ids."""
    if decoder == "robust":
        return decode_robust(blob, row_time_s=row_time_s, codebook=codebook, exposure_s=exposure_s)
    if decoder == "fwr":
        return decode_fwr(blob)
    return decode_classic(blob)


def detect_and_decode(
    grey: np.ndarray,
    row_time_s: float,
    exposure_s: float | None,
    leds: Sequence[MapLed],
    *,
    decoder: Decoder = "robust",
    centre: CentreMethod = "plain",
) -> tuple[
    list[LedBlob], list[dict[str, Any]], dict[int, tuple[int, LedObservation, float]], dict[str, float]
]:
    """Detect lamps, decode their beacons and match them to the LED map.

    Returns the blobs, one ``ObservedLed``-shaped dict per blob, the matched observations by LED id
    (blob index, observation, confidence) and stage timings (ms).
    """
    timings: dict[str, float] = {}
    start = time.perf_counter()
    blobs = detect_leds(grey)
    timings["detect_ms"] = (time.perf_counter() - start) * 1000.0

    start = time.perf_counter()
    by_beacon = {(led.beacon_scheme, led.beacon_value): led for led in leds}
    codebook = list(by_beacon)
    readings = [
        decode_blob(blob, decoder, row_time_s=row_time_s, exposure_s=exposure_s, codebook=codebook)
        for blob in blobs
    ]
    timings["beacon_decode_ms"] = (time.perf_counter() - start) * 1000.0

    observed: list[dict[str, Any]] = []
    candidates: dict[int, tuple[int, LedObservation, float]] = {}  # led id → (index, obs, confidence)
    for index, (blob, reading) in enumerate(zip(blobs, readings, strict=True)):
        u, v = (
            (blob.weighted_centre_u_px, blob.weighted_centre_v_px)
            if centre == "weighted"
            else (blob.centre_u_px, blob.centre_v_px)
        )
        entry: dict[str, Any] = {
            "led_id": None, "beacon": None, "confidence": float(np.clip(reading.confidence, 0.0, 1.0)),
            "used": False, "rejected_reason": None, "pixel_u_px": float(u), "pixel_v_px": float(v),
            "diameter_px": float(blob.diameter_px),
        }  # fmt: skip
        observed.append(entry)
        if reading.value is None:
            entry["rejected_reason"] = f"beacon not decoded: {reading.reason or 'no reason given'}"
            continue
        entry["beacon"] = {"scheme": reading.scheme, "value": int(reading.value)}
        led = by_beacon.get((reading.scheme, int(reading.value)))
        if led is None:
            entry["rejected_reason"] = (
                f"beacon {reading.scheme} {reading.value} is not in this venue's LED map"
            )
            continue
        entry["led_id"] = led.id
        if _touches_border(blob, grey.shape):
            # a lamp cut by the frame edge still names its LED, but its centroid and diameter are biased
            entry["rejected_reason"] = "lamp cut by the image border: its centre and diameter are unreliable"
            continue
        observation = LedObservation(
            led_id=led.id, u_px=float(u), v_px=float(v), diameter_px=float(blob.diameter_px),
            position_world_m=np.array([led.x_m, led.y_m, led.z_m]), diameter_m=led.diameter_m,
        )  # fmt: skip
        previous = candidates.get(led.id)
        if previous is not None:  # two lamps read as the same LED: keep the more confident one
            keep_new = reading.confidence > previous[2]
            loser = previous[0] if keep_new else index
            observed[loser]["rejected_reason"] = (
                f"another lamp decoded as the same LED {led.id} with more confidence"
            )
            if not keep_new:
                continue
        candidates[led.id] = (index, observation, reading.confidence)

    return blobs, observed, candidates, timings


def solve_candidates(
    blob_count: int,
    candidates: dict[int, tuple[int, LedObservation, float]],
    camera: CameraIntrinsics,
    imu: ImuAttitude | None,
    solver: Solver,
) -> PoseEstimate:
    """Solve from the matched LEDs, or say why there is nothing to solve from."""
    observations = [obs for _, obs, _ in candidates.values()]
    if blob_count == 0:
        return PoseEstimate(success=False, method=solver, reason="no LED found in the frame")
    if not observations:
        return PoseEstimate(
            success=False, method=solver, reason="no detected LED decoded to a beacon of this venue"
        )
    return solve_camera_fix(observations, camera, imu, method=solver)


#: a lamp whose bounding box comes this close (px) to the frame edge counts as cut by it
BORDER_MARGIN_PX = 1


def _touches_border(blob: LedBlob, shape: tuple[int, ...]) -> bool:
    u0, v0, width, height = blob.bbox
    return (
        u0 <= BORDER_MARGIN_PX
        or v0 <= BORDER_MARGIN_PX
        or u0 + width >= shape[1] - BORDER_MARGIN_PX
        or v0 + height >= shape[0] - BORDER_MARGIN_PX
    )


def run_camera_pipeline(
    grey: np.ndarray,
    camera: CameraIntrinsics,
    row_time_s: float,
    exposure_s: float | None,
    leds: Sequence[MapLed],
    imu: ImuAttitude | None,
    *,
    decoder: Decoder = "robust",
    solver: Solver = "pose",
    centre: CentreMethod = "plain",
) -> tuple[PoseEstimate, list[dict[str, Any]], dict[str, float]]:
    """Detect → decode → match → solve on a prepared frame (no database, no HTTP).

    Returns the estimate, one dict per detected lamp (``ObservedLed`` fields) and stage timings (ms).
    Benchmarks call this directly so they time exactly what the service runs.
    """
    blobs, observed, candidates, timings = detect_and_decode(
        grey, row_time_s, exposure_s, leds, decoder=decoder, centre=centre
    )
    start = time.perf_counter()
    estimate = solve_candidates(len(blobs), candidates, camera, imu, solver)
    timings["solve_ms"] = (time.perf_counter() - start) * 1000.0

    index_by_led = {led_id: index for led_id, (index, _, _) in candidates.items()}
    for led_id, index in index_by_led.items():
        if led_id in estimate.rejected:
            observed[index]["rejected_reason"] = estimate.rejected[led_id]
        elif estimate.success and led_id in estimate.used_led_ids:
            observed[index]["used"] = True
        elif estimate.success:
            observed[index]["rejected_reason"] = f"not used by the {solver} solver"
    return estimate, observed, timings


def fix_from_estimate(
    estimate: PoseEstimate,
    *,
    venue: Venue,
    observed: list[dict[str, Any]],
    method: str,
    decoder: str | None,
    timings: dict[str, float],
    timestamp: datetime,
    device_id: str | None,
    modality: str = "camera",
) -> dict[str, Any]:
    """A ``FixRead``-shaped dict from a solver result."""
    uncertainty = None
    if estimate.covariance_m2 is not None:
        uncertainty = uncertainty_from_covariance(estimate.covariance_m2)
    heading = None if estimate.heading_deg is None else geometry.wrap_deg(float(estimate.heading_deg))
    return fix_record(
        venue=venue, modality=modality, method=method, decoder=decoder, success=estimate.success,
        reason=estimate.reason, position_m=estimate.position_world_m, uncertainty=uncertainty,
        heading_deg=heading, residual=estimate.residual_px, leds=observed, timings_ms=timings,
        timestamp=timestamp, device_id=device_id,
    )  # fmt: skip
