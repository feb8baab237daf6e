"""The whole camera pipeline on simulated frames: orientation, matching, border policy, no-fix, refusals.

Ground truth is the simulator's camera centre; the venue is Paper A's room as a snapshot (LED ids 1..9).
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from app.algorithms import geometry
from app.algorithms.camera.pipeline import ImuReading, locate_from_frame
from app.algorithms.errors import MeasurementRejected
from app.simulation.camera import SimOptions, hd_camera, simulate_frame
from app.simulation.scenes import paper_a_room, scene_leds, scene_snapshot
from tests.helpers.camera_frames import front_camera_spec

ROOM = paper_a_room()
VENUE = scene_snapshot(ROOM)
CAMERA = hd_camera()
SPEC = front_camera_spec(CAMERA)
# 1.5 cm: the pose solver is sub-centimetre on these 1080p frames (bench: mean < 1 cm with ≥ 2 LEDs);
# a wrong LED match would be off by ≥ 1 m
TOLERANCE_M = 0.015


def _frame(seed: int, position: tuple[float, float, float], heading_deg: float) -> np.ndarray:
    sim_leds, _ = scene_leds(ROOM)
    R_world_cam = (
        geometry.R_world_device_from_attitude(heading_deg, 0.0, 0.0) @ geometry.R_DEVICE_FRONT_CAMERA
    )
    frame = simulate_frame(CAMERA, sim_leds, R_world_cam, np.array(position), options=SimOptions(),
                           rng=np.random.default_rng(seed))  # fmt: skip
    return frame.image


def _imu(heading_deg: float) -> ImuReading:
    """The phone's compass reading for a venue heading (Paper A room: venue +y points south)."""
    return ImuReading(heading_deg=geometry.compass_from_venue_heading(heading_deg, ROOM.y_axis_azimuth_deg),
                      pitch_deg=0.0, roll_deg=0.0)  # fmt: skip


def test_fix_matches_the_simulated_pose() -> None:
    truth = (1.9, 1.9, 1.0)  # LEDs 5, 6 and 8 fully in view
    fix = locate_from_frame(_frame(1, truth, 30.0), SPEC, VENUE, _imu(30.0))
    assert fix.success and fix.position_m is not None, fix.no_fix_reason
    assert np.linalg.norm(fix.position_m - np.array(truth)) < TOLERANCE_M
    assert fix.modality == "camera" and fix.method == "pose" and fix.decoder == "robust"
    assert fix.venue_id == VENUE.id and fix.map_version == VENUE.map_version
    assert fix.heading_deg is not None and abs(geometry.angle_diff_deg(fix.heading_deg, 30.0)) < 2.0
    assert fix.accuracy_m is not None and fix.covariance_m2 is not None and fix.covariance_m2.shape == (3, 3)
    # the pose solver's covariance is its whole noise model's information inverse: crlb_m = √tr Σ
    assert fix.crlb_m == pytest.approx(float(np.sqrt(np.trace(fix.covariance_m2))))
    used = [led for led in fix.leds if led.used]
    assert len(used) >= 2 and all(led.led_id in VENUE.leds_by_id for led in used)
    assert {"prepare_ms", "detect_ms", "beacon_decode_ms", "solve_ms"} <= set(fix.timings_ms)


def test_mirrored_frame_gives_the_same_fix_and_reports_uploaded_pixels() -> None:
    image = _frame(2, (1.2, 1.3, 1.3), 200.0)
    plain = locate_from_frame(image, SPEC, VENUE, _imu(200.0))
    mirrored = locate_from_frame(
        cv2.flip(image, 1), dataclasses.replace(SPEC, mirrored=True), VENUE, _imu(200.0)
    )
    assert plain.position_m is not None and mirrored.position_m is not None
    # the un-mirrored image is the same pixels: the same fix to rounding
    np.testing.assert_allclose(mirrored.position_m, plain.position_m, atol=1e-9)
    for a, b in zip(plain.leds, mirrored.leds, strict=True):
        assert a.pixel_u_px is not None and b.pixel_u_px is not None
        assert b.pixel_u_px == pytest.approx(CAMERA.width_px - 1 - a.pixel_u_px)
        assert b.pixel_v_px == pytest.approx(a.pixel_v_px)


def test_downscaled_frame_scales_the_intrinsics_and_the_row_time() -> None:
    truth = (1.9, 1.9, 1.0)
    image = _frame(3, truth, 90.0)
    # a phone that saves photos at 75 %: each image row spans 4/3 sensor rows, so the stripes shrink; with
    # the profile's row time unscaled the beacons do not decode at all
    small = cv2.resize(
        image, (CAMERA.width_px * 3 // 4, CAMERA.height_px * 3 // 4), interpolation=cv2.INTER_AREA
    )
    fix = locate_from_frame(small, SPEC, VENUE, _imu(90.0))
    assert fix.position_m is not None, fix.no_fix_reason
    # fewer pixels: more centre noise, still far below a wrong match
    assert np.linalg.norm(fix.position_m - np.array(truth)) < 2 * TOLERANCE_M


def test_an_empty_frame_is_a_no_fix_with_the_reason() -> None:
    dark = np.full((CAMERA.height_px, CAMERA.width_px), 12, dtype=np.uint8)
    fix = locate_from_frame(dark, SPEC, VENUE, _imu(0.0))
    assert not fix.success and fix.position_m is None and fix.heading_deg is None and fix.accuracy_m is None
    assert fix.no_fix_reason == "no LED found in the frame" and fix.leds == ()


def test_lamps_of_another_venue_are_reported_but_not_solved_from() -> None:
    other = dataclasses.replace(VENUE, leds=tuple(dataclasses.replace(led, beacon_value=led.beacon_value + 100)
                                                  for led in VENUE.leds))  # fmt: skip
    # fwr (Paper A) reads any 8-bit id without a codebook, so the lamps decode to ids the map lacks
    fix = locate_from_frame(_frame(4, (1.9, 1.9, 1.0), 30.0), SPEC, other, _imu(30.0), decoder="fwr")
    assert not fix.success and fix.no_fix_reason == "no detected LED decoded to a beacon of this venue"
    assert fix.leds and all(led.led_id is None and not led.used for led in fix.leds)
    assert any("is not in this venue's LED map" in (led.rejected_reason or "") for led in fix.leds)


def test_a_frame_of_another_aspect_ratio_is_refused() -> None:
    square = np.zeros((500, 500), dtype=np.uint8)
    with pytest.raises(MeasurementRejected, match="aspect ratio"):
        locate_from_frame(square, SPEC, VENUE, None)


def test_a_zero_gravity_vector_is_refused() -> None:
    with pytest.raises(MeasurementRejected, match="imu.gravity"):
        locate_from_frame(_frame(5, (1.5, 1.6, 1.2), 0.0), SPEC, VENUE, ImuReading(gravity=(0.0, 0.0, 0.0)))


def test_a_paper_solver_fix_states_no_cramer_rao_bound() -> None:
    """Paper A's dual method has no noise model: its fix carries no covariance and no crlb_m."""
    fix = locate_from_frame(
        _frame(1, (1.9, 1.9, 1.0), 30.0), SPEC, VENUE, _imu(30.0), decoder="fwr", solver="dual"
    )
    assert fix.success, fix.no_fix_reason
    assert fix.crlb_m is None and fix.covariance_m2 is None
