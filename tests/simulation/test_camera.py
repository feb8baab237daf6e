"""Rolling-shutter frame simulator: geometry, stripes, sensor and ground truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.algorithms.beacons.waveform import BeaconWaveform, paper_a_waveform, tone_waveform
from app.algorithms.geometry import R_DEVICE_FRONT_CAMERA, R_world_device_from_attitude, project_points
from app.simulation.camera import (
    CameraModel,
    SimLed,
    SimOptions,
    hd_camera,
    paper_a_front_camera,
    simulate_frame,
)

#: a lamp that is always on: no stripes, so brightness centroids are unbiased by the beacon
ALWAYS_ON = BeaconWaveform(np.array([1]), 80e-6)
#: phone flat, screen up: the front camera looks straight up at the ceiling
R_LOOK_UP = R_world_device_from_attitude(0.0) @ R_DEVICE_FRONT_CAMERA
IDEAL = SimOptions.ideal()


def _centroid(
    image: np.ndarray, bbox: tuple[int, int, int, int], ambient_dn: float, margin: int = 8
) -> np.ndarray:
    """Background-subtracted brightness centroid (u, v) over the bbox grown by ``margin``."""
    u0, v0, w, h = bbox
    va, vb = max(0, v0 - margin), min(image.shape[0], v0 + h + margin)
    ua, ub = max(0, u0 - margin), min(image.shape[1], u0 + w + margin)
    sub = image[va:vb, ua:ub].astype(float) - ambient_dn
    vv, uu = np.mgrid[va:vb, ua:ub]
    return np.array([(sub * uu).sum() / sub.sum(), (sub * vv).sum() / sub.sum()])


def _polygon_centroid(poly: np.ndarray) -> np.ndarray:
    x, y = poly[:, 0], poly[:, 1]
    cross = x * np.roll(y, -1) - np.roll(x, -1) * y
    area = cross.sum() / 2
    return np.array([((x + np.roll(x, -1)) * cross).sum(), ((y + np.roll(y, -1)) * cross).sum()]) / (6 * area)


def _rim(led: SimLed, n: int = 720) -> np.ndarray:
    """Rim of a down-facing lamp (independent of the simulator's own rim code)."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    r = led.diameter_m / 2
    return led.position_world_m + r * np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1)


def _on_axis_point(R: np.ndarray, t: np.ndarray, z_m: float, offset_x_m: float = 0.0) -> np.ndarray:
    """Point at height z_m on the optical axis, nudged along the camera x axis."""
    axis = R[:, 2]
    return t + axis * (z_m - t[2]) / axis[2] + R[:, 0] * offset_x_m


# --------------------------------------------------------------------------------------- cameras


def test_camera_presets():
    a = paper_a_front_camera()
    # sensor orientation: 3264-px rows, 2448 rows (module docstring); 77° HFOV → f = 1632/tan 38.5°
    assert (a.width_px, a.height_px) == (3264, 2448)
    assert a.K[0, 0] == pytest.approx(1632 / math.tan(math.radians(38.5)), rel=1e-12)
    assert a.exposure_s == 100e-6 and 10e-6 <= a.row_time_s <= 20e-6
    hd = hd_camera()
    assert (hd.width_px, hd.height_px) == (1920, 1080)
    assert hd.K[0, 0] == pytest.approx(960 / math.tan(math.radians(32.5)), rel=1e-12)
    assert hd.row_time_s == 25e-6 and hd.exposure_s == 100e-6


def test_camera_validation():
    K = hd_camera().K
    with pytest.raises(ValueError, match="width_px"):
        CameraModel(0, 10, K)
    with pytest.raises(ValueError, match="K"):
        CameraModel(10, 10, np.eye(2))
    with pytest.raises(ValueError, match="distortion"):
        CameraModel(10, 10, K, np.zeros(3))
    with pytest.raises(ValueError, match="row_time_s"):
        CameraModel(10, 10, K, row_time_s=-1.0)


# ------------------------------------------------------------------------------------- geometry


