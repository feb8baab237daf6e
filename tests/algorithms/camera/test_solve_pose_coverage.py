"""solve_pose's reported uncertainty against a seeded Monte-Carlo with real-world error sources.

Ground truth: a random camera pose in Paper A's room (0.5–2 m below the ceiling, tilt ≤ 10°); the
LED centres and lampshade outlines are projected with ``geometry.project_points`` (through
``tests.helpers.camera_poses.observe``, lens distortion included). Then every error the default
noise model claims to cover is applied:

* pixel centres: Gaussian, σ drawn per frame in 0.5–1.5 px (stated to the solver as pixel_sigma_px);
* map: every LED's venue position handed to the solver is off by N(0, 1 cm) per axis;
* apparent diameters: a per-frame detector bias drawn in 0–4 % plus 2 % noise per LED;
* IMU: tilt σ 0.5°, heading σ 3° (the solver's defaults).

The solver runs at its defaults (map_sigma_m 1 cm, diameter_rel_sigma 5 %). Asserted per LED count
(1, 2, ≥ 3; 200 frames each): the true horizontal error lies within the reported 95 % horizontal
radius (``fix.horizontal_radius_95_m``) for 90–98 % of fixes and never beyond 3× it; the heading
error within 1.96 heading_sigma_deg for 90–99 % of fixes.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.algorithms import geometry
from app.algorithms.camera.results import LedObservation
from app.algorithms.camera.solve_pose import solve_pose
from app.algorithms.fix import horizontal_radius_95_m
from tests.helpers.camera_poses import CAMERA, noisy_imu, observe, random_pose

FRAMES = 200
MAP_SIGMA_M = 0.01
SIZE_BIAS_RANGE = (0.0, 0.04)
SIZE_NOISE_REL = 0.02


def _trials(
    rng: np.random.Generator, min_leds: int, exact: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Horizontal error / r95, horizontal error (m), |heading error| / σ_heading and
    (3-D error, √tr Σ) pairs (m, (FRAMES, 2)) over FRAMES fixes.

    ``exact``: keep ``min_leds`` of the visible LEDs (a frame where the others are blocked), else all.
    """
    ratio: list[float] = []
    err_m: list[float] = []
    heading_z: list[float] = []
    error_and_bound: list[tuple[float, float]] = []
    while len(ratio) < FRAMES:
        t, psi, pitch, roll = random_pose(rng)
        visible = observe(t, psi, pitch, roll)
        if len(visible) < min_leds:
            continue
        if exact:
            visible = [visible[k] for k in sorted(rng.choice(len(visible), min_leds, replace=False))]
        sigma_px = rng.uniform(0.5, 1.5)
        bias = rng.uniform(*SIZE_BIAS_RANGE)
        observations = [
            LedObservation(
                o.led_id,
                o.u_px + rng.normal(0.0, sigma_px),
                o.v_px + rng.normal(0.0, sigma_px),
                o.diameter_px * (1.0 + bias) * (1.0 + rng.normal(0.0, SIZE_NOISE_REL)),
                o.position_world_m + rng.normal(0.0, MAP_SIGMA_M, 3),
                o.diameter_m,
            )
            for o in visible
        ]
        est = solve_pose(observations, CAMERA, noisy_imu(rng, psi, pitch, roll), pixel_sigma_px=sigma_px)
        assert est.success, est.reason  # IMU tilt + heading: every frame with an LED has a fix
        assert est.position_world_m is not None and est.covariance_m2 is not None
        assert est.heading_deg is not None and est.heading_sigma_deg is not None
        horizontal_m = float(np.hypot(*(est.position_world_m - t)[:2]))
        ratio.append(horizontal_m / horizontal_radius_95_m(est.covariance_m2))
        err_m.append(horizontal_m)
        heading_z.append(abs(geometry.angle_diff_deg(est.heading_deg, psi)) / est.heading_sigma_deg)
        error_and_bound.append(
            (float(np.linalg.norm(est.position_world_m - t)), math.sqrt(float(np.trace(est.covariance_m2))))
        )
    return np.array(ratio), np.array(err_m), np.array(heading_z), np.array(error_and_bound)


@pytest.mark.parametrize(
    "min_leds, exact, seed",
    [(1, True, 101), (2, True, 102), (3, False, 103)],
    ids=["1 LED", "2 LEDs", ">=3 LEDs"],
)
def test_reported_95_percent_radius_covers_the_true_error(min_leds: int, exact: bool, seed: int) -> None:
    """Coverage of the 95 % horizontal radius and of the heading σ, per LED count.

    Measured over 1500 frames per count (seed 100): radius coverage 97.3 % (1 LED), 96.3 % (2),
    96.3 % (≥ 3) — above 95 % because the circle of the ellipse's larger axis holds more than the
    ellipse, and for 1 LED because the 5 % size σ exceeds this test's ≈ 3 % RMS size error. With 200
    frames the coverage's binomial σ is ≈ 1.2 %, so [90 %, 98 %] is the brief's band, not a wide
    margin (over seeds 0–9 the 200-frame coverage spanned 94–99 % for 1 LED, 92.5–97.5 % for 2,
    91–98.5 % for ≥ 3). The worst error seen was 1.9× the radius; 3× allows for heavy tails.
    """
    ratio, err_m, heading_z, error_and_bound = _trials(np.random.default_rng(seed), min_leds, exact)
    # √tr Σ is the fix's crlb_m (app.algorithms.camera.pipeline): the RMS 3-D error over the RMS bound
    # measured 0.70 (1 LED: the stated 5 % size σ exceeds this test's ≈ 3 % size error), 0.99 (2), 1.06
    # (≥ 3) on these seeds; over seeds 0–7 it spanned 0.955–1.083 (2 LEDs) and 0.97–1.06 (≥ 3), a spread
    # of ≈ 4.5 %, so [0.85, 1.2] is ≈ 3 σ wide. Above 1.2 the stated covariance is too optimistic (or the
    # solver inefficient); below 0.85 it is loose
    efficiency = math.sqrt(np.mean(error_and_bound[:, 0] ** 2) / np.mean(error_and_bound[:, 1] ** 2))
    assert efficiency <= 1.2, f"RMS 3-D error {efficiency:.2f}× the RMS Cramér–Rao bound"
    if min_leds >= 2:
        assert efficiency >= 0.85, f"RMS 3-D error only {efficiency:.2f}× the bound: the bound is loose"
    coverage = float(np.mean(ratio <= 1.0))
    assert 0.90 <= coverage <= 0.98, (
        f"95 % radius covers {coverage:.1%} (mean error {err_m.mean() * 100:.1f} cm)"
    )
    assert float(ratio.max()) < 3.0, f"worst error {ratio.max():.2f}× the 95 % radius"
    # heading: |error| ≤ 1.96 σ for a calibrated Gaussian 95 % of the time; [90 %, 99 %] for 200 frames
    heading_coverage = float(np.mean(heading_z <= 1.96))
    assert 0.90 <= heading_coverage <= 0.99, f"heading within 1.96 σ for {heading_coverage:.1%}"
    assert math.isfinite(float(err_m.mean()))
