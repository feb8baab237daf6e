"""Real-phone realism of the frame simulator: lamp profiles, emission falloff, ISP, vignetting, presets."""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import cv2
import numpy as np
import pytest
from scipy import stats

from app.algorithms.beacons.waveform import BeaconWaveform, paper_a_waveform
from app.algorithms.geometry import R_DEVICE_FRONT_CAMERA, R_world_device_from_attitude
from app.simulation.camera import (
    CameraModel,
    SimLed,
    SimOptions,
    hd_camera,
    phone_main_camera_41mp,
    realistic_camera,
    realistic_options,
    simulate_frame,
)

#: a lamp that is always on: no stripes, so the luminance map is seen directly
ALWAYS_ON = BeaconWaveform(np.array([1]), 80e-6)
#: phone flat, screen up: the front camera looks straight up at the ceiling
R_LOOK_UP = R_world_device_from_attitude(0.0) @ R_DEVICE_FRONT_CAMERA
#: every option added for realism, at its neutral value
NEUTRAL: dict[str, Any] = {
    "lamp_profile": "flat",
    "diffuser_edge_level": 0.04,
    "diffuser_exponent": 1.5,
    "halo_level": 0.15,
    "halo_width_fraction": 0.35,
    "emission_order": 0.0,
    "brightness_gradient": 0.0,
    "tone_curve": "linear",
    "gamma": 2.2,
    "sharpen_amount": 0.0,
    "sharpen_sigma_px": 1.0,
    "vignetting": 0.0,
    "black_level_dn": 0.0,
}


def _srgb(x_dn: np.ndarray | float) -> np.ndarray:
    """IEC 61966-2-1 on the 0–255 scale (independent float64 implementation)."""
    lin = np.clip(np.asarray(x_dn, dtype=float) / 255.0, 0.0, 1.0)
    return 255.0 * np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)


def _gamma(x_dn: np.ndarray | float, gamma: float) -> np.ndarray:
    return 255.0 * (np.clip(np.asarray(x_dn, dtype=float) / 255.0, 0.0, 1.0)) ** (1.0 / gamma)


def _disc_rho(
    led: SimLed, cam: CameraModel, R: np.ndarray, t: np.ndarray, uu: np.ndarray, vv: np.ndarray
) -> np.ndarray:
    """ρ = r/R of the disc point each pixel sees: undistort, cast the ray, intersect the lamp plane."""
    pts = np.stack([uu.ravel(), vv.ravel()], axis=1).astype(np.float64).reshape(-1, 1, 2)
    xy = cv2.undistortPoints(pts, cam.K, cam.distortion).reshape(-1, 2)
    rays = np.column_stack([xy, np.ones(len(xy))]) @ R.T  # venue-frame directions
    n = led.facing_world
    s = ((led.position_world_m - t) @ n) / (rays @ n)
    hit = t + s[:, None] * rays
    return (np.linalg.norm(hit - led.position_world_m, axis=1) / (0.5 * led.diameter_m)).reshape(uu.shape)


def _truths(frame) -> list[tuple]:
    """The geometric and timing truth of every lamp (NaN-safe with np.testing.assert_equal)."""
    return [(x.visible, x.bbox, x.phase_s, x.diameter_px, tuple(x.centre_px)) for x in frame.leds]


def _diffuser(rho: np.ndarray, edge: float, p: float) -> np.ndarray:
    return edge + (1 - edge) * np.clip(1 - rho**2, 0, None) ** p


# ------------------------------------------------------------------------------------- neutrality