@pytest.mark.parametrize(
    "options", [SimOptions.ideal(), SimOptions(led_peak_dn=200.0)], ids=["ideal", "noisy"]
)
def test_truth_centre_matches_brightness_centroid_head_on(options):
    cam = hd_camera()
    t = np.array([0.5, 0.5, 1.2])
    led = SimLed(1, np.array([0.8, 0.4, 2.65]), 0.2, ALWAYS_ON)
    frame = simulate_frame(cam, [led], R_LOOK_UP, t, options=options, rng=np.random.default_rng(11))
    truth = frame.leds[0]
    assert truth.visible and truth.fully_inside
    # head-on, a disc's image is a circle centred on the projected centre. 0.05 px: the 4× super-
    # sampled coverage edge error (measured ~0.01 px); read/shot noise over ~34 000 lamp pixels moves
    # the centroid by < 0.02 px (measured), so the same bound holds with noise
    centroid = _centroid(frame.image, truth.bbox, options.ambient_dn)
    np.testing.assert_allclose(centroid, truth.centre_px, atol=0.05)


@pytest.mark.parametrize("distortion", [np.zeros(5), np.array([-0.1, 0.02, 0.001, -0.001, 0.0])])
def test_tilted_camera_renders_the_projected_ellipse(distortion):
    hd = hd_camera()
    cam = CameraModel(hd.width_px, hd.height_px, hd.K, distortion, hd.row_time_s, hd.exposure_s)
    R = R_world_device_from_attitude(30.0, 25.0, -15.0) @ R_DEVICE_FRONT_CAMERA
    t = np.array([0.5, 0.5, 1.2])
    led = SimLed(1, _on_axis_point(R, t, 2.65, offset_x_m=0.3), 0.2, ALWAYS_ON)
    frame = simulate_frame(cam, [led], R, t, options=IDEAL, rng=np.random.default_rng(2))
    truth = frame.leds[0]
    rim_px, _ = project_points(_rim(led), R, t, cam.K, cam.distortion)
    # the lit region is the projected rim polygon: its area centroid (0.05 px, coverage edge error)
    centroid = _centroid(frame.image, truth.bbox, 10.0)
    np.testing.assert_allclose(centroid, _polygon_centroid(rim_px), atol=0.05)
    # the projected lamp centre is *not* the ellipse centroid under tilt (perspective bias of order
    # f·r²·tan(tilt)/Z² ≈ 2 px here); the truth must be the projection, as promised
    centre_px, _ = project_points(led.position_world_m[None], R, t, cam.K, cam.distortion)
    np.testing.assert_allclose(truth.centre_px, centre_px[0], atol=1e-9)
    assert 0.5 < np.linalg.norm(centroid - truth.centre_px) < 5.0
    # equal-area diameter (0.5 %: the simulator's 256-gon vs this 720-gon and the coverage raster)
    x, y = rim_px[:, 0], rim_px[:, 1]
    area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    assert truth.diameter_px == pytest.approx(2 * math.sqrt(area / math.pi), rel=5e-3)


@pytest.mark.parametrize("height_m", [0.6, 1.0, 1.5, 2.2])
def test_apparent_diameter_is_f_d_over_z(height_m):
    cam = hd_camera()
    t = np.array([1.0, 1.0, 2.65 - height_m])
    led = SimLed(3, np.array([1.0, 1.0, 2.65]), 0.2, ALWAYS_ON)
    frame = simulate_frame(cam, [led], R_LOOK_UP, t, options=IDEAL, rng=np.random.default_rng(0))
    truth = frame.leds[0]
    expected = cam.K[0, 0] * 0.2 / height_m
    # truth: a 256-gon inscribed in the circle loses area (2π/n)²/6 → 3e-5 in diameter; 1e-4 covers it
    assert truth.diameter_px == pytest.approx(expected, rel=1e-4)
    # image: pixels above half the lamp's contrast form a disc of the same area; ±1 px is the
    # boundary quantisation of the threshold count
    lit = (frame.image.astype(float) - 10.0) > 100.0
    assert 2 * math.sqrt(lit.sum() / math.pi) == pytest.approx(expected, abs=1.0)


