"""The whole camera pipeline: a grey frame of ceiling LEDs (+ IMU) and a venue snapshot → a :class:`Fix`.

Stages (each timed, in ``Fix.timings_ms``):

1. **prepare** — make the frame a plain pinhole image whose rolling shutter reads rows: un-mirror a
   front-camera frame, rotate a column-readout sensor by 90°, scale the intrinsics of a downscaled
   frame (:func:`prepare_frame`); turn the IMU's compass heading into venue heading.
2. **detect** — find the lamps (:func:`app.algorithms.camera.detect.detect_leds`).
3. **decode** — read each lamp's beacon with the chosen decoder (:func:`decode_blob`): ``robust`` (ours),
   ``fwr`` (Paper A's fringe-width ratio), ``classic`` (Paper A's baseline).
4. **match** — look the beacons up in the venue's LED map; apply the border policy (a lamp cut by the
   frame edge names its LED but is not solved from) and keep the more confident of two lamps that read
   as the same LED (:func:`detect_and_match`).
5. **solve** — ``pose`` (ours), ``dual`` / ``single`` (Paper A), ``dual_legacy`` (:func:`solve_matched`).

No I/O, no web or database types: services decode the upload and load the snapshot; benchmarks and
tests call these functions directly, so they time and check exactly what the service runs. Pixel
coordinates in the returned observations are those of the frame as given (before preparation).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, cast

import cv2
import numpy as np
from numpy.typing import NDArray

from app.algorithms import geometry
from app.algorithms.beacons.waveform import waveform_for_beacon
from app.algorithms.camera.decode_classic import decode_classic
from app.algorithms.camera.decode_fft import decode_fft
from app.algorithms.camera.decode_fwr import decode_fwr
from app.algorithms.camera.decode_robust import decode_robust
from app.algorithms.camera.detect import detect_lamps
from app.algorithms.camera.intrinsics import CameraIntrinsics, ImuAttitude
from app.algorithms.camera.limits import (
    EXPOSURE_RANGE_US,
    FOCAL_TO_SIDE_RANGE,
    MAX_ABS_DISTORTION,
    ROW_TIME_RANGE_US,
)
from app.algorithms.camera.results import BeaconReading, LedBlob, LedObservation, PoseEstimate
from app.algorithms.camera.solve_joint import solve_camera_fix
from app.algorithms.errors import MeasurementRejected
from app.algorithms.fix import Fix, ObservedLed, make_fix
from app.algorithms.venue import MapLed, VenueSnapshot

Decoder = Literal["robust", "fwr", "classic", "fft"]
Solver = Literal["pose", "dual", "dual_legacy", "single"]
CentreMethod = Literal["plain", "weighted"]

#: the beacon schemes each decoder reads (Paper A's decoders read 8-bit Manchester ids; Luxapose's FFT reads
#: tones; ours reads all three)
DECODER_SCHEMES: dict[Decoder, tuple[str, ...]] = {
    "robust": ("manchester", "manchester_ext", "tone"),
    "fwr": ("manchester",),
    "classic": ("manchester",),
    "fft": ("tone",),
}
#: clockwise rotations (deg) from the sensor image to an uploaded image that :func:`prepare_frame` undoes
ROTATIONS_DEG = (0, 90, 180, 270)
#: the decoders that read a lamp by fitting the venue's beacons (a codebook) rather than reading any id
CODEBOOK_DECODERS: tuple[Decoder, ...] = ("robust", "fft")
#: why a codebook decoder reads nothing in a venue none of whose LEDs sends a camera beacon
NO_CAMERA_BEACON_REASON = "no LED of this venue sends a camera beacon (its LEDs serve photodiode fixes only)"

CUT_BY_EDGE_REASON = "lamp cut by the image border: its centre and diameter are unreliable"
#: a lamp whose bounding box comes this close (px) to the frame edge counts as cut by it
BORDER_MARGIN_PX = 1

#: numerical failures a solver may hit on extreme but well-formed input (answered as a no-fix)
_NUMERICAL_ERRORS = (np.linalg.LinAlgError, OverflowError, FloatingPointError, ZeroDivisionError, cv2.error)


@dataclass(frozen=True)
class CameraSpec:
    """Everything the pipeline needs to know about the camera, in SI units.

    Intrinsics (px) describe the un-mirrored image in sensor orientation at ``width_px`` × ``height_px``;
    ``R_device_cam`` maps camera vectors into the device (IMU) frame; ``readout_axis`` says whether the
    rolling shutter reads rows or columns.
    """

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

    @classmethod
    def from_profile(cls, camera: Any) -> CameraSpec:
        """From anything with the camera-profile fields (``row_time_us``, ``exposure_us``, …): a stored
        profile or an inline camera of a request."""
        return cls(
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


@dataclass(frozen=True)
class ImuReading:
    """The IMU as the client sent it: compass heading (clockwise from magnetic north) and tilt.

    Tilt is ``pitch_deg`` + ``roll_deg`` (README conventions) or a ``gravity`` vector in the device
    frame (the accelerometer at rest; (0, 0, 9.81) lying flat, screen up).
    """

    heading_deg: float | None = None
    pitch_deg: float | None = None
    roll_deg: float | None = None
    gravity: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class StatedAccuracy:
    """Accuracies a client states for its own sensors (None: the solver's defaults).

    ``pixel_sigma_px`` is the 1-σ of a lamp centre per image axis; ``heading_sigma_deg`` and
    ``tilt_sigma_deg`` those of the IMU's compass heading and of its pitch/roll.
    """

    pixel_sigma_px: float | None = None
    heading_sigma_deg: float | None = None
    tilt_sigma_deg: float | None = None

    def stated(self) -> dict[str, float]:
        """The accuracies given, by solver option name."""
        return {k: float(v) for k, v in dataclasses.asdict(self).items() if v is not None}


@dataclass(frozen=True)
class MatchedLamps:
    """Detected lamps, what each one read as, and the map LEDs they were matched to.

    ``observed`` has one entry per blob (pixels in the prepared frame); ``candidates`` maps a map LED id
    to (blob index, solver observation, decoder confidence) for lamps the solver may use.
    """

    blobs: tuple[LedBlob, ...]
    observed: tuple[ObservedLed, ...]
    candidates: dict[int, tuple[int, LedObservation, float]]
    timings_ms: dict[str, float]


PixelMap = Callable[[float, float], tuple[float, float]]


def camera_spec_problem(spec: CameraSpec) -> str | None:
    """Why the camera cannot be a real one (a unit error, a typo), or None.

    Checks the row time (:data:`ROW_TIME_RANGE_US`), the exposure (:data:`EXPOSURE_RANGE_US`), each focal
    length against its image side (:data:`FOCAL_TO_SIDE_RANGE`), the principal point (inside the image)
    and the distortion coefficients (finite, within :data:`MAX_ABS_DISTORTION`). The request schemas
    refuse the same values (422 per field); a stored camera profile is checked here at fix time.
    """
    numbers = {
        "width_px": spec.width_px, "height_px": spec.height_px, "fx_px": spec.fx_px, "fy_px": spec.fy_px,
        "cx_px": spec.cx_px, "cy_px": spec.cy_px, "row_time_s": spec.row_time_s,
    }  # fmt: skip
    for name, value in numbers.items():
        if not math.isfinite(float(value)):
            return f"camera {name} is not a finite number"
    if spec.width_px < 1 or spec.height_px < 1:
        return f"camera image size {spec.width_px}×{spec.height_px} px is empty"
    lo_us, hi_us = ROW_TIME_RANGE_US
    if not _within(spec.row_time_s * 1e6, lo_us, hi_us):
        return (
            f"camera row time {spec.row_time_s * 1e6:.3g} µs is outside what rolling-shutter sensors do "
            f"({lo_us:g}–{hi_us:g} µs): a unit error?"
        )
    if spec.exposure_s is not None:
        lo_us, hi_us = EXPOSURE_RANGE_US
        if not (math.isfinite(spec.exposure_s) and _within(spec.exposure_s * 1e6, lo_us, hi_us)):
            return f"camera exposure {spec.exposure_s * 1e6:.3g} µs is outside {lo_us:g}–{hi_us:g} µs"
    lo, hi = FOCAL_TO_SIDE_RANGE
    for name, focal, side in (("fx_px", spec.fx_px, spec.width_px), ("fy_px", spec.fy_px, spec.height_px)):
        if not lo * side <= focal <= hi * side:
            return (
                f"camera {name} = {focal:g} px is outside {lo:g}–{hi:g} × the image side ({side} px): no "
                "pinhole lens has that field of view"
            )
    if not (0 <= spec.cx_px <= spec.width_px and 0 <= spec.cy_px <= spec.height_px):
        return "the camera's principal point (cx_px, cy_px) lies outside the image"
    distortion = np.asarray(spec.distortion, dtype=float)
    if not (np.all(np.isfinite(distortion)) and np.all(np.abs(distortion) <= MAX_ABS_DISTORTION)):
        return f"camera distortion coefficients must be finite and within ±{MAX_ABS_DISTORTION:g}"
    return None


def _within(value: float, low: float, high: float) -> bool:
    """low ≤ value ≤ high up to a relative 1e-9 (µs → s → µs round trips must not refuse a bound)."""
    return low * (1 - 1e-9) <= value <= high * (1 + 1e-9)


def prepare_frame(
    grey: NDArray[np.uint8], spec: CameraSpec, *, rotation_deg: int | None = None
) -> tuple[NDArray[np.uint8], CameraIntrinsics, float, PixelMap]:
    """Make the frame a plain pinhole image whose shutter reads rows; adapt the intrinsics to match.

    * An upload turned from the sensor's orientation (a portrait photo of a landscape sensor) is turned
      back first: ``rotation_deg`` is the clockwise rotation from the sensor image to the upload (0, 90,
      180 or 270). When it is not given, a frame whose sides are the profile's swapped is taken as turned
      90° clockwise — what a phone's rear camera (sensor orientation 90°) delivers held upright — and an
      unswapped frame as not turned. The profile's intrinsics always describe the sensor's orientation.

    * Mirrored (front-camera) frames are flipped back left-right: u ← W − 1 − u. The profile's intrinsics
      describe the un-mirrored image.
    * A sensor that reads columns is rotated 90° clockwise so stripes run along rows. A rotation (not a
      transpose, which is a reflection) keeps the camera frame right-handed: the new camera frame is the
      old one turned by +90° about the optical axis, so u' = H − 1 − v, v' = u, f'x = fy, f'y = fx,
      c'x = H − 1 − cy, c'y = cx, and R_device_cam' = R_device_cam · Rz(−90°).
    * A frame whose size differs from the profile's but has the same aspect ratio (a downscaled photo)
      scales the intrinsics by the same factor s, and its row time by 1/s: each of its rows spans 1/s
      sensor rows, so a tone's stripe period 1/(f·t_row) (docs/physics.md §1.1) holds with t_row' = t_row/s.

    Parameters
    ----------
    grey : ndarray of uint8, shape (H, W)
        The frame as uploaded.
    spec : CameraSpec
        The camera.

    Returns
    -------
    grey : ndarray of uint8
        The prepared frame (C-contiguous).
    camera : CameraIntrinsics
        Intrinsics of the prepared frame.
    row_time_s : float
        Rolling-shutter time per row of the prepared frame, seconds.
    to_upload_px : callable
        Maps a pixel (u, v) of the prepared frame back to the uploaded frame's.

    Raises
    ------
    MeasurementRejected
        The camera is not a real one (:func:`camera_spec_problem`), the frame's aspect ratio is not the
        camera's, or a column-readout camera has a distortion model of more than 8 coefficients.
    """
    problem = camera_spec_problem(spec)
    if problem is not None:
        raise MeasurementRejected(problem)
    grey, undo_rotation = _undo_rotation(grey, spec, rotation_deg)
    height, width = grey.shape
    scale = _scale_to_profile(width, height, spec)
    fx, fy, cx, cy = spec.fx_px * scale, spec.fy_px * scale, spec.cx_px * scale, spec.cy_px * scale
    R_device_cam = np.asarray(spec.R_device_cam, dtype=float)
    distortion = np.asarray(spec.distortion, dtype=float)
    mirrored = spec.mirrored
    if mirrored:
        grey = cast("NDArray[np.uint8]", cv2.flip(grey, 1))  # flip and rotate keep the uint8 depth
    rotated = spec.readout_axis == "columns"
    if rotated:
        grey = cast("NDArray[np.uint8]", cv2.rotate(grey, cv2.ROTATE_90_CLOCKWISE))
        fx, fy, cx, cy = fy, fx, (height - 1) - cy, cx
        # p_new = Rz(+90°) p_old (x' = −y, y' = x), so R_device_new = R_device_cam · Rz(+90°)ᵀ
        R_device_cam = R_device_cam @ geometry.rot_z(-math.pi / 2)
        if distortion.size > 8:
            raise MeasurementRejected(
                "column-readout cameras support distortion models of up to 8 coefficients"
            )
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
        return undo_rotation(float(u), float(v))

    return np.ascontiguousarray(grey), camera, spec.row_time_s / scale, to_upload_px


def _undo_rotation(
    grey: NDArray[np.uint8], spec: CameraSpec, rotation_deg: int | None
) -> tuple[NDArray[np.uint8], PixelMap]:
    """The upload turned back to the sensor's orientation, and the map from its pixels to the upload's."""
    up_h, up_w = grey.shape
    if rotation_deg is None:
        swapped = spec.width_px != spec.height_px and _same_aspect(up_h, up_w, spec)
        rotation_deg = 90 if swapped and not _same_aspect(up_w, up_h, spec) else 0
    if rotation_deg not in ROTATIONS_DEG:
        raise MeasurementRejected(f"rotation_deg must be one of {ROTATIONS_DEG}, got {rotation_deg!r}")
    if rotation_deg == 0:
        return grey, lambda u, v: (u, v)
    # turning the upload counter-clockwise by the rotation restores the sensor image (flip/rotate keep uint8)
    undo = {90: cv2.ROTATE_90_COUNTERCLOCKWISE, 180: cv2.ROTATE_180, 270: cv2.ROTATE_90_CLOCKWISE}
    sensor = cast("NDArray[np.uint8]", cv2.rotate(grey, undo[rotation_deg]))
    sensor_h, sensor_w = sensor.shape

    def to_upload(u: float, v: float) -> tuple[float, float]:
        # a clockwise turn by 90° maps sensor (u, v) to (H_s − 1 − v, u); 180° to (W_s − 1 − u, H_s − 1 − v)
        if rotation_deg == 90:
            return (sensor_h - 1) - v, u
        if rotation_deg == 180:
            return (sensor_w - 1) - u, (sensor_h - 1) - v
        return v, (sensor_w - 1) - u

    return np.ascontiguousarray(sensor), to_upload


def _same_aspect(width: int, height: int, spec: CameraSpec) -> bool:
    scale_w, scale_h = width / spec.width_px, height / spec.height_px
    return abs(scale_w - scale_h) <= 0.01 * max(scale_w, scale_h)


def _scale_to_profile(width: int, height: int, spec: CameraSpec) -> float:
    if (width, height) == (spec.width_px, spec.height_px):
        return 1.0
    scale_w, scale_h = width / spec.width_px, height / spec.height_px
    if not _same_aspect(width, height, spec):
        raise MeasurementRejected(
            f"the frame is {width}×{height} px in the sensor's orientation but the camera profile is "
            f"{spec.width_px}×{spec.height_px} px with another aspect ratio (cropped, or rotation_deg wrong?); "
            "send frames as the camera delivers them"
        )
    return (scale_w + scale_h) / 2.0


def venue_attitude(reading: ImuReading | None, y_axis_azimuth_deg: float) -> ImuAttitude | None:
    """The client's IMU reading as venue-frame attitude (compass heading → venue heading, tilt in degrees).

    Raises
    ------
    MeasurementRejected
        The gravity vector is not finite or is (near) zero.
    """
    if reading is None:
        return None
    if reading.gravity is not None:
        try:
            pitch_deg, roll_deg = geometry.tilt_from_gravity(reading.gravity)
        except ValueError as error:
            raise MeasurementRejected(f"imu.gravity: {error}") from error
    else:
        pitch_deg, roll_deg = reading.pitch_deg or 0.0, reading.roll_deg or 0.0
    heading = None
    if reading.heading_deg is not None:
        heading = geometry.venue_heading_from_compass(reading.heading_deg, y_axis_azimuth_deg)
    return ImuAttitude(heading_deg=heading, pitch_deg=pitch_deg, roll_deg=roll_deg)


def decode_blob(
    blob: LedBlob,
    decoder: Decoder,
    *,
    row_time_s: float,
    exposure_s: float | None,
    codebook: Sequence[tuple[str, int]],
) -> BeaconReading:
    """One blob through the chosen decoder (:data:`DECODER_SCHEMES` says which beacons each one reads)."""
    if decoder == "robust":
        return decode_robust(blob, row_time_s=row_time_s, codebook=codebook, exposure_s=exposure_s)
    if decoder == "fft":
        return decode_fft(blob, row_time_s=row_time_s, codebook=codebook, exposure_s=exposure_s)
    if decoder == "fwr":
        return decode_fwr(blob)
    return decode_classic(blob)


def check_decoder_reads_venue(decoder: Decoder, leds: Sequence[MapLed]) -> None:
    """Refuse a decoder that reads none of the venue's beacon schemes (it could only ever answer no-fix).

    Raises
    ------
    MeasurementRejected
        Naming the schemes the decoder reads and those the venue uses.
    """
    readable = DECODER_SCHEMES[decoder]
    # LEDs without a camera beacon (photodiode-only) send nothing a decoder could read
    venue_schemes = sorted({beacon[0] for led in leds if (beacon := led.beacon) is not None})
    if venue_schemes and not set(venue_schemes) & set(readable):
        raise MeasurementRejected(
            f"the {decoder} decoder reads only {', '.join(readable)} beacons, but this venue's LEDs use "
            f"{', '.join(venue_schemes)}; choose a decoder that reads them (robust reads every scheme)"
        )


def map_led_problem(led: MapLed) -> str | None:
    """Why a map LED cannot be solved from by a camera (a non-finite position, no diameter, a diameter that
    is not a finite number > 0), or None. Such an LED still names a decoded lamp; it is reported, not used.

    (An LED without a camera beacon is never matched to a lamp at all: :func:`detect_and_match` leaves
    it out of the codebook.)
    """
    if not all(math.isfinite(float(v)) for v in (led.x_m, led.y_m, led.z_m)):
        return f"LED {led.id} in the map has a position that is not finite: it cannot be solved from"
    if led.diameter_m is None:
        return (
            f"LED {led.id} has no diameter_m: its lamp is named but cannot be solved from (the lampshade's "
            "size is the camera's range cue); set the LED's diameter_m"
        )
    if not (math.isfinite(float(led.diameter_m)) and led.diameter_m > 0):
        return f"LED {led.id} in the map has an unusable diameter ({led.diameter_m!r} m): it cannot be solved from"
    return None


def touches_border(blob: LedBlob, shape: tuple[int, ...]) -> bool:
    """True when the lamp is cut by the frame edge: its outline (fitted through its lit rows, so a dark
    stripe on the edge rows does not hide the cut) reaches past it, or its pixels come within
    :data:`BORDER_MARGIN_PX` of it."""
    if blob.cut_by_edge:
        return True
    u0, v0, _, _ = blob.bbox
    rows = np.flatnonzero(blob.mask.any(axis=1))
    cols = np.flatnonzero(blob.mask.any(axis=0))
    if rows.size == 0:
        return False
    return bool(
        u0 + cols[0] <= BORDER_MARGIN_PX
        or v0 + rows[0] <= BORDER_MARGIN_PX
        or u0 + cols[-1] >= shape[1] - 1 - BORDER_MARGIN_PX
        or v0 + rows[-1] >= shape[0] - 1 - BORDER_MARGIN_PX
    )


#: rows added to the longest dark run of a beacon for the optical blur at both of its ends
DARK_RUN_BLUR_ROWS = 3


@functools.lru_cache(maxsize=256)
def _longest_off_s(beacon: tuple[str, int]) -> float:
    return waveform_for_beacon(*beacon).longest_off_s


def longest_dark_rows(codebook: Sequence[tuple[str, int]], row_time_s: float) -> int | None:
    """Longest run of dark rows a lamp of this codebook can show: its longest off-time / row time.

    A row is dark while the LED is off for its whole exposure, so the run is at most off-time / t_row
    rows (docs/physics.md §1.1; the exposure only shortens it), plus :data:`DARK_RUN_BLUR_ROWS` for the
    blur. None for an empty codebook (the detector then measures the gaps in the frame).
    """
    if not codebook:
        return None
    off_s = max(_longest_off_s((str(scheme), int(value))) for scheme, value in codebook)
    return math.ceil(off_s / row_time_s) + DARK_RUN_BLUR_ROWS


def detect_and_match(
    grey: NDArray[np.uint8],
    row_time_s: float,
    exposure_s: float | None,
    leds: Sequence[MapLed],
    *,
    decoder: Decoder = "robust",
    centre: CentreMethod = "plain",
) -> MatchedLamps:
    """Detect lamps in a prepared frame, decode their beacons and match them to the LED map.

    Parameters
    ----------
    grey : ndarray of uint8, shape (H, W)
        A prepared frame (shutter reads rows).
    row_time_s, exposure_s : float
        Rolling-shutter row time and exposure, seconds (exposure None: unknown).
    leds : sequence of MapLed
        The venue's LED map; its beacons are the decoder's codebook (LEDs without a beacon are left out:
        no lamp is ever matched to them).
    decoder, centre
        Beacon decoder; LED centre (region centroid, or Paper B eq. 1's circularity-weighted centre).
    """
    timings: dict[str, float] = {}
    by_beacon = {beacon: led for led in leds if (beacon := led.beacon) is not None}
    codebook = list(by_beacon)
    start = time.perf_counter()
    detection = detect_lamps(grey, max_dark_rows=longest_dark_rows(codebook, row_time_s))
    blobs = list(detection.lamps)
    timings["detect_ms"] = (time.perf_counter() - start) * 1000.0

    start = time.perf_counter()
    if codebook or decoder not in CODEBOOK_DECODERS:
        readings = [
            decode_blob(blob, decoder, row_time_s=row_time_s, exposure_s=exposure_s, codebook=codebook)
            for blob in blobs
        ]
    else:  # no LED sends a camera beacon (none at all, or photodiode-only ones): nothing to match against
        nothing = BeaconReading(scheme=DECODER_SCHEMES[decoder][0], value=None, confidence=0.0,
                                reason=NO_CAMERA_BEACON_REASON)  # fmt: skip
        readings = [nothing] * len(blobs)
    timings["beacon_decode_ms"] = (time.perf_counter() - start) * 1000.0

    observed: list[ObservedLed] = []
    candidates: dict[int, tuple[int, LedObservation, float]] = {}  # led id → (index, obs, confidence)
    for index, (blob, reading) in enumerate(zip(blobs, readings, strict=True)):
        u, v = (
            (blob.weighted_centre_u_px, blob.weighted_centre_v_px)
            if centre == "weighted"
            else (blob.centre_u_px, blob.centre_v_px)
        )
        entry = ObservedLed(
            used=False, confidence=float(np.clip(reading.confidence, 0.0, 1.0)), pixel_u_px=float(u),
            pixel_v_px=float(v), diameter_px=float(blob.diameter_px), frequency_hz=reading.frequency_hz,
            frequency_sigma_hz=reading.frequency_sigma_hz,
        )  # fmt: skip
        if reading.value is None:
            observed.append(
                dataclasses.replace(
                    entry, rejected_reason=f"beacon not decoded: {reading.reason or 'no reason given'}"
                )
            )
            continue
        entry = dataclasses.replace(entry, beacon=(reading.scheme, int(reading.value)))
        led = by_beacon.get((reading.scheme, int(reading.value)))
        if led is None:
            reason = f"beacon {reading.scheme} {reading.value} is not in this venue's LED map"
            observed.append(dataclasses.replace(entry, rejected_reason=reason))
            continue
        entry = dataclasses.replace(entry, led_id=led.id)
        unusable = map_led_problem(led)
        if unusable is not None:
            observed.append(dataclasses.replace(entry, rejected_reason=unusable))
            continue
        if touches_border(blob, grey.shape):
            # a lamp cut by the frame edge still names its LED, but its centroid and diameter are biased
            reason = CUT_BY_EDGE_REASON
            observed.append(dataclasses.replace(entry, rejected_reason=reason))
            continue
        observed.append(entry)
        assert led.diameter_m is not None  # map_led_problem refused an LED without one
        observation = LedObservation(
            led_id=led.id, u_px=float(u), v_px=float(v), diameter_px=float(blob.diameter_px),
            position_world_m=led.position_m, diameter_m=led.diameter_m,
        )  # fmt: skip
        previous = candidates.get(led.id)
        if previous is not None:  # two lamps read as the same LED: keep the more confident one
            keep_new = reading.confidence > previous[2]
            loser = previous[0] if keep_new else index
            observed[loser] = dataclasses.replace(
                observed[loser],
                rejected_reason=f"another lamp decoded as the same LED {led.id} with more confidence",
            )
            if not keep_new:
                continue
        candidates[led.id] = (index, observation, reading.confidence)

    # regions the detector considered and dropped come after the lamps (whose indices they keep)
    for region in detection.dropped:
        observed.append(
            ObservedLed(
                used=False,
                pixel_u_px=region.centre_u_px,
                pixel_v_px=region.centre_v_px,
                rejected_reason=f"not used as a lamp: {region.reason}",
            )
        )
    return MatchedLamps(tuple(blobs), tuple(observed), candidates, timings)


def solve_matched(
    matched: MatchedLamps,
    camera: CameraIntrinsics,
    imu: ImuAttitude | None,
    solver: Solver,
    pose_options: Mapping[str, Any] | None = None,
) -> PoseEstimate:
    """Solve from the matched LEDs, or say why there is nothing to solve from.

    ``pose_options`` (accuracies of the pixels, the IMU and the map) go to the ``pose`` solver only; the
    paper solvers have no noise model to put them in.
    """
    observations = [obs for _, obs, _ in matched.candidates.values()]
    if not matched.blobs:
        return PoseEstimate(success=False, method=solver, reason="no LED found in the frame")
    if not observations:
        cut = [
            o.led_id
            for o in matched.observed
            if o.led_id is not None and o.rejected_reason == CUT_BY_EDGE_REASON
        ]
        if cut:
            return PoseEstimate(
                success=False,
                method=solver,
                reason=(
                    f"every lamp that decoded to a venue LED is cut by the frame edge (LED {', '.join(map(str, cut))}): "
                    "their centres and sizes are unreliable; frame the lamps whole"
                ),
            )
        return PoseEstimate(
            success=False, method=solver, reason="no detected LED decoded to a beacon of this venue"
        )
    try:
        with np.errstate(all="ignore"):  # overflow on absurd input is caught as a result, not a warning
            if solver == "pose" and pose_options:
                return solve_camera_fix(observations, camera, imu, method=solver, **pose_options)
            return solve_camera_fix(observations, camera, imu, method=solver)
    except _NUMERICAL_ERRORS as error:
        return PoseEstimate(
            success=False, method=solver, reason=f"numerical failure in the {solver} solver: {error}"
        )


def mark_solver_use(matched: MatchedLamps, estimate: PoseEstimate, solver: Solver) -> list[ObservedLed]:
    """The per-lamp observations with the solver's verdict: used, set aside (and why), or not used."""
    observed = list(matched.observed)
    for led_id, (index, _, _) in matched.candidates.items():
        if led_id in estimate.rejected:
            observed[index] = dataclasses.replace(observed[index], rejected_reason=estimate.rejected[led_id])
        elif estimate.success and led_id in estimate.used_led_ids:
            observed[index] = dataclasses.replace(observed[index], used=True)
        elif estimate.success:
            observed[index] = dataclasses.replace(
                observed[index], rejected_reason=f"not used by the {solver} solver"
            )
    return observed


#: rim points per lamp when the model's lamp image is measured at a solved pose
_RIM_POINTS = 48


def lamp_size_ratio(
    matched: MatchedLamps, estimate: PoseEstimate, camera: CameraIntrinsics, leds: Sequence[MapLed]
) -> float | None:
    """Median ratio of the used lamps' apparent diameters to their lampshades' images at the solved pose.

    With ≥ 2 LEDs the pose comes from their geometry, so this ratio measures how much larger the venue's
    lamps image than their lampshade (a halo, a diffuser's glow): the value a venue states as
    ``lamp_size_bias`` (ratio − 1). None with fewer than two used LEDs or no solved pose.
    """
    if not estimate.success or estimate.R_world_cam is None or estimate.position_world_m is None:
        return None
    used = [led_id for led_id in estimate.used_led_ids if led_id in matched.candidates]
    if len(used) < 2:
        return None
    by_id = {led.id: led for led in leds}
    angles = np.linspace(0.0, 2.0 * math.pi, _RIM_POINTS, endpoint=False)
    ratios = []
    for led_id in used:
        led = by_id[led_id]
        if led.diameter_m is None:  # never a candidate (map_led_problem); kept for the type checker
            continue
        _, observation, _ = matched.candidates[led_id]
        # the lampshade's rim: a horizontal circle of diameter_m around the LED (docs/physics.md §3.2)
        rim = led.position_m + 0.5 * led.diameter_m * np.stack(
            [np.cos(angles), np.sin(angles), 0 * angles], axis=1
        )
        pixels, depth = geometry.project_points(
            rim, estimate.R_world_cam, estimate.position_world_m, camera.K, camera.distortion
        )
        if not (np.all(depth > 0) and np.all(np.isfinite(pixels))):
            continue
        _, axes, _ = cv2.fitEllipse(pixels.astype(np.float32))
        ratios.append(observation.diameter_px / max(axes))
    return float(np.median(ratios)) if len(ratios) >= 2 else None


def run_on_prepared_frame(
    grey: NDArray[np.uint8],
    camera: CameraIntrinsics,
    row_time_s: float,
    exposure_s: float | None,
    leds: Sequence[MapLed],
    imu: ImuAttitude | None,
    *,
    decoder: Decoder = "robust",
    solver: Solver = "pose",
    centre: CentreMethod = "plain",
    pose_options: Mapping[str, Any] | None = None,
) -> tuple[PoseEstimate, list[ObservedLed], dict[str, float]]:
    """Detect → decode → match → solve on a prepared frame.

    Returns the estimate, one observation per detected lamp (pixels of the prepared frame) and the
    stage timings (ms).
    """
    matched = detect_and_match(grey, row_time_s, exposure_s, leds, decoder=decoder, centre=centre)
    timings = dict(matched.timings_ms)
    start = time.perf_counter()
    estimate = solve_matched(matched, camera, imu, solver, pose_options)
    timings["solve_ms"] = (time.perf_counter() - start) * 1000.0
    ratio = lamp_size_ratio(matched, estimate, camera, leds)
    if ratio is not None:
        note = (
            f"apparent lamp size / lampshade image = {ratio:.3f} (median over the LEDs used; a venue whose "
            "lamps always read larger or smaller states it as lamp_size_bias = ratio − 1)"
        )
        estimate = dataclasses.replace(estimate, notes=(*estimate.notes, note))
    return estimate, mark_solver_use(matched, estimate, solver), timings


def locate_from_frame(
    grey: NDArray[np.uint8],
    camera: CameraSpec,
    venue: VenueSnapshot,
    imu: ImuReading | None = None,
    *,
    decoder: Decoder = "robust",
    solver: Solver = "pose",
    centre: CentreMethod = "plain",
    accuracy: StatedAccuracy | None = None,
    rotation_deg: int | None = None,
) -> Fix:
    """The whole camera pipeline on one grey frame as the camera delivered it.

    Parameters
    ----------
    grey : ndarray of uint8, shape (H, W)
        The frame (any size with the camera's aspect ratio).
    camera : CameraSpec
        The camera that took it.
    venue : VenueSnapshot
        The venue and its LED map.
    imu : ImuReading, optional
        Compass heading and tilt at capture.
    decoder, solver, centre
        Method choices (module docstring).
    accuracy : StatedAccuracy, optional
        The client's own pixel and IMU accuracies; with the venue's ``map_sigma_m`` and
        ``lamp_size_sigma_rel`` they weight the ``pose`` solver. Refused with a paper solver.
    rotation_deg : int, optional
        Clockwise rotation from the sensor image to the frame (:func:`prepare_frame`).

    Returns
    -------
    Fix
        ``modality`` "camera"; ``method`` the solver that actually ran (Paper A's dual method falls back
        to its single-LED method on one LED); observations carry pixels of the frame as given.

    Raises
    ------
    MeasurementRejected
        The frame or the IMU reading cannot be used with this camera (see :func:`prepare_frame`,
        :func:`venue_attitude`).
    """
    timings: dict[str, float] = {}
    check_decoder_reads_venue(decoder, venue.leds)
    stated = {} if accuracy is None else accuracy.stated()
    if stated and solver != "pose":
        raise MeasurementRejected(
            f"the {solver} solver (Paper A) has no noise model: stated accuracies "
            f"({', '.join(sorted(stated))}) apply to the pose solver only"
        )
    pose_options: dict[str, Any] = {}
    if solver == "pose":
        pose_options = {"map_sigma_m": venue.map_sigma_m, "diameter_rel_sigma": venue.lamp_size_sigma_rel,
                        "diameter_bias": venue.lamp_size_bias}  # fmt: skip
        pose_options.update(stated)
    start = time.perf_counter()
    prepared, intrinsics, row_time_s, to_upload_px = prepare_frame(grey, camera, rotation_deg=rotation_deg)
    attitude = venue_attitude(imu, venue.y_axis_azimuth_deg)
    timings["prepare_ms"] = (time.perf_counter() - start) * 1000.0

    estimate, observed, stage_ms = run_on_prepared_frame(
        prepared, intrinsics, row_time_s, camera.exposure_s, venue.leds, attitude,
        decoder=decoder, solver=solver, centre=centre, pose_options=pose_options,
    )  # fmt: skip
    timings.update(stage_ms)

    in_upload_px = []
    for entry in observed:  # report pixels in the uploaded frame's coordinates
        if entry.pixel_u_px is not None and entry.pixel_v_px is not None:
            u, v = to_upload_px(entry.pixel_u_px, entry.pixel_v_px)
            entry = dataclasses.replace(entry, pixel_u_px=u, pixel_v_px=v)
        in_upload_px.append(entry)
    crlb_m = None
    if estimate.success and estimate.method == "pose" and estimate.covariance_m2 is not None:
        # the pose solver's covariance is (JᵀWJ)⁻¹ of its whole noise model (pixels, map σ, lamp size,
        # IMU priors) at the fix: the Cramér–Rao bound on the 3-D RMS error is √tr of its position block
        crlb_m = math.sqrt(float(np.trace(estimate.covariance_m2)))
    notes = list(estimate.notes)
    if estimate.success and estimate.reason and estimate.reason not in notes:
        notes.append(estimate.reason)  # a success's reason carries remarks (older solvers put them there)
    return make_fix(
        venue, modality="camera", method=estimate.method, decoder=decoder, success=estimate.success,
        reason=estimate.reason, position_m=estimate.position_world_m, covariance_m2=estimate.covariance_m2,
        crlb_m=crlb_m, heading_deg=estimate.heading_deg, heading_sigma_deg=estimate.heading_sigma_deg, notes=notes,
        candidates_m=estimate.candidates_world_m, residual=estimate.residual_px, leds=in_upload_px,
        timings_ms=timings,
    )  # fmt: skip
