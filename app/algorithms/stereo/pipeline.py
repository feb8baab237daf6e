"""The whole stereo pipeline: a left/right frame pair + IMU attitude → a typed :class:`~app.algorithms.fix.Fix`.

1. detect the lamps in each frame (the camera pipeline's detector, :func:`detect_lamps`, which also
   measures Paper B eq. 1's circularity and circularity-weighted centre);
2. take each lamp's centre: ``"plain"`` (ours: the outline ellipse fitted through the lamp's lit rows'
   edges) or ``"weighted"`` (Paper B eq. 1: O = α·O1 + (1 − α)·O2);
3. decode each lamp's beacon from its stripes when the cameras' row time is known (the camera
   pipeline's decoders), otherwise take the beacon ids the client's photodiode heard;
4. pair left and right lamps on the epipolar constraint and triangulate each pair with its covariance
   (:mod:`.triangulate`);
5. locate the rig: Paper B (eq. 2, §2.6) or ours (joint position + heading least squares), :mod:`.position`.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from app.algorithms.camera.detect import detect_lamps
from app.algorithms.camera.intrinsics import ImuAttitude
from app.algorithms.camera.pipeline import decode_blob, longest_dark_rows
from app.algorithms.camera.results import LedBlob
from app.algorithms.fix import Fix, ObservedLed, make_fix
from app.algorithms.stereo import position
from app.algorithms.stereo.position import JointParams, LampVector, StereoSolution
from app.algorithms.stereo.rig import StereoRigModel
from app.algorithms.stereo.triangulate import StereoMatch, match_lamps
from app.algorithms.venue import VenueSnapshot

StereoMethod = Literal["ours", "paper_b"]
CentreMethod = Literal["plain", "weighted"]


@dataclass(frozen=True)
class StereoOptions:
    """How to locate: the solver, the lamp centre, the stated accuracies, and where identities come from.

    ``heard_beacons``: the (scheme, value) beacons the client's photodiode received (Paper B's LED-ID);
    every triangulated lamp may be any of them. ``row_time_s``: the cameras' rolling-shutter row time;
    when given, each lamp's beacon is decoded from its stripes (a decoded lamp is that LED only).
    """

    method: StereoMethod = "ours"
    centre: CentreMethod = "plain"
    sigma_px: float = 0.5
    heading_sigma_deg: float = 4.0
    tilt_sigma_deg: float = 0.1
    map_sigma_m: float | None = None  #: None: the venue's map σ
    heard_beacons: tuple[tuple[str, int], ...] | None = None
    row_time_s: float | None = None
    exposure_s: float | None = None
    max_epipolar_px: float = 3.0


def _centre(blob: LedBlob, how: CentreMethod) -> tuple[float, float]:
    if how == "weighted":
        return blob.weighted_centre_u_px, blob.weighted_centre_v_px
    return blob.centre_u_px, blob.centre_v_px


def _usable(blobs: Sequence[LedBlob]) -> list[LedBlob]:
    return [blob for blob in blobs if not blob.cut_by_edge]


def locate_stereo(
    left_image: NDArray[np.uint8],
    right_image: NDArray[np.uint8],
    rig: StereoRigModel,
    venue: VenueSnapshot,
    attitude: ImuAttitude,
    options: StereoOptions = StereoOptions(),
) -> Fix:
    """Locate a stereo rig from one synchronised frame pair.

    Parameters
    ----------
    left_image, right_image : ndarray (H, W) uint8 grey or (H, W, 3) BGR
        The two frames at the rig's calibrated sizes (checked by the caller).
    attitude : ImuAttitude
        Pitch and roll of the IMU (device frame) and its heading in the venue frame (clockwise from
        venue +y), or None when there is none (then two lamps are needed).

    Returns
    -------
    Fix
        modality "stereo", method "stereo_ours" / "stereo_paper_b"; the position is the baseline
        midpoint's, the heading the IMU's (device +y) corrected by the lamps.
    """
    timings: dict[str, float] = {}
    method = f"stereo_{options.method}"
    codebook = sorted({led.beacon for led in venue.leds if led.beacon is not None})
    # the longest dark run inside one lamp, from the venue's beacons and the row time (as the camera
    # pipeline does): two lamps one above the other along the readout then never close into one
    dark_rows = None if options.row_time_s is None else longest_dark_rows(codebook, options.row_time_s)
    t0 = time.perf_counter()
    left = _usable(detect_lamps(left_image, max_dark_rows=dark_rows).lamps)
    right = _usable(detect_lamps(right_image, max_dark_rows=dark_rows).lamps)
    timings["detect_ms"] = (time.perf_counter() - t0) * 1e3

    t0 = time.perf_counter()
    decoded_left = _decode(left, options, codebook)
    decoded_right = _decode(right, options, codebook)
    timings["decode_ms"] = (time.perf_counter() - t0) * 1e3

    t0 = time.perf_counter()
    uv_left = np.array([_centre(b, options.centre) for b in left]).reshape(-1, 2)
    uv_right = np.array([_centre(b, options.centre) for b in right]).reshape(-1, 2)
    matches = match_lamps(
        rig, uv_left, uv_right,
        diameters_left_px=np.array([b.diameter_px for b in left]),
        diameters_right_px=np.array([b.diameter_px for b in right]),
        beacons_left=decoded_left, beacons_right=decoded_right,
        max_epipolar_px=options.max_epipolar_px, sigma_px=options.sigma_px,
    )  # fmt: skip
    timings["triangulate_ms"] = (time.perf_counter() - t0) * 1e3

    lamps, reasons = _identify(matches, decoded_left, decoded_right, venue, options, rig)
    t0 = time.perf_counter()
    solution = _solve(lamps, rig, attitude, venue, options)
    timings["solve_ms"] = (time.perf_counter() - t0) * 1e3
    assigned = iter(solution.led_ids if solution.success else ())
    observed = []
    for match, why in zip(matches, reasons, strict=True):
        led_id = next(assigned, None) if why is None and solution.success else None
        observed.append(_observed(match, left, right, led_id, venue, used=led_id is not None, reason=why))
    reason = solution.reason
    if not matches and reason is not None:
        reason = (
            f"{reason} (lamps found: {len(left)} left, {len(right)} right; none paired on the epipolar line)"
        )
    return make_fix(
        venue, modality="stereo", method=method, success=solution.success, reason=reason,
        position_m=solution.position_m, leds=observed, timings_ms=timings, covariance_m2=solution.covariance_m2,
        heading_deg=solution.heading_deg, heading_sigma_deg=solution.heading_sigma_deg, residual=solution.chi2,
        notes=solution.notes, candidates_m=solution.candidates_m,
    )  # fmt: skip


def _decode(
    blobs: Sequence[LedBlob], options: StereoOptions, codebook: Sequence[tuple[str, int]]
) -> list[tuple[str, int] | None]:
    if options.row_time_s is None or not codebook:
        return [None] * len(blobs)
    out: list[tuple[str, int] | None] = []
    for blob in blobs:
        reading = decode_blob(
            blob, "robust", row_time_s=options.row_time_s, exposure_s=options.exposure_s, codebook=codebook
        )
        out.append(None if reading.value is None else (reading.scheme, int(reading.value)))
    return out


def _identify(
    matches: Sequence[StereoMatch],
    decoded_left: Sequence[tuple[str, int] | None],
    decoded_right: Sequence[tuple[str, int] | None],
    venue: VenueSnapshot,
    options: StereoOptions,
    rig: StereoRigModel,
) -> tuple[list[LampVector], list[str | None]]:
    """Each paired lamp's candidate LEDs: its decoded beacon's LED, else every LED the photodiode heard.

    Returns the lamps to solve from (in match order) and, per match, None (kept) or why it was left out.
    """
    by_beacon = venue.leds_by_beacon
    heard = [by_beacon[b] for b in (options.heard_beacons or ()) if b in by_beacon]
    lamps: list[LampVector] = []
    reasons: list[str | None] = []
    for match in matches:
        beacon = decoded_left[match.left_index] or decoded_right[match.right_index]
        if beacon is not None and beacon in by_beacon:
            candidates = [by_beacon[beacon]]
        elif beacon is not None:
            reasons.append("decoded beacon not in the map")
            continue
        else:
            candidates = heard
        if not candidates:
            reasons.append("no identity: not decoded and no beacon heard")
            continue
        l_rig = match.point.p_rig_m - rig.midpoint_rig_m  # Paper B's l: from the baseline midpoint
        lamps.append(
            LampVector(
                l_rig, match.point.covariance_m2, tuple((led.id, led.position_m) for led in candidates)
            )
        )
        reasons.append(None)
    return lamps, reasons


def _solve(
    lamps: Sequence[LampVector],
    rig: StereoRigModel,
    attitude: ImuAttitude,
    venue: VenueSnapshot,
    options: StereoOptions,
) -> StereoSolution:
    if not lamps:
        return StereoSolution(False, "no identified lamp seen in both images")
    if options.method == "paper_b":
        if attitude.heading_deg is None:
            return StereoSolution(False, "Paper B needs the IMU heading")
        return position.paper_b_solve(
            lamps, rig.R_imu_rig, attitude.heading_deg, attitude.pitch_deg, attitude.roll_deg
        )
    params = JointParams(
        heading_sigma_deg=options.heading_sigma_deg,
        tilt_sigma_deg=options.tilt_sigma_deg,
        map_sigma_m=venue.map_sigma_m if options.map_sigma_m is None else options.map_sigma_m,
    )
    return position.joint_solve(
        lamps, rig.R_imu_rig, attitude.heading_deg, attitude.pitch_deg, attitude.roll_deg, params
    )


def _observed(
    match: StereoMatch,
    left: Sequence[LedBlob],
    right: Sequence[LedBlob],
    led_id: int | None,
    venue: VenueSnapshot,
    *,
    used: bool,
    reason: str | None = None,
) -> ObservedLed:
    a, b = left[match.left_index], right[match.right_index]
    led = venue.leds_by_id.get(led_id) if led_id is not None else None
    return ObservedLed(
        used=used, led_id=led_id, beacon=None if led is None else led.beacon, rejected_reason=reason,
        pixel_u_px=a.centre_u_px, pixel_v_px=a.centre_v_px, diameter_px=a.diameter_px,
        right_pixel_u_px=b.centre_u_px, right_pixel_v_px=b.centre_v_px, residual=match.point.reprojection_px,
    )  # fmt: skip