def test_led_behind_the_camera_or_seen_from_behind_is_invisible():
    cam = hd_camera()
    t = np.array([1.0, 1.0, 1.2])
    below = SimLed(1, np.array([1.0, 1.0, 0.5]), 0.2, ALWAYS_ON)  # behind a camera looking up
    frame = simulate_frame(cam, [below], R_LOOK_UP, t, options=IDEAL, rng=np.random.default_rng(0))
    assert not frame.leds[0].visible and frame.leds[0].bbox is None
    assert frame.leds[0].depth_m < 0
    assert frame.image.max() == 10  # ideal background only
    # a down-facing lamp seen from above (camera looking down at it) shows its unlit back
    R_look_down = R_world_device_from_attitude(0.0) @ np.diag([1.0, -1.0, -1.0])
    above = SimLed(2, np.array([1.0, 1.0, 0.5]), 0.2, ALWAYS_ON)
    frame = simulate_frame(cam, [above], R_look_down, t, options=IDEAL, rng=np.random.default_rng(0))
    assert frame.leds[0].depth_m > 0 and not frame.leds[0].visible
    assert frame.image.max() == 10


def test_partly_outside_and_outside_the_image():
    cam = hd_camera()
    t = np.array([0.0, 0.0, 1.65])  # 1 m below the ceiling: lamp ≈ 302 px across
    f_px = cam.K[0, 0]
    # centre projected exactly onto the left image edge (u = −0.5) → half of it is inside
    x_edge = -(cam.K[0, 2] + 0.5) / f_px  # camera x runs towards venue −x for the front camera
    half = SimLed(1, np.array([-x_edge, 0.0, 2.65]), 0.2, ALWAYS_ON)
    gone = SimLed(2, np.array([5.0, 0.0, 2.65]), 0.2, ALWAYS_ON)
    frame = simulate_frame(cam, [half, gone], R_LOOK_UP, t, options=IDEAL, rng=np.random.default_rng(0))
    a, b = frame.leds
    assert a.centre_px[0] == pytest.approx(-0.5, abs=1e-6)
    assert a.visible and not a.fully_inside and a.bbox[0] == 0
    assert not b.visible and b.bbox is None
    assert len(frame.visible_leds) == 1


# --------------------------------------------------------------------------------------- stripes


@pytest.mark.parametrize("frequency_hz", [1_000.0, 2_000.0, 4_000.0])
def test_tone_stripe_period_in_rows(frequency_hz):
    cam = hd_camera()
    led = SimLed(1, np.array([0.0, 0.0, 1.0]), 0.2, tone_waveform(frequency_hz))
    frame = simulate_frame(cam, [led], R_LOOK_UP, np.zeros(3), options=IDEAL, rng=np.random.default_rng(4))
    truth = frame.leds[0]
    u = round(truth.centre_px[0])
    _u0, v0, _w, h = truth.bbox
    column = frame.image[v0 + 3 : v0 + h - 3, u].astype(float)
    mid = 0.5 * (column.max() + column.min())
    # rising crossings of the mid level, interpolated linearly between rows
    idx = np.nonzero((column[:-1] < mid) & (column[1:] >= mid))[0]
    crossings = idx + (mid - column[idx]) / (column[idx + 1] - column[idx])
    period_rows = np.diff(crossings).mean()
    expected = 1.0 / (frequency_hz * cam.row_time_s)  # docs/physics.md §1.1: 1/(f·t_row)
    # crossing interpolation on 8-bit codes is good to ~0.1 row per crossing; 1 % of ≥ 10 rows is ample
    assert period_rows == pytest.approx(expected, rel=1e-2)


