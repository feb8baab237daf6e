"""Camera description and IMU attitude reading taken by every camera positioning solver.

Frames and angle conventions are those of :mod:`app.algorithms.geometry` (venue frame right-handed,
z up; Android device frame; OpenCV camera frame; ``R_world_device = Rz(-ψ)·Rx(θ)·Ry(φ)`` with the
heading ψ clockwise from venue +y).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from app.algorithms import geometry

FloatArray = NDArray[np.float64]

#: distortion vector lengths OpenCV accepts
_DISTORTION_LENGTHS = (0, 4, 5, 8, 12, 14)


def _frozen_array(value: ArrayLike, name: str, shape: tuple[int, ...] | None) -> FloatArray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric") from exc
    if shape is not None and arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class CameraIntrinsics:
    """A calibrated camera and how it sits in the phone.

    Parameters
    ----------
    K : array of shape (3, 3)
        Pinhole intrinsic matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` in pixels.
    distortion : array of shape (n,), n ∈ {0, 4, 5, 8, 12, 14}
        OpenCV distortion coefficients (k1, k2, p1, p2[, k3, ...]); empty for an ideal pinhole.
    width_px, height_px : int
        Image size in pixels.
    R_device_cam : array of shape (3, 3)
        Camera-to-device rotation (``p_device = R_device_cam @ p_cam``), e.g.
        :data:`geometry.R_DEVICE_FRONT_CAMERA` for the front (selfie) camera.

    Raises
    ------
    ValueError
        If a field has the wrong shape, is not finite, K is not an upper-triangular pinhole matrix with
        positive focal lengths, the image size is not positive, or R_device_cam is not a rotation.

    Notes
    -----
    Arrays are copied and made read-only; equality is identity (``eq=False``) because numpy arrays do
    not compare to a single bool.
    """

    K: FloatArray
    distortion: FloatArray
    width_px: int
    height_px: int
    R_device_cam: FloatArray

    def __post_init__(self) -> None:
        K = _frozen_array(self.K, "K", (3, 3))
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError("K must have positive focal lengths K[0,0], K[1,1]")
        if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
            raise ValueError("K must be a pinhole matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
        dist = _frozen_array(self.distortion, "distortion", None).reshape(-1)
        dist.setflags(write=False)
        if dist.size not in _DISTORTION_LENGTHS:
            raise ValueError(f"distortion must have length in {_DISTORTION_LENGTHS}, got {dist.size}")
        for name in ("width_px", "height_px"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        R = geometry.proper_rotation(self.R_device_cam, "R_device_cam")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "distortion", dist)
        object.__setattr__(self, "width_px", int(self.width_px))
        object.__setattr__(self, "height_px", int(self.height_px))
        object.__setattr__(self, "R_device_cam", R)

    @classmethod
    def from_pinhole(
        cls,
        fx_px: float,
        fy_px: float,
        cx_px: float,
        cy_px: float,
        *,
        width_px: int,
        height_px: int,
        distortion: ArrayLike | None = None,
        R_device_cam: ArrayLike | None = None,
    ) -> CameraIntrinsics:
        """Build from focal lengths and principal point (pixels).

        ``R_device_cam`` defaults to the front camera (Paper A's setting: phone flat, front camera up).
        """
        for name, value in (("fx_px", fx_px), ("fy_px", fy_px), ("cx_px", cx_px), ("cy_px", cy_px)):
            if not math.isfinite(float(value)):
                raise ValueError(f"{name} must be finite")
        return cls(
            K=geometry.camera_matrix(float(fx_px), float(fy_px), float(cx_px), float(cy_px)),
            distortion=np.zeros(0) if distortion is None else np.asarray(distortion, dtype=float),
            width_px=width_px,
            height_px=height_px,
            R_device_cam=geometry.R_DEVICE_FRONT_CAMERA if R_device_cam is None else np.asarray(R_device_cam),
        )

    @property
    def fx_px(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy_px(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx_px(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy_px(self) -> float:
        return float(self.K[1, 2])

    @property
    def f_px(self) -> float:
        """Geometric-mean focal length sqrt(fx·fy) (pixels): the scale of image *areas*."""
        return math.sqrt(self.fx_px * self.fy_px)


@dataclass(frozen=True)
class ImuAttitude:
    """The phone's orientation sensor reading at the moment of capture.

    Parameters
    ----------
    heading_deg : float or None
        Device heading ψ (top edge), clockwise from venue +y, degrees; None when unknown
        (e.g. no magnetometer fix).
    pitch_deg : float
        Rotation about the device x axis, degrees; positive lifts the top edge.
    roll_deg : float
        Rotation about the device y axis, degrees; positive lifts the left edge.

    Raises
    ------
    ValueError
        If an angle is not a finite number.
    """

    heading_deg: float | None
    pitch_deg: float
    roll_deg: float

    def __post_init__(self) -> None:
        for name in ("pitch_deg", "roll_deg", "heading_deg"):
            value = getattr(self, name)
            if value is None and name == "heading_deg":
                continue
            try:
                number = float(value)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{name} must be a number") from exc
            if not math.isfinite(number):
                raise ValueError(f"{name} must be finite")
            object.__setattr__(self, name, number)

    def R_world_device(self, heading_deg: float | None = None) -> FloatArray:
        """``Rz(-ψ)·Rx(θ)·Ry(φ)`` (geometry module), shape (3, 3).

        ``heading_deg`` overrides the stored heading; one of the two must be known.
        """
        psi = self.heading_deg if heading_deg is None else heading_deg
        if psi is None:
            raise ValueError("heading_deg is unknown: pass one to R_world_device")
        return geometry.R_world_device_from_attitude(psi, self.pitch_deg, self.roll_deg)


def validate_observation(obs: object, name: str = "obs") -> None:
    """Check one :class:`~app.algorithms.camera.results.LedObservation` before a solver uses it.

    Raises
    ------
    ValueError
        Naming ``name`` if it is not a LedObservation, a pixel coordinate is not finite, the apparent
        diameter is not a positive finite number of pixels, ``position_world_m`` is not three finite
        metres, or ``diameter_m`` is not a positive finite number of metres.
    """
    from app.algorithms.camera.results import LedObservation  # local: keep this module dependency-light

    if not isinstance(obs, LedObservation):
        raise ValueError(f"{name} must be a LedObservation, got {type(obs).__name__}")
    for field_name in ("u_px", "v_px"):
        value = getattr(obs, field_name)
        if not isinstance(value, (int, float, np.floating, np.integer)) or not math.isfinite(float(value)):
            raise ValueError(f"{name}.{field_name} must be a finite number")
    for field_name in ("diameter_px", "diameter_m"):
        value = getattr(obs, field_name)
        if (
            not isinstance(value, (int, float, np.floating, np.integer))
            or not math.isfinite(float(value))
            or float(value) <= 0
        ):
            raise ValueError(f"{name}.{field_name} must be a positive finite number")
    position = np.asarray(obs.position_world_m, dtype=float)
    if position.shape != (3,) or not np.all(np.isfinite(position)):
        raise ValueError(f"{name}.position_world_m must be three finite numbers (m)")


def validate_camera(camera: object, name: str = "camera") -> None:
    """Raise ValueError naming ``name`` unless it is a :class:`CameraIntrinsics`."""
    if not isinstance(camera, CameraIntrinsics):
        raise ValueError(f"{name} must be a CameraIntrinsics, got {type(camera).__name__}")


def validate_imu(imu: object, name: str = "imu", *, optional: bool = True) -> None:
    """Raise ValueError naming ``name`` unless it is an :class:`ImuAttitude` (or None if optional)."""
    if imu is None and optional:
        return
    if not isinstance(imu, ImuAttitude):
        raise ValueError(f"{name} must be an ImuAttitude, got {type(imu).__name__}")


def validate_solver_inputs(observations: object, camera: object, imu: object) -> None:
    """The checks every camera solver makes on its inputs (ValueError naming the bad one)."""
    if isinstance(observations, (str, bytes)) or not isinstance(observations, Sequence):
        raise ValueError("observations must be a sequence of LedObservation")
    for k, obs in enumerate(observations):
        validate_observation(obs, f"observations[{k}]")
    validate_camera(camera, "camera")
    validate_imu(imu, "imu")
