"""Calibrating a camera profile from photos: row time from a known lamp, intrinsics from a chessboard."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, File, Header, Response

import app.api.http_semantics  # noqa: F401 -- registers the {…:id} path convertor used below
from app.algorithms.camera.calibrate import BeaconSpec
from app.api.auth_gate import heavy_work
from app.api.deps import AdminKey, DbId, SessionDep, SettingsDep
from app.api.http_semantics import parse_entity_tags
from app.api.schemas.camera_calibration import (
    CameraCalibrationRead,
    CameraCalibrationRequest,
    CameraCalibrationUpload,
)
from app.services import camera_calibration as service

router = APIRouter(prefix="/camera-profiles", tags=["camera profiles"])

_ETAG_HEADER = {
    "description": "The profile's entity tag after the request (a write changes it): send it back in If-Match.",
    "schema": {"type": "string"},
}


@router.post(
    "/{profile_id:id}/calibrate",
    response_model=CameraCalibrationRead,
    summary="Calibrate a camera profile from photos (row time from a known lamp, intrinsics from a chessboard)",
    description=(
        "Multipart body: repeated `frames` parts (JPEG, PNG or raw grey frames of one lamp whose beacon is "
        "`params.beacon`), repeated `chessboards` parts (photos of the chessboard `params.chessboard`), or both, "
        "and the JSON `params` part (`CameraCalibrationRequest`). Answers the row time ± σ (and the exposure, "
        "checked against the profile's), the intrinsics ± σ with the RMS reprojection error, and every part "
        "used or rejected with its reason. With `apply` the estimates are stored in one transaction; If-Match "
        "(the ETag of an earlier answer, or `*`) is checked before the work and again at the write. No usable "
        "frame, or fewer than 3 chessboard views, is a 422 listing each part's reason."
    ),
    responses={200: {"headers": {"ETag": _ETAG_HEADER}}},
)
@heavy_work
def calibrate_profile(
    profile_id: DbId,
    upload: Annotated[CameraCalibrationUpload, File()],
    session: SessionDep,
    settings: SettingsDep,
    _key: AdminKey,
    response: Response,
    if_match: Annotated[
        str | None,
        Header(
            description="Only if the profile is at this ETag (from an earlier calibration answer), or * ; else 412."
        ),
    ] = None,
) -> CameraCalibrationRead:
    tags = parse_entity_tags("If-Match", if_match, strict=True)
    strong: service.IfMatch = (
        tags if tags is None or tags == "*" else tuple(tag.opaque for tag in tags if not tag.weak)
    )
    params = _params(upload.params, strong)
    frames = [part.file.read() for part in upload.frames]
    chessboards = [part.file.read() for part in upload.chessboards]
    outcome = service.calibrate_profile(
        session, profile_id, frames, chessboards, params, max_pixels=settings.max_image_pixels
    )
    response.headers["ETag"] = outcome.etag
    return CameraCalibrationRead.from_outcome(outcome)


def _params(request: CameraCalibrationRequest, if_match: service.IfMatch) -> service.CalibrationParams:
    beacon = None
    if request.beacon is not None:
        slot = request.beacon.slot_time_us
        beacon = BeaconSpec(
            request.beacon.scheme, request.beacon.value, None if slot is None else slot * 1e-6
        )
    board = request.chessboard
    return service.CalibrationParams(
        beacon=beacon, pattern_size=None if board is None else (board.columns, board.rows),
        square_size_m=None if board is None else board.square_size_m, fix_k3=False if board is None else board.fix_k3,
        apply=request.apply, row_time_guess_us=request.row_time_guess_us, raw_width_px=request.width_px,
        raw_height_px=request.height_px, if_match=if_match,
    )  # fmt: skip
