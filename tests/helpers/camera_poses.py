"""Camera-solver scaffolding shared by the solver tests: Paper A's room, cameras, and projected observations.

Ground truth: LED centres and lampshade outlines are projected with ``geometry.project_points`` at a
known camera pose (with lens distortion), then centre/diameter pixel noise and IMU noise are added.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from app.algorithms import geometry
from app.algorithms.camera.intrinsics import CameraIntrinsics, ImuAttitude
from app.algorithms.camera.results import LedObservation

# --- Paper A's room: 3×3 LEDs Ø 0.20 m on a 2.65 m ceiling ---------------------------------------

CEILING_Z_M = 2.65
LED_DIAMETER_M = 0.20
GRID_X_M = (0.465, 1.484, 2.503)
GRID_Y_M = (0.578, 1.578, 2.578)
PAPER_A_LEDS: dict[int, np.ndarray] = {
    3 * row + col + 1: np.array([x, y, CEILING_Z_M])
    for row, y in enumerate(GRID_Y_M)
    for col, x in enumerate(GRID_X_M)
}

# A front camera downscaled to 1280×960: f = 1000 px ⇒ HFOV = 2·atan(640/1000) ≈ 65°, a typical
# selfie-camera field of view; mild radial distortion so that undistortion matters.
CAMERA = CameraIntrinsics.from_pinhole(
    1000.0, 1000.0, 640.0, 480.0, width_px=1280, height_px=960, distortion=(0.05, -0.02, 0.0, 0.0, 0.0)
)
CAMERA_IDEAL = CameraIntrinsics.from_pinhole(1000.0, 1000.0, 640.0, 480.0, width_px=1280, height_px=960)


def R_world_cam_of(
    heading_deg: float, pitch_deg: float, roll_deg: float, camera: CameraIntrinsics
) -> np.ndarray:
    return geometry.R_world_device_from_attitude(heading_deg, pitch_deg, roll_deg) @ camera.R_device_cam


def apparent_diameter_px(
    led_world_m: np.ndarray,
    diameter_m: float,
    R_world_cam: np.ndarray,
    t_world_cam_m: np.ndarray,
    camera,
    model: str = "major_axis",
) -> float:
    """Diameter of the projected (distorted) lampshade outline, sampled as a 180-gon (px).

    ``"major_axis"``: major axis of the ellipse fitted to the outline (as detect.py measures it);
    ``"area_equivalent"``: √(4·area/π) of the outline.
    """
    a = np.linspace(0.0, 2 * np.pi, 180, endpoint=False)
    rim = led_world_m + 0.5 * diameter_m * np.column_stack([np.cos(a), np.sin(a), np.zeros_like(a)])
    pix, _ = geometry.project_points(rim, R_world_cam, t_world_cam_m, camera.K, camera.distortion)
    if model == "major_axis":
        _, axes, _ = cv2.fitEllipse(pix.astype(np.float32))
        return float(max(axes))
    u, v = pix[:, 0], pix[:, 1]
    area = 0.5 * abs(float(u @ np.roll(v, 1) - v @ np.roll(u, 1)))  # shoelace
    return math.sqrt(4.0 * area / math.pi)


def observe(
    t_world_cam_m,
    heading_deg: float,
    pitch_deg: float,
    roll_deg: float,
    camera: CameraIntrinsics = CAMERA,
    *,
    rng: np.random.Generator | None = None,
    centre_sigma_px: float = 0.0,
    diameter_sigma_px: float = 0.0,
    leds: dict[int, np.ndarray] = PAPER_A_LEDS,
    diameter_model: str = "major_axis",
) -> list[LedObservation]:
    """LEDs whose whole disc is in the frame, as a detector+decoder would report them."""
    t = np.asarray(t_world_cam_m, dtype=float)
    R = R_world_cam_of(heading_deg, pitch_deg, roll_deg, camera)
    out = []
    for led_id, P in leds.items():
        pix, depth = geometry.project_points(P[None], R, t, camera.K, camera.distortion)
        if depth[0] <= 0:
            continue
        # keep to the field where the distortion polynomial is valid (ideal projection inside the frame)
        ideal, _ = geometry.project_points(P[None], R, t, camera.K, None)
        if not (0 < ideal[0, 0] < camera.width_px and 0 < ideal[0, 1] < camera.height_px):
            continue
        d = apparent_diameter_px(P, LED_DIAMETER_M, R, t, camera, diameter_model)
        u, v = pix[0]
        if not (d / 2 < u < camera.width_px - d / 2 and d / 2 < v < camera.height_px - d / 2):
            continue
        if rng is not None:
            u, v = u + rng.normal(0.0, centre_sigma_px), v + rng.normal(0.0, centre_sigma_px)
            d = d + rng.normal(0.0, diameter_sigma_px)
        out.append(LedObservation(led_id, float(u), float(v), float(d), P.copy(), LED_DIAMETER_M))
    return out


def noisy_imu(
    rng, heading_deg, pitch_deg, roll_deg, *, heading_sigma_deg=3.0, tilt_sigma_deg=0.5
) -> ImuAttitude:
    return ImuAttitude(
        geometry.wrap_deg(heading_deg + rng.normal(0.0, heading_sigma_deg)),
        pitch_deg + rng.normal(0.0, tilt_sigma_deg),
        roll_deg + rng.normal(0.0, tilt_sigma_deg),
    )


def random_pose(rng, *, below_ceiling_m=(0.5, 2.0), max_tilt_deg=10.0):
    """Camera centre in the room, 0.5–2 m below the ceiling; any heading; tilt magnitude ≤ max_tilt_deg."""
    t = np.array([rng.uniform(0.2, 2.8), rng.uniform(0.3, 2.9), CEILING_Z_M - rng.uniform(*below_ceiling_m)])
    tilt, azimuth = rng.uniform(0.0, max_tilt_deg), rng.uniform(0.0, 2 * np.pi)
    return t, rng.uniform(0.0, 360.0), tilt * math.cos(azimuth), tilt * math.sin(azimuth)


def misidentify(obs: LedObservation, led_id: int) -> LedObservation:
    """The same blob, decoded as another LED (so carrying that LED's venue position)."""
    return LedObservation(
        led_id, obs.u_px, obs.v_px, obs.diameter_px, PAPER_A_LEDS[led_id].copy(), obs.diameter_m
    )


# --- noise-free: the model is the simulator's, so the fix is exact ------------------------------
# Poses checked to show 1, 2, 3 and 4 LEDs (asserted below so a change of camera cannot silently skip).
POSES = {
    1: ((1.4, 1.5, 1.9), (37.0, 3.0, -4.0)),
    2: ((0.975, 1.578, 1.15), (0.0, 4.0, 3.0)),
    3: ((1.6, 1.3, 1.0), (300.0, -6.0, 6.0)),
    4: ((1.1, 1.2, 0.8), (75.0, 8.0, -5.0)),
}
