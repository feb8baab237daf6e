"""Stereo-pair simulator: rig geometry, disparity, visibility, the shared clock and reproducibility."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from app.algorithms.geometry import R_DEVICE_FRONT_CAMERA
from app.algorithms.stereo.rig import paper_b_rig
from app.simulation.camera import SimLed, SimOptions, realistic_options
from app.simulation.scenes import paper_b_corridor, scene_leds
from app.simulation.stereo import (
    PAPER_B_RIG_HEIGHT_M,
    StereoPose,
    paper_b_pair_leds,
    simulate_stereo_pair,
    stereo_cameras,
)

RIG = paper_b_rig()
F_PX = RIG.left.fx_px  # 640 / tan 35° ≈ 914 px (docs/physics.md §4, Paper B)
BASELINE_M = 0.170
#: Paper B's grid test: under the pair's centre (1.5, 1.25), the lights 2.6 m above the rig
GRID_POSE = StereoPose(np.array([1.5, 1.25, PAPER_B_RIG_HEIGHT_M]))


def _brightest_blob_centroid(image: np.ndarray, ambient_dn: float) -> np.ndarray:
    """Background-subtracted brightness centroid (u, v) of the brightest blob of the image.

    The beacon's dark stripes (≤ 6.4 rows off for Manchester ids 1, 2 at 25 µs/row) split a lamp into
    bars; a 15-row vertical closing joins them into one blob.
    """
    mask = (image.astype(float) > ambient_dn + 40.0).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((15, 1), np.uint8))
    n, labels = cv2.connectedComponents(mask, connectivity=8)
    weight = np.clip(image.astype(float) - ambient_dn, 0.0, None)
    totals = [float(weight[labels == k].sum()) for k in range(1, n)]
    assert totals, "no blob in the image"
    vv, uu = np.nonzero(labels == 1 + int(np.argmax(totals)))
    w = weight[vv, uu]
    return np.array([(w * uu).sum() / w.sum(), (w * vv).sum() / w.sum()])


# ------------------------------------------------------------------------------------------ geometry


def test_paper_b_pair_leds_are_the_corridors_first_pair():
    leds = paper_b_pair_leds()
    corridor, _ = scene_leds(paper_b_corridor())
    assert [led.led_id for led in leds] == [1, 2]
    a, b = (led.position_world_m for led in leds)
    # Paper B: Ø 7 cm downlights in pairs 0.6 m apart, ceiling 3.1 m; the rig 2.6 m below them
    assert np.linalg.norm(a - b) == pytest.approx(0.6, abs=1e-9)
    assert a[2] == b[2] == 3.1 and 3.1 - PAPER_B_RIG_HEIGHT_M == pytest.approx(2.6, abs=1e-12)
    assert all(led.diameter_m == 0.07 and led.beacon_scheme == "manchester" for led in leds)
    assert [led.beacon_value for led in leds] == [1, 2]
    for led, scene_led in zip(leds, corridor[:2], strict=True):
        np.testing.assert_array_equal(led.position_world_m, scene_led.position_world_m)
        assert led.waveform == scene_led.waveform


def test_pose_geometry():
    # level rig, heading 0: R_world_imu = I, so R_world_rig is the front-camera mounting (optical axis up)
    np.testing.assert_allclose(GRID_POSE.R_world_rig(RIG), R_DEVICE_FRONT_CAMERA, atol=1e-15)
    pose = StereoPose(np.array([2.0, 1.0, 0.7]), heading_deg=30.0, pitch_deg=6.0, roll_deg=-4.0)
    R = pose.R_world_rig(RIG)
    np.testing.assert_allclose(R, pose.R_world_imu @ RIG.R_imu_rig, atol=1e-15)
    np.testing.assert_allclose(pose.attitude.R_world_device(), pose.R_world_imu, atol=1e-15)
    c_left, c_right = pose.camera_centres_world_m(RIG)
    # the reference point is the baseline midpoint; the right camera sits B along the rig's +x
    np.testing.assert_allclose(0.5 * (c_left + c_right), pose.position_m, atol=1e-15)
    np.testing.assert_allclose(c_right - c_left, BASELINE_M * R[:, 0], atol=1e-15)
    R_left, R_right = pose.camera_rotations(RIG)
    np.testing.assert_allclose(R_left, R, atol=0)
    np.testing.assert_allclose(R_right, R @ RIG.R_right_left.T, atol=0)
    # l = R_world_rigᵀ (p − c_mid) and back
    p = np.array([[1.2, 1.25, 3.1], [1.8, 1.25, 3.1]])
    np.testing.assert_allclose(pose.position_m + pose.to_rig(RIG, p) @ R.T, p, atol=1e-14)
    with pytest.raises(ValueError, match="position_m"):
        StereoPose(np.array([0.0, math.nan, 1.0]))
    with pytest.raises(ValueError, match="pitch_deg"):
        StereoPose(np.zeros(3), pitch_deg=math.inf)


def test_stereo_cameras_carry_the_rig_intrinsics():
    left, right = stereo_cameras(RIG, row_time_s=30e-6, exposure_s=60e-6)
    for cam, intr in ((left, RIG.left), (right, RIG.right)):
        assert (cam.width_px, cam.height_px) == (intr.width_px, intr.height_px) == (1280, 720)
        np.testing.assert_array_equal(cam.K, intr.K)
        np.testing.assert_array_equal(cam.distortion, intr.distortion)
        assert (cam.row_time_s, cam.exposure_s) == (30e-6, 60e-6)


# ------------------------------------------------------------------------------------------ disparity


@pytest.mark.parametrize(
    ("position_m", "pitch_deg", "roll_deg"),
    [((1.5, 1.25, PAPER_B_RIG_HEIGHT_M), 0.0, 0.0), ((1.45, 1.2, 1.3), 8.0, -5.0)],
    ids=["grid-2.6m-level", "1.8m-tilted"],
)
def test_disparity_is_f_B_over_Z(position_m, pitch_deg, roll_deg):
    pose = StereoPose(np.array(position_m), heading_deg=20.0, pitch_deg=pitch_deg, roll_deg=roll_deg)
    leds = paper_b_pair_leds()
    pair = simulate_stereo_pair(RIG, leds, pose, rng=np.random.default_rng(11))
    assert pair.led_ids == (1, 2)
    for truth in pair.truth:
        led = leds[truth.index]
        assert truth.led_id == led.led_id
        np.testing.assert_allclose(truth.l_rig_m, pose.to_rig(RIG, led.position_world_m)[0], atol=1e-15)
        # a parallel, undistorted rig: same row in both images, disparity f·B/Z with Z the rig-frame depth
        # (exact up to float round-off)
        Z = truth.depth_left_m
        assert truth.disparity_px == pytest.approx(F_PX * BASELINE_M / Z, abs=1e-9)
        assert truth.centre_left_px[1] == pytest.approx(truth.centre_right_px[1], abs=1e-9)
        # the rig model's projection is what each frame reports for a static rig
        np.testing.assert_allclose(truth.centre_left_px, truth.left.centre_px, atol=1e-9)
        np.testing.assert_allclose(truth.centre_right_px, truth.right.centre_px, atol=1e-9)
        assert truth.left.depth_m == pytest.approx(Z, abs=1e-12)
        assert truth.right.depth_m == pytest.approx(Z, abs=1e-12)  # parallel cameras: same depth
    # level at the grid point: l = (±0.3, 0, 2.6) m, disparity 914·0.17/2.6 ≈ 59.8 px
    if pitch_deg == 0.0 and roll_deg == 0.0:
        for truth in pair.truth:
            assert truth.depth_left_m == pytest.approx(2.6, abs=1e-12)
            assert abs(truth.l_rig_m[0]) ** 2 + truth.l_rig_m[1] ** 2 == pytest.approx(0.09, abs=1e-12)


@pytest.mark.parametrize("height_m", [PAPER_B_RIG_HEIGHT_M, 1.6], ids=["Z2.6m", "Z1.5m"])
def test_brightest_blob_disparity_in_the_images(height_m):
    # one lamp (D1) and SimOptions() (blur σ 1 px, saturating 300 DN peak, bloom, shot and read noise)
    led = paper_b_pair_leds()[0]
    pose = StereoPose(np.array([1.3, 1.2, height_m]), heading_deg=0.0)
    pair = simulate_stereo_pair(RIG, [led], pose, rng=np.random.default_rng(3))
    (truth,) = pair.truth
    centroid_left = _brightest_blob_centroid(pair.left.image, pair.left.options.ambient_dn)
    centroid_right = _brightest_blob_centroid(pair.right.image, pair.right.options.ambient_dn)
    Z = led.position_world_m[2] - height_m
    expected_px = F_PX * BASELINE_M / Z
    # the blob is the lamp: a saturated 25–43 px disc; the stripes weight whole rows, so only u is
    # unbiased. Its u-centroid sits within 0.05 px of the true centre (measured over seeds 0–4 at both
    # depths: noise averaged over ~500–1400 pixels, the threshold cutting the blurred rim at different
    # sub-pixel phases in the two images); 0.25 px per image and 0.5 px on the disparity are 5–10× that
    # and well inside the ~1 px a stereo pipeline needs (docs/physics.md §4: σ_d ≈ 0.2–0.8 px)
    assert centroid_left[0] == pytest.approx(truth.centre_left_px[0], abs=0.25)
    assert centroid_right[0] == pytest.approx(truth.centre_right_px[0], abs=0.25)
    assert centroid_left[0] - centroid_right[0] == pytest.approx(expected_px, abs=0.5)
    # synchronised cameras see the same stripes in the same rows (the lamp is on the same row in both),
    # so the stripe-weighted v-centroids agree too (measured ≤ 0.03 px), though both are biased by up to
    # ~2 px from the centre row by the stripe pattern
    assert centroid_left[1] == pytest.approx(centroid_right[1], abs=0.25)
    assert abs(centroid_left[1] - truth.centre_left_px[1]) < 0.25 * truth.left.diameter_px


# ------------------------------------------------------------------------------------------ visibility


@pytest.mark.parametrize("seen_by", ["right", "left"])
def test_lamp_outside_one_view_is_not_in_truth(seen_by):
    leds = paper_b_pair_leds()
    W = RIG.left.width_px
    Z = 2.6
    # level rig, heading 0: rig x = −venue x, so D1 (smaller venue x) is the pair's right lamp in the
    # images. Put D1 40 px beyond the left image's right edge (seen only by the right camera, whose image
    # is shifted by −f·B/Z ≈ −60 px), or D2 40 px left of the right image's left edge (seen only by the
    # left camera); the other lamp is 0.6 m (≈ 211 px) nearer the image centre, in both views
    target, other = (leds[0], leds[1]) if seen_by == "right" else (leds[1], leds[0])
    p = target.position_world_m
    u_target = W + 40.0 if seen_by == "right" else -40.0 + F_PX * BASELINE_M / Z
    x_rig = (u_target - RIG.left.cx_px) * Z / F_PX
    c_left_x = p[0] + x_rig
    pose = StereoPose(np.array([c_left_x - 0.5 * BASELINE_M, p[1], p[2] - Z]))
    px_left, px_right = RIG.project(RIG.midpoint_rig_m + pose.to_rig(RIG, p))
    radius_px = 0.5 * F_PX * 0.07 / Z  # ≈ 12 px: 40 px from the edge is clear of blur and bloom too
    inside = [(-0.5 < px[0, 0] < W - 0.5) for px in (px_left, px_right)]
    assert inside == ([False, True] if seen_by == "right" else [True, False])
    assert min(abs(px[0, 0] - edge) for px in (px_left, px_right) for edge in (-0.5, W - 0.5)) > radius_px
    pair = simulate_stereo_pair(RIG, leds, pose, rng=np.random.default_rng(5))
    assert pair.led_ids == (other.led_id,)
    with pytest.raises(ValueError, match="not visible in both"):
        pair.truth_for(target.led_id)
    assert pair.left.truth(target.led_id).visible is (seen_by == "left")
    assert pair.right.truth(target.led_id).visible is (seen_by == "right")
    # the frame that sees the lamp does show it: bright pixels in its box
    frame = pair.right if seen_by == "right" else pair.left
    u0, v0, w, h = frame.truth(target.led_id).bbox
    assert frame.image[v0 : v0 + h, u0 : u0 + w].max() >= 200


# ------------------------------------------------------------------------------------------ clock, seeds


def test_same_seed_gives_identical_pairs():
    leds = paper_b_pair_leds()
    a = simulate_stereo_pair(RIG, leds, GRID_POSE, rng=np.random.default_rng(21))
    b = simulate_stereo_pair(RIG, leds, GRID_POSE, rng=np.random.default_rng(21))
    c = simulate_stereo_pair(RIG, leds, GRID_POSE, rng=np.random.default_rng(22))
    np.testing.assert_array_equal(a.left.image, b.left.image)
    np.testing.assert_array_equal(a.right.image, b.right.image)
    assert a.left.frame_start_s == b.left.frame_start_s and a.right.frame_start_s == b.right.frame_start_s
    for ta, tb in zip(a.truth, b.truth, strict=True):
        assert ta.led_id == tb.led_id and ta.right.phase_s == tb.right.phase_s
        np.testing.assert_array_equal(ta.centre_right_px, tb.centre_right_px)
    # another seed: other noise and phases (the two views of a pair never share their noise either)
    assert not np.array_equal(a.left.image, c.left.image)
    assert a.left.leds[0].phase_s != c.left.leds[0].phase_s


def _row_levels_dn(frame, led: SimLed) -> tuple[np.ndarray, np.ndarray]:
    """Centre-column codes of a lamp's inner rows and the ideal model's prediction from its truth phase.

    Without blur or noise a fully covered pixel of row v reads ambient + peak·mean level over
    [phase + v·t_row, phase + v·t_row + T_exp] (docs/physics.md §1.1), rounded to the nearest code.
    """
    truth = frame.truth(led.led_id)
    u_c, v_c = np.rint(truth.centre_px).astype(int)
    half = int(0.5 * truth.diameter_px) - 2  # rows whose centre-column pixel is fully inside the disc
    rows = np.arange(v_c - half, v_c + half + 1)
    cam, opts = frame.camera, frame.options
    t0 = truth.phase_s + rows * cam.row_time_s
    expected = np.rint(opts.ambient_dn + opts.led_peak_dn * led.waveform.mean_level(t0, t0 + cam.exposure_s))
    return frame.image[rows, u_c].astype(float), expected


def test_time_skew_moves_nothing_for_a_static_rig_but_shifts_the_stripes():
    leds = paper_b_pair_leds()
    opts = SimOptions.ideal()  # exact codes: checks the reported phases against the stripes themselves
    skew_s = 0.37e-3  # ≈ 15 rows of 25 µs, a fifth of the 1.76 ms beacon period
    sync = simulate_stereo_pair(RIG, leds, GRID_POSE, options=opts, rng=np.random.default_rng(8))
    skewed = simulate_stereo_pair(
        RIG, leds, GRID_POSE, options=opts, rng=np.random.default_rng(8), time_skew_s=skew_s
    )
    assert sync.time_skew_s == 0.0 and skewed.time_skew_s == skew_s
    # static rig: the camera poses and every geometric truth are those of the synchronised pair
    for a, b in ((sync.left, skewed.left), (sync.right, skewed.right)):
        np.testing.assert_array_equal(a.R_world_cam, b.R_world_cam)
        np.testing.assert_array_equal(a.t_world_cam, b.t_world_cam)
    assert sync.led_ids == skewed.led_ids == (1, 2)
    for ta, tb in zip(sync.truth, skewed.truth, strict=True):
        np.testing.assert_array_equal(ta.l_rig_m, tb.l_rig_m)
        np.testing.assert_array_equal(ta.centre_left_px, tb.centre_left_px)
        np.testing.assert_array_equal(ta.centre_right_px, tb.centre_right_px)
        assert ta.right.bbox == tb.right.bbox
    np.testing.assert_array_equal(sync.left.image, skewed.left.image)  # same draws for the left frame
    for pair, skew in ((sync, 0.0), (skewed, skew_s)):
        # one clock: the right frame starts `skew` after the left, each lamp's phase advances by as much
        # (float round-off of sums of ~1 s numbers: 1e-12 s)
        assert pair.right.frame_start_s - pair.left.frame_start_s == pytest.approx(skew, abs=1e-12)
        for lt, rt in zip(pair.left.leds, pair.right.leds, strict=True):
            assert rt.phase_s - lt.phase_s == pytest.approx(skew, abs=1e-12)
        # and the stripes in both images are those of the real waveform at the reported phase (rounding
        # to the nearest code: the prediction matches exactly, ±1 only for a level on a .5 boundary)
        for frame in (pair.left, pair.right):
            for led in leds:
                seen, expected = _row_levels_dn(frame, led)
                assert np.max(np.abs(seen - expected)) <= 1.0
    # synchronised: the same stripes on the same rows in both images; skewed: the right's differ
    for led in leds:
        left_rows, _ = _row_levels_dn(sync.left, led)
        right_rows, _ = _row_levels_dn(sync.right, led)
        np.testing.assert_array_equal(left_rows, right_rows)
        skewed_rows, _ = _row_levels_dn(skewed.right, led)
        assert np.max(np.abs(skewed_rows - left_rows)) > 100.0  # a whole on/off swing of the 200 DN peak


def test_a_moving_rig_with_skew_moves_the_right_camera():
    leds = paper_b_pair_leds()
    v_world = np.array([0.8, -0.3, 0.0])  # m/s, a walking-speed robot
    opts = SimOptions(camera_velocity_world_m_s=tuple(v_world))
    skew_s = 4e-3
    pair = simulate_stereo_pair(
        RIG, leds, GRID_POSE, options=opts, rng=np.random.default_rng(2), time_skew_s=skew_s
    )
    c_left, c_right = GRID_POSE.camera_centres_world_m(RIG)
    # pure translation: each camera moves with the rig; the right one is rendered skew_s later
    np.testing.assert_allclose(pair.left.t_world_cam, c_left, atol=1e-15)
    np.testing.assert_allclose(pair.right.t_world_cam, c_right + v_world * skew_s, atol=1e-15)
    np.testing.assert_allclose(pair.right.R_world_cam, pair.left.R_world_cam, atol=1e-15)
    for frame in (pair.left, pair.right):
        np.testing.assert_allclose(frame.options.camera_velocity_world_m_s, v_world, atol=1e-15)
    # the stereo truth stays the geometry at the pose; the right frame saw the lamps ~f·v·skew/Z ≈ 1.1 px away
    for truth in pair.truth:
        shift_px = np.linalg.norm(truth.right.centre_px - truth.centre_right_px)
        assert shift_px == pytest.approx(F_PX * np.linalg.norm(v_world) * skew_s / 2.6, rel=1e-6)
    # a turning rig: the right camera's rate is R_right_left·ω (= ω for the parallel rig); its centre moves
    # at v + ω_world × (c − c_mid)
    w_rig = np.array([0.0, 0.0, 0.5])  # rad/s about the optical axis
    turning = simulate_stereo_pair(
        RIG, leds, GRID_POSE, options=SimOptions(camera_angular_velocity_cam_rad_s=tuple(w_rig)),
        rng=np.random.default_rng(2),
    )  # fmt: skip
    R = GRID_POSE.R_world_rig(RIG)
    for frame, c in ((turning.left, c_left), (turning.right, c_right)):
        np.testing.assert_allclose(frame.options.camera_angular_velocity_cam_rad_s, w_rig, atol=1e-15)
        expected_v = np.cross(R @ w_rig, c - GRID_POSE.position_m)
        np.testing.assert_allclose(frame.options.camera_velocity_world_m_s, expected_v, atol=1e-15)


# ------------------------------------------------------------------------------------------ realism


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_realistic_options_render(seed):
    rng = np.random.default_rng(seed)
    opts = realistic_options(rng)
    pose = StereoPose(
        np.array([1.45, 1.3, PAPER_B_RIG_HEIGHT_M]), heading_deg=12.0, pitch_deg=3.0, roll_deg=-2.0
    )
    pair = simulate_stereo_pair(RIG, paper_b_pair_leds(), pose, options=opts, rng=rng)
    assert pair.led_ids == (1, 2)
    for frame in (pair.left, pair.right):
        assert frame.image.shape == (720, 1280) and frame.image.dtype == np.uint8
        assert frame.options is opts
        background = float(np.median(frame.image))
        for truth in frame.leds:
            u0, v0, w, h = truth.bbox
            # the lamp (peak ≥ 200 DN before the tone curve) stands out of the ambient (≤ 40 DN)
            assert float(frame.image[v0 : v0 + h, u0 : u0 + w].max()) > background + 80.0


def test_validation():
    leds = paper_b_pair_leds()
    rng = np.random.default_rng(0)
    small = paper_b_rig(640, 360)
    left_small, _ = stereo_cameras(small)
    with pytest.raises(ValueError, match="left_camera"):
        simulate_stereo_pair(RIG, leds, GRID_POSE, rng=rng, left_camera=left_small)
    with pytest.raises(ValueError, match="rng"):
        simulate_stereo_pair(RIG, leds, GRID_POSE, rng=0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="pose"):
        simulate_stereo_pair(RIG, leds, np.zeros(3), rng=rng)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="time_skew_s"):
        simulate_stereo_pair(RIG, leds, GRID_POSE, rng=rng, time_skew_s=math.nan)
    with pytest.raises(ValueError, match="leds"):
        simulate_stereo_pair(RIG, [object()], GRID_POSE, rng=rng)  # type: ignore[list-item]
