"""Stereo rig calibration: OpenCV ``stereoCalibrate`` files, and chessboard image pairs.

**Conventions** (those of :mod:`app.algorithms.stereo.rig`, which are OpenCV's): camera 1 of
``cv2.stereoCalibrate`` is the **left** camera, whose OpenCV frame is the rig frame; its ``R`` and ``T``
take left-camera coordinates to right-camera coordinates, ``p_right = R·p_left + T``. The right camera's
centre is then ``C_right = −Rᵀ·T`` in the rig frame: for a right camera on the rig's +x side, ``T`` points
along −x (``T ≈ (−b, 0, 0)`` for baseline ``b``). ``T`` is in the units of the square size the board was
given in; here it is always stored in metres (``translation_unit="mm"`` converts a file written with
millimetre squares).

**Files.** :func:`load_opencv_stereo_calibration` reads what OpenCV users write after
``cv2.stereoCalibrate``: ``cv2.FileStorage`` YAML (``%YAML:1.0`` or ``%YAML 1.2`` headers, ``!!opencv-matrix``
nodes), ``cv2.FileStorage`` JSON (``"type_id": "opencv-matrix"`` objects), plain JSON of nested lists, and
the XML ``cv2.FileStorage`` also writes. Everything is parsed by ``cv2.FileStorage`` itself
(``FILE_STORAGE_MEMORY``). Key names are matched without regard to case, ``_``, ``-`` or spaces; the usual
variants are known (see :data:`KEY_ALIASES`): ``K1``/``M1``/``cameraMatrix1``/``cameraMatrixL``/``left_K``…,
``D1``/``distCoeffs1``/``d1``…, ``R``, ``T``, and the same inside ``left``/``right`` (or ``cam0``/``cam1``)
sections. Kalibr's own ``camchain.yaml`` uses block-style YAML sequences that ``cv2.FileStorage`` cannot
parse; its ``T_cam_imu``/``T_imu_cam`` 4×4 matrices are understood inside OpenCV files.

**Images.** :func:`calibrate_stereo_from_pairs` finds the board in each image
(:func:`app.algorithms.camera.calibrate.find_chessboard`), calibrates each camera's intrinsics from every
image in which it sees the board (Zhang's method, ``cv2.calibrateCameraExtended``), sets aside pairs whose
two board poses disagree with the other pairs' relative pose (a mismatched pair, or corners ordered
differently in the two images, which it first tries to repair), then runs ``cv2.stereoCalibrateExtended``
with ``CALIB_FIX_INTRINSIC`` on the pairs seen by both cameras.

Pure: numpy and OpenCV only.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from app.algorithms.camera.calibrate import MIN_CHESSBOARD_VIEWS, find_chessboard
from app.algorithms.camera.intrinsics import CameraIntrinsics
from app.algorithms.camera.limits import FOCAL_TO_SIDE_RANGE, MAX_ABS_DISTORTION
from app.algorithms.stereo.rig import StereoRigModel

FloatArray = NDArray[np.float64]

#: how far a rotation read from a file may be from orthonormal (entries of RᵀR − I): files print 6–8
#: significant digits, or hold float32; the API accepts the same tolerance. Within it the matrix is
#: replaced by the nearest rotation (SVD), so the rig holds an exact rotation.
ROTATION_TOLERANCE = 1e-4
#: a baseline shorter than this is refused (the rig model's rule: below it depth is unmeasurable)
MIN_BASELINE_M = 1e-3
#: a baseline longer than this is taken for a unit error (T in mm read as m): no rigid rig is that wide
MAX_BASELINE_M = 5.0
#: the fewest pairs, seen by both cameras and consistent, that ``stereoCalibrate`` is run on: R and T have
#: six unknowns and one pair fixes them, but three are needed for one bad pair to show (see below)
MIN_STEREO_PAIRS = 3
#: a pair's board poses (left, right) imply a relative pose; pairs whose relative rotation differs from
#: the consensus by more than this, or whose relative translation by more than
#: :data:`PAIR_TRANSLATION_TOLERANCE` × the baseline (at least :data:`PAIR_TRANSLATION_FLOOR_M`), are set
#: aside. Single-view relative poses scatter by ≤ 0.1° and ≤ 0.5 % of the baseline with corners found to
#: 0.03 px (the synthetic boards of the tests), about ten times that at a real board's 0.3 px; a
#: mismatched pair or a 180°-flipped corner order is off by tens of degrees.
PAIR_ROTATION_TOLERANCE_DEG = 3.0
PAIR_TRANSLATION_TOLERANCE = 0.2
PAIR_TRANSLATION_FLOOR_M = 0.01

TranslationUnit = Literal["m", "mm"]
_UNIT_TO_M = {"m": 1.0, "mm": 1e-3}


# ------------------------------------------------------------------------------------------------
# The calibration
# ------------------------------------------------------------------------------------------------


def nearest_rotation(matrix: ArrayLike, name: str, *, tolerance: float = ROTATION_TOLERANCE) -> FloatArray:
    """The rotation nearest ``matrix`` (3, 3), which must be one to within ``tolerance``.

    Raises
    ------
    ValueError
        Not a finite 3×3 matrix, rows not orthonormal within ``tolerance``, or a reflection (det < 0).
    """
    R = np.array(matrix, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"{name} must be a 3×3 rotation matrix, got shape {R.shape}")
    if not np.all(np.isfinite(R)):
        raise ValueError(f"{name} must be finite")
    error = float(np.abs(R.T @ R - np.eye(3)).max())
    if not error <= tolerance:
        raise ValueError(
            f"{name} is not a rotation matrix: RᵀR differs from I by {error:.2g} (at most {tolerance:g})"
        )
    if np.linalg.det(R) < 0:
        raise ValueError(f"{name} is a reflection (determinant −1), not a rotation")
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


@dataclass(frozen=True, eq=False)
class StereoCalibration:
    """Two calibrated cameras and the pose of the right one relative to the left (OpenCV's R, T).

    Parameters
    ----------
    left, right : CameraIntrinsics
        Each camera's K (no skew in what OpenCV estimates), distortion and image size; their
        ``R_device_cam`` is not used (set by :meth:`to_rig_model`).
    R_right_left : array of shape (3, 3)
        OpenCV's ``R``: ``p_right = R_right_left @ p_left + t_right_left_m``.
    t_right_left_m : array of shape (3,)
        OpenCV's ``T``, in metres.
    R_imu_rig : array of shape (3, 3), optional
        Rotation from rig (left-camera) to IMU coordinates, when the file gave one.

    Raises
    ------
    ValueError
        A camera a pinhole lens cannot be (focal length outside :data:`FOCAL_TO_SIDE_RANGE` × the image
        side, principal point outside the image, a distortion coefficient beyond ±``MAX_ABS_DISTORTION``),
        a matrix that is not a rotation, or a baseline outside [1 mm, 5 m] (the message suggests the unit).
    """

    left: CameraIntrinsics
    right: CameraIntrinsics
    R_right_left: FloatArray
    t_right_left_m: FloatArray
    R_imu_rig: FloatArray | None = None

    def __post_init__(self) -> None:
        for role, camera in (("left", self.left), ("right", self.right)):
            _check_camera(role, camera)
        object.__setattr__(self, "R_right_left", _frozen(nearest_rotation(self.R_right_left, "R")))
        t = np.array(self.t_right_left_m, dtype=float).reshape(-1)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise ValueError(f"T must be 3 finite numbers, got {np.array(self.t_right_left_m).tolist()}")
        baseline = float(np.linalg.norm(t))
        if baseline < MIN_BASELINE_M:
            raise ValueError(
                f"the baseline |T| = {baseline * 1e3:.3g} mm is shorter than 1 mm: was T in metres but "
                "read as millimetres (translation_unit)?"
            )
        if baseline > MAX_BASELINE_M:
            raise ValueError(
                f"the baseline |T| = {baseline:.4g} m is longer than {MAX_BASELINE_M:g} m: is T in "
                "millimetres (translation_unit='mm')?"
            )
        object.__setattr__(self, "t_right_left_m", _frozen(t))
        if self.R_imu_rig is not None:
            object.__setattr__(self, "R_imu_rig", _frozen(nearest_rotation(self.R_imu_rig, "R_imu_rig")))

    # OpenCV's names, for readers who know stereoCalibrate
    @property
    def K1(self) -> FloatArray:
        return self.left.K

    @property
    def D1(self) -> FloatArray:
        return self.left.distortion

    @property
    def K2(self) -> FloatArray:
        return self.right.K

    @property
    def D2(self) -> FloatArray:
        return self.right.distortion

    @property
    def R(self) -> FloatArray:
        return self.R_right_left

    @property
    def T_m(self) -> FloatArray:
        return self.t_right_left_m

    @property
    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.t_right_left_m))

    @property
    def right_centre_rig_m(self) -> FloatArray:
        """The right camera's centre in the rig (left-camera) frame (m): −Rᵀ·T."""
        return -(self.R_right_left.T @ self.t_right_left_m)

    def to_rig_model(self, R_imu_rig: ArrayLike | None = None) -> StereoRigModel:
        """The rig model, with ``R_imu_rig`` (3, 3) or, when None, the one the file gave.

        Each camera's ``R_device_cam`` is set to its rotation into the IMU frame: ``R_imu_rig`` for the
        left camera, ``R_imu_rig · R_right_leftᵀ`` for the right.

        Raises
        ------
        ValueError
            No IMU rotation was given and the calibration holds none, or it is not a rotation.
        """
        if R_imu_rig is None:
            if self.R_imu_rig is None:
                raise ValueError(
                    "the calibration gives no IMU rotation (R_imu_rig): state how the rig is mounted"
                )
            R_imu = self.R_imu_rig
        else:
            R_imu = nearest_rotation(R_imu_rig, "R_imu_rig")
        return StereoRigModel(
            left=dataclasses.replace(self.left, R_device_cam=R_imu),
            right=dataclasses.replace(self.right, R_device_cam=R_imu @ self.R_right_left.T),
            R_right_left=self.R_right_left,
            t_right_left_m=self.t_right_left_m,
            R_imu_rig=R_imu,
        )


def _frozen(array: FloatArray) -> FloatArray:
    array = np.array(array, dtype=float)
    array.setflags(write=False)
    return array


def _check_camera(role: str, camera: CameraIntrinsics) -> None:
    if not isinstance(camera, CameraIntrinsics):
        raise ValueError(f"the {role} camera must be a CameraIntrinsics")
    low, high = FOCAL_TO_SIDE_RANGE
    for name, focal, side in (("fx", camera.fx_px, camera.width_px), ("fy", camera.fy_px, camera.height_px)):
        if not low * side <= focal <= high * side:
            raise ValueError(
                f"the {role} camera's {name} = {focal:.5g} px is outside {low:g}–{high:g} × the image side "
                f"({side} px): no pinhole lens has that field of view (wrong image size?)"
            )
    if not (0 <= camera.cx_px <= camera.width_px and 0 <= camera.cy_px <= camera.height_px):
        raise ValueError(
            f"the {role} camera's principal point ({camera.cx_px:.5g}, {camera.cy_px:.5g}) px lies outside "
            f"its {camera.width_px}×{camera.height_px} px image (wrong image size?)"
        )
    if np.any(np.abs(camera.distortion) > MAX_ABS_DISTORTION):
        raise ValueError(
            f"the {role} camera's distortion coefficients must lie within ±{MAX_ABS_DISTORTION:g}, got "
            f"{camera.distortion.tolist()}"
        )


# ------------------------------------------------------------------------------------------------
# Reading OpenCV files
# ------------------------------------------------------------------------------------------------

FileFormat = Literal["yaml", "json", "xml"]


def parse_opencv_storage(text: str, *, fmt: FileFormat | None = None) -> dict[str, Any]:
    """The top-level mapping of a ``cv2.FileStorage`` document, as plain Python values.

    Maps become dicts, sequences lists, numbers floats (ints for integer nodes), OpenCV matrices
    (``!!opencv-matrix``, ``opencv-nd-matrix``, or any map of ``rows``/``cols``/``data``) float arrays.

    Parameters
    ----------
    text : str
        The document.
    fmt : "yaml", "json", "xml" or None
        Its format; None: guessed from its first character (``{`` JSON, ``<`` XML, else YAML). A YAML
        document without a ``%YAML`` header is read as YAML 1.0 (OpenCV requires the header).

    Raises
    ------
    ValueError
        An empty or unparsable document, a top level that is not a mapping, a key given twice, or a
        malformed matrix (the message names the key and repeats OpenCV's).
    """
    if not isinstance(text, str):
        raise ValueError("the calibration file must be text")
    stripped = text.lstrip("\ufeff \t\r\n")
    if not stripped:
        raise ValueError("the calibration file is empty")
    if fmt is None:
        fmt = "json" if stripped.startswith("{") else "xml" if stripped.startswith("<") else "yaml"
    if fmt not in ("yaml", "json", "xml"):
        raise ValueError(f"fmt must be 'yaml', 'json' or 'xml', got {fmt!r}")
    if fmt == "yaml" and not stripped.startswith("%YAML"):
        stripped = "%YAML:1.0\n" + stripped
    if fmt == "json" and not stripped.startswith("{"):
        raise ValueError("a JSON calibration file must hold one object ({ … }) at the top")
    flag = {
        "yaml": cv2.FILE_STORAGE_FORMAT_YAML,
        "json": cv2.FILE_STORAGE_FORMAT_JSON,
        "xml": cv2.FILE_STORAGE_FORMAT_XML,
    }
    try:
        storage = cv2.FileStorage(stripped, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY | flag[fmt])
    except (cv2.error, SystemError) as error:  # the binding's constructor surfaces cv2.error as SystemError
        raise ValueError(
            f"not a {fmt.upper()} file cv2.FileStorage can read: {_opencv_message(error)}"
        ) from None
    try:
        if not storage.isOpened():
            raise ValueError(f"not a {fmt.upper()} file cv2.FileStorage can read")
        root = storage.root()
        if not root.isMap():
            raise ValueError("the calibration file must hold a mapping of names to values at the top")
        value = _node_value(root, "")
    finally:
        storage.release()
    if not isinstance(value, dict):  # the whole document is one matrix
        raise ValueError("the calibration file must hold a mapping of names to values at the top")
    return value


def _opencv_message(error: BaseException) -> str:
    """The one useful line of an OpenCV error (its ``error: (…) …`` part)."""
    source = error.__cause__ if error.__cause__ is not None else error
    message = getattr(source, "msg", None) or str(source)
    lines = [line.strip() for line in str(message).splitlines() if line.strip()]
    for line in lines:
        if "error:" in line:
            return line.split("error:", 1)[1].strip()
    return lines[0] if lines else type(source).__name__


_MATRIX_KEYS = frozenset({"rows", "cols", "data"})


def _node_value(node: cv2.FileNode, path: str) -> Any:
    if node.isMap():
        keys = list(node.keys())
        seen: set[str] = set()
        for key in keys:
            if key in seen:
                raise ValueError(f"{_shown(path, key)} is given twice")
            seen.add(key)
        if "dt" in seen or "type_id" in seen:  # an OpenCV matrix (YAML tag, or JSON "type_id")
            try:
                matrix = node.mat()
            except (cv2.error, SystemError) as error:
                raise ValueError(
                    f"{path or 'the file'} is not a valid OpenCV matrix: {_opencv_message(error)}"
                ) from None
            if matrix is None:
                raise ValueError(f"{path or 'the file'} is not a valid OpenCV matrix")
            return np.asarray(matrix, dtype=float)
        value = {key: _node_value(node.getNode(key), _shown(path, key)) for key in keys}
        if _MATRIX_KEYS <= seen:  # a plain map of rows/cols/data (ROS camera_info style)
            return _plain_matrix(value, path)
        return value
    if node.isSeq():
        return [_node_value(node.at(i), f"{path}[{i}]") for i in range(node.size())]
    if node.isInt():
        return int(node.real())
    if node.isReal():
        return float(node.real())
    if node.isString():
        return node.string()
    return None


def _shown(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _plain_matrix(value: dict[str, Any], path: str) -> FloatArray:
    rows, cols, data = value["rows"], value["cols"], value["data"]
    if not (isinstance(rows, int) and isinstance(cols, int) and rows > 0 and cols > 0):
        raise ValueError(f"{path}: rows and cols must be positive integers")
    array = _numbers(data, f"{path}.data")
    if array.size != rows * cols:
        raise ValueError(f"{path}: data holds {array.size} numbers, rows × cols = {rows * cols}")
    return array.reshape(rows, cols)


def _numbers(value: Any, name: str) -> FloatArray:
    """``value`` (a matrix, a number or nested lists of numbers) as a float array."""
    if isinstance(value, (dict, str)) or value is None:
        raise ValueError(f"{name} must be numbers, got {_kind(value)}")
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be numbers in rows of equal length") from None
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} holds a non-finite value (NaN or infinity)")
    return array


def _kind(value: Any) -> str:
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, str):
        return f"the text {value!r}"
    return "nothing" if value is None else type(value).__name__


