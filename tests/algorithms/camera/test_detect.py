"""LED detection on simulated rolling-shutter frames (Paper A room: Ø 0.20 m lamps, 2.65 m ceiling)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from app.algorithms.beacons.waveform import paper_a_waveform
from app.algorithms.camera.detect import detect_leds, estimate_stripe_gap_px
from app.simulation.camera import SimLed, SimOptions, hd_camera, paper_a_front_camera, simulate_frame
from app.simulation.scenes import PAPER_A_CEILING_M, paper_a_room

CAMERA_UP = np.eye(3)  # camera z along venue +z: the phone lies flat, camera looking at the ceiling


def room_leds() -> list[SimLed]:
    return [
        SimLed(
            i + 1,
            np.array([l.x_m, l.y_m, l.z_m]),
            l.diameter_m,
            paper_a_waveform(l.beacon_value),
            "manchester",
            l.beacon_value,
        )
        for i, l in enumerate(paper_a_room().leds)
    ]


def one_led(beacon_id: int = 5) -> SimLed:
    return SimLed(
        beacon_id,
        np.array([1.484, 1.578, PAPER_A_CEILING_M]),
        0.20,
        paper_a_waveform(beacon_id),
        "manchester",
        beacon_id,
    )


def test_empty_frame_gives_no_blob() -> None:
    rng = np.random.default_rng(1)
    # a lamp-free frame: ambient and sensor noise only
    frame = simulate_frame(
        hd_camera(), [], CAMERA_UP, np.array([1.0, 1.0, 1.0]), options=SimOptions(), rng=rng
    )
    assert detect_leds(frame.image) == []
    assert detect_leds(np.zeros((480, 640), np.uint8)) == []


@pytest.mark.parametrize("distance_m", [0.5, 1.0, 2.0])
def test_single_led_centre_and_diameter(distance_m: float) -> None:
    rng = np.random.default_rng(int(distance_m * 100))
    cam = paper_a_front_camera()
    for _ in range(3):
        offset = rng.uniform(-0.15, 0.15, 2)
        t = np.array([1.484 + offset[0], 1.578 + offset[1], PAPER_A_CEILING_M - distance_m])
        frame = simulate_frame(cam, [one_led()], CAMERA_UP, t, options=SimOptions(), rng=rng)
        truth = frame.leds[0]
        assert truth.fully_inside
        blobs = detect_leds(frame.image)
        assert len(blobs) == 1
        b = blobs[0]
        # sub-pixel: the filled region is symmetric about the true centre up to the 1-row cap a dark
        # stripe may cut off at the disc's top or bottom (→ ≤ ~0.5 px bias); 1 px leaves margin
        assert abs(b.weighted_centre_u_px - truth.centre_px[0]) < 1.0
        assert abs(b.weighted_centre_v_px - truth.centre_px[1]) < 1.0
        assert abs(b.centre_u_px - truth.centre_px[0]) < 1.0
        # diameter: an ellipse through the lit rows' edges at the rim level (background + 12 DN). On a
        # flat lamp ~280 DN above the background blurred by σ = 1 px that level is crossed Φ⁻¹(1 − 12/280)
        # ≈ 1.7 σ outside the true edge, so the diameter reads ~3.4 px large; allow 0–2 × 2.5 σ (+1 px)
        assert truth.diameter_px - 1.0 <= b.diameter_px <= truth.diameter_px + 2 * 2.5 + 1.0
        # a flat-on disc: Paper B's α close to 1 (> 0.9 allows the digitised hull)
        assert 0.9 < b.circularity <= 1.0
        assert b.mask.shape == b.sub_image.shape and b.mask.any()


def test_several_leds_in_paper_a_room() -> None:
    rng = np.random.default_rng(7)
    cam = paper_a_front_camera()
    # 2.0 m under the ceiling between LEDs 5 and 6: several lamps in view
    frame = simulate_frame(
        cam,
        room_leds(),
        CAMERA_UP,
        np.array([1.9, 1.4, PAPER_A_CEILING_M - 2.0]),
        options=SimOptions(),
        rng=rng,
    )
    inside = [t for t in frame.leds if t.fully_inside]
    assert len(inside) >= 2
    blobs = detect_leds(frame.image)
    assert len(blobs) == len([t for t in frame.leds if t.visible])
    for t in inside:
        d = [
            np.hypot(b.weighted_centre_u_px - t.centre_px[0], b.weighted_centre_v_px - t.centre_px[1])
            for b in blobs
        ]
        assert min(d) < 1.0  # every fully visible lamp is found within a pixel (see test above)


def test_motion_blurred_led_is_found() -> None:
    rng = np.random.default_rng(3)
    opts = SimOptions(
        motion_blur_px=10.0, motion_blur_angle_deg=30.0, camera_velocity_world_m_s=(0.5, 0.2, 0.0)
    )
    frame = simulate_frame(
        paper_a_front_camera(), [one_led()], CAMERA_UP, np.array([1.5, 1.5, 1.4]), options=opts, rng=rng
    )
    blobs = detect_leds(frame.image)
    assert len(blobs) == 1
    truth = frame.leds[0]
    # the blur smears the disc by 10 px along 30°: its centre stays within a few pixels of the rendered one
    assert (
        np.hypot(
            blobs[0].weighted_centre_u_px - truth.rendered_centre_px[0],
            blobs[0].weighted_centre_v_px - truth.rendered_centre_px[1],
        )
        < 3.0
    )


def test_bgr_input_and_non_led_rejection() -> None:
    rng = np.random.default_rng(4)
    frame = simulate_frame(
        hd_camera(), [one_led()], CAMERA_UP, np.array([1.5, 1.5, 1.2]), options=SimOptions(), rng=rng
    )
    img = frame.image.copy()
    img[50:60, 100:700] = 250  # a long bright bar (a tube light's edge): α ≈ 0.06 → rejected
    grey_blobs = detect_leds(img)
    bgr_blobs = detect_leds(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    assert len(grey_blobs) == 1 and len(bgr_blobs) == 1
    assert bgr_blobs[0].centre_u_px == pytest.approx(grey_blobs[0].centre_u_px, abs=1e-6)


def test_stripe_gap_estimate() -> None:
    b = np.zeros((100, 50), bool)
    for v in range(10, 90, 10):
        b[v : v + 6, 5:45] = True  # bright 6 rows, dark 4 rows
    assert estimate_stripe_gap_px(b) == 4


def test_malformed_input_raises() -> None:
    with pytest.raises(ValueError, match="image"):
        detect_leds(np.zeros((10, 10, 4), np.uint8))
    with pytest.raises(ValueError, match="max_leds"):
        detect_leds(np.zeros((10, 10), np.uint8), max_leds=0)


def test_textured_ceiling_without_lamps_gives_no_blob_and_no_error() -> None:
    """Regression: small blobs whose convex hull has < 5 corners used to crash cv2.fitEllipse."""
    rng = np.random.default_rng(31)
    texture = np.clip(rng.normal(40, 12, size=(135, 240)), 0, 255).astype(np.uint8)
    frame = cv2.resize(texture, (1920, 1080), interpolation=cv2.INTER_LINEAR)
    assert detect_leds(frame) == []
