"""The camera side answers extreme but well-formed input with a no-fix or a refusal, never a 500.

Simulate a valid frame (or valid observations) in Paper A's room → provoke one failure (a row time of
1e-300 s, distortion coefficients of 1e300, an absurd camera profile, a map LED with an unusable
diameter, a solver that hits a LinAlgError) → assert the no-fix and its reason, or the refusal.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from app.algorithms import geometry
from app.algorithms.camera import pipeline
from app.algorithms.camera.decode_robust import decode_robust
from app.algorithms.camera.intrinsics import CameraIntrinsics, ImuAttitude
from app.algorithms.camera.pipeline import ImuReading, camera_spec_problem, locate_from_frame
from app.algorithms.camera.solve_pose import solve_pose
from app.algorithms.errors import MeasurementRejected
from app.algorithms.fix import NUMERICAL_FAILURE
from app.simulation.camera import SimOptions, hd_camera, simulate_frame
from app.simulation.scenes import paper_a_room, scene_leds, scene_snapshot
from tests.helpers.camera_frames import CAM, ROOM_CODEBOOK, frames, front_camera_spec
from tests.helpers.camera_poses import CAMERA, POSES, observe

ROOM = paper_a_room()
VENUE = scene_snapshot(ROOM)
HD = hd_camera()
SPEC = front_camera_spec(HD)
TRUTH = (1.9, 1.9, 1.0)  # LEDs 5, 6 and 8 fully in view
TOLERANCE_M = 0.015  # as tests/algorithms/camera/test_pipeline.py: sub-centimetre fixes, a wrong LED ≥ 1 m


@pytest.fixture(scope="module")
def frame() -> np.ndarray:
    sim_leds, _ = scene_leds(ROOM)
    R_world_cam = geometry.R_world_device_from_attitude(30.0, 0.0, 0.0) @ geometry.R_DEVICE_FRONT_CAMERA
    return simulate_frame(HD, sim_leds, R_world_cam, np.array(TRUTH), options=SimOptions(),
                          rng=np.random.default_rng(1)).image  # fmt: skip


IMU = ImuReading(heading_deg=geometry.compass_from_venue_heading(30.0, ROOM.y_axis_azimuth_deg), pitch_deg=0.0,
                 roll_deg=0.0)  # fmt: skip


def test_the_simulated_frame_is_a_fix(frame: np.ndarray) -> None:
    fix = locate_from_frame(frame, SPEC, VENUE, IMU)
    assert fix.position_m is not None, fix.no_fix_reason
    assert np.linalg.norm(fix.position_m - np.array(TRUTH)) < TOLERANCE_M


def test_a_row_time_far_below_any_sensor_is_no_decode_not_a_terabyte_grid() -> None:
    """1e-300 s used to ask np.arange for 10³⁰⁰ phases ("Maximum allowed size exceeded", a 500)."""
    (value, blob), *_ = frames("manchester", [5], seed=3, options=SimOptions(), distances_m=(1.0,))
    assert blob is not None
    control = decode_robust(blob, row_time_s=CAM.row_time_s, codebook=ROOM_CODEBOOK)
    assert control.value == value
    for row_time_s in (1e-300, 1e-12, 1e300):
        reading = decode_robust(blob, row_time_s=row_time_s, codebook=ROOM_CODEBOOK)
        assert reading.value is None and reading.reason, row_time_s
    reading = decode_robust(blob, row_time_s=1e-300, codebook=ROOM_CODEBOOK)
    assert "template" in (reading.reason or "") and "no rolling-shutter sensor" in (reading.reason or "")


@pytest.mark.parametrize(
    ("changes", "words"),
    [
        ({"row_time_s": 1e-306}, "row time"),  # 1e-300 µs
        ({"row_time_s": 2.0}, "row time"),  # seconds sent as µs
        ({"exposure_s": 1e-300}, "exposure"),
        ({"fx_px": 1e-300}, "fx_px"),
        ({"fy_px": 1e6 * 1080}, "fy_px"),
        ({"cx_px": -5.0}, "principal point"),
        ({"distortion": (1e300, 0.0, 0.0, 0.0)}, "distortion"),
        ({"distortion": (math.nan, 0.0, 0.0, 0.0)}, "distortion"),
        ({"fx_px": math.inf}, "fx_px"),
    ],
)
def test_a_camera_no_lens_can_be_is_refused(frame: np.ndarray, changes: dict, words: str) -> None:
    """A stored profile predates the request schemas' bounds: the pipeline refuses it (422), not a 500."""
    spec = dataclasses.replace(SPEC, **changes)
    assert camera_spec_problem(SPEC) is None
    problem = camera_spec_problem(spec)
    assert problem is not None and words in problem
    with pytest.raises(MeasurementRejected, match=words):
        locate_from_frame(frame, spec, VENUE, IMU)


