"""Calibrating a stored camera profile from photos: row time and exposure from a known lamp, intrinsics from
a chessboard, optionally written back to the profile.

The use case reads the profile in one short transaction, checks the upload (how many parts, their sizes
from the image headers, before anything is decoded), decodes the parts one at a time while the pure
estimators of :mod:`app.algorithms.camera.calibrate` consume them (no transaction held), converts the
estimates to the profile's image size, and — with ``apply`` — writes them in a second transaction that
locks the profile row, re-checks If-Match against the profile's current ETag and commits once.

Frames are prepared as the camera pipeline prepares a fix's frame (:func:`prepare_frame`): turned back to
the sensor's orientation, un-mirrored, a column-readout sensor's frame rotated so stripes run along rows,
and a downscaled frame's row time scaled back to the profile's rows.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from sqlalchemy.orm import Session

from app.algorithms.camera.calibrate import (
    BeaconSpec,
    FrameRowTime,
    IntrinsicsEstimate,
    RowTimeEstimate,
    calibrate_intrinsics,
    estimate_row_time,
)
from app.algorithms.camera.frames import decode_frame, image_size_from_header
from app.algorithms.camera.limits import FOCAL_TO_SIDE_RANGE, MAX_ABS_DISTORTION, ROW_TIME_RANGE_US
from app.algorithms.camera.pipeline import CameraSpec, prepare_frame
from app.algorithms.errors import MeasurementRejected, MeasurementTooLarge
from app.errors import Conflict, InvalidInput, PayloadTooLarge, PreconditionFailed
from app.persistence.models import CameraProfile
from app.persistence.queries import lock_row, not_found
from app.services.cameras import get_camera_profile, update_camera_profile
from app.services.snapshots import as_domain_errors, read_transaction

#: most lamp frames one request may carry (the row time needs ~5; more only lengthens the request)
MAX_LAMP_FRAMES = 16
#: most chessboard photos one request may carry (10–20 is the usual advice for Zhang's method)
MAX_CHESSBOARD_PHOTOS = 40
#: the exposure estimate is written to the profile only when its 1-σ is at most this fraction of it
MAX_APPLIED_EXPOSURE_SIGMA = 0.25

#: a parsed If-Match: None (absent), "*" (any version), or the opaque strong tags listed (weak tags left out)
IfMatch = None | Literal["*"] | tuple[str, ...]

_EPOCH = datetime(1970, 1, 1, tzinfo=UTC)


def profile_etag(profile: CameraProfile) -> str:
    """The strong ETag of a camera profile: its id and the microsecond of its last change.

    ``updated_at`` changes on every UPDATE that changes a field, so the tag names one version.
    """
    changed_us = (profile.updated_at - _EPOCH) // timedelta(microseconds=1)
    return f'"p{profile.id}-{changed_us}"'


@dataclass(frozen=True)
class CalibrationParams:
    """What to estimate from which parts, and whether to store it."""

    beacon: BeaconSpec | None = None
    #: (columns, rows) of inner corners, and the square side (m)
    pattern_size: tuple[int, int] | None = None
    square_size_m: float | None = None
    fix_k3: bool = False
    apply: bool = False
    row_time_guess_us: float | None = None
    raw_width_px: int | None = None
    raw_height_px: int | None = None
    if_match: IfMatch = None


@dataclass(frozen=True)
class FrameReport:
    """One lamp frame in the profile's units (µs; px of the frame as uploaded for the lamp centre)."""

    index: int
    used: bool
    reason: str | None = None
    row_time_us: float | None = None
    row_time_sigma_us: float | None = None
    exposure_us: float | None = None
    exposure_sigma_us: float | None = None
    stripe_period_rows: float | None = None
    r_squared: float | None = None
    rows: int | None = None
    saturated_rows: int | None = None
    reversed: bool | None = None
    lamp_u_px: float | None = None
    lamp_v_px: float | None = None


@dataclass(frozen=True)
class ExposureReport:
    given_us: float
    estimate_us: float
    sigma_us: float
    consistent: bool
    detail: str


@dataclass(frozen=True)
class RowTimeReport:
    """The row time of the profile's rows (µs) and the exposure, with their 1-σ, and every frame."""

    row_time_us: float
    row_time_sigma_us: float
    exposure_us: float
    exposure_sigma_us: float
    exposure_check: ExposureReport | None
    birge_ratio: float | None
    frames: tuple[FrameReport, ...]
    #: exposures the stripes cannot tell from ``exposure_us`` (n·P ± T of the beacon period P), ≤ 1 ms
    exposure_aliases_us: tuple[float, ...] = ()


