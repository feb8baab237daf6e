"""make_fix never hands out a non-finite number: a solver "success" with NaN/inf becomes a no-fix.

And geometry.tilt_from_gravity scales before the norm, so a huge gravity reading is not a flat phone.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.algorithms import geometry
from app.algorithms.fix import NUMERICAL_FAILURE, ObservedLed, make_fix
from app.simulation.scenes import paper_c_room, scene_snapshot

VENUE = scene_snapshot(paper_c_room())
LEDS = (ObservedLed(used=True, led_id=1, power=1e-6, power_sigma=1e-8, snr_db=40.0),)


def _fix(**kw):
    args = {
        "modality": "pd",
        "method": "lsq",
        "success": True,
        "reason": None,
        "leds": LEDS,
        "timings_ms": {},
    }
    args.update(kw)
    return make_fix(VENUE, **args)


def test_a_finite_success_passes_through_unchanged() -> None:
    cov = np.diag([1e-4, 4e-4, 9e-4])
    fix = _fix(position_m=[1.0, 2.0, 0.5], covariance_m2=cov, crlb_m=0.01, residual=0.3, heading_deg=370.0)
    assert fix.success and fix.no_fix_reason is None
    np.testing.assert_array_equal(fix.position_m, [1.0, 2.0, 0.5])
    assert fix.accuracy_m == pytest.approx(math.sqrt(5.991 * 4e-4))
    assert fix.heading_deg == pytest.approx(10.0) and fix.crlb_m == 0.01 and fix.residual == 0.3
    assert fix.leds == LEDS


@pytest.mark.parametrize(
    ("kw", "what"),
    [
        ({"position_m": [math.nan, math.nan, 0.0]}, "position"),  # trilateration's old x_m: null
        ({"position_m": [1.0, math.inf, 0.5]}, "position"),
        ({"position_m": [1.0, 2.0, 0.5], "covariance_m2": np.full((3, 3), math.inf)}, "covariance"),
        ({"position_m": [1.0, 2.0, 0.5], "covariance_m2": np.diag([1.0, math.nan, 1.0])}, "covariance"),
        ({"position_m": [1.0, 2.0, 0.5], "heading_deg": math.nan}, "heading"),
    ],
)
def test_a_non_finite_success_is_a_numerical_failure_no_fix(kw: dict, what: str) -> None:
    fix = _fix(**kw)
    assert not fix.success and fix.position_m is None
    assert fix.no_fix_reason is not None and fix.no_fix_reason.startswith(NUMERICAL_FAILURE)
    assert what in fix.no_fix_reason
    assert fix.covariance_m2 is None and fix.accuracy_m is None and fix.heading_deg is None
    assert not any(led.used for led in fix.leds)  # no LED was "used" for a fix that is not given


def test_non_finite_side_numbers_are_dropped_not_shown() -> None:
    led = ObservedLed(used=True, led_id=1, power=1e-6, power_sigma=1e-30, snr_db=math.inf, residual=math.nan)
    fix = _fix(position_m=[1.0, 2.0, 0.5], crlb_m=math.inf, residual=math.nan, leds=(led,))
    assert fix.success  # the position is fine; only the side numbers were not
    assert fix.crlb_m is None and fix.residual is None
    assert fix.leds[0].snr_db is None and fix.leds[0].residual is None and fix.leds[0].power == 1e-6
    no_fix = _fix(success=False, reason="too few LEDs", position_m=None, residual=math.inf)
    assert no_fix.no_fix_reason == "too few LEDs" and no_fix.residual is None


def test_huge_gravity_is_scaled_before_the_norm() -> None:
    # a phone tilted 45° (roll): (−sin 45°, 0, cos 45°) at any scale; the unscaled norm of 1e200 overflows
    for scale in (9.81, 1e-3, 1e200, 1.7e308):
        pitch, roll = geometry.tilt_from_gravity((-scale, 0.0, scale))
        assert pitch == pytest.approx(0.0) and roll == pytest.approx(45.0), scale
    pitch, _ = geometry.tilt_from_gravity((0.0, 1e300, 1e300))
    assert pitch == pytest.approx(45.0)
    with pytest.raises(ValueError, match="zero"):
        geometry.tilt_from_gravity((1e-300, 0.0, 0.0))


def test_gravity_scaling_is_exact_for_ordinary_readings() -> None:
    rng = np.random.default_rng(5)
    for g in rng.normal(size=(200, 3)) * 9.81:
        up = g / float(np.linalg.norm(g))  # the unscaled formula
        expected = (
            math.degrees(math.asin(max(-1.0, min(1.0, up[1])))),
            math.degrees(math.atan2(-up[0], up[2])),
        )
        assert geometry.tilt_from_gravity(g) == expected  # bit for bit