def _normal(key: str) -> str:
    return "".join(c for c in key.lower() if c.isalnum())


def _side_aliases(bases: Sequence[str], sides: Sequence[str]) -> tuple[str, ...]:
    return tuple(
        dict.fromkeys(f"{a}{b}" for base in bases for side in sides for a, b in ((base, side), (side, base)))
    )


_K_BASES = ("k", "m", "cameramatrix", "cameramat", "intrinsicmatrix", "intrinsic", "intrinsics", "mtx")
_D_BASES = (
    "d", "dist", "distcoeffs", "distcoeff", "distcoef", "distortion", "distortioncoefficients",
    "distortioncoeffs",
)  # fmt: skip
_LEFT = ("1", "l", "left")
_RIGHT = ("2", "r", "right")

#: normalised key names (lower case, letters and digits only) tried for each quantity, in order
KEY_ALIASES: dict[str, tuple[str, ...]] = {
    "K1": _side_aliases(_K_BASES, _LEFT),
    "D1": _side_aliases(_D_BASES, _LEFT),
    "K2": _side_aliases(_K_BASES, _RIGHT),
    "D2": _side_aliases(_D_BASES, _RIGHT),
    "K": _K_BASES,
    "D": _D_BASES,
    "R": ("r", "rotation", "rotationmatrix", "rrightleft"),
    "T": ("t", "translation", "translationvector", "trightleft", "trightleftm"),
    "size": ("imagesize", "imgsize", "size", "resolution", "framesize"),
    "width": ("imagewidth", "width", "imgwidth"),
    "height": ("imageheight", "height", "imgheight"),
    # rotations whose transpose is the IMU rotation, or 3×4 / 4×4 transforms whose rotation part is
    "R_imu_rig": ("rimurig", "rimucam", "rimucam0", "rimuleft", "rbodycam0"),
    "R_rig_imu": ("rrigimu", "rcamimu", "rcam0imu", "rleftimu"),
    "T_imu_rig": ("timurig", "timucam", "timucam0", "timuleft", "bodytcam0", "tbodycam0"),
    "T_rig_imu": ("trigimu", "tcamimu", "tcam0imu", "tleftimu"),
}
#: section names for the left and right camera, tried pairwise
SECTION_PAIRS = (
    ("left", "right"), ("l", "r"), ("leftcamera", "rightcamera"), ("cameraleft", "cameraright"),
    ("camleft", "camright"), ("leftcam", "rightcam"), ("camera1", "camera2"), ("cam1", "cam2"),
    ("cam0", "cam1"), ("camera0", "camera1"),
)  # fmt: skip