def test_the_bounds_themselves_are_accepted(frame: np.ndarray) -> None:
    """0.1 µs and 1000 µs row times (µs → s round trips) and a 169° lens are real cameras."""
    for changes in (
        {"row_time_s": 0.1e-6},
        {"row_time_s": 1000e-6},
        {"exposure_s": 1e-6},
        {"fx_px": 0.05 * 1920},
    ):
        assert camera_spec_problem(dataclasses.replace(SPEC, **changes)) is None, changes


@pytest.mark.parametrize("n_leds", [1, 2, 3, 4])
def test_pose_with_overflowing_distortion_is_a_numerical_failure(n_leds: int) -> None:
    """Distortion of 1e300 made the undistorted centres NaN and least_squares raise ValueError."""
    t, att = POSES[n_leds]
    obs = observe(t, *att)
    assert solve_pose(obs, CAMERA, ImuAttitude(*att)).success  # control
    for distortion in ([1e300, 0, 0, 0, 0], [0, 0, 0, 0, 1e300]):
        camera = CameraIntrinsics(CAMERA.K, np.array(distortion, float), CAMERA.width_px, CAMERA.height_px,
                                  CAMERA.R_device_cam)  # fmt: skip
        estimate = solve_pose(obs, camera, ImuAttitude(*att))
        assert not estimate.success and estimate.position_world_m is None
        assert (estimate.reason or "").startswith("numerical failure"), estimate.reason


@pytest.mark.parametrize(
    "changes", [{"diameter_m": math.nan}, {"diameter_m": 0.0}, {"diameter_m": -0.2}, {"x_m": math.inf}]
)
def test_a_map_led_with_unusable_values_is_reported_and_the_fix_comes_from_the_rest(
    frame: np.ndarray, changes: dict
) -> None:
    control = locate_from_frame(frame, SPEC, VENUE, IMU)
    used = [led.led_id for led in control.leds if led.used]
    assert len(used) >= 3
    broken_id = used[0]
    leds = tuple(dataclasses.replace(l, **changes) if l.id == broken_id else l for l in VENUE.leds)
    fix = locate_from_frame(frame, SPEC, dataclasses.replace(VENUE, leds=leds), IMU)
    assert fix.position_m is not None, fix.no_fix_reason
    assert np.linalg.norm(fix.position_m - np.array(TRUTH)) < TOLERANCE_M
    (broken,) = [led for led in fix.leds if led.led_id == broken_id]
    assert not broken.used and "cannot be solved from" in (broken.rejected_reason or "")


def test_a_solver_hitting_a_linalg_error_gives_a_numerical_failure_no_fix(
    frame: np.ndarray, monkeypatch: pytest.MonkeyPatch
) -> None:
    def singular(*args: object, **kwargs: object) -> object:
        raise np.linalg.LinAlgError("Singular matrix")

    monkeypatch.setattr(pipeline, "solve_camera_fix", singular)
    fix = locate_from_frame(frame, SPEC, VENUE, IMU)
    assert fix.position_m is None and (fix.no_fix_reason or "").startswith(NUMERICAL_FAILURE)
    assert "Singular matrix" in (fix.no_fix_reason or "") and not any(led.used for led in fix.leds)
