"""solve_camera_fix: Paper A §4.2's joint selection and the dispatch to solve_pose."""

from __future__ import annotations

import numpy as np
import pytest

from app.algorithms.camera.intrinsics import ImuAttitude
from app.algorithms.camera.solve_joint import rank_by_centrality, solve_camera_fix
from tests.helpers.camera_poses import (
    CAMERA,
    CAMERA_IDEAL,
    POSES,
    noisy_imu,
    observe,
    random_pose,
)

FLAT_3 = (np.array([1.6, 1.3, 1.0]), (300.0, 0.0, 0.0))  # flat phone seeing LEDs 2, 5, 8


def test_joint_no_led_fails_with_reason():
    for method in ("pose", "dual", "dual_legacy", "single"):
        est = solve_camera_fix([], CAMERA, ImuAttitude(0.0, 0.0, 0.0), method=method)
        assert not est.success and "no decoded LED" in est.reason


def test_joint_paper_methods_use_two_leds_even_when_three_decode():
    t, att = FLAT_3
    obs = observe(t, *att, CAMERA_IDEAL)
    assert len(obs) == 3
    est = solve_camera_fix(obs, CAMERA_IDEAL, ImuAttitude(*att), method="dual")
    assert est.success and est.method == "dual" and len(est.used_led_ids) == 2
    expected = {o.led_id for o in rank_by_centrality(obs, CAMERA_IDEAL)[:2]}
    assert set(est.used_led_ids) == expected
    np.testing.assert_allclose(est.position_world_m, t, atol=1e-6)  # flat, ideal lens → exact
    pose = solve_camera_fix(obs, CAMERA_IDEAL, ImuAttitude(*att))
    assert pose.method == "pose" and set(pose.used_led_ids) == {o.led_id for o in obs}


def test_joint_falls_back_to_single_with_one_led_and_a_heading():
    t, att = POSES[1]
    obs = observe(t, *att, CAMERA_IDEAL)
    assert len(obs) == 1
    for method in ("dual", "dual_legacy", "single"):
        est = solve_camera_fix(obs, CAMERA_IDEAL, ImuAttitude(*att), method=method)
        assert est.success and est.method == "single"
    est = solve_camera_fix(obs, CAMERA_IDEAL, ImuAttitude(None, *att[1:]), method="dual")
    assert not est.success and "heading" in est.reason


def test_joint_single_method_uses_the_most_central_led():
    t, att = FLAT_3
    obs = observe(t, *att, CAMERA_IDEAL)
    est = solve_camera_fix(obs, CAMERA_IDEAL, ImuAttitude(*att), method="single")
    assert est.method == "single" and est.used_led_ids == (rank_by_centrality(obs, CAMERA_IDEAL)[0].led_id,)
    np.testing.assert_allclose(est.position_world_m, t, atol=1e-4)


def test_joint_rejects_unknown_method_and_misplaced_options():
    with pytest.raises(ValueError, match="method"):
        solve_camera_fix([], CAMERA, None, method="trilateration")
    with pytest.raises(ValueError, match="pose_options"):
        solve_camera_fix([], CAMERA, None, method="dual", pixel_sigma_px=2.0)


def test_joint_no_fix_lost_while_one_led_decodes_and_pose_is_best():
    """Paper A's room, tilts ≤ 10°, 1 px centre noise, 3° heading noise: every frame with an LED gets a
    fix from every method, and pose is far more accurate than the flat-phone paper methods.

    Measured on 600 frames (seed 5): pose 1.9 cm (1 LED) / 1.5 cm (≥ 2) mean horizontal error;
    dual (Paper A joint) 9.7 / 15.3 cm; single 9.7 / 14.4 cm — the paper methods pay h·tan(tilt).
    """
    rng = np.random.default_rng(5)
    err = {m: [] for m in ("pose", "dual", "dual_legacy", "single")}
    frames = 0
    while frames < 60:
        t, psi, pitch, roll = random_pose(rng)
        obs = observe(t, psi, pitch, roll, rng=rng, centre_sigma_px=1.0, diameter_sigma_px=1.0)
        if not obs:
            continue
        frames += 1
        imu = noisy_imu(rng, psi, pitch, roll)
        for method, errors in err.items():
            est = solve_camera_fix(obs, CAMERA, imu, method=method)
            assert est.success, (method, est.reason)
            errors.append(np.linalg.norm(est.position_world_m[:2] - t[:2]))
    means = {m: float(np.mean(v)) for m, v in err.items()}
    # pose: ≈ 1.7 cm expected (see test_solve_pose); the paper methods ≈ 10–15 cm at these tilts
    assert means["pose"] < 0.03
    assert all(means["pose"] < 0.5 * means[m] for m in ("dual", "dual_legacy", "single"))


def test_joint_pose_options_match_solve_pose_and_are_forwarded():
    """PoseOptions lists exactly solve_pose's keyword options, and the stated accuracies reach it."""
    import inspect
    from typing import get_type_hints

    from app.algorithms.camera.solve_joint import PoseOptions
    from app.algorithms.camera.solve_pose import solve_pose

    keyword_only = {
        name
        for name, p in inspect.signature(solve_pose).parameters.items()
        if p.kind is inspect.Parameter.KEYWORD_ONLY
    }
    assert set(get_type_hints(PoseOptions)) == keyword_only

    rng = np.random.default_rng(21)
    t, att = POSES[3]
    obs = observe(t, *att, rng=rng, centre_sigma_px=1.0, diameter_sigma_px=1.0)
    imu = noisy_imu(rng, *att)
    stated: PoseOptions = {"pixel_sigma_px": 1.5, "heading_sigma_deg": 5.0, "tilt_sigma_deg": 1.0,
                           "map_sigma_m": 0.03, "diameter_rel_sigma": 0.1}  # fmt: skip
    default = solve_camera_fix(obs, CAMERA, imu)
    forwarded = solve_camera_fix(obs, CAMERA, imu, **stated)
    direct = solve_pose(obs, CAMERA, imu, **stated)
    assert default.success and forwarded.success
    np.testing.assert_array_equal(forwarded.covariance_m2, direct.covariance_m2)  # same call underneath
    # every stated σ is larger than the default, so the fix must claim less: a larger 3-D covariance
    assert np.trace(forwarded.covariance_m2) > 2.0 * np.trace(default.covariance_m2)


def test_joint_paper_methods_accept_a_rear_camera_on_a_face_down_phone():
    from app.algorithms import geometry
    from app.algorithms.camera.intrinsics import CameraIntrinsics

    rear = CameraIntrinsics.from_pinhole(
        1000.0, 1000.0, 640.0, 480.0, width_px=1280, height_px=960, R_device_cam=geometry.R_DEVICE_REAR_CAMERA
    )
    t, heading = np.array([1.6, 1.3, 1.0]), 300.0
    obs = observe(t, heading, 0.0, 180.0, rear)
    assert len(obs) >= 2
    imu = ImuAttitude(heading, 0.0, 180.0)
    for method in ("dual", "single", "pose"):
        est = solve_camera_fix(obs, rear, imu, method=method)
        assert est.success, (method, est.reason)
        # 1e-4 m: upward camera without distortion — the paper methods are exact, pose to its tolerance
        np.testing.assert_allclose(est.position_world_m, t, atol=1e-4)