@pytest.mark.parametrize("case", ["default", "moving_jpeg_tilted"])
def test_new_options_at_neutral_values_reproduce_the_default_frame(case):
    hd = hd_camera()
    cam, R, default = hd, R_LOOK_UP, SimOptions()
    if case == "moving_jpeg_tilted":
        cam = dataclasses.replace(hd, distortion=np.array([-0.1, 0.02, 0.001, -0.001, 0.0]))
        R = R_world_device_from_attitude(20.0, 10.0, -15.0) @ R_DEVICE_FRONT_CAMERA
        default = SimOptions(
            camera_angular_velocity_cam_rad_s=(0.2, 0.1, 0.0), jpeg_quality=90, led_peak_dn=700.0
        )
    leds = [
        SimLed(i, np.array([0.4 * (i % 3) - 0.2, 0.35 * (i // 3) - 0.3, 2.65]), 0.2, paper_a_waveform(i + 3))
        for i in range(6)
    ]
    t = np.array([0.0, 0.1, 1.2])
    explicit = dataclasses.replace(default, **NEUTRAL)
    assert not default.profile_active and not default.isp_active
    rng_a, rng_b = np.random.default_rng(42), np.random.default_rng(42)
    a = simulate_frame(cam, leds, R, t, options=default, rng=rng_a)
    b = simulate_frame(cam, leds, R, t, options=explicit, rng=rng_b)
    # bit-for-bit: same image, same truths, and the generators consumed exactly the same draws
    np.testing.assert_array_equal(a.image, b.image)
    np.testing.assert_equal(_truths(a), _truths(b))
    assert rng_a.bit_generator.state == rng_b.bit_generator.state
    assert sum(x.visible for x in a.leds) >= 4


def test_new_features_draw_after_the_frame_timing():
    # the gradient direction is the only new random draw; it comes after the frame start and phases,
    # so turning any realism feature on leaves the timing truth of the same seed unchanged
    cam = hd_camera()
    leds = [SimLed(i, np.array([0.3 * i, 0.0, 2.65]), 0.2, paper_a_waveform(i + 1)) for i in range(3)]
    t = np.array([0.3, 0.0, 1.2])
    ref = simulate_frame(cam, leds, R_LOOK_UP, t, rng=np.random.default_rng(3))
    for opts in (
        SimOptions(brightness_gradient=0.2),
        SimOptions(lamp_profile="halo", tone_curve="srgb", vignetting=0.2, sharpen_amount=0.5),
    ):
        other = simulate_frame(cam, leds, R_LOOK_UP, t, options=opts, rng=np.random.default_rng(3))
        assert other.frame_start_s == ref.frame_start_s
        assert [x.phase_s for x in other.leds] == [x.phase_s for x in ref.leds]
        # truths stay geometric (the rim's projection), whatever the luminance model
        np.testing.assert_equal(_truths(other), _truths(ref))
        assert not np.array_equal(other.image, ref.image)


# ---------------------------------------------------------------------------------- lamp profiles


def test_diffuser_profile_follows_the_radial_law():
    cam = hd_camera()
    t = np.array([0.5, 0.5, 1.2])
    led = SimLed(1, np.array([0.8, 0.4, 2.65]), 0.2, ALWAYS_ON)
    opts = SimOptions.ideal(lamp_profile="diffuser")
    frame = simulate_frame(cam, [led], R_LOOK_UP, t, options=opts, rng=np.random.default_rng(1))
    truth = frame.leds[0]
    assert truth.bbox is not None
    u0, v0, w, h = truth.bbox
    vv, uu = np.mgrid[v0 : v0 + h, u0 : u0 + w]
    rho = _disc_rho(led, cam, R_LOOK_UP, t, uu.astype(float), vv.astype(float))
    inside = rho < 1 - 1.5 / (0.5 * truth.diameter_px)  # pixels fully covered by the disc
    expected = 10.0 + 200.0 * _diffuser(rho, 0.04, 1.5)
    got = frame.image[v0 : v0 + h, u0 : u0 + w].astype(float)
    # ±0.5 DN rounding; the profile is evaluated at the pixel centre, whose ρ is the true ray's to
    # 1e-4 (the homography of a pinhole image of a plane is exact): 0.6 DN in all
    assert np.max(np.abs(got[inside] - expected[inside])) <= 0.6
    # row-mean profile (noisy default sensor, 300 DN peak: saturating centre): the row at ρ_y = 0.97
    # keeps ≤ 10 % of the centre row's contrast (without blur: chord means 0.047·300 = 14 DN vs
    # 0.605·300 = 182 DN, clipped to ≈ 166 DN → 0.085; blur σ = 1 px adds ≈ 1 DN)
    noisy = simulate_frame(
        cam, [led], R_LOOK_UP, t, options=SimOptions(lamp_profile="diffuser"), rng=np.random.default_rng(2)
    )
    c_u, c_v = truth.centre_px
    radius = 0.5 * truth.diameter_px

    def row_contrast(dy: float) -> float:
        v = round(c_v + dy)
        half = math.sqrt(max(radius**2 - (v - c_v) ** 2, 0.0))
        cols = np.arange(math.ceil(c_u - half + 1), math.floor(c_u + half - 1) + 1)
        return float(noisy.image[v, cols].astype(float).mean() - 20.0)

    assert noisy.image[round(c_v), round(c_u)] == 255  # the centre saturates, as in real frames
    centre_row, rim_row = row_contrast(0.0), row_contrast(0.97 * radius)
    assert rim_row <= 0.10 * centre_row


def test_diffuser_profile_under_tilt_and_distortion():
    # the luminance map lives in the lamp's own disc: under a tilted, distorted view each pixel must
    # carry the luminance of the disc point its ray hits (independent ray–plane intersection here)
    hd = hd_camera()
    cam = dataclasses.replace(hd, distortion=np.array([-0.1, 0.02, 0.001, -0.001, 0.0]))
    R = R_world_device_from_attitude(30.0, 25.0, -15.0) @ R_DEVICE_FRONT_CAMERA
    t = np.array([0.5, 0.5, 1.2])
    axis = R[:, 2]
    centre = t + axis * (2.65 - t[2]) / axis[2] + R[:, 0] * 0.4
    led = SimLed(1, centre, 0.25, ALWAYS_ON)
    opts = SimOptions.ideal(lamp_profile="diffuser", diffuser_edge_level=0.0, diffuser_exponent=2.0)
    frame = simulate_frame(cam, [led], R, t, options=opts, rng=np.random.default_rng(1))
    assert frame.leds[0].bbox is not None
    u0, v0, w, h = frame.leds[0].bbox
    vv, uu = np.mgrid[v0 : v0 + h, u0 : u0 + w]
    rho = _disc_rho(led, cam, R, t, uu.astype(float), vv.astype(float))
    inside = rho < 0.95
    err = (
        frame.image[v0 : v0 + h, u0 : u0 + w].astype(float)[inside]
        - (10 + 200 * _diffuser(rho, 0.0, 2.0))[inside]
    )
    # ±0.5 DN rounding plus the homography's fit to a distorted rim: the distortion bends the map
    # across one lamp by a few 1e-3 in ρ (≤ 1 DN where the profile is steepest); measured max 0.84 DN
    assert np.max(np.abs(err)) <= 1.5
    assert np.mean(np.abs(err)) <= 0.4


def test_halo_puts_light_beyond_the_rim():
    cam = hd_camera()
    t = np.array([0.5, 0.5, 1.2])
    led = SimLed(1, np.array([0.5, 0.5, 2.65]), 0.2, ALWAYS_ON)
    frames = {
        p: simulate_frame(
            cam,
            [led],
            R_LOOK_UP,
            t,
            options=SimOptions.ideal(lamp_profile=p),
            rng=np.random.default_rng(0),
        )
        for p in ("flat", "halo")
    }
    truth = frames["halo"].leds[0]
    assert truth.bbox == frames["flat"].leds[0].bbox  # the truth is the rim, not the glow
    c_u, c_v = truth.centre_px
    radius = 0.5 * truth.diameter_px
    vv, uu = np.mgrid[0 : cam.height_px, 0 : cam.width_px]
    rho = np.hypot(uu - c_u, vv - c_v) / radius  # head-on: the disc images as a circle
    ring = (rho > 1.02) & (rho < 1.30)
    s = np.clip((rho - 1) / 0.35, 0, 1)
    expected = 10 + 200 * 0.15 * (1 - 3 * s**2 + 2 * s**3)
    # ±0.5 DN rounding, +0.1 DN for ρ at the pixel centre vs the 256-gon rim
    assert np.max(np.abs(frames["halo"].image[ring] - expected[ring])) <= 0.6
    assert np.all(frames["flat"].image[ring] == 10)
    assert np.all(frames["halo"].image[rho > 1.36] == 10)  # the glow ends at 1 + 0.35 (0.01 slack)
    # inside, the halo lamp is the flat disc
    np.testing.assert_array_equal(frames["halo"].image[rho < 0.98], frames["flat"].image[rho < 0.98])


def test_brightness_gradient_rim_to_rim():
    cam = hd_camera()
    t = np.array([0.5, 0.5, 1.2])
    led = SimLed(1, np.array([0.5, 0.5, 2.65]), 0.2, ALWAYS_ON)
    directions = []
    for seed in (0, 1):
        opts = SimOptions.ideal(brightness_gradient=0.3)
        frame = simulate_frame(cam, [led], R_LOOK_UP, t, options=opts, rng=np.random.default_rng(seed))
        truth = frame.leds[0]
        c_u, c_v = truth.centre_px
        radius = 0.5 * truth.diameter_px
        vv, uu = np.mgrid[0 : cam.height_px, 0 : cam.width_px]
        inside = np.hypot(uu - c_u, vv - c_v) < 0.9 * radius
        contrast = frame.image[inside].astype(float) - 10.0
        # plane fit contrast = a + b·(u − c_u) + c·(v − c_v); rim-to-rim change = |(b, c)|·D / a
        design = np.column_stack([np.ones(inside.sum()), uu[inside] - c_u, vv[inside] - c_v])
        (a, b, c), *_ = np.linalg.lstsq(design, contrast, rcond=None)
        assert a == pytest.approx(200.0, abs=0.1)  # the centre keeps its luminance
        # 8-bit rounding over ~27 000 pixels leaves the slope exact to ≈ 1e-4 of the 0.3
        assert math.hypot(b, c) * truth.diameter_px / a == pytest.approx(0.3, abs=3e-3)
        directions.append(math.atan2(c, b))
    assert abs(directions[0] - directions[1]) > 1e-3  # the direction is drawn per lamp and frame


def test_emission_order_dims_off_axis_lamps():
    cam = hd_camera()
    t = np.array([0.0, 0.0, 1.2])
    on_axis = SimLed(1, np.array([0.0, 0.0, 2.65]), 0.2, ALWAYS_ON)
    off_axis = SimLed(2, np.array([0.75, 0.0, 2.65]), 0.2, ALWAYS_ON)
    cos_phi = 1.45 / math.hypot(1.45, 0.75)  # facing down, camera 1.45 m below and 0.75 m aside
    for m in (0.0, 1.0, 1.5):
        opts = SimOptions.ideal(emission_order=m)
        frame = simulate_frame(
            cam, [on_axis, off_axis], R_LOOK_UP, t, options=opts, rng=np.random.default_rng(0)
        )
        levels = [float(frame.image[round(x.centre_px[1]), round(x.centre_px[0])]) - 10.0 for x in frame.leds]
        # the centre pixel is fully covered (camera parallel to the ceiling): contrast = peak·cos^m φ
        # to the ±0.5 DN rounding
        assert levels[0] == pytest.approx(200.0, abs=0.5)
        assert levels[1] == pytest.approx(200.0 * cos_phi**m, abs=0.5)
    assert 200.0 * cos_phi**1.5 < 170.0  # the test really distinguishes the orders


# ------------------------------------------------------------------------------------------- ISP


@pytest.mark.parametrize("curve", ["srgb", "gamma"])
def test_tone_curve_maps_a_flat_field(curve):
    cam = hd_camera()
    t = np.zeros(3)
    gamma = 1.9
    expected_of = (lambda x: _srgb(x)) if curve == "srgb" else (lambda x: _gamma(x, gamma))
    quiet = SimOptions(noise=False, ambient_dn=64.0, tone_curve=curve, gamma=gamma)
    frame = simulate_frame(cam, [], R_LOOK_UP, t, options=quiet, rng=np.random.default_rng(0))
    code = int(np.rint(expected_of(64.0)))
    assert code - 64 > 50  # sRGB(64) = 137.2, 255·(64/255)^(1/1.9) = 123.2: far from linear 64
    assert np.all(frame.image == code)
    # with noise: the background goes through the curve too. Its mean and spread must be those of
    # rint(T(X)), X ~ Normal(64, σ²) with §1.6's σ² = gain·64 + (gain·σ_r)² (the Poisson skew,
    # 1/√1500, moves the mean by < 0.002 DN)
    noisy = SimOptions(ambient_dn=64.0, tone_curve=curve, gamma=gamma)
    img = simulate_frame(cam, [], R_LOOK_UP, t, options=noisy, rng=np.random.default_rng(1)).image.astype(
        float
    )
    sigma = math.sqrt(noisy.gain * 64.0 + (noisy.gain * noisy.read_noise_e) ** 2)
    k = np.arange(256)
    x_thr = np.interp(k + 0.5, expected_of(np.linspace(0, 255, 20001)), np.linspace(0, 255, 20001))
    cdf = stats.norm.cdf((x_thr - 64.0) / sigma)
    p = np.diff(np.concatenate([[0.0], cdf]))
    mean = float((p * k).sum())
    std = math.sqrt(float((p * (k - mean) ** 2).sum()))
    # 2 M pixels: sampling error of the mean ≈ 1e-3 DN, of the std ≈ 0.1 %
    assert img.mean() == pytest.approx(mean, abs=0.01)
    assert img.std() == pytest.approx(std, rel=0.01)


def test_isp_background_table_matches_the_exact_sensor_law():
    # an identity curve (γ = 1) routes the background through the ISP's quantile table; its code
    # histogram must match the legacy path's exact Poisson–Gaussian CDF to sampling error
    cam = hd_camera()
    legacy = simulate_frame(
        cam, [], R_LOOK_UP, np.zeros(3), options=SimOptions(ambient_dn=7.3), rng=np.random.default_rng(5)
    )
    isp_opts = SimOptions(ambient_dn=7.3, tone_curve="gamma", gamma=1.0)
    assert isp_opts.isp_active
    isp = simulate_frame(cam, [], R_LOOK_UP, np.zeros(3), options=isp_opts, rng=np.random.default_rng(6))
    n = legacy.image.size
    h_a = np.bincount(legacy.image.ravel(), minlength=256) / n
    h_b = np.bincount(isp.image.ravel(), minlength=256) / n
    # two independent samples of 2 M pixels: 5 σ of the difference of two binomial frequencies
    tol = 5 * np.sqrt(2 * np.maximum(h_a, 1e-6) * (1 - h_a) / n)
    assert np.all(np.abs(h_a - h_b) <= tol)
    assert (h_a > 0.01).sum() >= 4  # several codes really populated


def test_black_level_and_sharpening():
    cam = hd_camera()
    t = np.array([0.0, 0.0, 1.2])
    base = SimOptions(noise=False, ambient_dn=20.0, black_level_dn=5.0)
    flat = simulate_frame(cam, [], R_LOOK_UP, t, options=base, rng=np.random.default_rng(0))
    assert np.all(flat.image == 25)  # linear curve: the offset adds
    srgb = dataclasses.replace(base, tone_curve="srgb")
    frame = simulate_frame(cam, [], R_LOOK_UP, t, options=srgb, rng=np.random.default_rng(0))
    assert np.all(frame.image == int(np.rint(_srgb(25.0))))
    # unsharp mask on a striped lamp: compare with an independent unsharp mask of the unsharpened
    # frame; the only difference is that this one acts on rounded codes: ≤ 0.5·(1 + 2a) + 0.5 DN
    led = SimLed(1, np.array([0.0, 0.0, 2.65]), 0.2, paper_a_waveform(0b10110010))
    blurry = SimOptions(noise=False, ambient_dn=20.0, led_peak_dn=200.0, tone_curve="srgb")
    a = 0.6
    soft = simulate_frame(cam, [led], R_LOOK_UP, t, options=blurry, rng=np.random.default_rng(4))
    sharp = simulate_frame(
        cam,
        [led],
        R_LOOK_UP,
        t,
        options=dataclasses.replace(blurry, sharpen_amount=a),
        rng=np.random.default_rng(4),
    )
    y = soft.image.astype(np.float32)
    ref = np.clip(y + a * (y - cv2.GaussianBlur(y, (0, 0), 1.0, borderType=cv2.BORDER_REFLECT_101)), 0, 255)
    assert np.max(np.abs(sharp.image - ref)) <= 0.5 * (1 + 2 * a) + 0.5 + 1e-3
    assert int(sharp.image.max()) > int(soft.image.max())  # overshoot at the stripe edges


def test_vignetting_corner_to_centre():
    cam = hd_camera()
    t = np.array([0.0, 0.0, 1.2])
    v = 0.3
    cx, cy = cam.K[0, 2], cam.K[1, 2]
    r2_corner = cx**2 + cy**2  # principal point at the image centre: all corners equally far
    vv, uu = np.mgrid[0 : cam.height_px, 0 : cam.width_px]
    falloff = 1 - v * ((uu - cx) ** 2 + (vv - cy) ** 2) / r2_corner
    quiet = SimOptions(noise=False, ambient_dn=100.0, vignetting=v)
    img = simulate_frame(cam, [], R_LOOK_UP, t, options=quiet, rng=np.random.default_rng(0)).image
    assert img[0, 0] == 70 and img[-1, -1] == 70  # 1 − v at the corner
    assert np.max(np.abs(img - 100 * falloff)) <= 0.5 + 1e-3  # rounding only
    # noisy: 64×64 patch means, corner / centre = mean falloff over the patches (noise σ ≈ 2 DN over
    # 4096 pixels → 0.03 DN per patch mean: 0.2 % on the ratio)
    noisy = dataclasses.replace(quiet, noise=True)
    img = simulate_frame(cam, [], R_LOOK_UP, t, options=noisy, rng=np.random.default_rng(1)).image.astype(
        float
    )
    c = (slice(508, 572), slice(928, 992))
    k = (slice(0, 64), slice(0, 64))
    assert img[k].mean() / img[c].mean() == pytest.approx(falloff[k].mean() / falloff[c].mean(), abs=0.004)
    # the vignetted background keeps §1.6's per-pixel law: residual variance = gain·A + (gain·σ_r)²
    # + 1/12 DN² of rounding, averaged over the frame (2 M samples: 0.1 % sampling error; 1 %)
    residual = img - 100 * falloff
    expected_var = (
        float(np.mean(noisy.gain * 100 * falloff)) + (noisy.gain * noisy.read_noise_e) ** 2 + 1 / 12
    )
    assert residual.mean() == pytest.approx(0.0, abs=0.01)
    assert residual.var() == pytest.approx(expected_var, rel=0.01)
    # the lamps are vignetted like the ambient: lamp + ambient at the lamp centre × falloff
    led = SimLed(1, np.array([-0.9, 0.45, 2.65]), 0.2, ALWAYS_ON)  # towards a corner
    lamp_opts = SimOptions.ideal(vignetting=v)
    frame = simulate_frame(cam, [led], R_LOOK_UP, t, options=lamp_opts, rng=np.random.default_rng(0))
    u, w = (round(x) for x in frame.leds[0].centre_px)
    assert falloff[w, u] < 0.85
    assert float(frame.image[w, u]) == pytest.approx(210.0 * falloff[w, u], abs=0.5)


# -------------------------------------------------------------------------- realistic settings


def test_realistic_options_are_valid_and_reproducible():
    rng = np.random.default_rng(0)
    draws = [realistic_options(rng) for _ in range(1500)]
    assert realistic_options(np.random.default_rng(7)) == realistic_options(np.random.default_rng(7))
    assert realistic_options(np.random.default_rng(7)) != realistic_options(np.random.default_rng(8))
    profiles = [o.lamp_profile for o in draws]
    # binomial σ ≤ 0.013 for 1500 draws: 4 σ ≈ 0.05
    for name, share in (("diffuser", 0.6), ("halo", 0.2), ("flat", 0.2)):
        assert profiles.count(name) / len(draws) == pytest.approx(share, abs=0.05)
    for o in draws:
        assert 0.02 <= o.diffuser_edge_level <= 0.10 and 1.0 <= o.diffuser_exponent <= 2.5
        assert o.tone_curve in ("srgb", "gamma") and 1.8 <= o.gamma <= 2.4
        assert 0 <= o.sharpen_amount <= 0.8 and 0 <= o.vignetting <= 0.35
        assert 0.5 <= o.emission_order <= 1.5 and 0 <= o.brightness_gradient <= 0.3
        assert 200 <= o.led_peak_dn <= 900 and 5 <= o.ambient_dn <= 40
        assert 0.7 <= o.optical_blur_sigma_px <= 1.8 and 1.5 <= o.read_noise_e <= 3.5
        assert o.jpeg_quality is None or 80 <= o.jpeg_quality <= 95
    jpeg_share = sum(o.jpeg_quality is not None for o in draws) / len(draws)
    assert jpeg_share == pytest.approx(0.5, abs=0.05)
    assert sum(o.led_peak_dn > 255 for o in draws) / len(draws) > 0.7  # often saturating


def test_realistic_camera_and_frames():
    hd = hd_camera()
    rng = np.random.default_rng(0)
    cams = [realistic_camera(hd, rng) for _ in range(2000)]
    exposures = np.array([c.exposure_s for c in cams])
    assert np.all((exposures >= 30e-6) & (exposures <= 250e-6))
    # log-uniform: median at the geometric mean √(30·250) µs = 86.6 µs; the sample median of 2000
    # draws has σ ≈ 1.7 % in log (1.25·0.61/√2000), so 7 % is 4 σ
    assert np.median(exposures) == pytest.approx(86.6e-6, rel=0.07)
    dist = np.array([c.distortion for c in cams])
    assert np.all(np.abs(dist[:, 0]) <= 0.08) and np.all(np.abs(dist[:, 1]) <= 0.02)
    assert np.all(dist[:, 2:] == 0)
    assert all(
        c.width_px == hd.width_px and np.array_equal(c.K, hd.K) and c.row_time_s == hd.row_time_s
        for c in cams
    )
    c1, c2 = (realistic_camera(hd, np.random.default_rng(3)) for _ in range(2))
    assert c1.exposure_s == c2.exposure_s and np.array_equal(c1.distortion, c2.distortion)
    assert c1.exposure_s != realistic_camera(hd, np.random.default_rng(4)).exposure_s
    # frames render, and a realistic setting does not move the geometric truth
    leds = [SimLed(i, np.array([0.4 * i - 0.4, 0.2, 2.65]), 0.2, paper_a_waveform(i + 5)) for i in range(3)]
    t = np.array([0.0, 0.2, 1.2])
    for seed in range(6):
        rng = np.random.default_rng(seed)
        opts = realistic_options(rng)
        cam = realistic_camera(hd, rng)
        frame = simulate_frame(cam, leds, R_LOOK_UP, t, options=opts, rng=np.random.default_rng(seed))
        plain = simulate_frame(cam, leds, R_LOOK_UP, t, options=SimOptions(), rng=np.random.default_rng(seed))
        assert frame.image.dtype == np.uint8 and frame.image.shape == (1080, 1920)
        np.testing.assert_equal(_truths(frame), _truths(plain))
        for x in frame.leds:  # every lamp still stands out of the (toned) background
            assert x.bbox is not None
            u0, v0, w, h = x.bbox
            assert frame.image[v0 : v0 + h, u0 : u0 + w].max() > np.median(frame.image) + 40


def test_phone_main_camera_41mp_renders_a_lamp():
    cam = phone_main_camera_41mp()
    assert (cam.width_px, cam.height_px) == (7152, 5368)
    assert cam.K[0, 0] == pytest.approx(3576 / math.tan(math.radians(35.0)), rel=1e-12)
    assert cam.row_time_s == 7e-6 and cam.exposure_s == 60e-6
    led = SimLed(1, np.array([0.2, 0.1, 2.65]), 0.2, paper_a_waveform(0b1011))
    t = np.array([0.2, 0.1, 1.2])
    start = time.perf_counter()
    frame = simulate_frame(cam, [led], R_LOOK_UP, t, rng=np.random.default_rng(0))
    elapsed_s = time.perf_counter() - start
    truth = frame.leds[0]
    assert truth.visible and truth.fully_inside
    # head-on: D_px = f·D/Z (0.01 %: the 256-gon's area)
    assert truth.diameter_px == pytest.approx(cam.K[0, 0] * 0.2 / 1.45, rel=1e-4)
    # ~0.6 s measured on an idle core (38 M background codes dominate); 20 s leaves room for a busy CI
    assert elapsed_s < 20.0
    # an 80 µs slot spans 80/7 ≈ 11.4 rows: the stripes are wide at this row time
    assert truth.bbox is not None
    _u0, v0, _w, h = truth.bbox
    column = frame.image[v0 + 5 : v0 + h - 5, round(truth.centre_px[0])].astype(float)
    bright = column > 0.5 * (column.max() + column.min())
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], bright.astype(int), [0]]))))[::2]
    # inner runs (the first and last are cut by the lamp's rim); ±2 rows of threshold quantisation
    assert runs[1:-1].min() >= 80e-6 / cam.row_time_s - 2


def test_option_validation():
    with pytest.raises(ValueError, match="lamp_profile"):
        SimOptions(lamp_profile="dome")
    with pytest.raises(ValueError, match="tone_curve"):
        SimOptions(tone_curve="log")
    with pytest.raises(ValueError, match="vignetting"):
        SimOptions(vignetting=1.0)
    with pytest.raises(ValueError, match="brightness_gradient"):
        SimOptions(brightness_gradient=2.0)
    with pytest.raises(ValueError, match="gamma"):
        SimOptions(gamma=0.0)
    with pytest.raises(ValueError, match="diffuser_edge_level"):
        SimOptions(diffuser_edge_level=1.5)
    with pytest.raises(ValueError, match="rng"):
        realistic_options(np.random.RandomState(0))  # type: ignore[arg-type]