@dataclass(frozen=True)
class ViewReport:
    index: int
    used: bool
    reason: str | None
    rms_px: float | None


@dataclass(frozen=True)
class IntrinsicsReport:
    """Intrinsics in px of the profile's image size (the photos' scaled to it), distortion, 1-σ."""

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    fx_sigma_px: float
    fy_sigma_px: float
    cx_sigma_px: float
    cy_sigma_px: float
    distortion: tuple[float, ...]
    distortion_sigma: tuple[float, ...]
    rms_px: float
    photo_width_px: int
    photo_height_px: int
    views: tuple[ViewReport, ...]


@dataclass(frozen=True)
class CalibrationOutcome:
    profile: CameraProfile
    etag: str
    row_time: RowTimeReport | None
    intrinsics: IntrinsicsReport | None
    applied: bool
    updated_fields: tuple[str, ...]
    notes: tuple[str, ...]


def calibrate_profile(
    session: Session,
    profile_id: int,
    frames: Sequence[bytes],
    chessboards: Sequence[bytes],
    params: CalibrationParams,
    *,
    max_pixels: int,
) -> CalibrationOutcome:
    """Estimate a profile's row time, exposure and intrinsics from uploaded photos; store them with ``apply``.

    Raises
    ------
    NotFound
        No such profile (404).
    PreconditionFailed
        If-Match names none of the profile's current ETags (412), before or at the write.
    PayloadTooLarge
        Too many parts, or an image over ``max_pixels`` (413).
    InvalidInput
        Nothing to do, a part without its params (or params without parts), images of different sizes, a
        part that does not decode, no usable frame or too few chessboard views (422, with each part's
        reason in ``frames`` / ``chessboards``), or estimates a profile may not hold.
    Conflict
        The profile's image size or readout changed while the photos were being processed (409).
    """
    with read_transaction(session):
        profile = get_camera_profile(session, profile_id)
        spec = CameraSpec.from_profile(profile)
        geometry = _geometry(profile)
        _check_if_match(params.if_match, profile_etag(profile), profile_id)
        exposure_us = profile.exposure_us
    _check_parts(frames, chessboards, params, max_pixels)

    notes: list[str] = []
    row_time = intrinsics = None
    with as_domain_errors():
        if frames:
            row_time = _row_time_report(frames, spec, params, max_pixels, exposure_us, notes)
        if chessboards:
            intrinsics = _intrinsics_report(chessboards, spec, params, max_pixels, notes)

    changes = _changes(row_time, intrinsics, exposure_us, spec, notes) if params.apply else {}
    if not params.apply:
        # the profile read above (detached, every column loaded) is what the response shows
        return CalibrationOutcome(
            profile, profile_etag(profile), row_time, intrinsics, False, (), tuple(notes)
        )
    profile, updated = _write(session, profile_id, geometry, params.if_match, changes)
    return CalibrationOutcome(
        profile, profile_etag(profile), row_time, intrinsics, True, updated, tuple(notes)
    )


# --- checks before any decoding -------------------------------------------------------------------------


def _geometry(profile: CameraProfile) -> tuple[int, int, str, bool]:
    return profile.width_px, profile.height_px, profile.readout_axis, profile.mirrored


def _check_if_match(if_match: IfMatch, current: str, profile_id: int) -> None:
    if if_match is None or if_match == "*":
        return  # "*": any current version of an existing profile
    if current.strip('"') not in if_match:
        raise PreconditionFailed(
            f"camera profile {profile_id} is at ETag {current}; If-Match names none of its current ETags: "
            "GET it again (nothing was written)"
        )


