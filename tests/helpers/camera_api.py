"""Camera-fix API test scaffolding: a 1080p front-camera profile, simulated Paper A room frames, posting."""

from __future__ import annotations

import json
from typing import Any

import cv2
import numpy as np
from fastapi.testclient import TestClient

from app.algorithms import geometry
from app.simulation.camera import SimOptions, hd_camera, simulate_frame
from app.simulation.scenes import paper_a_room, scene_leds
from tests.helpers.database import Keys

CAMERA = hd_camera()
# 1.5 cm: the pose solver's fixes on these frames are sub-centimetre (bench: mean < 1 cm at ≥ 2 LEDs);
# the margin covers detector bias at the 1080p scale. A wrong LED match would be off by ≥ 1 m.
TOLERANCE_M = 0.015


def profile_body(**changes: Any) -> dict[str, Any]:
    return {
        "name": "hd front", "width_px": CAMERA.width_px, "height_px": CAMERA.height_px,
        "fx_px": float(CAMERA.K[0, 0]), "fy_px": float(CAMERA.K[1, 1]), "cx_px": float(CAMERA.K[0, 2]),
        "cy_px": float(CAMERA.K[1, 2]), "distortion": [], "row_time_us": CAMERA.row_time_s * 1e6,
        "exposure_us": CAMERA.exposure_s * 1e6, "R_device_cam": geometry.R_DEVICE_FRONT_CAMERA.tolist(),
        **changes,
    }  # fmt: skip


def simulate(seed: int, position: tuple[float, float, float], heading_deg: float, pitch_deg: float = 0.0,
             roll_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    rng = np.random.default_rng(seed)
    sim_leds, _ = scene_leds(paper_a_room())
    R_world_cam = (
        geometry.R_world_device_from_attitude(heading_deg, pitch_deg, roll_deg)
        @ geometry.R_DEVICE_FRONT_CAMERA
    )
    frame = simulate_frame(CAMERA, sim_leds, R_world_cam, np.array(position), options=SimOptions(), rng=rng)
    return frame.image, np.array(position)


def post_frame(client: TestClient, keys: Keys, venue_id: int, data: bytes, params: dict[str, Any], *,
               filename: str = "frame.png", headers: dict[str, str] | None = None) -> Any:  # fmt: skip
    return client.post(
        f"/v1/venues/{venue_id}/fixes/camera",
        files={"frame": (filename, data, "application/octet-stream")},
        data={"params": json.dumps(params)},
        headers=headers or keys.device,
    )


def png(image: np.ndarray) -> bytes:
    return cv2.imencode(".png", image)[1].tobytes()


def compass(venue_heading_deg: float) -> float:
    """The phone's compass reading for a venue heading (Paper A room: +y points south)."""
    return geometry.wrap_deg(venue_heading_deg + paper_a_room().y_axis_azimuth_deg)