def test_paper_a_stripes_follow_the_slot_pattern():
    # rows integrate the waveform at t = phase + v·t_row: reconstruct each row's expected level and
    # compare with the image column through the lamp centre (ideal sensor: exact up to rounding)
    cam = hd_camera()
    w = paper_a_waveform(0b10110010)
    led = SimLed(7, np.array([0.0, 0.0, 1.0]), 0.2, w, "manchester", 0b10110010)
    opts = SimOptions.ideal()
    frame = simulate_frame(cam, [led], R_LOOK_UP, np.zeros(3), options=opts, rng=np.random.default_rng(9))
    truth = frame.leds[0]
    u = round(truth.centre_px[0])
    _u0, v0, _width, h = truth.bbox
    rows = np.arange(v0 + 3, v0 + h - 3)
    t_rows = truth.phase_s + rows * cam.row_time_s
    expected = opts.ambient_dn + opts.led_peak_dn * w.mean_level(t_rows, t_rows + cam.exposure_s)
    # ±0.5 DN rounding, ±0.5 DN for the coverage of the centre column (fully covered there)
    np.testing.assert_allclose(frame.image[rows, u], expected, atol=1.0)
    # the header (5 slots × 80 µs / 25 µs = 16 rows) is the widest bright run at half contrast
    bright = frame.image[v0 : v0 + h, u].astype(float) > opts.ambient_dn + opts.led_peak_dn / 2
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], bright.astype(int), [0]]))))[::2]
    # the first data bit is 1 here, so the header run is 6 slots = 19.2 rows (Paper A note); ±1 row
    assert runs.max() == pytest.approx(6 * 80e-6 / cam.row_time_s, abs=1.0)


# ---------------------------------------------------------------------------------------- sensor


def test_background_noise_statistics():
    cam = hd_camera()
    opts = SimOptions()
    frame = simulate_frame(cam, [], R_LOOK_UP, np.zeros(3), options=opts, rng=np.random.default_rng(5))
    lam_e = opts.ambient_dn / opts.gain
    # Poisson–Gaussian (§1.6): σ_DN = gain·sqrt(λ + σ_r²), plus 1/12 DN² of 8-bit rounding
    sigma_dn = math.sqrt(opts.gain**2 * (lam_e + opts.read_noise_e**2) + 1 / 12)
    img = frame.image.astype(float)
    # 2 M samples: the mean is good to ~1e-3 DN and the std to ~0.1 %; 0.01 DN / 2 % leave margin for
    # the 2⁻¹⁶ resolution of the background table
    assert img.mean() == pytest.approx(opts.ambient_dn, abs=0.01)
    assert img.std() == pytest.approx(sigma_dn, rel=0.02)


def test_bloom_brightens_dark_stripes_next_to_saturated_ones():
    cam = hd_camera()
    led = SimLed(1, np.array([0.0, 0.0, 1.0]), 0.2, tone_waveform(2_000.0))
    base = {"noise": False, "optical_blur_sigma_px": 0.0, "led_peak_dn": 600.0, "ambient_dn": 10.0}
    dry_opts = SimOptions(bloom_spill_fraction=0.0, **base)
    wet_opts = SimOptions(bloom_spill_fraction=0.2, **base)
    dry = simulate_frame(cam, [led], R_LOOK_UP, np.zeros(3), options=dry_opts, rng=np.random.default_rng(1))
    wet = simulate_frame(cam, [led], R_LOOK_UP, np.zeros(3), options=wet_opts, rng=np.random.default_rng(1))
    truth = dry.leds[0]
    _u0, v0, _w, h = truth.bbox
    col_dry = dry.image[v0 : v0 + h, round(truth.centre_px[0])].astype(int)
    col_wet = wet.image[v0 : v0 + h, round(truth.centre_px[0])].astype(int)
    assert col_dry.max() == 255  # the on-stripes saturate (600 DN expected)
    # bloom only adds charge, and it does so in the unsaturated rows beside saturated ones
    assert np.all(col_wet >= col_dry)
    assert (col_wet - col_dry).max() > 10


def test_determinism_for_a_seed():
    cam = hd_camera()
    leds = [
        SimLed(i, np.array([0.3 * i, 0.1, 2.65]), 0.2, paper_a_waveform(i), "manchester", i) for i in range(3)
    ]
    t = np.array([0.3, 0.1, 1.2])
    opts = SimOptions(camera_angular_velocity_cam_rad_s=(0.2, 0.1, 0.0), jpeg_quality=90)
    a = simulate_frame(cam, leds, R_LOOK_UP, t, options=opts, rng=np.random.default_rng(123))
    b = simulate_frame(cam, leds, R_LOOK_UP, t, options=opts, rng=np.random.default_rng(123))
    c = simulate_frame(cam, leds, R_LOOK_UP, t, options=opts, rng=np.random.default_rng(124))
    np.testing.assert_array_equal(a.image, b.image)
    assert a.frame_start_s == b.frame_start_s
    assert [x.phase_s for x in a.leds] == [x.phase_s for x in b.leds]
    assert not np.array_equal(a.image, c.image)
    assert a.frame_start_s != c.frame_start_s


