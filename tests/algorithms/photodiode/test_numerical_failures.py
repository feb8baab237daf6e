"""Every photodiode solver answers extreme but well-formed input with a no-fix and a reason, never an
exception or a made-up position (simulate a valid measurement → provoke the failure → assert the no-fix).

Paper C's room, a receiver at (1, 2, 0.75) m, 50 dB. The provocations are the requests that used to give
500s or "fixes" with a null coordinate: powers of 1e308 W, powers of 1e-320 W, a concentrator index
of 1e200, Fisher matrices and surveys that overflow.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.algorithms.photodiode.calibrate import calibrate_leds
from app.algorithms.photodiode.cdma import despread, spreading_codes
from app.algorithms.photodiode.channel import (
    LedEmitter,
    Receiver,
    lambertian_order,
    led_arrays,
    unusable_gain,
)
from app.algorithms.photodiode.crlb import bound_from_fisher, position_crlb
from app.algorithms.photodiode.solve_immune import ImmuneParams, solve_immune
from app.algorithms.photodiode.solve_lsq import solve_lsq
from app.algorithms.photodiode.solve_trilateration import solve_trilateration
from app.simulation.photodiode import (
    PAPER_C_ROOM_SIZE_M,
    paper_c_leds,
    paper_c_receiver,
    simulate_cdma_stream,
    simulate_powers,
)

ROOM = PAPER_C_ROOM_SIZE_M
PRIOR = (0.0, 2.0)
LEDS = paper_c_leds()
RX = paper_c_receiver()
TRUTH = np.array([1.0, 2.0, 0.75])
FAST_IMMUNE = ImmuneParams(max_generations=5)


def _measured(seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    samples = simulate_powers(TRUTH[None, :], LEDS, RX, np.random.default_rng(seed), snr_db=50.0)
    return samples.measured[0], samples.sigmas[0]


def _solve(solver: str, powers, receiver: Receiver = RX, sigmas=None, height_m=None):
    if solver == "lsq":
        return solve_lsq(
            powers, LEDS, receiver, sigmas=sigmas, height_m=height_m, room_size_m=ROOM, z_range_m=PRIOR
        )
    if solver == "trilateration":
        return solve_trilateration(powers, LEDS, receiver, height_m=height_m, z_range_m=PRIOR)
    return solve_immune(
        powers,
        LEDS,
        receiver,
        room_size_m=ROOM,
        z_range_m=PRIOR,
        rng=np.random.default_rng(0),
        params=FAST_IMMUNE,
    )


def _assert_no_fix(result, *words: str) -> None:
    assert not result.success, (result.position_m, result.reason)
    assert result.position_m is None and result.covariance_m2 is None
    assert result.reason is not None and all(w in result.reason for w in words), result.reason


@pytest.mark.parametrize("solver", ["lsq", "trilateration", "immune"])
def test_the_simulated_measurement_is_a_fix(solver: str) -> None:
    """The control: the unprovoked measurement gives a fix near the truth with every solver."""
    powers, sigmas = _measured()
    fix = _solve(solver, powers, sigmas=sigmas if solver == "lsq" else None)
    if solver == "immune":  # 5 generations only: a fix or a plain "no convergence", never an error
        assert fix.success or "no convergence" in (fix.reason or "")
        return
    assert fix.success, fix.reason
    assert np.linalg.norm(fix.position_m - TRUTH) < 0.05


def test_lsq_powers_of_1e308_are_a_numerical_failure_not_a_linalg_error() -> None:
    """Used to raise numpy LinAlgError (500): with weights 1/1e308 the information matrix underflows."""
    powers, _ = _measured()
    provoked = powers * 1e308 / powers.max()
    for height_m in (None, 0.75):
        result = _solve("lsq", provoked, height_m=height_m)
        _assert_no_fix(result)
        assert result.reason.startswith("numerical failure") or "inconsistent" in result.reason


def test_lsq_without_sigmas_refuses_powers_no_position_explains() -> None:
    powers, _ = _measured()
    assert _solve("lsq", powers).success  # control: same powers, plain units
    _assert_no_fix(_solve("lsq", powers * 1e4), "inconsistent", "strongest power")  # 10⁴× too strong


@pytest.mark.parametrize("solver", ["lsq", "trilateration", "immune"])
def test_a_concentrator_index_of_1e200_is_answered_not_raised(solver: str) -> None:
    """n² overflows (OverflowError in Receiver.concentrator_gain, K = inf): every solver says so."""
    receiver = Receiver(concentrator_index=1e200)
    assert receiver.concentrator_gain == math.inf
    assert unusable_gain(led_arrays(LEDS, receiver)) is not None
    powers, _ = _measured()
    _assert_no_fix(_solve(solver, powers, receiver=receiver), "numerical failure", "gain K")


def test_trilateration_never_returns_a_nan_coordinate() -> None:
    """Powers of 1e-320 make d = (K h²/P)^¼ overflow; the linear solve gave (NaN, NaN, 0) as a "fix"."""
    powers, _ = _measured()
    for provoked in (np.full(4, 1e-320), powers * 1e-314):
        for height_m in (None, 0.75):
            _assert_no_fix(
                _solve("trilateration", provoked, height_m=height_m), "numerical failure", "distance"
            )


def test_trilateration_refuses_ranges_no_position_fits() -> None:
    """Powers of 1e308 W put the receiver "at" every LED at once: a 2.6 m residual is not a fix."""
    _assert_no_fix(_solve("trilateration", np.full(4, 1e308)), "no position fits")
    _assert_no_fix(_solve("trilateration", np.full(4, 1e308), height_m=1.0), "no position fits")


def test_trilateration_with_leds_on_the_floor_is_a_no_fix() -> None:
    """LEDs stored at floor level leave no height below them: trilateration used to raise ValueError."""
    floor = tuple(
        LedEmitter(position_m=(x, y, 0.0), power_w=5.0, order_m=1.0) for x, y in ((0, 0), (3, 0), (0, 3))
    )
    result = solve_trilateration(np.full(3, 1e-6), floor, RX, z_range_m=PRIOR)
    _assert_no_fix(result, "empty z range")
    result = solve_immune(np.full(3, 1e-6), floor, RX, room_size_m=ROOM, rng=np.random.default_rng(0))
    _assert_no_fix(result, "below the lowest candidate height")


def test_immune_with_no_finite_fitness_says_numerical_failure() -> None:
    _assert_no_fix(_solve("immune", np.full(4, 1e-320)), "numerical failure", "finite fitness")


def test_crlb_of_an_overflowing_fisher_matrix_is_unknown_not_an_error() -> None:
    _, sigmas = _measured()
    good = position_crlb(TRUTH, LEDS, RX, sigmas)
    assert 0 < good.rms_m < 0.05
    for fisher in (
        np.full((3, 3), np.nan),
        np.full((3, 3), np.inf),
        np.diag([1e-320, 1e-320, 1e-320]),
        np.zeros((3, 3)),
    ):
        bound = bound_from_fisher(fisher)
        assert bound.rms_m == math.inf and np.all(np.isinf(bound.covariance_m2))
    tiny = position_crlb(TRUTH, LEDS, RX, np.full(4, 5e-324))  # ∇P/σ overflows
    assert tiny.rms_m == math.inf


def test_calibration_of_a_1e308_survey_is_a_per_led_numerical_failure() -> None:
    """Used to raise "Residuals are not finite in the initial point" (500); now each LED says why."""
    positions = np.array([(x, y, z) for x in (0.5, 1.5, 2.5) for y in (0.5, 1.5, 2.5) for z in (0.5, 1.5)])
    clean = simulate_powers(positions, LEDS, RX, np.random.default_rng(2), snr_db=40.0).measured
    control = calibrate_leds(positions, clean, LEDS)
    assert control.success and np.all(np.isfinite(control.gain_k))
    provoked = calibrate_leds(positions, clean / clean.max() * 1e308, LEDS)
    assert not provoked.success and np.all(np.isnan(provoked.gain_k))
    assert set(provoked.led_reasons) == {0, 1, 2, 3}
    assert all("numerical failure" in why for why in provoked.led_reasons.values()), provoked.led_reasons
    at_the_led = np.vstack([positions, [[0.0, 0.0, 4.0]]])  # a survey point at LED 0 (d = 0)
    result = calibrate_leds(at_the_led, np.vstack([clean, clean[:1]]), LEDS)
    assert result.success and np.all(np.isfinite(result.gain_k))  # that point is simply not usable


def test_despreading_overflowing_samples_is_a_failed_result() -> None:
    stream = simulate_cdma_stream(TRUTH, LEDS, RX, np.random.default_rng(4), sigma_sample_w=1e-9)
    codes = spreading_codes("walsh", 8, [0, 1, 2, 3])
    kw = {"sample_rate_hz": stream.sample_rate_hz, "chip_rate_hz": stream.chip_rate_hz, "codes": codes}
    assert despread(stream.samples, **kw).success  # control
    huge = stream.samples / np.abs(stream.samples).max() * 1e308
    for search_phase in (False, True):
        result = despread(huge, **kw, search_phase=search_phase)
        assert not result.success and result.powers is None
        assert "numerical failure" in (result.reason or ""), result.reason
    with pytest.raises(ValueError, match="chip rate"):
        despread(stream.samples, sample_rate_hz=1e9, chip_rate_hz=1e-300, codes=codes)


def test_a_half_power_angle_too_small_for_float_is_a_value_error() -> None:
    assert lambertian_order(60.0) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="too small"):
        lambertian_order(1e-10)  # cos rounds to 1: m = −ln 2 / 0 used to raise ZeroDivisionError


def test_walsh_codes_are_built_row_by_row_not_as_an_n_squared_matrix() -> None:
    """spreading_codes used to build the whole 4096 × 4096 Hadamard matrix (134 MB, ~1.7 s per request)."""
    from app.algorithms.photodiode.cdma import walsh_codes, walsh_rows

    for length in (2, 8, 64, 512):
        np.testing.assert_array_equal(walsh_rows(length, np.arange(length)), walsh_codes(length))
    np.testing.assert_array_equal(spreading_codes("walsh", 8, [0, 3, 6]), walsh_codes(8)[[1, 4, 7]])
    codes = spreading_codes("walsh", 4096, [0, 1, 2, 3])
    assert codes.shape == (4, 4096) and codes.dtype == np.int8
    np.testing.assert_array_equal(codes.astype(int) @ codes.T.astype(int), 4096 * np.eye(4))  # orthogonal
    with pytest.raises(ValueError, match="code_indices"):
        spreading_codes("walsh", 8, [7])
