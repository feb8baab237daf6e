"""Synthetic chessboard image pairs seen by a known stereo rig (shared by the stereo-calibration tests).

A board pose is drawn in the rig (left-camera) frame; each camera sees the board plane through its own
homography ``K·[r1 r2 t]`` (docs/physics.md §3.1), rendered by ``cv2.warpPerspective`` of a printed-board
texture at 3× supersampling and area-averaged, then remapped through the camera's Brown–Conrady distortion,
blurred (σ 0.7 px) and given 2 DN of Gaussian noise. Corner pixels of the true board are projected with
``cv2.projectPoints`` to keep every pose whose whole board lies inside both images.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from app.algorithms.camera.intrinsics import CameraIntrinsics
from app.algorithms.stereo.rig import R_IMU_RIG_UPWARD, StereoRigModel

#: inner corners (columns, rows) of the board, and its squares' side
PATTERN = (9, 6)
SQUARE_M = 0.025
IMAGE_SIZE = (800, 600)


def true_rig() -> StereoRigModel:
    """Two slightly different lenses, 150 mm apart, the right camera turned ~1.8° and a little offset."""
    width, height = IMAGE_SIZE
    left = CameraIntrinsics.from_pinhole(
        720.0, 722.0, 405.0, 297.0, width_px=width, height_px=height,
        distortion=np.array([-0.11, 0.05, 0.0006, -0.0004, -0.01]), R_device_cam=np.eye(3),
    )  # fmt: skip
    right = CameraIntrinsics.from_pinhole(
        715.0, 716.5, 396.0, 305.0, width_px=width, height_px=height,
        distortion=np.array([-0.09, 0.03, -0.0003, 0.0005, 0.0]), R_device_cam=np.eye(3),
    )  # fmt: skip
    R_right_left, _ = cv2.Rodrigues(np.array([0.01, -0.03, 0.005]))
    right_centre_rig_m = np.array([0.150, 0.003, -0.002])
    return StereoRigModel(
        left=left,
        right=right,
        R_right_left=R_right_left,
        t_right_left_m=-(R_right_left @ right_centre_rig_m),
        R_imu_rig=R_IMU_RIG_UPWARD,
    )


@dataclass(frozen=True)
class StereoPairs:
    left: list[NDArray[np.uint8]]
    right: list[NDArray[np.uint8]]


def board_texture(pattern: tuple[int, int] = PATTERN, px_per_square: int = 48) -> NDArray[np.uint8]:
    """The printed board: (columns + 1) × (rows + 1) dark and light squares and a one-square white margin."""
    across, down = pattern[0] + 1, pattern[1] + 1
    texture = np.full(((down + 2) * px_per_square, (across + 2) * px_per_square), 230, np.uint8)
    for r in range(down):
        for c in range(across):
            if (r + c) % 2 == 0:
                y, x = (r + 1) * px_per_square, (c + 1) * px_per_square
                texture[y : y + px_per_square, x : x + px_per_square] = 25
    return texture


def _distortion_maps(camera: CameraIntrinsics) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """For every pixel of the distorted image, where it lies in the ideal (pinhole) image."""
    width, height = camera.width_px, camera.height_px
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pixels = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-9)
    ideal = cv2.undistortPoints(pixels, camera.K, camera.distortion, None, camera.K, criteria=criteria)
    ideal = ideal.reshape(height, width, 2)
    return ideal[..., 0].astype(np.float32), ideal[..., 1].astype(np.float32)


def render_stereo_pairs(
    n: int,
    seed: int,
    *,
    rig: StereoRigModel | None = None,
    pattern: tuple[int, int] = PATTERN,
    square_m: float = SQUARE_M,
    roll_rad: tuple[float, float] = (-0.4, 0.4),
) -> StereoPairs:
    """``n`` image pairs of the whole board, each at a random tilt (±0.5 rad), roll (within ``roll_rad``
    about the board's normal, in the left camera), distance and offset."""
    rig = true_rig() if rig is None else rig
    rng = np.random.default_rng(seed)
    cameras = (rig.left, rig.right)
    maps = [_distortion_maps(camera) for camera in cameras]
    texture = board_texture(pattern)
    px = texture.shape[1] / (pattern[0] + 3)
    # texture pixel → board metres, the first inner corner at the origin
    board_from_texture = np.array(
        [[square_m / px, 0, -2 * square_m], [0, square_m / px, -2 * square_m], [0, 0, 1]]
    )
    centre = np.array([(pattern[0] - 1) * square_m / 2, (pattern[1] - 1) * square_m / 2, 0.0])
    outline = (
        np.array(
            [[-1, -1, 0], [pattern[0], -1, 0], [-1, pattern[1], 0], [pattern[0], pattern[1], 0]], dtype=float
        )
        * square_m
    )
    ss = 3
    supersample = np.array([[ss, 0, (ss - 1) / 2], [0, ss, (ss - 1) / 2], [0, 0, 1]])
    midpoint = rig.midpoint_rig_m
    left: list[NDArray[np.uint8]] = []
    right: list[NDArray[np.uint8]] = []
    while len(left) < n:
        tilt, _ = cv2.Rodrigues(np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), 0.0]))
        roll, _ = cv2.Rodrigues(np.array([0.0, 0.0, rng.uniform(*roll_rad)]))
        R_left_board = tilt @ roll
        z = rng.uniform(0.45, 0.8)
        target = midpoint + np.array([rng.uniform(-0.12, 0.12) * z, rng.uniform(-0.1, 0.1) * z, z])
        t_left_board = target - R_left_board @ centre
        poses = (
            (R_left_board, t_left_board),
            (rig.R_right_left @ R_left_board, rig.R_right_left @ t_left_board + rig.t_right_left_m),
        )
        inside = True
        for camera, (R, t) in zip(cameras, poses, strict=True):
            corners, _ = cv2.projectPoints(outline, cv2.Rodrigues(R)[0], t, camera.K, camera.distortion)
            limit = np.array([camera.width_px, camera.height_px]) - 15
            inside &= bool(np.all(corners >= 15) and np.all(corners.reshape(-1, 2) <= limit))
        if not inside:
            continue  # the whole board in view of both cameras, as a user is told to hold it
        for camera, (R, t), (map_u, map_v), out in zip(cameras, poses, maps, (left, right), strict=True):
            size = (camera.width_px, camera.height_px)
            H = supersample @ camera.K @ np.column_stack([R[:, 0], R[:, 1], t]) @ board_from_texture
            hi = cv2.warpPerspective(
                texture, H, (size[0] * ss, size[1] * ss), flags=cv2.INTER_LINEAR, borderValue=120
            )
            ideal = cv2.resize(hi, size, interpolation=cv2.INTER_AREA).astype(np.float32)
            image = cv2.remap(
                ideal, map_u, map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=120
            )
            image = cv2.GaussianBlur(image, (0, 0), 0.7) + rng.normal(0.0, 2.0, image.shape)
            out.append(np.clip(np.rint(image), 0, 255).astype(np.uint8))
    return StereoPairs(left, right)