def load_opencv_stereo_calibration(
    text: str,
    *,
    fmt: FileFormat | None = None,
    translation_unit: TranslationUnit = "m",
    image_size_px: tuple[int, int] | None = None,
) -> StereoCalibration:
    """A stereo calibration from an OpenCV ``stereoCalibrate`` file (YAML, JSON or XML).

    Parameters
    ----------
    text : str
        The file's content.
    fmt : "yaml", "json", "xml" or None
        Its format (None: guessed, see :func:`parse_opencv_storage`).
    translation_unit : "m" or "mm"
        The unit of ``T``: that of the square size given to the calibration (often mm).
    image_size_px : (width, height), optional
        Both cameras' image size, for a file that gives none (OpenCV's ``stereo_calib`` sample writes
        none). When the file gives one too, they must agree.

    Returns
    -------
    StereoCalibration
        With ``R_imu_rig`` when the file gives an IMU rotation (``R_imu_rig``, ``R_rig_imu``, or a
        ``T_imu_cam`` / ``T_cam_imu`` / VINS ``body_T_cam0`` transform of which the rotation is used).

    Raises
    ------
    ValueError
        The file cannot be parsed, a key is missing, ambiguous (two names for one quantity) or of the
        wrong shape, a value is not finite, a rotation is not one, or the cameras are implausible.
    """
    return stereo_calibration_from_mapping(
        parse_opencv_storage(text, fmt=fmt), translation_unit=translation_unit, image_size_px=image_size_px
    )


