"""Camera-test scaffolding shared by the decoder tests: simulated single-lamp frames and striped blobs."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import numpy as np

from app.algorithms import geometry
from app.algorithms.beacons.waveform import extended_waveform, paper_a_waveform, tone_waveform
from app.algorithms.camera.detect import detect_leds
from app.algorithms.camera.pipeline import CameraSpec
from app.algorithms.camera.results import LedBlob
from app.simulation.camera import CameraModel, SimLed, SimOptions, paper_a_front_camera, simulate_frame
from app.simulation.scenes import PAPER_A_CEILING_M

CAMERA_UP = np.eye(3)
CAM = paper_a_front_camera()
ROOM_CODEBOOK = [("manchester", i) for i in range(1, 10)]
LED_XY = np.array([1.484, 1.578])


def lamp(scheme: str, value: int) -> SimLed:
    wave = {"manchester": paper_a_waveform, "manchester_ext": extended_waveform, "tone": tone_waveform}[
        scheme
    ](value)
    return SimLed(1, np.array([*LED_XY, PAPER_A_CEILING_M]), 0.20, wave, scheme, value)


def frames(
    scheme: str,
    values: list[int],
    *,
    seed: int,
    options: SimOptions,
    exposure_s: float = 100e-6,
    distances_m: tuple[float, ...] = (0.5, 1.0, 1.5, 2.0),
) -> Iterator[tuple[int, LedBlob | None]]:
    """Yield (true value, blob or None) for one frame per (value, distance), camera jittered ±0.15 m."""
    rng = np.random.default_rng(seed)
    cam = dataclasses.replace(CAM, exposure_s=exposure_s)
    for i, value in enumerate(values):
        d = distances_m[i % len(distances_m)]
        t = np.array([*(LED_XY + rng.uniform(-0.15, 0.15, 2)), PAPER_A_CEILING_M - d])
        frame = simulate_frame(cam, [lamp(scheme, value)], CAMERA_UP, t, options=options, rng=rng)
        blobs = detect_leds(frame.image)
        yield value, (blobs[0] if blobs else None)


def rate(results: list[bool]) -> float:
    return sum(results) / len(results)


def ids(n: int, seed: int) -> list[int]:
    return [int(v) for v in np.random.default_rng(seed).integers(1, 10, n)]


def striped_blob(slots: np.ndarray, rows_per_slot: float, n_rows: int, phase_slots: float) -> LedBlob:
    """Test scaffold: a rectangular lamp whose rows sample the slot signal (no exposure blur)."""
    k = (np.arange(n_rows) / rows_per_slot + phase_slots).astype(int) % slots.size
    col = np.where(slots[k] == 1, 220, 15).astype(np.uint8)
    sub = np.repeat(col[:, None], 41, axis=1)
    mask = np.ones_like(sub, dtype=bool)
    return LedBlob(20, n_rows / 2, n_rows, 1.0, 20, n_rows / 2, (0, 0, 41, n_rows), sub, mask)


def front_camera_spec(camera: CameraModel) -> CameraSpec:
    """The pipeline's CameraSpec of a simulated phone front camera (no distortion, reads rows, not mirrored)."""
    return CameraSpec(
        width_px=camera.width_px, height_px=camera.height_px, fx_px=float(camera.K[0, 0]),
        fy_px=float(camera.K[1, 1]), cx_px=float(camera.K[0, 2]), cy_px=float(camera.K[1, 2]), distortion=(),
        row_time_s=camera.row_time_s, exposure_s=camera.exposure_s,
        R_device_cam=tuple(tuple(r) for r in geometry.R_DEVICE_FRONT_CAMERA),
    )  # fmt: skip
