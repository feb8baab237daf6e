"""solve_pose: our pinhole + IMU-prior camera fix, against simulated frames in Paper A's room.

Ground truth: LED centres and lampshade outlines are projected with ``geometry.project_points`` at a
known camera pose (with lens distortion), then centre/diameter pixel noise and IMU noise are added.
The room, cameras and ``observe``/``random_pose`` come from ``tests.helpers.camera_poses``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.algorithms import geometry
from app.algorithms.camera.intrinsics import CameraIntrinsics, ImuAttitude
from app.algorithms.camera.results import LedObservation
from app.algorithms.camera.solve_pose import solve_pose
from tests.helpers.camera_poses import (
    CAMERA,
    PAPER_A_LEDS,
    POSES,
    misidentify,
    noisy_imu,
    observe,
    random_pose,
)


# --- Paper A's room: 3×3 LEDs Ø 0.20 m on a 2.65 m ceiling ---------------------------------------
@pytest.mark.parametrize("n_leds", [1, 2, 3, 4])
def test_solve_pose_noise_free_is_exact(n_leds):
    t, att = POSES[n_leds]
    obs = observe(t, *att)
    assert len(obs) == n_leds
    est = solve_pose(obs, CAMERA, ImuAttitude(*att))
    assert est.success, est.reason
    # 1 mm: the only model mismatch left is the disc's off-centre perspective and the lens's
    # non-uniform magnification across the disc (sub-0.1 % of the diameter → < 1 mm of range)
    np.testing.assert_allclose(est.position_world_m, t, atol=1e-3)
    assert abs(geometry.angle_diff_deg(est.heading_deg, att[0])) < 0.05
    assert est.residual_px < 0.05
    assert est.covariance_m2.shape == (3, 3)
    assert set(est.used_led_ids) == {o.led_id for o in obs} and not est.rejected


@pytest.mark.parametrize("n_leds", [1, 4])
def test_solve_pose_area_equivalent_diameter_model(n_leds):
    t, att = POSES[n_leds]
    obs = observe(t, *att, diameter_model="area_equivalent")
    est = solve_pose(obs, CAMERA, ImuAttitude(*att), diameter_model="area_equivalent")
    assert est.success, est.reason
    np.testing.assert_allclose(est.position_world_m, t, atol=1e-3)  # as in the exact test above
    with pytest.raises(ValueError, match="diameter_model"):
        solve_pose(obs, CAMERA, ImuAttitude(*att), diameter_model="bbox")


def test_solve_pose_diameter_models_differ_on_a_tilted_single_led():
    # the wrong diameter model biases a single-LED range: on this 10°-tilted view the major axis
    # exceeds the area-equivalent diameter by ≈ 1.8 %, i.e. ≈ 2.4 cm of range at 1.3 m
    t, att = (np.array([1.4, 1.5, 1.35]), (37.0, 8.0, -6.0))
    obs = [o for o in observe(t, *att) if o.led_id == 5]
    assert len(obs) == 1
    right = solve_pose(obs, CAMERA, ImuAttitude(*att))
    wrong = solve_pose(obs, CAMERA, ImuAttitude(*att), diameter_model="area_equivalent")
    assert np.linalg.norm(right.position_world_m - t) < 1e-3
    assert np.linalg.norm(wrong.position_world_m - t) > 2 * np.linalg.norm(right.position_world_m - t)


def test_solve_pose_two_leds_give_heading_without_magnetometer():
    t, att = POSES[2]
    obs = observe(t, *att)
    est = solve_pose(obs, CAMERA, ImuAttitude(None, att[1], att[2]))
    assert est.success, est.reason
    np.testing.assert_allclose(est.position_world_m, t, atol=1e-3)
    assert abs(geometry.angle_diff_deg(est.heading_deg, att[0])) < 0.05


def test_solve_pose_two_leds_override_a_wrong_magnetic_heading():
    # Paper B's magnet test: the magnetic heading is 90° off; the LED pair's geometry decides
    t, att = POSES[2]
    obs = observe(t, *att)
    est = solve_pose(obs, CAMERA, ImuAttitude(att[0] + 90.0, att[1], att[2]))
    assert est.success
    assert "heading prior dropped" in est.reason
    np.testing.assert_allclose(est.position_world_m, t, atol=1e-3)
    assert abs(geometry.angle_diff_deg(est.heading_deg, att[0])) < 0.05


def test_solve_pose_four_leds_without_imu_is_plain_pnp():
    t, att = POSES[4]
    obs = observe(t, *att)
    est = solve_pose(obs, CAMERA, None)
    assert est.success, est.reason
    np.testing.assert_allclose(est.position_world_m, t, atol=1e-3)
    assert abs(geometry.angle_diff_deg(est.heading_deg, att[0])) < 0.05


def test_solve_pose_rejects_one_misidentified_led_among_four():
    rng = np.random.default_rng(7)
    t, att = POSES[4]
    obs = observe(t, *att, rng=rng, centre_sigma_px=1.0, diameter_sigma_px=1.0)
    assert [o.led_id for o in obs] == [1, 2, 4, 5]
    obs[3] = misidentify(obs[3], 9)  # LED 5's blob decoded as LED 9 (1.4 m away)
    for imu in (noisy_imu(rng, *att), ImuAttitude(None, att[1], att[2]), None):
        est = solve_pose(obs, CAMERA, imu)
        assert est.success, est.reason
        assert set(est.rejected) == {9} and "identity" in est.rejected[9]
        assert set(est.used_led_ids) == {1, 2, 4}
        # 2 cm: three LEDs at 1.85 m with 1 px noise and 0.5° tilt prior (see the statistical test)
        assert np.linalg.norm(est.position_world_m - t) < 0.02


def test_solve_pose_tilted_frames_beat_the_flat_dual_method():
    from app.algorithms.camera.solve_dual import solve_dual

    rng = np.random.default_rng(11)
    pose_err, dual_err = [], []
    while len(pose_err) < 30:
        t, psi, pitch, roll = random_pose(rng, max_tilt_deg=10.0)
        tilt = math.hypot(pitch, roll)
        if tilt < 5.0:
            continue
        obs = observe(t, psi, pitch, roll, rng=rng, centre_sigma_px=1.0, diameter_sigma_px=1.0)
        if len(obs) < 2:
            continue
        pose = solve_pose(obs, CAMERA, noisy_imu(rng, psi, pitch, roll))
        dual = solve_dual(obs[0], obs[1], CAMERA)
        assert pose.success and dual.success
        pose_err.append(np.linalg.norm(pose.position_world_m[:2] - t[:2]))
        dual_err.append(np.linalg.norm(dual.position_world_m[:2] - t[:2]))
    pose_err, dual_err = np.array(pose_err), np.array(dual_err)
    # a 5–10° tilt moves the flat method's fix by ≈ h·tan(tilt) ≈ 4–35 cm; pose corrects it from
    # the IMU (0.5° → ≈ 1 cm at these heights)
    assert dual_err.mean() > 0.08
    assert pose_err.mean() < 0.025
    assert np.mean(pose_err < dual_err) > 0.9


# --- failures are reported, not made up ----------------------------------------------------------


def test_solve_pose_no_led_fails_with_reason():
    est = solve_pose([], CAMERA, ImuAttitude(0.0, 0.0, 0.0))
    assert not est.success and "no decoded LED" in est.reason


def test_solve_pose_single_led_without_heading_fails():
    t, att = POSES[1]
    est = solve_pose(observe(t, *att), CAMERA, ImuAttitude(None, att[1], att[2]))
    assert not est.success and "heading" in est.reason


def test_solve_pose_two_leds_without_imu_fail():
    t, att = POSES[2]
    est = solve_pose(observe(t, *att), CAMERA, None)
    assert not est.success and "tilt" in est.reason


def test_solve_pose_two_leds_at_the_same_pixel_are_degenerate():
    t, att = POSES[1]
    (a,) = observe(t, *att)
    b = LedObservation(4, a.u_px, a.v_px, a.diameter_px, PAPER_A_LEDS[4].copy(), a.diameter_m)
    est = solve_pose([a, b], CAMERA, ImuAttitude(*att))
    assert not est.success and "degenerate" in est.reason


def test_solve_pose_led_behind_the_camera_fails():
    # the IMU says the phone lies face down: the front camera looks at the floor, yet an LED on the
    # ceiling is "seen" — no physical pose fits
    t, att = POSES[1]
    (a,) = observe(t, *att)
    est = solve_pose([a], CAMERA, ImuAttitude(att[0], 0.0, 180.0))
    assert not est.success and "not above the camera" in est.reason


@pytest.mark.parametrize(
    "mutate, name",
    [
        (
            lambda o: LedObservation(o.led_id, float("nan"), o.v_px, o.diameter_px, o.position_world_m, 0.2),
            "u_px",
        ),
        (lambda o: LedObservation(o.led_id, o.u_px, o.v_px, -3.0, o.position_world_m, 0.2), "diameter_px"),
        (
            lambda o: LedObservation(o.led_id, o.u_px, o.v_px, o.diameter_px, np.zeros(2), 0.2),
            "position_world_m",
        ),
    ],
)
def test_solve_pose_malformed_input_raises_naming_the_field(mutate, name):
    t, att = POSES[2]
    obs = observe(t, *att)
    obs[1] = mutate(obs[1])
    with pytest.raises(ValueError, match=rf"observations\[1\]\.{name}"):
        solve_pose(obs, CAMERA, ImuAttitude(*att))


def test_solve_pose_malformed_options_raise():
    t, att = POSES[2]
    obs = observe(t, *att)
    with pytest.raises(ValueError, match="pixel_sigma_px"):
        solve_pose(obs, CAMERA, ImuAttitude(*att), pixel_sigma_px=0.0)
    with pytest.raises(ValueError, match="observations"):
        solve_pose(obs[0], CAMERA, ImuAttitude(*att))
    with pytest.raises(ValueError, match="camera"):
        solve_pose(obs, "camera", ImuAttitude(*att))
    with pytest.raises(ValueError, match="pitch_deg"):
        ImuAttitude(0.0, float("nan"), 0.0)


# --- statistics over ~200 seeded random poses in Paper A's room -----------------------------------


def test_solve_pose_accuracy_over_random_poses():
    """Mean 3-D error ≤ 2 cm with ≥ 2 LEDs and ≤ 5 cm with 1 LED, plus a calibrated covariance.

    Noise: centres σ = 1 px (the pessimistic end of 0.5–1 px), diameters σ = 1 px, heading σ = 3°,
    tilt σ = 0.5°; heights 0.5–2 m below the ceiling, tilts ≤ 10°. Measured on this seed (solver at
    the same sigmas): 1 LED ≈ 1.9 cm mean (heading error × horizontal offset dominates, 3° × ~0.4 m),
    2 LEDs ≈ 1.5 cm (the IMU tilt, 0.5° × h, dominates — two centres cannot observe tilt), ≥ 3 LEDs
    ≈ 1.2 cm (the image observes tilt too); over seeds 0–7: 1.9–2.2 cm (1 LED), 1.3–1.6 cm (≥ 2).
    """
    rng = np.random.default_rng(2022)
    errors: dict[str, list[float]] = {"1": [], "2+": []}
    nees = []
    draws = 0
    while min(len(v) for v in errors.values()) < 60 and draws < 1000:
        draws += 1
        t, psi, pitch, roll = random_pose(rng)
        obs = observe(t, psi, pitch, roll, rng=rng, centre_sigma_px=1.0, diameter_sigma_px=1.0)
        if not obs:
            continue
        est = solve_pose(obs, CAMERA, noisy_imu(rng, psi, pitch, roll))
        assert est.success, est.reason
        err = est.position_world_m - t
        errors["1" if len(obs) == 1 else "2+"].append(float(np.linalg.norm(err)))
        nees.append(float(err @ np.linalg.solve(est.covariance_m2, err)))
    assert min(len(v) for v in errors.values()) >= 60
    mean_1 = float(np.mean(errors["1"]))
    mean_2 = float(np.mean(errors["2+"]))
    assert mean_2 <= 0.02, f"≥2 LEDs mean error {mean_2 * 100:.2f} cm"
    assert mean_1 <= 0.05, f"1 LED mean error {mean_1 * 100:.2f} cm"
    # NEES of a calibrated 3-D Gaussian averages 3; [2, 4.5] allows for ~120 samples' spread
    # (σ of the mean ≈ √(6/120) ≈ 0.22) and the small nonlinearity of the model
    assert 2.0 < float(np.mean(nees)) < 4.5


def test_solve_pose_inconsistent_pair_fails_instead_of_making_up_a_fix():
    # two LEDs, one decoded as its diagonal neighbour: the separation (1.43 m instead of 1.02 m) and
    # the apparent diameters imply ranges 40 % apart, and the pair's heading is 45° off the compass
    rng = np.random.default_rng(3)
    t, att = POSES[2]
    obs = observe(t, *att, rng=rng, centre_sigma_px=1.0, diameter_sigma_px=1.0)
    assert [o.led_id for o in obs] == [4, 5]
    est = solve_pose([obs[0], misidentify(obs[1], 2)], CAMERA, noisy_imu(rng, *att))
    assert not est.success and "inconsistent" in est.reason


def test_batched_residuals_match_the_single_point_model() -> None:
    """The Jacobian uses a batched copy of the residual model; both must give the same numbers."""
    import math

    import app.algorithms.camera.solve_pose as sp
    from app.algorithms.camera.intrinsics import ImuAttitude
    from app.algorithms.camera.results import LedObservation

    rng = np.random.default_rng(4242)
    camera = CameraIntrinsics.from_pinhole(1000, 1010, 640, 480, width_px=1280, height_px=960,
                                           distortion=[0.05, -0.02, 0.001, -0.001, 0.0])  # fmt: skip
    observations = [
        LedObservation(led_id=i, u_px=float(rng.uniform(100, 1100)), v_px=float(rng.uniform(100, 800)),
                       diameter_px=float(rng.uniform(40, 120)), position_world_m=np.array([x, y, 2.65]), diameter_m=0.2)
        for i, (x, y) in enumerate([(0.465, 0.578), (1.484, 0.578), (1.484, 1.578)])
    ]  # fmt: skip
    imu = ImuAttitude(heading_deg=30.0, pitch_deg=3.0, roll_deg=-2.0)
    data = sp._prepare(observations, camera, "major_axis")
    settings = sp._Settings(1.0, 1.0, math.radians(3.0), math.radians(0.5), 10.0)
    idx = np.arange(3)
    for _ in range(5):
        params = np.array([*rng.uniform(0.5, 2.5, 2), rng.uniform(0.5, 1.5), *rng.uniform(-0.3, 0.3, 3)])
        single = sp._residuals(params, data, idx, camera, imu, True, settings)
        batch = sp._residuals_batch(params[None], data, idx, camera, imu, True, settings)[0]
        # identical formulas in float64: agreement to 1e-9 of the whitened residual is round-off only
        assert np.allclose(single, batch, atol=1e-9)