def stereo_calibration_from_mapping(
    mapping: Mapping[str, Any],
    *,
    translation_unit: TranslationUnit = "m",
    image_size_px: tuple[int, int] | None = None,
) -> StereoCalibration:
    """A stereo calibration from a parsed file (:func:`parse_opencv_storage`); several files' mappings
    may be merged first (OpenCV's ``stereo_calib`` sample writes ``intrinsics.yml`` and ``extrinsics.yml``).

    See :func:`load_opencv_stereo_calibration` for the parameters and errors.
    """
    if translation_unit not in _UNIT_TO_M:
        raise ValueError(f"translation_unit must be 'm' or 'mm', got {translation_unit!r}")
    top = _Keys(mapping, "")
    sections = _sections(top)
    cameras = []
    for role, index in (("left", "1"), ("right", "2")):
        section = sections[0 if role == "left" else 1] if sections else None
        K_value = top.find(f"K{index}")
        D_value = top.find(f"D{index}")
        if section is not None:
            K_value = K_value or section.find("K")
            D_value = D_value or section.find("D")
        if K_value is None:
            raise ValueError(
                f"no {role} camera matrix: expected K{index} (or M{index}, cameraMatrix{index}, "
                f"cameraMatrix{role[0].upper()}, {role}_K, or K in a {role} section)"
            )
        if D_value is None:
            raise ValueError(
                f"no {role} distortion coefficients: expected D{index} (or distCoeffs{index}, d{index}, "
                f"distCoeffs{role[0].upper()}, {role}_D, or D in a {role} section); write zeros for an "
                "undistorted lens"
            )
        size = None if section is None else _image_size(section)
        size = _image_size(top) if size is None else size
        if size is None:
            if image_size_px is None:
                raise ValueError(
                    "the file gives no image size (image_width and image_height, or imageSize): give the "
                    "size of the calibration images"
                )
            size = _given_size(image_size_px)
        elif image_size_px is not None and _given_size(image_size_px) != size:
            shown = "×".join(str(v) for v in image_size_px)
            raise ValueError(
                f"the file gives a {size[0]}×{size[1]} px {role} image, the given size is {shown} px"
            )
        cameras.append(_camera(role, K_value, D_value, size))
    R_value, T_value = top.find("R"), top.find("T")
    if R_value is None:
        raise ValueError("no rotation between the cameras: expected R (stereoCalibrate's R, 3×3)")
    if T_value is None:
        raise ValueError("no translation between the cameras: expected T (stereoCalibrate's T, 3 numbers)")
    R = _rotation(R_value, R_value.key)
    T = _numbers(T_value.value, T_value.key)
    if T.size != 3:
        raise ValueError(f"{T_value.key} must hold 3 numbers (stereoCalibrate's T), got shape {T.shape}")
    return StereoCalibration(
        left=cameras[0],
        right=cameras[1],
        R_right_left=R,
        t_right_left_m=T.reshape(3) * _UNIT_TO_M[translation_unit],
        R_imu_rig=_imu_rotation(top),
    )


