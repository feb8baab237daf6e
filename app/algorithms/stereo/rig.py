"""A calibrated stereo rig: two pinhole cameras with distortion, their relative pose, and the IMU's.

Frames (one convention for the whole service, docs/architecture.md):

* **rig frame** = the left camera's OpenCV frame: x right, y down, z along the optical axis, metres,
  origin at the left camera's centre;
* **right camera**: ``p_right = R_right_left · p_rig + t_right_left_m`` (OpenCV ``stereoCalibrate``'s
  R and T, T in metres);
* **IMU (device) frame**: the service's device frame (x right, y forward/top edge, z up out of the
  screen); ``p_imu = R_imu_rig · p_rig``. The IMU attitude gives ``R_world_imu`` exactly as for a phone
  (:func:`app.algorithms.geometry.R_world_device_from_attitude`), so
  ``R_world_rig = R_world_imu · R_imu_rig``;
* the **reference point** a stereo fix reports is the baseline midpoint (Paper B §2.4's d), at
  ``c_mid = ½ (0 + C_right)`` in the rig frame with ``C_right = −R_right_leftᵀ · t_right_left_m``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from app.algorithms import geometry
from app.algorithms.camera.intrinsics import CameraIntrinsics

FloatArray = NDArray[np.float64]

#: an upward-looking rig on a level robot: the left camera's optical axis (z) up, its x against the robot's x
#: and its y (image down) towards the robot's back (image up = forward), i.e. a phone's front-camera mounting
R_IMU_RIG_UPWARD: FloatArray = geometry.R_DEVICE_FRONT_CAMERA


@dataclass(frozen=True, eq=False)
class StereoRigModel:
    """Two calibrated cameras rigidly mounted together, and the IMU that gives the rig's attitude.

    Parameters
    ----------
    left, right : CameraIntrinsics
        Each camera's K, distortion and image size (their ``R_device_cam`` is not used).
    R_right_left : array of shape (3, 3)
        Rotation from rig (left-camera) to right-camera coordinates.
    t_right_left_m : array of shape (3,)
        Translation (m): ``p_right = R_right_left @ p_rig + t_right_left_m``.
    R_imu_rig : array of shape (3, 3)
        Rotation from rig to IMU (device) coordinates.

    Raises
    ------
    ValueError
        For a malformed rotation or translation, or a baseline shorter than 1 mm.
    """

    left: CameraIntrinsics
    right: CameraIntrinsics
    R_right_left: FloatArray
    t_right_left_m: FloatArray
    R_imu_rig: FloatArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "R_right_left", geometry.proper_rotation(self.R_right_left, "R_right_left"))
        object.__setattr__(self, "R_imu_rig", geometry.proper_rotation(self.R_imu_rig, "R_imu_rig"))
        t = np.array(self.t_right_left_m, dtype=float).reshape(-1)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise ValueError("t_right_left_m must be 3 finite numbers (m)")
        if float(np.linalg.norm(t)) < 1e-3:
            raise ValueError("the stereo baseline |t_right_left_m| must be at least 1 mm")
        t.setflags(write=False)
        object.__setattr__(self, "t_right_left_m", t)

    @property
    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.t_right_left_m))

    @property
    def right_centre_rig_m(self) -> FloatArray:
        """The right camera's centre in the rig frame (m): −Rᵀ t."""
        return -(self.R_right_left.T @ self.t_right_left_m)

    @property
    def midpoint_rig_m(self) -> FloatArray:
        """The baseline midpoint in the rig frame (m): the point a stereo fix locates."""
        return 0.5 * self.right_centre_rig_m

    def project(self, points_rig_m: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Pixels (N, 2) of rig-frame points (N, 3) in the left and the right image (distortion applied).

        Points behind a camera come back as NaN in that camera's image.
        """
        points = np.asarray(points_rig_m, dtype=float).reshape(-1, 3)
        in_right = points @ self.R_right_left.T + self.t_right_left_m
        return _project(self.left, points), _project(self.right, in_right)

    def R_world_rig(self, R_world_imu: ArrayLike) -> FloatArray:
        """Rig-to-venue rotation for an IMU attitude ``R_world_imu`` (3, 3)."""
        return np.asarray(R_world_imu, dtype=float) @ self.R_imu_rig


def _project(camera: CameraIntrinsics, points_cam_m: FloatArray) -> FloatArray:
    """Pixels (N, 2) of camera-frame points (N, 3), OpenCV distortion applied; NaN behind the camera."""
    import cv2

    out = np.full((points_cam_m.shape[0], 2), np.nan)
    ahead = points_cam_m[:, 2] > 1e-9
    if np.any(ahead):
        pixels, _ = cv2.projectPoints(
            points_cam_m[ahead].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), camera.K, camera.distortion
        )
        out[ahead] = pixels.reshape(-1, 2)
    return out


def paper_b_rig(width_px: int = 1280, height_px: int = 720) -> StereoRigModel:
    """Paper B's module: 170 mm baseline, 70° horizontal field of view, parallel cameras, looking up.

    Both cameras share the intrinsics of an ideal pinhole with the 70° field of view at ``width_px``.
    """
    import math

    fx = 0.5 * width_px / math.tan(math.radians(35.0))
    camera = CameraIntrinsics.from_pinhole(
        fx, fx, (width_px - 1) / 2, (height_px - 1) / 2, width_px=width_px, height_px=height_px,
        R_device_cam=np.eye(3),
    )  # fmt: skip
    return StereoRigModel(
        left=camera,
        right=camera,
        R_right_left=np.eye(3),
        t_right_left_m=np.array([-0.170, 0.0, 0.0]),  # the right camera 170 mm along the rig's +x
        R_imu_rig=R_IMU_RIG_UPWARD,
    )