def _check_parts(
    frames: Sequence[bytes], chessboards: Sequence[bytes], params: CalibrationParams, max_pixels: int
) -> None:
    """Counts (413), pairing of parts and params (422), sizes from the headers (413 / 422)."""
    if len(frames) > MAX_LAMP_FRAMES:
        raise PayloadTooLarge(f"{len(frames)} frames: at most {MAX_LAMP_FRAMES} per request")
    if len(chessboards) > MAX_CHESSBOARD_PHOTOS:
        raise PayloadTooLarge(f"{len(chessboards)} chessboards: at most {MAX_CHESSBOARD_PHOTOS} per request")
    if not frames and not chessboards:
        raise InvalidInput(
            "nothing to calibrate: send `frames` of a known lamp (with params.beacon) and/or `chessboards` "
            "photos (with params.chessboard)"
        )
    pairs = (
        ("frames", frames, params.beacon, "beacon"),
        ("chessboards", chessboards, params.pattern_size, "chessboard"),
    )
    for part, uploaded, described, key in pairs:
        if uploaded and described is None:
            raise InvalidInput(f"`{part}` were sent without params.{key}")
        if described is not None and not uploaded:
            raise InvalidInput(f"params.{key} was given but no `{part}` were sent")
    for part, uploaded in (("frames", frames), ("chessboards", chessboards)):
        sizes = [_part_size(data, params, max_pixels, f"{part}[{i}]") for i, data in enumerate(uploaded)]
        for i, size in enumerate(sizes):
            if size != sizes[0]:
                raise InvalidInput(
                    f"`{part}` must all be one size: {part}[0] is {sizes[0][0]}×{sizes[0][1]} px, "
                    f"{part}[{i}] is {size[0]}×{size[1]} px"
                )


def _part_size(data: bytes, params: CalibrationParams, max_pixels: int, name: str) -> tuple[int, int]:
    """(width, height) of a part from its header (or the raw size): 413 over the pixel limit, 422 if broken."""
    if params.raw_width_px is not None or params.raw_height_px is not None:
        if params.raw_width_px is None or params.raw_height_px is None:
            raise InvalidInput("raw grey parts need both params.width_px and params.height_px")
        width, height = params.raw_width_px, params.raw_height_px
    else:
        try:
            _, width, height = image_size_from_header(data)
        except MeasurementRejected as error:
            raise InvalidInput(f"{name}: {error}") from error
    if width * height > max_pixels:
        raise PayloadTooLarge(f"{name} has {width}×{height} pixels; the limit is {max_pixels}")
    return width, height


# --- estimation ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Prepared:
    """How a prepared part relates to its upload: the scale to the profile, the pixel map back."""

    scale: float  #: part side / profile side (1 at the profile's size)
    to_upload_px: Callable[[float, float], tuple[float, float]]


def _prepared(
    parts: Sequence[bytes],
    spec: CameraSpec,
    params: CalibrationParams,
    max_pixels: int,
    part: str,
    prepared: list[_Prepared],
) -> Iterator[NDArray[np.uint8]]:
    """Decode and prepare the parts one at a time; a part that fails names itself in the error."""
    for i, data in enumerate(parts):
        try:
            frame = decode_frame(
                data,
                max_pixels=max_pixels,
                raw_width_px=params.raw_width_px,
                raw_height_px=params.raw_height_px,
            )
            grey, _, row_time_s, to_upload_px = prepare_frame(frame.grey, spec)
        except MeasurementTooLarge as error:
            raise MeasurementTooLarge(f"{part}[{i}]: {error}") from error
        except MeasurementRejected as error:
            raise MeasurementRejected(f"{part}[{i}]: {error}") from error
        # a frame downscaled by s has rows of 1/s sensor rows: t_row(frame) = t_row(profile) / s
        prepared.append(_Prepared(spec.row_time_s / row_time_s, to_upload_px))
        yield grey