@dataclass(frozen=True)
class _Found:
    key: str
    value: Any


class _Keys:
    """A mapping looked up by normalised key, refusing two keys that name the same quantity."""

    def __init__(self, mapping: Mapping[str, Any], path: str) -> None:
        if not isinstance(mapping, Mapping):
            raise ValueError(f"{path or 'the file'} must be a mapping of names to values")
        self.path = path
        self.by_normal: dict[str, list[str]] = {}
        for key in mapping:
            self.by_normal.setdefault(_normal(str(key)), []).append(str(key))
        self.mapping = mapping

    def find(self, quantity: str) -> _Found | None:
        found = [key for alias in KEY_ALIASES[quantity] for key in self.by_normal.get(alias, [])]
        if len(found) > 1:
            shown = ", ".join(_shown(self.path, key) for key in found)
            raise ValueError(f"{shown} all give {quantity}: keep one")
        if not found:
            return None
        return _Found(_shown(self.path, found[0]), self.mapping[found[0]])

    def section(self, normal: str) -> _Keys | None:
        keys = self.by_normal.get(normal, [])
        if len(keys) != 1 or not isinstance(self.mapping[keys[0]], Mapping):
            return None
        return _Keys(self.mapping[keys[0]], _shown(self.path, keys[0]))


def _sections(top: _Keys) -> tuple[_Keys, _Keys] | None:
    for left_name, right_name in SECTION_PAIRS:
        left, right = top.section(left_name), top.section(right_name)
        if left is not None and right is not None:
            return left, right
    return None


def _camera(role: str, K_value: _Found, D_value: _Found, size: tuple[int, int]) -> CameraIntrinsics:
    K = _numbers(K_value.value, K_value.key)
    if K.size == 4 and K.ndim == 1:  # Kalibr's intrinsics: fx fy cx cy
        K = np.array([[K[0], 0.0, K[2]], [0.0, K[1], K[3]], [0.0, 0.0, 1.0]])
    if K.shape != (3, 3):
        raise ValueError(f"{K_value.key} must be a 3×3 camera matrix, got shape {K.shape}")
    if not (
        abs(K[1, 0]) <= 1e-12 and abs(K[2, 0]) <= 1e-12 and abs(K[2, 1]) <= 1e-12 and abs(K[2, 2] - 1) <= 1e-9
    ):
        raise ValueError(f"{K_value.key} must be a camera matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(
            f"{K_value.key} must have positive focal lengths, got fx {K[0, 0]:g}, fy {K[1, 1]:g}"
        )
    K[1, 0] = K[2, 0] = K[2, 1] = 0.0
    K[2, 2] = 1.0
    D = _numbers(D_value.value, D_value.key)
    if D.ndim > 2 or (D.ndim == 2 and min(D.shape) != 1):
        raise ValueError(f"{D_value.key} must be a row or a column of coefficients, got shape {D.shape}")
    D = D.reshape(-1)
    if D.size not in (0, 4, 5, 8, 12, 14):
        raise ValueError(
            f"{D_value.key} must hold 4, 5, 8, 12 or 14 coefficients (OpenCV's models), got {D.size}"
        )
    width, height = size
    return CameraIntrinsics(K=K, distortion=D, width_px=width, height_px=height, R_device_cam=np.eye(3))


def _given_size(size: tuple[int, int]) -> tuple[int, int]:
    values = tuple(size)
    if len(values) != 2 or not all(isinstance(v, (int, np.integer)) and v > 0 for v in values):
        raise ValueError(f"image_size_px must be (width, height) in whole pixels, got {size!r}")
    return int(values[0]), int(values[1])


def _image_size(keys: _Keys) -> tuple[int, int] | None:
    size, width, height = keys.find("size"), keys.find("width"), keys.find("height")
    if size is not None:
        values = _numbers(size.value, size.key).reshape(-1)
        if values.size != 2:
            raise ValueError(f"{size.key} must be [width, height], got {values.size} numbers")
        pair = (values[0], values[1])
        name = size.key
    elif width is not None and height is not None:
        pair = (
            _numbers(width.value, width.key).reshape(-1)[0],
            _numbers(height.value, height.key).reshape(-1)[0],
        )
        name = f"{width.key}, {height.key}"
    elif width is not None or height is not None:
        given = width or height
        assert given is not None
        raise ValueError(f"{given.key} is given without the other image side")
    else:
        return None
    if not all(float(v).is_integer() and v > 0 for v in pair):
        raise ValueError(f"{name}: the image size must be positive whole pixels, got {pair[0]:g}×{pair[1]:g}")
    return int(pair[0]), int(pair[1])


