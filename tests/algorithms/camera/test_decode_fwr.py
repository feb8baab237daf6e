"""Paper A's fringe-width-ratio decoder: its ratios, its two decoding modes, its adaptive threshold, and
round trips on simulated phone frames (linear, tone-curved, tone-curved + diffuser)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from app.algorithms import geometry
from app.algorithms.beacons import manchester
from app.algorithms.beacons.waveform import paper_a_waveform
from app.algorithms.camera.decode_fwr import (
    balance_widths,
    classify_stripes,
    decode_fwr,
    line_stripes,
    linear_light,
    single_header_code_table,
    stripe_edges,
)
from app.algorithms.camera.detect import detect_leds
from app.algorithms.camera.results import LedBlob
from app.algorithms.camera.stripes import cyclic_runs_from_slots
from app.simulation.camera import SimOptions, paper_a_front_camera, simulate_frame
from app.simulation.scenes import paper_a_room, scene_leds
from tests.helpers.camera_frames import frames, ids, rate, striped_blob


def test_step7_ratios() -> None:
    w = np.array([10, 16.4, 16.6, 30, 30.1, 10, 16.4, 16.6])
    white = np.array([True] * 5 + [False] * 3)
    # white: < 1.6 → W1, 1.6–3 → W2, > 3 → W5; black: > 1.65 → B2 else B1 (Paper A step 7)
    assert classify_stripes(w, white, 10, 10) == ["W1", "W2", "W2", "W2", "W5", "B1", "B1", "B2"]


def test_two_headers_step_6_1() -> None:
    for beacon_id in (1, 5, 9, 200):
        slots = manchester.paper_a_slots(beacon_id)
        # 2.3 periods: two complete headers on the line
        blob = striped_blob(slots, 4.0, int(2.3 * 22 * 4), phase_slots=17.5)
        assert decode_fwr(blob).value == beacon_id


def test_single_header_window_step_6_2() -> None:
    slots = manchester.paper_a_slots(6)
    # 1.3 periods with the header near the middle: one complete header, 7 stripes before, 8 after
    blob = striped_blob(slots, 5.0, int(1.3 * 22 * 5), phase_slots=22 - 14.0)
    r = decode_fwr(blob, ids=range(1, 10))
    assert r.value == 6
    table = single_header_code_table(tuple(range(1, 10)))
    assert len(table) == 9 and all(len(k) == 16 for k in table)


def test_known_limit_no_w1_stripe() -> None:
    # 0x55: every data white stripe is 2 slots, so the shortest white is a W2 (faithful failure)
    runs = cyclic_runs_from_slots(manchester.paper_a_slots(0x55))
    assert min(n for high, n in runs if high) == 2
    blob = striped_blob(manchester.paper_a_slots(0x55), 4.0, int(2.3 * 22 * 4), phase_slots=17.5)
    r = decode_fwr(blob)
    assert r.value is None and r.reason


# --- step 2: the adaptive threshold, on synthetic lines with a known signal -------------------------

#: Paper A's phone (app.simulation.camera.paper_a_front_camera): 80 µs slot / 15 µs row, 100 µs / 15 µs
ROWS_PER_SLOT = 80.0 / 15.0
EXPOSURE_ROWS = 100.0 / 15.0


def _phone_line(
    beacon_id: int,
    n_rows: int,
    phase_slots: float,
    peak: float,
    rng: np.random.Generator,
    *,
    rim: float = 0.05,
    gamma: float = 2.2,
) -> np.ndarray:
    """Grey codes (n_rows,) of a lamp's middle line as a phone delivers it.

    Row i integrates the slot signal over [i, i + EXPOSURE_ROWS] rows (docs/physics.md §1.1); the lamp
    is peaked, ``rim + (peak − rim)(1 − u²)^1.5`` of full scale (u: −1…1 along the line; peak > 1
    saturates); ambient 3 %; noise σ 0.4 % of full scale; clipped, then encoded with a 1/γ tone curve
    and rounded to 8 bits (docs/physics.md §7b).
    """
    slots = manchester.paper_a_slots(beacon_id)
    sub = 24  # time samples per row
    m = round(EXPOSURE_ROWS * sub)
    t_rows = np.arange(n_rows * sub + m) / sub
    on = slots[(t_rows / ROWS_PER_SLOT + phase_slots).astype(int) % slots.size].astype(float)
    cumulative = np.concatenate([[0.0], np.cumsum(on)])
    starts = np.arange(n_rows) * sub
    level = (cumulative[starts + m] - cumulative[starts]) / m  # §1.1: mean LED level over the exposure
    u = (np.arange(n_rows) - (n_rows - 1) / 2) / (n_rows / 2)
    envelope = rim + (peak - rim) * (1.0 - u**2) ** 1.5
    linear = np.clip(0.03 + envelope * level + rng.normal(0.0, 0.004, n_rows), 0.0, 1.0)
    # §7b: display encoding V = L^(1/γ), then 8-bit rounding
    return np.rint(255.0 * linear ** (1.0 / gamma))


def _line_blob(line: np.ndarray) -> LedBlob:
    sub = np.repeat(line.astype(np.uint8)[:, None], 21, axis=1)
    n = line.size
    return LedBlob(10, n / 2, n, 1.0, 10, n / 2, (0, 0, 21, n), sub, np.ones_like(sub, dtype=bool))


def _synthetic_rate(peak: float, seed: int, tone_gamma: float = 2.2) -> float:
    rng = np.random.default_rng(seed)
    ok = []
    for beacon_id in range(1, 10):
        for phase in np.linspace(0.0, 22.0, 4, endpoint=False):
            # 300 rows ≈ 56 slots ≈ 2.5 periods: Paper A's lamp at ≈ 1.4 m
            line = _phone_line(beacon_id, 300, float(phase), peak, rng)
            ok.append(decode_fwr(_line_blob(line), tone_gamma=tone_gamma).value == beacon_id)
    return rate(ok)


@pytest.mark.parametrize("peak", [1.0, 1.8, 3.0])
def test_adaptive_threshold_on_gamma_peaked_lines(peak: float) -> None:
    # 36 lines (ids 1–9 × 4 phases) per saturation level, gamma 2.2, rim at 5 %: measured 36/36 at
    # peak 1.0 and 1.8, 35–36/36 at 3.0 (3× saturated middle); one miss allowed at 3.0
    r = _synthetic_rate(peak, seed=11)
    assert r >= (1.0 if peak < 2 else 0.97)


def test_linear_light_matters_on_gamma_lines() -> None:
    # the same lines read as if linear (γ = 1): half-way in gamma space narrows every B2 towards B1;
    # measured 0.2–0.3 at peak 1.8 — the linearisation of step 2 (Choice a) is what the decoder needs
    assert _synthetic_rate(1.8, seed=12, tone_gamma=1.0) < 0.6 < _synthetic_rate(1.8, seed=12)


def test_linear_light_inverts_the_tone_curve() -> None:
    codes = np.array([0.0, 64.0, 128.0, 255.0])
    # (code/255)^γ: 0 and full scale are fixed points; mid-grey 128 is 22 % linear at γ = 2.2
    lin = linear_light(codes, 2.2)
    assert lin[0] == 0.0 and lin[-1] == 1.0
    assert lin[2] == pytest.approx((128 / 255) ** 2.2, rel=1e-12)
    with pytest.raises(ValueError, match="tone_gamma"):
        linear_light(codes, 0.0)


def test_edges_are_sub_row_and_follow_the_envelope() -> None:
    rng = np.random.default_rng(5)
    beacon_id = 3
    line = _phone_line(beacon_id, 300, 4.0, 1.0, rng, rim=0.08)
    edges, rising, threshold = stripe_edges(line)
    assert edges.size > 20 and np.all(np.diff(edges) > 0)
    # colours alternate (Paper A step 4) and edges are fractional rows
    assert np.all(rising[1:] != rising[:-1])
    assert np.any(np.abs(edges - np.rint(edges)) > 0.1)
    # the per-edge threshold follows the envelope: lower at the dim rim than in the bright middle
    finite = np.isfinite(threshold)
    mid = threshold[140:160][finite[140:160]]
    end = threshold[:20][finite[:20]]
    assert end.max() < 0.5 * mid.min()
    # widths: every complete stripe is within 0.35 slot of a whole number of slots (1, 2, 5 or 6);
    # 0.35 slot ≈ 1.9 rows leaves room for the exposure's ramp asymmetry of a B1 between long whites
    widths, _ = line_stripes(line)
    slots = widths / ROWS_PER_SLOT
    assert np.all(np.abs(slots - np.rint(slots)) < 0.35)


def test_balance_removes_a_local_bias() -> None:
    # 40 alternating one-slot stripes (5 rows); the middle 20 carry a threshold bias of 2 rows
    # (whites 7, blacks 3), as in a saturated lamp middle
    n = 40
    white = np.arange(n) % 2 == 0
    widths = np.full(n, 5.0)
    core = slice(10, 30)
    widths[core] = np.where(white[core], 7.0, 3.0)
    out = balance_widths(widths, white)
    # away from the core's boundary (±4 stripes: the window half-width) the bias is removed exactly
    assert np.allclose(out[:6], 5.0) and np.allclose(out[14:26], 5.0) and np.allclose(out[34:], 5.0)
    with pytest.raises(ValueError):
        balance_widths(widths, white[:-1])


# --- round trips on simulated frames ---------------------------------------------------------------


def test_round_trip_default_sensor() -> None:
    truth = ids(16, 71)
    got = list(frames("manchester", truth, seed=71, options=SimOptions()))
    r = rate([b is not None and decode_fwr(b, ids=range(1, 10)).value == v for v, b in got])
    print(f"fwr decode rate, default sensor, 0.5–2 m: {r:.2f}")
    # measured 15/16 on this seeded set (0.81 with the old global Otsu threshold); the miss is a 2 m
    # frame whose single header has fewer than 8 stripes after it on the line (step 6-2's window)
    assert r >= 15 / 16


CONDITIONS: dict[str, dict[str, object]] = {
    # today's simulator (linear frames, flat saturating lamp)
    "sim": {},
    # phone frames: sRGB tone curve (docs/physics.md §7b)
    "gamma": {"tone_curve": "srgb"},
    # phone frames behind a frosted dome: sRGB + peaked lamp (rim at 4 % of the centre)
    "gamma+diffuser": {"tone_curve": "srgb", "lamp_profile": "diffuser"},
}


def _bench_blobs(
    extra: dict[str, object], distance_m: float, n: int, rng: np.random.Generator
) -> list[tuple[int, LedBlob | None]]:
    """Frames as app.bench.camera.bench_decode_rate makes them, the lamp under the camera (LED 5) given
    a random Paper A id 1–9; returns (true id, matched blob or None)."""
    scene = paper_a_room()
    sim_leds, _ = scene_leds(scene)
    camera = paper_a_front_camera()
    out: list[tuple[int, LedBlob | None]] = []
    for _ in range(n):
        value = int(rng.integers(1, 10))
        target = dataclasses.replace(sim_leds[4], waveform=paper_a_waveform(value), beacon_value=value)
        leds = [*sim_leds[:4], target, *sim_leds[5:]]
        offset = rng.uniform(-0.25, 0.25, size=2) * distance_m
        position = np.array([*(target.position_world_m[:2] + offset), scene.size_z_m - distance_m])
        tilt, tilt_dir = rng.uniform(0.0, 5.0), rng.uniform(0.0, 2 * math.pi)
        # the phone's front camera looking up (as the benchmark does)
        R = geometry.R_world_front_camera(
            rng.uniform(0, 360), tilt * math.cos(tilt_dir), tilt * math.sin(tilt_dir)
        )
        speed, direction = rng.uniform(0.2, 0.8), rng.uniform(0, 2 * math.pi)
        options = SimOptions(
            camera_velocity_world_m_s=(speed * math.cos(direction), speed * math.sin(direction), 0.0),
            camera_angular_velocity_cam_rad_s=(0.0, 0.0, rng.uniform(-0.5, 0.5)),
            **extra,  # type: ignore[arg-type]
        )
        frame = simulate_frame(camera, leds, R, position, options=options, rng=rng)
        truth = frame.truth(target.led_id)
        blob = None
        if truth.visible:
            near = [
                b
                for b in detect_leds(frame.image)
                if math.hypot(
                    b.centre_u_px - truth.rendered_centre_px[0], b.centre_v_px - truth.rendered_centre_px[1]
                )
                < max(truth.diameter_px / 2.0, 4.0)
            ]
            blob = near[0] if near else None
        out.append((value, blob))
    return out


@pytest.mark.parametrize("condition", list(CONDITIONS))
def test_decode_rate_vs_distance(condition: str) -> None:
    # Paper A fig. 11's test, reduced: 6 moving frames at each of 0.5, 1.0 and 1.5 m (the paper: ≥ 99 %
    # within 1.5 m on real frames). Full sweep (50 frames per distance, 0.5–2.65 m) measured 150/150
    # within 1.5 m for each condition, no wrong id; the old decoder (global Otsu) 58 %, 58 % and 0 %.
    rng = np.random.default_rng(20221019 + list(CONDITIONS).index(condition))
    ok = wrong = total = 0
    for distance in (0.5, 1.0, 1.5):
        for value, blob in _bench_blobs(CONDITIONS[condition], distance, 6, rng):
            total += 1
            got = decode_fwr(blob).value if blob is not None else None
            ok += got == value
            wrong += got is not None and got != value
    print(f"fwr on {condition}: {ok}/{total} decoded, {wrong} wrong")
    # one miss in 18 allowed: 150/150 in the full sweep puts the true rate above 98 % (95 % bound)
    assert ok >= total - 1
    assert wrong == 0