def _row_time_report(
    frames: Sequence[bytes],
    spec: CameraSpec,
    params: CalibrationParams,
    max_pixels: int,
    exposure_us: float | None,
    notes: list[str],
) -> RowTimeReport:
    assert params.beacon is not None
    prepared: list[_Prepared] = []
    greys = _prepared(frames, spec, params, max_pixels, "frames", prepared)
    first = next(greys)  # every frame has one size: the first one's scale is every frame's
    scale = prepared[0].scale
    # the guess is of the profile's rows; the frames' rows are 1/scale of them
    guess_s = None if params.row_time_guess_us is None else params.row_time_guess_us * 1e-6 / scale
    exposure_s = None if exposure_us is None else exposure_us * 1e-6
    try:
        estimate = estimate_row_time(
            itertools.chain([first], greys), params.beacon, row_time_guess_s=guess_s, exposure_s=exposure_s
        )
    except ValueError as error:
        if isinstance(error, MeasurementRejected):
            raise
        raise InvalidInput(f"frames: {error}") from error
    frame_reports = tuple(_frame_report(f, prepared[f.index], scale) for f in estimate.frames)
    if not estimate.success or estimate.row_time_s is None:
        raise InvalidInput(
            f"no usable lamp frame: {estimate.reason}",
            frames=[{"index": f.index, "reason": f.reason} for f in frame_reports],
        )
    assert estimate.row_time_sigma_s is not None and estimate.exposure_s is not None
    assert estimate.exposure_sigma_s is not None
    if scale != 1.0:
        notes.append(
            f"the frames are {scale:.3g}× the profile's size: the row time was scaled to the profile's rows"
        )
    flipped = sum(1 for f in frame_reports if f.reversed)
    if flipped:
        notes.append(
            f"in {flipped} frame(s) the pattern ran bottom-to-top: those frames are upside down relative to the "
            "sensor's readout (the row time is unaffected)"
        )
    # t_row(profile) = s · t_row(frame)
    return RowTimeReport(
        row_time_us=estimate.row_time_s * scale * 1e6,
        row_time_sigma_us=estimate.row_time_sigma_s * scale * 1e6,
        exposure_us=estimate.exposure_s * 1e6,
        exposure_sigma_us=estimate.exposure_sigma_s * 1e6,
        exposure_check=_exposure_report(estimate),
        birge_ratio=estimate.birge_ratio,
        frames=frame_reports,
        exposure_aliases_us=tuple(alias * 1e6 for alias in estimate.exposure_aliases_s),
    )


def _exposure_report(estimate: RowTimeEstimate) -> ExposureReport | None:
    check = estimate.exposure_check
    if check is None:
        return None
    return ExposureReport(
        check.given_s * 1e6, check.estimate_s * 1e6, check.sigma_s * 1e6, check.consistent, check.detail
    )


def _frame_report(frame: FrameRowTime, prepared: _Prepared, scale: float) -> FrameReport:
    fit = frame.fit
    if fit is None:
        return FrameReport(frame.index, frame.used, frame.reason)
    lamp_u, lamp_v = prepared.to_upload_px(fit.centre_u_px, fit.centre_v_px)
    return FrameReport(
        index=frame.index,
        used=frame.used,
        reason=frame.reason,
        row_time_us=fit.row_time_s * scale * 1e6,
        row_time_sigma_us=fit.row_time_sigma_s * scale * 1e6,
        exposure_us=fit.exposure_s * 1e6,
        exposure_sigma_us=fit.exposure_sigma_s * 1e6,
        stripe_period_rows=fit.stripe_period_rows,
        r_squared=fit.r_squared,
        rows=fit.rows,
        saturated_rows=fit.censored_rows,
        reversed=fit.reversed,
        lamp_u_px=float(lamp_u),
        lamp_v_px=float(lamp_v),
    )


def _intrinsics_report(
    chessboards: Sequence[bytes],
    spec: CameraSpec,
    params: CalibrationParams,
    max_pixels: int,
    notes: list[str],
) -> IntrinsicsReport:
    assert params.pattern_size is not None and params.square_size_m is not None
    # intrinsics describe the sensor's orientation, un-mirrored, whatever axis the shutter reads
    sensor_spec = dataclasses.replace(spec, readout_axis="rows")
    prepared: list[_Prepared] = []
    greys = _prepared(chessboards, sensor_spec, params, max_pixels, "chessboards", prepared)
    try:
        estimate = calibrate_intrinsics(
            greys, params.pattern_size, params.square_size_m, fix_k3=params.fix_k3
        )
    except ValueError as error:
        if isinstance(error, MeasurementRejected):
            raise
        raise InvalidInput(f"chessboards: {error}") from error
    views = tuple(ViewReport(v.index, v.used, v.reason, v.rms_px) for v in estimate.views)
    if not estimate.success:
        raise InvalidInput(
            f"no intrinsics: {estimate.reason}",
            chessboards=[{"index": v.index, "reason": v.reason} for v in views],
        )
    return _scaled_intrinsics(estimate, views, prepared[0].scale, notes)


