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
        if imu is None and not est.success:
            # without an IMU the three consistent LEDs have a P3P twin that only their sizes (a weak cue,
            # judged at 25 % σ) could rule out: "ambiguous", the truth among the candidates, is honest
            assert est.reason.startswith("ambiguous"), est.reason
            assert min(np.linalg.norm(c - t) for c in est.candidates_world_m) < 0.02
            continue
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
    tilt σ = 0.5°; heights 0.5–2 m below the ceiling, tilts ≤ 10°; the map is exact. The solver is
    told exactly that noise (``map_sigma_m=0``, ``diameter_rel_sigma=0``: a perfect map and a 1 px
    size cue), so its covariance must be calibrated. Measured on this seed: 1 LED ≈ 2.1 cm mean
    (heading error × horizontal offset dominates, 3° × ~0.4 m), ≥ 2 LEDs ≈ 1.5 cm (the IMU tilt,
    0.5° × h, dominates); over seeds 0–7: 1.9–2.2 cm (1 LED), 1.3–1.6 cm (≥ 2). With the default
    weights (1 cm map σ, 5 % size σ — honest for a real map, see test_solve_pose_coverage.py) the
    same frames give 2.1 / 1.9 cm and a NEES of 1.5 (conservative, since this map is exact).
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
        est = solve_pose(
            obs, CAMERA, noisy_imu(rng, psi, pitch, roll), map_sigma_m=0.0, diameter_rel_sigma=0.0
        )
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
    settings = sp._Settings(1.0, 1.0, math.radians(3.0), math.radians(0.5), None, 0.01, 0.05, 0.02)
    idx = np.arange(3)
    for _ in range(5):
        params = np.array([*rng.uniform(0.5, 2.5, 2), rng.uniform(0.5, 1.5), *rng.uniform(-0.3, 0.3, 3)])
        weights = sp._weights(params, data, camera, settings)
        single = sp._residuals(params, data, idx, camera, imu, True, settings, weights)
        batch = sp._residuals_batch(params[None], data, idx, camera, imu, True, settings, weights)[0]
        # identical formulas in float64: agreement to 1e-9 of the whitened residual is round-off only
        assert np.allclose(single, batch, atol=1e-9)


# --- lamp size as a weak prior (issue 10 item 1) --------------------------------------------------


def _frames_with_and_without_size_bias(seed: int, n_frames: int, bias: float):
    """Seeded random frames (1 px centre/diameter noise, exact map): (truth, observations, biased
    observations, imu), the biased copy with every apparent diameter × (1 + bias), same noise."""
    rng = np.random.default_rng(seed)
    frames = []
    while len(frames) < n_frames:
        t, psi, pitch, roll = random_pose(rng)
        obs = observe(t, psi, pitch, roll, rng=rng, centre_sigma_px=1.0, diameter_sigma_px=1.0)
        if not obs:
            continue
        biased = [
            LedObservation(
                o.led_id, o.u_px, o.v_px, o.diameter_px * (1 + bias), o.position_world_m, o.diameter_m
            )
            for o in obs
        ]
        frames.append((t, obs, biased, noisy_imu(rng, psi, pitch, roll)))
    return frames


def test_solve_pose_size_bias_barely_moves_a_multi_led_fix():
    """+3 % apparent size (another renderer reads +2.4 %): with ≥ 2 LEDs the separations fix the range.

    Measured (seed 31, 81 frames with ≥ 2 LEDs): mean 3-D error 2.02 → 2.14 cm with the bias —
    growth 0.12 cm against 3 % of the 1.77 m mean range = 5.3 cm; with a hard size cue
    (diameter_rel_sigma = 0) 1.95 → 4.59 cm and 1 frame refused as "inconsistent".
    """
    bias = 0.03
    frames = _frames_with_and_without_size_bias(31, 150, bias)
    multi = [f for f in frames if len(f[1]) >= 2]
    assert len(multi) >= 50

    def growth_m(**options) -> tuple[float, float, int]:
        """Mean 3-D error growth (m) from the bias, mean range (m), biased frames refused."""
        plain, biased, ranges, refused = [], [], [], 0
        for t, obs, obs_biased, imu in multi:
            a = solve_pose(obs, CAMERA, imu, **options)
            b = solve_pose(obs_biased, CAMERA, imu, **options)
            assert a.success, a.reason
            if not b.success:
                assert "inconsistent" in b.reason
                refused += 1
                continue
            plain.append(np.linalg.norm(a.position_world_m - t))
            biased.append(np.linalg.norm(b.position_world_m - t))
            ranges.append(np.mean([np.linalg.norm(o.position_world_m - t) for o in obs]))
        return float(np.mean(biased) - np.mean(plain)), float(np.mean(ranges)), refused

    weak, mean_range_m, refused = growth_m()
    assert refused == 0  # a biased lamp size is not "inconsistent … a mis-identified LED?"
    # "far less than 3 % of range": under a tenth of it (measured ≈ 2 %)
    assert weak < 0.1 * bias * mean_range_m, f"error grew {weak * 100:.2f} cm"
    hard, _, hard_refused = growth_m(diameter_rel_sigma=0.0)
    # the weak prior is what does it: the hard 1 px size cue lets the bias through and refuses
    # frames as inconsistent (measured: growth 22× and 1 refusal)
    assert hard > 3.0 * max(weak, 1e-4) and hard_refused > 0


