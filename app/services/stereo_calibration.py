"""Storing a stereo calibration: the two camera profiles and the rig, in one transaction.

A :class:`~app.algorithms.stereo.calibration.StereoCalibration` (from an OpenCV file or from chessboard
pairs) becomes two ``camera_profile`` rows and one ``stereo_rig`` row that the API serves
(``GET /v1/stereo-rigs/{id}``, ``GET /v1/camera-profiles/{id}``). The three rows are added and committed
together: either all exist afterwards or none (a taken name is a 409 and stores nothing).

The records are built and committed here, with the helpers the camera services are built on
(:mod:`app.services.unique_names`), rather than through ``create_camera_profile`` and
``create_stereo_rig``, because each of those commits on its own (three transactions). The field rules
are the request schemas' (``app/api/schemas/cameras.py``), restated here because a service may not
import the API layer: image sides 8–20 000 px, the row time and exposure ranges of
:mod:`app.algorithms.camera.limits`, a readout axis of "rows" or "columns", a sync skew of 0–1000 ms,
names of one visible line of at most 200 characters. The lens rules (focal length, principal point,
distortion, rotations, a baseline of at least 1 mm) hold already for every ``StereoCalibration``.

Each profile's ``R_device_cam`` is its camera's rotation into the IMU frame: ``R_imu_rig`` for the left
camera, ``R_imu_rig · R_right_leftᵀ`` for the right (:meth:`StereoCalibration.to_rig_model`).
"""

from __future__ import annotations

import math
import unicodedata
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike
from sqlalchemy.orm import Session

from app.algorithms.camera.intrinsics import CameraIntrinsics
from app.algorithms.camera.limits import EXPOSURE_RANGE_US, ROW_TIME_RANGE_US
from app.algorithms.stereo.calibration import StereoCalibration
from app.errors import InvalidInput
from app.persistence.models import CameraProfile, StereoRig
from app.services.text_rules import character_problem
from app.services.unique_names import commit_named, ensure_name_free, reload_or_404

#: image sides a camera profile may have (px): the API's ``ImageSide`` (a 400 MP sensor's long side)
IMAGE_SIDE_RANGE_PX = (8, 20_000)
#: longest record name (the ``name`` columns are 200 characters)
MAX_NAME_LENGTH = 200
READOUT_AXES = ("rows", "columns")
#: how far apart a pair's capture times may be (ms): the API's ``SyncSkew``
SYNC_SKEW_RANGE_MS = (0.0, 1000.0)