def _scaled_intrinsics(
    estimate: IntrinsicsEstimate, views: tuple[ViewReport, ...], scale: float, notes: list[str]
) -> IntrinsicsReport:
    values = (estimate.fx_px, estimate.fy_px, estimate.cx_px, estimate.cy_px)
    sigmas = (estimate.fx_sigma_px, estimate.fy_sigma_px, estimate.cx_sigma_px, estimate.cy_sigma_px)
    assert all(
        v is not None for v in (*values, *sigmas, estimate.rms_px, estimate.width_px, estimate.height_px)
    )
    if scale != 1.0:
        notes.append(
            f"the chessboard photos are {scale:.3g}× the profile's size: intrinsics scaled to the profile"
        )
    # pixels of a photo downscaled by s are s profile pixels: f_profile = f_photo / s (as prepare_frame scales)
    fx, fy, cx, cy = (float(v) / scale for v in values)  # type: ignore[arg-type]
    sfx, sfy, scx, scy = (float(v) / scale for v in sigmas)  # type: ignore[arg-type]
    return IntrinsicsReport(
        fx_px=fx, fy_px=fy, cx_px=cx, cy_px=cy, fx_sigma_px=sfx, fy_sigma_px=sfy, cx_sigma_px=scx, cy_sigma_px=scy,
        distortion=estimate.distortion, distortion_sigma=estimate.distortion_sigma, rms_px=float(estimate.rms_px or 0.0),
        photo_width_px=int(estimate.width_px or 0), photo_height_px=int(estimate.height_px or 0), views=views,
    )  # fmt: skip


# --- writing ---------------------------------------------------------------------------------------------


def _changes(
    row_time: RowTimeReport | None,
    intrinsics: IntrinsicsReport | None,
    exposure_us: float | None,
    spec: CameraSpec,
    notes: list[str],
) -> dict[str, object]:
    """The profile fields the estimates set, each checked against what a profile may hold (422)."""
    changes: dict[str, object] = {}
    if row_time is not None:
        low, high = ROW_TIME_RANGE_US
        if not low <= row_time.row_time_us <= high:
            raise InvalidInput(
                f"the estimated row time {row_time.row_time_us:.4g} µs is outside {low:g}–{high:g} µs"
            )
        changes["row_time_us"] = row_time.row_time_us
        check = row_time.exposure_check
        well_measured = row_time.exposure_sigma_us <= MAX_APPLIED_EXPOSURE_SIGMA * row_time.exposure_us
        if exposure_us is not None and (check is None or check.consistent):
            notes.append("the frames agree with the profile's exposure_us; it was kept")
        elif row_time.exposure_aliases_us:
            shown = ", ".join(f"{alias:.4g}" for alias in row_time.exposure_aliases_us)
            notes.append(
                f"the exposure was not stored: this beacon's stripes look the same at {shown} µs; state "
                "exposure_us, or calibrate with a beacon of a longer period (a Manchester id)"
            )
        elif well_measured:
            changes["exposure_us"] = row_time.exposure_us
        else:
            notes.append("the exposure is too poorly determined to store; the profile's was kept")
    if intrinsics is not None:
        low, high = FOCAL_TO_SIDE_RANGE
        for name, focal, side in (
            ("fx_px", intrinsics.fx_px, spec.width_px),
            ("fy_px", intrinsics.fy_px, spec.height_px),
        ):
            if not low * side <= focal <= high * side:
                raise InvalidInput(
                    f"the estimated {name} {focal:.5g} px is outside {low:g}–{high:g} × {side} px"
                )
        if any(not abs(c) <= MAX_ABS_DISTORTION for c in intrinsics.distortion):
            raise InvalidInput(f"an estimated distortion coefficient exceeds ±{MAX_ABS_DISTORTION:g}")
        changes.update(
            fx_px=intrinsics.fx_px, fy_px=intrinsics.fy_px, cx_px=intrinsics.cx_px, cy_px=intrinsics.cy_px,
            distortion=[float(c) for c in intrinsics.distortion],
        )  # fmt: skip
    return changes


def _write(
    session: Session,
    profile_id: int,
    geometry: tuple[int, int, str, bool],
    if_match: IfMatch,
    changes: dict[str, object],
) -> tuple[CameraProfile, tuple[str, ...]]:
    """One transaction: lock the profile, re-check If-Match and the geometry, update, commit."""
    if not lock_row(session, CameraProfile, profile_id):
        session.rollback()
        raise not_found(CameraProfile, profile_id)
    profile = get_camera_profile(session, profile_id)
    try:
        _check_if_match(if_match, profile_etag(profile), profile_id)
        if _geometry(profile) != geometry:
            raise Conflict(
                f"camera profile {profile_id} changed its image size, readout axis or mirroring while the photos "
                "were processed; send them again"
            )
    except Exception:
        session.rollback()
        raise
    before = {key: getattr(profile, key) for key in changes}
    updated = tuple(key for key, value in changes.items() if before[key] != value)
    profile = update_camera_profile(session, profile_id, changes)
    return profile, updated
