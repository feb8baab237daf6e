"""solve_dual (Paper A eqs 1–4, unique clockwise θ) and solve_dual_legacy (±θ with eq. 8)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.algorithms import geometry
from app.algorithms.camera.intrinsics import CameraIntrinsics, ImuAttitude
from app.algorithms.camera.results import LedObservation
from app.algorithms.camera.solve_dual import (
    LEGACY_THRESHOLD_M,
    legacy_candidates,
    solve_dual,
    solve_dual_legacy,
)
from tests.helpers.camera_poses import CAMERA_IDEAL, PAPER_A_LEDS, observe

# camera 1.5 m below the ceiling between LEDs 4 and 5 (1.019 m apart along venue x)
T_PAIR = np.array([0.975, 1.578, 1.15])


def pair_at(heading_deg, pitch_deg=0.0, roll_deg=0.0, t=T_PAIR):
    obs = {o.led_id: o for o in observe(t, heading_deg, pitch_deg, roll_deg, CAMERA_IDEAL)}
    return obs[4], obs[5]


@pytest.mark.parametrize("heading_deg", [0.0, 10.0, 45.0, 90.0, 135.0, 179.0, 180.0, 200.0, 270.0, 355.0])
def test_dual_is_exact_on_a_flat_phone_at_every_heading(heading_deg):
    a, b = pair_at(heading_deg)
    for first, second in ((a, b), (b, a)):  # the order of the LEDs does not matter
        est = solve_dual(first, second, CAMERA_IDEAL)
        assert est.success and est.method == "dual"
        # 1e-9 m: flat phone, no distortion → eqs 1–4 are exact up to rounding
        np.testing.assert_allclose(est.position_world_m, T_PAIR, atol=1e-9)
        assert abs(geometry.angle_diff_deg(est.heading_deg, heading_deg)) < 1e-9
        np.testing.assert_allclose(
            est.R_world_cam,
            geometry.R_world_device_from_attitude(heading_deg) @ CAMERA_IDEAL.R_device_cam,
            atol=1e-12,
        )


REAR_IDEAL = CameraIntrinsics.from_pinhole(
    1000.0, 1000.0, 640.0, 480.0, width_px=1280, height_px=960, R_device_cam=geometry.R_DEVICE_REAR_CAMERA
)


@pytest.mark.parametrize("heading_deg", [0.0, 45.0, 90.0, 200.0, 355.0])
def test_dual_rear_camera_on_a_face_down_phone_is_exact(heading_deg):
    # the rear camera looks straight up when the phone lies face down (roll 180°): the same geometry
    obs = {o.led_id: o for o in observe(T_PAIR, heading_deg, 0.0, 180.0, REAR_IDEAL)}
    a, b = obs[4], obs[5]
    est = solve_dual(a, b, REAR_IDEAL)
    assert est.success, est.reason
    # 1e-9 m: upward camera, no distortion → eqs 1–4 exact up to rounding, as for the front camera
    np.testing.assert_allclose(est.position_world_m, T_PAIR, atol=1e-9)
    assert abs(geometry.angle_diff_deg(est.heading_deg, heading_deg)) < 1e-9
    truth_R = geometry.R_world_device_from_attitude(heading_deg, 0.0, 180.0) @ REAR_IDEAL.R_device_cam
    np.testing.assert_allclose(est.R_world_cam, truth_R, atol=1e-12)
    legacy = solve_dual_legacy(a, b, REAR_IDEAL)
    assert legacy.success
    if not legacy.reason:  # the legacy method's own flaw (averaging) aside, it is exact too
        np.testing.assert_allclose(legacy.position_world_m, T_PAIR, atol=1e-9)


def test_dual_theta_is_the_clockwise_image_rotation():
    # Paper A eq. 4 with their definition: θ = β − α is the clockwise angle of the image frame
    # relative to the venue; for the front camera that is the device heading + 180°
    a, b = pair_at(30.0)
    alpha = math.atan2(
        b.position_world_m[1] - a.position_world_m[1], b.position_world_m[0] - a.position_world_m[0]
    )
    beta = math.atan2(b.v_px - a.v_px, b.u_px - a.u_px)
    theta_cw = geometry.wrap_deg(math.degrees(beta - alpha))
    assert theta_cw == pytest.approx(geometry.wrap_deg(30.0 + 180.0))
    assert solve_dual(a, b, CAMERA_IDEAL).heading_deg == pytest.approx(30.0)


def test_dual_ignores_tilt():
    a, b = pair_at(60.0, pitch_deg=4.0, roll_deg=-3.0)
    est = solve_dual(a, b, CAMERA_IDEAL, ImuAttitude(60.0, 4.0, -3.0))
    # a 5° tilt at 1.5 m moves the flat-phone fix by ≈ 1.5·tan 5° ≈ 13 cm
    assert np.linalg.norm(est.position_world_m[:2] - T_PAIR[:2]) > 0.08


def test_dual_two_leds_at_the_same_pixel_are_degenerate():
    a, _ = pair_at(0.0)
    b = LedObservation(5, a.u_px, a.v_px, a.diameter_px, PAPER_A_LEDS[5].copy(), 0.2)
    for solver in (solve_dual, solve_dual_legacy):
        est = solver(a, b, CAMERA_IDEAL)
        assert not est.success and "degenerate" in est.reason
    same_place = LedObservation(5, a.u_px + 200, a.v_px, a.diameter_px, a.position_world_m.copy(), 0.2)
    assert "degenerate" in solve_dual(a, same_place, CAMERA_IDEAL).reason


def test_dual_malformed_input_raises():
    a, b = pair_at(0.0)
    bad = LedObservation(5, b.u_px, b.v_px, b.diameter_px, np.array([1.0, np.nan, 2.65]), 0.2)
    with pytest.raises(ValueError, match="obs_b.position_world_m"):
        solve_dual(a, bad, CAMERA_IDEAL)
    with pytest.raises(ValueError, match="obs_a"):
        solve_dual_legacy("led", b, CAMERA_IDEAL)


# --- the legacy ±θ method ---------------------------------------------------------------------


def test_legacy_single_candidate_is_exact():
    # image rotated 90° against the venue: θ2 = β − α is 180° off θ1's rotation and its A/B estimates
    # differ by 2·|AB| ≫ 0.6 m, so only θ1 = α − β survives eq. 8 and it is the right rotation
    a, b = pair_at(90.0)
    c1, c2 = legacy_candidates(a, b, CAMERA_IDEAL)
    assert c1.passes_eq8 and not c2.passes_eq8
    est = solve_dual_legacy(a, b, CAMERA_IDEAL)
    assert est.success and est.reason is None
    np.testing.assert_allclose(est.position_world_m, T_PAIR, atol=1e-9)
    assert est.heading_deg == pytest.approx(90.0)


def test_legacy_averages_when_both_candidates_pass_and_flags_it():
    # image rotated 10° from the venue's 180°: θ2 rotates by 2·10° the wrong way, its A/B estimates
    # differ by 2·|AB|·sin 10° ≈ 0.35 m < 0.6 m, so both pass and the legacy method averages
    # (the camera sits 0.28 m off the LEDs' midpoint: the averaged fix errs by ≈ ½·2 sin 10°·0.28 m;
    # under the midpoint the wrong rotation would be invisible)
    heading = 10.0
    t = np.array([1.25, 1.60, 1.15])
    a, b = pair_at(heading, t=t)
    c1, c2 = legacy_candidates(a, b, CAMERA_IDEAL)
    assert c1.passes_eq8 and c2.passes_eq8
    legacy = solve_dual_legacy(a, b, CAMERA_IDEAL)
    assert legacy.success and legacy.reason.startswith("averaged")
    assert legacy.heading_deg is None
    np.testing.assert_allclose(legacy.position_world_m, 0.5 * (c1.position_world_m + c2.position_world_m))
    legacy_err = np.linalg.norm(legacy.position_world_m[:2] - t[:2])
    assert legacy_err > 0.03  # the averaged fix is centimetres off …
    unique = solve_dual(a, b, CAMERA_IDEAL)  # … while the unique clockwise θ is exact
    np.testing.assert_allclose(unique.position_world_m, t, atol=1e-9)


def test_legacy_eq8_rule_over_all_headings():
    """θ2 passes exactly when both |ΔX|, |ΔY| of R(2(β−α))·AB − AB are ≤ 0.6 m (module docstring)."""
    averaged = []
    for heading in np.arange(0.0, 360.0, 2.5):
        a, b = pair_at(float(heading))
        c1, c2 = legacy_candidates(a, b, CAMERA_IDEAL)
        # θ1 is the true rotation: its A and B estimates coincide, so it always passes
        assert c1.passes_eq8
        np.testing.assert_allclose(c1.position_from_a_world_m, c1.position_from_b_world_m, atol=1e-9)
        AB = (b.position_world_m - a.position_world_m)[:2]
        alpha = math.atan2(AB[1], AB[0])
        beta = math.atan2(b.v_px - a.v_px, b.u_px - a.u_px)
        predicted = geometry.rot_z(2 * (beta - alpha))[:2, :2] @ AB - AB
        measured = c2.position_from_a_world_m[:2] - c2.position_from_b_world_m[:2]
        np.testing.assert_allclose(measured, predicted, atol=1e-9)
        assert c2.passes_eq8 == bool(np.all(np.abs(predicted) <= LEGACY_THRESHOLD_M))
        est = solve_dual_legacy(a, b, CAMERA_IDEAL)
        assert est.success
        if c2.passes_eq8:
            averaged.append(float(heading))
            assert est.reason.startswith("averaged")
        else:
            np.testing.assert_allclose(est.position_world_m, T_PAIR, atol=1e-9)
    # |AB| = 1.019 m along x: θ2 passes while 2|AB||sin(β − α)| stays under ~0.6 m in each axis,
    # i.e. within ≈ ±17° of image rotations 0° and 180° (headings near 0° and 180°): Paper A §4.1's
    # "when the rotation is near 0° or 180°"
    assert averaged and all(
        min(abs(geometry.angle_diff_deg(h, 0.0)), abs(geometry.angle_diff_deg(h, 180.0))) < 20.0
        for h in averaged
    )