def store_stereo_calibration(
    session: Session,
    calibration: StereoCalibration,
    *,
    name: str,
    row_time_us: float,
    R_imu_rig: ArrayLike | None = None,
    exposure_us: float | None = None,
    readout_axis: Literal["rows", "columns"] = "rows",
    mirrored: bool = False,
    max_sync_skew_ms: float | None = None,
    left_name: str | None = None,
    right_name: str | None = None,
) -> StereoRig:
    """Store a calibrated rig: a camera profile per camera and the stereo rig joining them.

    Parameters
    ----------
    session : Session
        Committed once, at the end (rolled back on any refusal).
    calibration : StereoCalibration
        K, distortion and image size of each camera; R and T (m) between them.
    name : str
        The rig's name; the profiles are named ``"{name} (left)"`` and ``"{name} (right)"`` unless
        ``left_name`` / ``right_name`` are given.
    row_time_us : float
        Both cameras' rolling-shutter row time (µs); a chessboard calibration does not measure it
        (``POST /v1/camera-profiles/{id}/calibration`` does, from frames of a known lamp).
    R_imu_rig : array of shape (3, 3), optional
        Rotation from rig (left-camera) to IMU coordinates; None: the calibration's own.
    exposure_us, readout_axis, mirrored
        As for a camera profile, the same for both cameras.
    max_sync_skew_ms : float, optional
        The rig's ``max_sync_skew_ms`` (None: the column's default, 5 ms).

    Returns
    -------
    StereoRig
        The stored rig (its ``left_camera`` and ``right_camera`` are the new profiles).

    Raises
    ------
    InvalidInput
        A field a profile or rig may not hold, or no IMU rotation (neither given nor in the calibration).
    Conflict
        A rig or profile of that name exists already (nothing is stored).
    """
    if not isinstance(calibration, StereoCalibration):
        raise InvalidInput("calibration must be a StereoCalibration")
    rig_name = _name(name, "name")
    names = {
        "left": _name(f"{rig_name} (left)" if left_name is None else left_name, "left_name"),
        "right": _name(f"{rig_name} (right)" if right_name is None else right_name, "right_name"),
    }
    if names["left"] == names["right"]:
        raise InvalidInput("the left and the right camera profile need different names")
    _check_range("row_time_us", row_time_us, ROW_TIME_RANGE_US, "µs")
    if exposure_us is not None:
        _check_range("exposure_us", exposure_us, EXPOSURE_RANGE_US, "µs")
    if max_sync_skew_ms is not None:
        _check_range("max_sync_skew_ms", max_sync_skew_ms, SYNC_SKEW_RANGE_MS, "ms")
    if readout_axis not in READOUT_AXES:
        raise InvalidInput(f"readout_axis must be 'rows' or 'columns', got {readout_axis!r}")
    try:
        model = calibration.to_rig_model(R_imu_rig)
    except ValueError as error:
        raise InvalidInput(str(error)) from error
    profiles = {
        role: _profile(camera, names[role], role, row_time_us, exposure_us, readout_axis, mirrored)
        for role, camera in (("left", model.left), ("right", model.right))
    }
    ensure_name_free(session, StereoRig, rig_name, "stereo rig")
    for profile in profiles.values():
        ensure_name_free(session, CameraProfile, profile.name, "camera profile")
    rig = StereoRig(
        name=rig_name,
        left_camera=profiles["left"],
        right_camera=profiles["right"],
        R_right_left=_matrix(model.R_right_left),
        t_right_left_m=[float(v) for v in model.t_right_left_m],
        R_imu_rig=_matrix(model.R_imu_rig),
    )
    if max_sync_skew_ms is not None:
        rig.max_sync_skew_ms = float(max_sync_skew_ms)
    session.add(rig)  # the profiles follow through the relationships, inserted first
    commit_named(session, "stereo rig or camera profile", rig_name)
    reload_or_404(session, rig, "stereo rig")
    return rig


def _profile(
    camera: CameraIntrinsics,
    name: str,
    role: str,
    row_time_us: float,
    exposure_us: float | None,
    readout_axis: str,
    mirrored: bool,
) -> CameraProfile:
    low, high = IMAGE_SIDE_RANGE_PX
    for side, value in (("width", camera.width_px), ("height", camera.height_px)):
        if not low <= value <= high:
            raise InvalidInput(f"the {role} camera's image {side} {value} px is outside {low}–{high} px")
    if camera.K[0, 1] != 0.0:
        raise InvalidInput(
            f"the {role} camera matrix has a skew term; camera profiles hold none (K[0][1] = 0)"
        )
    return CameraProfile(
        name=name,
        width_px=camera.width_px,
        height_px=camera.height_px,
        fx_px=camera.fx_px,
        fy_px=camera.fy_px,
        cx_px=camera.cx_px,
        cy_px=camera.cy_px,
        distortion=[float(v) for v in camera.distortion],
        row_time_us=float(row_time_us),
        exposure_us=None if exposure_us is None else float(exposure_us),
        readout_axis=readout_axis,
        R_device_cam=_matrix(camera.R_device_cam),
        mirrored=bool(mirrored),
    )


def _name(value: str, field: str) -> str:
    if not isinstance(value, str):
        raise InvalidInput(f"{field} must be text")
    problem = character_problem(value)
    if problem is not None:
        raise InvalidInput(f"{field} {problem}")
    name = value.strip()
    if not any(not c.isspace() and unicodedata.category(c) != "Cf" for c in name):  # Cf: zero-width …
        raise InvalidInput(f"{field} must contain a visible character")
    if len(name) > MAX_NAME_LENGTH:
        raise InvalidInput(f"{field} is {len(name)} characters long; at most {MAX_NAME_LENGTH} are allowed")
    return name


def _check_range(field: str, value: float, bounds: tuple[float, float], unit: str) -> None:
    low, high = bounds
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InvalidInput(f"{field} must be a finite number ({unit})")
    if not low <= value <= high:
        raise InvalidInput(f"{field} = {value:g} {unit} is outside {low:g}–{high:g} {unit}")


def _matrix(matrix: np.ndarray) -> list[list[float]]:
    return [[float(v) for v in row] for row in np.asarray(matrix, dtype=float)]