def test_solve_pose_size_bias_with_one_led_is_covered_by_its_95_percent_radius():
    """With 1 LED the range comes from the size alone: +3 % size ⇒ ≈ 3 % short, and the covariance
    (5 % size σ) must say so. Measured (seed 32, 97 frames): range short by 2.9 % on average, mean
    3-D error 2.06 → 3.90 cm, 99 % of the horizontal errors within the 95 % radius."""
    from app.algorithms.fix import horizontal_radius_95_m

    bias = 0.03
    single = [f for f in _frames_with_and_without_size_bias(32, 200, bias) if len(f[1]) == 1]
    assert len(single) >= 50
    covered, shortfall = [], []
    for t, _, obs_biased, imu in single:
        est = solve_pose(obs_biased, CAMERA, imu)
        assert est.success, est.reason
        err = est.position_world_m - t
        covered.append(np.hypot(*err[:2]) <= horizontal_radius_95_m(est.covariance_m2))
        led = obs_biased[0].position_world_m
        shortfall.append(1.0 - np.linalg.norm(led - est.position_world_m) / np.linalg.norm(led - t))
    # the size is the only range cue: the fix comes 3 % ± (1 px noise ≈ 1 %, averaged) closer
    assert 0.02 < float(np.mean(shortfall)) < 0.04
    # ≥ 90 %: the brief's lower coverage bound (the bias is inside the 5 % size σ)
    assert float(np.mean(covered)) >= 0.90


def test_solve_pose_known_diameter_bias_is_removed():
    t, att = POSES[1]
    obs = [
        LedObservation(o.led_id, o.u_px, o.v_px, o.diameter_px * 1.03, o.position_world_m, o.diameter_m)
        for o in observe(t, *att)
    ]
    biased = solve_pose(obs, CAMERA, ImuAttitude(*att))
    corrected = solve_pose(obs, CAMERA, ImuAttitude(*att), diameter_bias=0.03)
    # noise-free 1 LED at ≈ 0.8 m: an uncorrected 3 % size bias is ≈ 2.3 cm of range; corrected, the
    # 1 mm of the exact test
    assert np.linalg.norm(biased.position_world_m - t) > 0.015
    np.testing.assert_allclose(corrected.position_world_m, t, atol=1e-3)


# --- map accuracy in the gate (issue 10 item 2) ---------------------------------------------------

# f = 5600 px, 2.3 m below the ceiling: 1 px is 0.4 mm in the map, the old 10 px gate 4 mm
TELE = CameraIntrinsics.from_pinhole(5600.0, 5600.0, 2000.0, 1500.0, width_px=4000, height_px=3000)
T_TELE = np.array([0.975, 1.078, 0.35])  # under the middle of LEDs 1, 2, 4, 5


def test_solve_pose_gate_follows_the_map_accuracy():
    obs = observe(T_TELE, 0.0, 0.0, 0.0, TELE)
    assert [o.led_id for o in obs] == [1, 2, 4, 5]
    # LED 4 installed 2 cm off its mapped position (2σ of the 1 cm map): 49 px at this focal length
    o = obs[2]
    obs[2] = LedObservation(
        o.led_id, o.u_px, o.v_px, o.diameter_px, o.position_world_m + [0.02, 0.0, 0.0], 0.2
    )
    imu = ImuAttitude(0.0, 0.0, 0.0)
    est = solve_pose(obs, TELE, imu)
    # gate 4·√(1 + (5600·0.01/2.3)²) ≈ 97 px: LED 4 is kept and its 2 cm spread over four LEDs
    assert est.success and set(est.used_led_ids) == {1, 2, 4, 5} and not est.rejected
    assert np.linalg.norm(est.position_world_m - T_TELE) < 0.02
    fixed = solve_pose(obs, TELE, imu, outlier_threshold_px=10.0)  # the old fixed gate, as an override
    assert set(fixed.rejected) == {4} and "10.0 px" in fixed.rejected[4]
    # a wrong identity (LED 5's blob decoded as LED 9, 1.4 m away) is still far outside the gate
    wrong = observe(T_TELE, 0.0, 0.0, 0.0, TELE)
    wrong[3] = misidentify(wrong[3], 9)
    est = solve_pose(wrong, TELE, imu)
    assert est.success and set(est.rejected) == {9}


# --- no confident twins (issue 10 item 3) ---------------------------------------------------------