def _rodrigues(rotation_vector: ArrayLike) -> FloatArray:
    """The rotation matrix (3, 3) of a rotation vector (axis × angle, rad)."""
    matrix, _ = cv2.Rodrigues(np.asarray(rotation_vector, dtype=np.float64).reshape(3, 1))
    return np.asarray(matrix, dtype=np.float64)


def _rotation(value: Any, name: str) -> FloatArray:
    R = _numbers(value.value if isinstance(value, _Found) else value, name)
    if R.size == 3 and R.ndim <= 2 and (R.ndim < 2 or min(R.shape) == 1):  # a rotation vector (Rodrigues)
        R = _rodrigues(R)
    if R.shape in ((3, 4), (4, 4)):
        R = R[:3, :3]
    if R.shape != (3, 3):
        raise ValueError(f"{name} must be a 3×3 rotation matrix (or a rotation vector), got shape {R.shape}")
    return nearest_rotation(R, name)


def _imu_rotation(top: _Keys) -> FloatArray | None:
    found: list[tuple[str, FloatArray]] = []
    for quantity, transpose in (
        ("R_imu_rig", False),
        ("T_imu_rig", False),
        ("R_rig_imu", True),
        ("T_rig_imu", True),
    ):
        value = top.find(quantity)
        if value is None:
            continue
        array = _numbers(value.value, value.key)
        if quantity.startswith("T") and array.shape not in ((3, 4), (4, 4), (3, 3)):
            raise ValueError(f"{value.key} must be a 4×4 (or 3×4) transform, got shape {array.shape}")
        R = _rotation(array, value.key)
        found.append((value.key, R.T if transpose else R))
    if len(found) > 1:
        raise ValueError(f"{', '.join(key for key, _ in found)} all give the IMU rotation: keep one")
    return found[0][1] if found else None