def test_jpeg_option():
    cam = hd_camera()
    led = SimLed(1, np.array([0.5, 0.5, 2.65]), 0.2, paper_a_waveform(5), "manchester", 5)
    t = np.array([0.5, 0.5, 1.2])
    raw = simulate_frame(cam, [led], R_LOOK_UP, t, options=SimOptions(), rng=np.random.default_rng(8))
    jpg_opts = SimOptions(jpeg_quality=75)
    jpg = simulate_frame(cam, [led], R_LOOK_UP, t, options=jpg_opts, rng=np.random.default_rng(8))
    assert jpg.image.dtype == np.uint8 and jpg.image.shape == raw.image.shape
    diff = np.abs(jpg.image.astype(int) - raw.image.astype(int))
    assert diff.max() > 0  # JPEG really ran
    # quality 75 keeps the frame close on average (measured ≈ 0.8 DN; 2 DN bound) and moves the lamp's
    # brightness centroid by well under a pixel
    assert diff.mean() < 2.0
    bbox = raw.leds[0].bbox
    np.testing.assert_allclose(_centroid(jpg.image, bbox, 20.0), _centroid(raw.image, bbox, 20.0), atol=0.3)
    with pytest.raises(ValueError, match="jpeg_quality"):
        SimOptions(jpeg_quality=0)


def test_camera_motion_skews_the_lamp():
    cam = hd_camera()
    led = SimLed(1, np.array([0.2, 0.5, 2.65]), 0.2, ALWAYS_ON)
    t = np.array([0.3, 0.3, 1.2])
    # a 0.5 rad/s turn about the camera y axis sweeps the image along u at ≈ f·ω ≈ 750 px/s
    opts = SimOptions.ideal(camera_angular_velocity_cam_rad_s=(0.0, 0.5, 0.0))
    frame = simulate_frame(cam, [led], R_LOOK_UP, t, options=opts, rng=np.random.default_rng(0))
    truth = frame.leds[0]
    tau_s = (truth.centre_px[1] - 0.5 * (cam.height_px - 1)) * cam.row_time_s
    shift = truth.rendered_centre_px - truth.centre_px
    # expected shift of the centre: du/dt·τ with du/dt ≈ −f·ω·(1 + x²) (pinhole); 10 %: the (1 + x²)
    # factor and the small dv/dt term are approximated here
    x = (truth.centre_px[0] - cam.K[0, 2]) / cam.K[0, 0]
    assert shift[0] == pytest.approx(-cam.K[0, 0] * 0.5 * (1 + x * x) * tau_s, rel=0.1)
    # the rendering follows the skewed truth: centroid within 0.1 px (coverage error + remap interpolation)
    np.testing.assert_allclose(_centroid(frame.image, truth.bbox, 10.0), truth.rendered_centre_px, atol=0.1)


def test_input_validation():
    cam = hd_camera()
    led = SimLed(1, np.array([0.0, 0.0, 2.65]), 0.2, ALWAYS_ON)
    with pytest.raises(ValueError, match="rng"):
        simulate_frame(cam, [led], R_LOOK_UP, np.zeros(3), rng=np.random.RandomState(0))
    with pytest.raises(ValueError, match="R_world_cam"):
        simulate_frame(cam, [led], 2 * np.eye(3), np.zeros(3), rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="t_world_cam"):
        simulate_frame(cam, [led], R_LOOK_UP, np.zeros(2), rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="diameter_m"):
        SimLed(1, np.zeros(3), 0.0, ALWAYS_ON)
    with pytest.raises(ValueError, match="optical_blur_sigma_px"):
        SimOptions(optical_blur_sigma_px=-1.0)