# three LEDs and a pose with a real P3P twin 1.78 m away: the same image from a camera at
# (2.53, 0.72, 0.80) tilted ≈ 40°, lamp sizes within 5 % (found by searching random triangles)
TWIN_LEDS = {
    1: np.array([1.289, 0.728, 2.65]),
    2: np.array([1.658, 0.98, 2.65]),
    3: np.array([1.582, 1.593, 2.65]),
}
TWIN_T = np.array([0.986, 1.554, 0.549])
TWIN_ATT = (211.6, -8.1, 6.9)


def test_solve_pose_three_leds_without_imu_report_the_p3p_twin():
    obs = observe(TWIN_T, *TWIN_ATT, CAMERA, leds=TWIN_LEDS)
    assert len(obs) == 3
    est = solve_pose(obs, CAMERA, None)
    assert not est.success and est.reason.startswith("ambiguous:")
    assert len(est.candidates_world_m) == 2
    distances = sorted(np.linalg.norm(c - TWIN_T) for c in est.candidates_world_m)
    assert distances[0] < 1e-3  # the truth is a candidate (noise-free: exact)
    assert distances[1] > 1.0  # and the twin is a different place, not a duplicate
    # the gravity prior tells them apart: the twin needs a 40° tilt
    fix = solve_pose(obs, CAMERA, ImuAttitude(None, TWIN_ATT[1], TWIN_ATT[2]))
    assert fix.success, fix.reason
    np.testing.assert_allclose(fix.position_world_m, TWIN_T, atol=1e-3)
    # with noise the verdicts stand (twin χ² ≈ 2.6 against a bound of 18.6)
    rng = np.random.default_rng(17)
    noisy = observe(
        TWIN_T, *TWIN_ATT, CAMERA, leds=TWIN_LEDS, rng=rng, centre_sigma_px=0.5, diameter_sigma_px=0.5
    )
    assert solve_pose(noisy, CAMERA, None).reason.startswith("ambiguous:")
    assert solve_pose(noisy, CAMERA, noisy_imu(rng, *TWIN_ATT)).success


def test_solve_pose_four_spread_leds_without_imu_are_not_ambiguous():
    """≥ 4 LEDs spread over the image pin the pose down without any IMU: no twin survives.

    Measured (seed 11): all 25 random frames with ≥ 4 LEDs are fixes, mean error 1.3 cm, max 4.0 cm
    (and 57/57 frames over a longer run, none ambiguous).
    """
    rng = np.random.default_rng(11)
    errors = []
    while len(errors) < 25:
        t, psi, pitch, roll = random_pose(rng)
        obs = observe(t, psi, pitch, roll, rng=rng, centre_sigma_px=1.0, diameter_sigma_px=1.0)
        if len(obs) < 4:
            continue
        est = solve_pose(obs, CAMERA, None)
        assert est.success, est.reason
        errors.append(np.linalg.norm(est.position_world_m - t))
    # 6 cm: PnP without IMU at 1 px noise and the 1 cm map σ weighting (max 4.0 cm here, 5.9 cm seen
    # over 57 frames); a surviving twin would be ≥ 1 m off
    assert max(errors) < 0.06


# --- honest uncertainty (issue 10 item 4) ---------------------------------------------------------


def test_solve_pose_heading_sigma_says_where_the_heading_comes_from():
    rng = np.random.default_rng(8)
    t, att = POSES[1]
    one = solve_pose(observe(t, *att, rng=rng, centre_sigma_px=1.0), CAMERA, ImuAttitude(*att))
    # 1 LED: the heading is the compass's (σ 3°), barely sharpened by the single bearing
    assert 2.0 < one.heading_sigma_deg <= 3.0
    t, att = POSES[2]
    two = solve_pose(observe(t, *att), CAMERA, ImuAttitude(att[0] + 90.0, att[1], att[2]))
    # 2 LEDs with a compass 90° off: the prior is dropped (note), the pair's baseline gives the heading
    assert two.success and any("heading prior dropped" in n for n in two.notes)
    assert two.heading_sigma_deg < 1.0


def test_solve_pose_new_options_are_validated():
    t, att = POSES[2]
    obs = observe(t, *att)
    imu = ImuAttitude(*att)
    with pytest.raises(ValueError, match="map_sigma_m"):
        solve_pose(obs, CAMERA, imu, map_sigma_m=-0.01)
    with pytest.raises(ValueError, match="diameter_rel_sigma"):
        solve_pose(obs, CAMERA, imu, diameter_rel_sigma=float("nan"))
    with pytest.raises(ValueError, match="diameter_bias"):
        solve_pose(obs, CAMERA, imu, diameter_bias=0.7)
    with pytest.raises(ValueError, match="outlier_threshold_px"):
        solve_pose(obs, CAMERA, imu, outlier_threshold_px=0.0)
    assert solve_pose(obs, CAMERA, imu, map_sigma_m=0.0, diameter_rel_sigma=0.0).success