def write_opencv_stereo_calibration(
    calibration: StereoCalibration, *, fmt: Literal["yaml", "json"] = "yaml"
) -> str:
    """The calibration as ``cv2.FileStorage`` writes it: image_width, image_height, K1 D1 K2 D2, R, T (m)
    and R_imu_rig (left/right sections with each image size when the cameras' sizes differ).

    :func:`load_opencv_stereo_calibration` reads it back (with ``translation_unit="m"``).
    """
    if fmt not in ("yaml", "json"):
        raise ValueError(f"fmt must be 'yaml' or 'json', got {fmt!r}")
    storage = cv2.FileStorage(f".{fmt}", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    same_size = (calibration.left.width_px, calibration.left.height_px) == (
        calibration.right.width_px,
        calibration.right.height_px,
    )
    if same_size:
        storage.write("image_width", calibration.left.width_px)
        storage.write("image_height", calibration.left.height_px)
    storage.write("K1", np.asarray(calibration.K1))
    storage.write("D1", np.asarray(calibration.D1).reshape(1, -1))
    storage.write("K2", np.asarray(calibration.K2))
    storage.write("D2", np.asarray(calibration.D2).reshape(1, -1))
    storage.write("R", np.asarray(calibration.R_right_left))
    storage.write("T", np.asarray(calibration.t_right_left_m).reshape(3, 1))
    if calibration.R_imu_rig is not None:
        storage.write("R_imu_rig", np.asarray(calibration.R_imu_rig))
    if not same_size:
        for name, camera in (("left", calibration.left), ("right", calibration.right)):
            storage.startWriteStruct(name, cv2.FILE_NODE_MAP)
            storage.write("image_width", camera.width_px)
            storage.write("image_height", camera.height_px)
            storage.endWriteStruct()
    return storage.releaseAndGetString()


# ------------------------------------------------------------------------------------------------
# Calibrating from chessboard pairs
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StereoPairView:
    """One image pair: used by ``stereoCalibrate`` or not (and why), and its RMS reprojection error (px)
    in the left and the right image."""

    index: int
    used: bool
    reason: str | None = None
    left_rms_px: float | None = None
    right_rms_px: float | None = None


@dataclass(frozen=True, eq=False)
class StereoCalibrationResult:
    """A stereo calibration from chessboard pairs, or why there is none.

    Attributes
    ----------
    success, reason
        ``success`` False: ``reason`` says why and ``calibration`` is None.
    pairs
        Every pair, used or not (with the reason).
    calibration
        K1 D1 K2 D2 R T (m), without an IMU rotation.
    rms_px
        ``stereoCalibrate``'s RMS reprojection error over both images of the pairs used (px).
    left_rms_px, right_rms_px, left_views, right_views
        Each camera's intrinsic calibration: its RMS error and the images it used (every image in which
        that camera saw the board, also of pairs not used for R and T).
    """

    success: bool
    reason: str | None
    pairs: tuple[StereoPairView, ...]
    calibration: StereoCalibration | None = None
    rms_px: float | None = None
    left_rms_px: float | None = None
    right_rms_px: float | None = None
    left_views: int = 0
    right_views: int = 0

    @property
    def pairs_used(self) -> int:
        return sum(1 for pair in self.pairs if pair.used)


@dataclass
class _Intrinsics:
    K: FloatArray
    D: FloatArray
    rms_px: float
    poses: dict[int, tuple[FloatArray, FloatArray]]  # pair index → (R_cam_board, t_cam_board_m)


def calibrate_stereo_from_pairs(
    left_images: Iterable[NDArray[np.uint8]],
    right_images: Iterable[NDArray[np.uint8]],
    pattern_size: tuple[int, int],
    square_size_m: float,
    *,
    fix_k3: bool = False,
) -> StereoCalibrationResult:
    """K1 D1 K2 D2 R T of a stereo rig from simultaneous photos of a flat chessboard.

    Parameters
    ----------
    left_images, right_images : iterables of ndarray of shape (H, W), uint8
        Grey photos, pair by pair (the i-th left with the i-th right, taken at the same moment); each
        camera's photos all of one size. Consumed once, one pair at a time. Hold the board at different
        angles (20–45° tilts) and distances, whole in both images.
    pattern_size : (columns, rows)
        Inner corners per board row and per board column (squares − 1 each way), each ≥ 2.
    square_size_m : float
        Side of one square (m): the scale of T.
    fix_k3 : bool
        Keep each lens's k3 at 0 (few views, or a narrow lens).

    Returns
    -------
    StereoCalibrationResult
        Refused (``success`` False) when a camera saw the board in fewer than
        :data:`~app.algorithms.camera.calibrate.MIN_CHESSBOARD_VIEWS` photos, fewer than
        :data:`MIN_STEREO_PAIRS` consistent pairs show it in both, or a calibration is ill-conditioned.

    Raises
    ------
    ValueError
        A photo is not a 2-D uint8 image, one camera's photos differ in size, the two sequences differ
        in length, or the pattern or square size is invalid.
    """
    columns, rows = (int(v) for v in pattern_size)
    if columns < 2 or rows < 2:
        raise ValueError(f"pattern_size needs at least 2 inner corners each way, got {pattern_size}")
    if not (isinstance(square_size_m, (int, float)) and math.isfinite(square_size_m) and square_size_m > 0):
        raise ValueError(f"square_size_m must be positive, got {square_size_m!r}")
    grid = np.mgrid[0:columns, 0:rows].T.reshape(-1, 2)
    board = np.hstack([grid * float(square_size_m), np.zeros((grid.shape[0], 1))]).astype(np.float32)
    corners: list[tuple[FloatArray | None, FloatArray | None]] = []
    sizes: dict[str, tuple[int, int]] = {}
    left_iter, right_iter = iter(left_images), iter(right_images)
    index = 0
    while True:
        left, right = next(left_iter, None), next(right_iter, None)
        if left is None and right is None:
            break
        if left is None or right is None:
            shorter, longer = ("left", "right") if left is None else ("right", "left")
            raise ValueError(f"there are fewer {shorter} images ({index}) than {longer} images")
        pair = []
        for role, image in (("left", left), ("right", right)):
            arr = np.asarray(image)
            if arr.ndim != 2 or arr.dtype != np.uint8 or arr.size == 0:
                raise ValueError(
                    f"{role} image {index} must be a non-empty 2-D uint8 image, got {arr.dtype} {arr.shape}"
                )
            size = (arr.shape[1], arr.shape[0])
            first = sizes.setdefault(role, size)
            if size != first:
                raise ValueError(
                    f"{role} image {index} is {size[0]}×{size[1]} px, the first {role} image "
                    f"{first[0]}×{first[1]} px"
                )
            pair.append(find_chessboard(arr, (columns, rows)))
        corners.append((pair[0], pair[1]))
        index += 1
    n = len(corners)
    not_found = f"no chessboard of {columns}×{rows} inner corners found"
    views: list[StereoPairView] = []
    for i, (cl, cr) in enumerate(corners):
        if cl is None or cr is None:
            where = (
                "in either image"
                if cl is None and cr is None
                else f"in the {'left' if cl is None else 'right'} image"
            )
            views.append(StereoPairView(i, False, f"{not_found} {where} (count corners, not squares)"))
        else:
            views.append(StereoPairView(i, True))
    if n == 0:
        return StereoCalibrationResult(False, "no image pairs were given", ())

    intrinsics: list[_Intrinsics] = []
    for side, role in enumerate(("left", "right")):
        seen = [i for i, pair in enumerate(corners) if pair[side] is not None]
        if len(seen) < MIN_CHESSBOARD_VIEWS:
            reason = (
                f"the {role} camera saw the board in {len(seen)} image(s); at least {MIN_CHESSBOARD_VIEWS} "
                "are needed for its intrinsics"
            )
            return StereoCalibrationResult(False, reason, tuple(views))
        points = [np.asarray(corners[i][side], dtype=np.float32).reshape(-1, 1, 2) for i in seen]
        camera_fit = _calibrate_camera(board, points, seen, sizes[role], fix_k3=fix_k3)
        if isinstance(camera_fit, str):
            return StereoCalibrationResult(False, f"the {role} camera: {camera_fit}", tuple(views))
        intrinsics.append(camera_fit)
    left_fit, right_fit = intrinsics

    both = [i for i, view in enumerate(views) if view.used]
    right_points: dict[int, FloatArray] = {i: np.asarray(corners[i][1], dtype=float) for i in both}
    consistent, notes = _consistent_pairs(both, board, right_points, left_fit, right_fit)
    for i, note in notes.items():
        views[i] = StereoPairView(i, i in consistent, note)
    fitted = StereoCalibrationResult(
        False, None, (), left_rms_px=left_fit.rms_px, right_rms_px=right_fit.rms_px,
        left_views=len(left_fit.poses), right_views=len(right_fit.poses),
    )  # fmt: skip
    if len(consistent) < MIN_STEREO_PAIRS:
        reason = (
            f"{len(consistent)} pair(s) show the board consistently in both images; at least "
            f"{MIN_STEREO_PAIRS} are needed"
        )
        return dataclasses.replace(fitted, reason=reason, pairs=tuple(views))
    points_left = [np.asarray(corners[i][0], dtype=np.float32).reshape(-1, 1, 2) for i in consistent]
    points_right = [right_points[i].astype(np.float32).reshape(-1, 1, 2) for i in consistent]
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-10)
    try:
        rms, *_, R, T, _E, _F, _rvecs, _tvecs, per_view = cv2.stereoCalibrateExtended(
            [board] * len(consistent), points_left, points_right,
            left_fit.K, left_fit.D, right_fit.K, right_fit.D, sizes["left"],
            np.eye(3), np.zeros((3, 1)), flags=cv2.CALIB_FIX_INTRINSIC, criteria=criteria,
        )  # fmt: skip
    except cv2.error as error:
        reason = f"stereoCalibrate failed: {_opencv_message(error)}"
        return dataclasses.replace(fitted, reason=reason, pairs=tuple(views))
    per_view_px = np.asarray(per_view, dtype=float).reshape(-1, 2)
    for k, i in enumerate(consistent):
        views[i] = StereoPairView(
            i, True, views[i].reason, float(per_view_px[k, 0]), float(per_view_px[k, 1])
        )
    try:
        calibration = StereoCalibration(
            left=_intrinsics(left_fit, sizes["left"]),
            right=_intrinsics(right_fit, sizes["right"]),
            R_right_left=np.asarray(R, dtype=float),
            t_right_left_m=np.asarray(T, dtype=float).reshape(3),
        )
    except ValueError as error:
        reason = f"the calibration is implausible: {error}"
        return dataclasses.replace(fitted, reason=reason, pairs=tuple(views))
    return dataclasses.replace(
        fitted, success=True, pairs=tuple(views), calibration=calibration, rms_px=float(rms)
    )


def _intrinsics(fit: _Intrinsics, size: tuple[int, int]) -> CameraIntrinsics:
    return CameraIntrinsics(
        K=fit.K, distortion=fit.D, width_px=size[0], height_px=size[1], R_device_cam=np.eye(3)
    )


def _calibrate_camera(
    board: NDArray[np.float32],
    points: list[NDArray[np.float32]],
    indices: list[int],
    size: tuple[int, int],
    *,
    fix_k3: bool,
) -> _Intrinsics | str:
    """One camera's K and distortion from its views (Zhang's method), or why not."""
    width, height = size
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-10)
    try:
        rms, K_out, D_out, rvecs, tvecs, *_ = cv2.calibrateCameraExtended(
            [board] * len(points),
            points,
            (width, height),
            np.eye(3),
            np.zeros(5),
            flags=flags,
            criteria=criteria,
        )
    except cv2.error as error:
        return f"the intrinsic calibration failed: {_opencv_message(error)}"
    K: FloatArray = np.asarray(K_out, dtype=np.float64)
    D: FloatArray = np.asarray(D_out, dtype=np.float64).reshape(-1)[:5]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(D)) and fx > 0 and fy > 0):
        return "the intrinsic calibration is ill-conditioned: photograph the board at more angles"
    if not (0 <= cx <= width and 0 <= cy <= height):
        return (
            "the intrinsic calibration is ill-conditioned: photograph the board at more angles, filling more "
            "of the frame"
        )
    poses = {
        i: (_rodrigues(r), np.asarray(t, dtype=np.float64).reshape(3))
        for i, r, t in zip(indices, rvecs, tvecs, strict=True)
    }
    return _Intrinsics(K, D, float(rms), poses)


def _relative_pose(
    left_pose: tuple[FloatArray, FloatArray], right_pose: tuple[FloatArray, FloatArray]
) -> tuple[FloatArray, FloatArray]:
    """R, T of the rig implied by one pair: p_right = R p_left + T, with both board poses."""
    (R_l, t_l), (R_r, t_r) = left_pose, right_pose
    R = R_r @ R_l.T
    return R, t_r - R @ t_l


def _angle_deg(R_a: FloatArray, R_b: FloatArray) -> float:
    cosine = (np.trace(R_a.T @ R_b) - 1.0) / 2.0
    return math.degrees(math.acos(float(np.clip(cosine, -1.0, 1.0))))


def _consistent_pairs(
    both: list[int],
    board: NDArray[np.float32],
    right_points: dict[int, FloatArray],
    left_fit: _Intrinsics,
    right_fit: _Intrinsics,
) -> tuple[list[int], dict[int, str]]:
    """The pairs whose relative pose agrees with the consensus, and notes on the others (``right_points``
    of a pair repaired by reversing its corner order are replaced in place)."""
    poses = {i: _relative_pose(left_fit.poses[i], right_fit.poses[i]) for i in both}
    if len(both) < 2:
        return list(both), {}

    def agrees(a: tuple[FloatArray, FloatArray], b: tuple[FloatArray, FloatArray]) -> bool:
        baseline = max(float(np.linalg.norm(a[1])), float(np.linalg.norm(b[1])))
        tolerance = max(PAIR_TRANSLATION_FLOOR_M, PAIR_TRANSLATION_TOLERANCE * baseline)
        return (
            _angle_deg(a[0], b[0]) <= PAIR_ROTATION_TOLERANCE_DEG
            and float(np.linalg.norm(a[1] - b[1])) <= tolerance
        )

    # the reference: the pair most others agree with (ties: the earliest)
    support = {i: sum(agrees(poses[i], poses[j]) for j in both) for i in both}
    reference = poses[max(both, key=lambda i: (support[i], -i))]
    consistent: list[int] = []
    notes: dict[int, str] = {}
    for i in both:
        if agrees(poses[i], reference):
            consistent.append(i)
            continue
        # the right image's corners may run the other way (a board that looks alike turned 180°)
        reversed_points = right_points[i][::-1].copy()
        ok, rvec, tvec = cv2.solvePnP(board, reversed_points.astype(np.float32), right_fit.K, right_fit.D)
        if ok:
            repaired = _relative_pose(
                left_fit.poses[i], (_rodrigues(rvec), np.asarray(tvec, dtype=np.float64).reshape(3))
            )
            if agrees(repaired, reference):
                right_points[i] = reversed_points
                consistent.append(i)
                notes[i] = "the right image's corners ran the other way round; reversed"
                continue
        angle = _angle_deg(poses[i][0], reference[0])
        shift_mm = float(np.linalg.norm(poses[i][1] - reference[1])) * 1e3
        notes[i] = (
            f"its two board poses put the right camera {angle:.1f}° and {shift_mm:.0f} mm away from where "
            "the other pairs put it (images not taken together, or the cameras moved)"
        )
    return consistent, notes
