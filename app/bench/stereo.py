"""``vlp bench stereo``: Paper B's tests in simulation, Paper B's method against ours, same frames.

Every frame pair is rendered by :func:`app.simulation.stereo.simulate_stereo_pair` (the camera simulator
for each eye) and run through the whole pipeline :func:`app.algorithms.stereo.pipeline.locate_stereo`.

1. **Grid** (Paper B §3.2): a 5 × 5 grid over 2 × 2 m, 2.6 m below Paper B's pair of Ø 7 cm downlights
   0.6 m apart (rig 0.5 m above the floor, lights at 3.1 m), the rig turned 45° so every grid point
   sees both lamps whole in a 1280 × 720 frame. Dual-LED (both lamps, the photodiode heard both ids) and
   single-LED (one lamp); a compass with 3° noise, and a "magnet" case with a +20° bias on top. The tilt
   the solvers get carries 0.1° noise. Methods: Paper B (eq. 2 / §2.6) and ours (joint least squares),
   each with Paper B's circularity-weighted centre and with our plain (outline) centre.
2. **Ranging** (Paper B Table 2): one lamp straight above at 1–4 m, 800 × 600, 1280 × 720 and 1920 × 1080
   (70° horizontal field of view each), 2σ of the triangulated depth error next to Paper B's figures and
   next to the Z² law 2·√2·σ_c·Z²/(f·B) with σ_c the measured lamp-centre scatter at that distance.
3. **Realistic grid**: the grid with a drawn real-phone image formation per pair (lamp profiles, ISP tone
   curve, blur, noise: :func:`app.simulation.camera.realistic_options`), the map surveyed with 1 cm errors
   (the solver's LED positions are off by N(0, 1 cm) per axis, the venue states σ = 1 cm), ours only
   against Paper B; `accuracy_m` coverage.
4. **Time** per stereo pair at 1280 × 720 (detect both, match, triangulate, solve), one core.
"""

from __future__ import annotations

import math
import statistics
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.algorithms import geometry
from app.algorithms.camera.intrinsics import ImuAttitude
from app.algorithms.fix import Fix
from app.algorithms.stereo.pipeline import StereoOptions, locate_stereo
from app.algorithms.stereo.rig import paper_b_rig
from app.algorithms.venue import MapLed, VenueSnapshot
from app.bench.report import finish_run, fmt, machine_facts, summarize, table
from app.simulation import stereo as stereo_sim
from app.simulation.camera import SimLed, realistic_options

#: Paper B Table 2: ranging 2σ error (cm) at 100/200/300/400 cm for each resolution
PAPER_B_RANGING_2SIGMA_CM = {
    (800, 600): (1.2, 5.8, 13.8, 25.2),
    (1280, 720): (1.0, 3.2, 8.2, 17.8),
    (1920, 1080): (0.6, 2.8, 5.2, 11.2),
}
RANGING_DEPTHS_M = (1.0, 2.0, 3.0, 4.0)
#: Paper B's anchors: dual-LED 3-D error < 5 cm, heading error < 1.4°
PAPER_B_DUAL_MAX_CM = 5.0
PAPER_B_HEADING_DEG = 1.4
ROW_TIME_S = stereo_sim.DEFAULT_ROW_TIME_S
GRID_HEADING_DEG = 45.0
COMPASS_SIGMA_DEG = 3.0
MAGNET_BIAS_DEG = 20.0
TILT_SIGMA_DEG = 0.1
METHODS = (("paper_b", "weighted"), ("paper_b", "plain"), ("ours", "weighted"), ("ours", "plain"))


@dataclass(frozen=True)
class StereoBenchConfig:
    grid_n: int = 5
    ranging_trials: int = 40
    timing_pairs: int = 30
    realistic_repeats: int = 2
    seed: int = 20261221


STEREO_SMOKE = StereoBenchConfig(grid_n=2, ranging_trials=3, timing_pairs=2, realistic_repeats=1)


def run(config: StereoBenchConfig, out: Path) -> dict[str, Any]:
    started = time.perf_counter()
    result: dict[str, Any] = {"benchmark": "stereo", "config": asdict(config), "machine": machine_facts()}
    result["grid"] = bench_grid(config, realistic=False)
    print(render_grid(result["grid"], "Grid"))
    result["realistic"] = bench_grid(config, realistic=True)
    print(render_grid(result["realistic"], "Realistic grid"))
    result["ranging"] = bench_ranging(config)
    print(render_ranging(result["ranging"]))
    result["timing"] = bench_timing(config)
    print(render_timing(result["timing"]))
    return finish_run(out, result, started)


def render(result: dict[str, Any]) -> str:
    return "\n".join(
        [
            render_grid(result["grid"], "Grid"),
            render_grid(result["realistic"], "Realistic grid"),
            render_ranging(result["ranging"]),
            render_timing(result["timing"]),
        ]
    )


# --- the venue -------------------------------------------------------------------------------------------


def _venue(leds: list[SimLed], rng: np.random.Generator | None, map_sigma_m: float) -> VenueSnapshot:
    """Paper B's corridor with its two lamps; with ``rng``, the map positions are surveyed with errors."""
    mapped = []
    for led in leds:
        p = np.asarray(led.position_world_m, dtype=float)
        if rng is not None:
            p = p + rng.normal(0.0, map_sigma_m, 3)
        mapped.append(
            MapLed(
                id=led.led_id,
                beacon_scheme=led.beacon_scheme,
                beacon_value=led.beacon_value,
                x_m=float(p[0]),
                y_m=float(p[1]),
                z_m=float(p[2]),
                diameter_m=led.diameter_m,
            )
        )
    return VenueSnapshot(
        id=1,
        map_version=1,
        size_x_m=12.0,
        size_y_m=2.5,
        size_z_m=3.1,
        leds=tuple(mapped),
        map_sigma_m=map_sigma_m,
    )


def _grid_points(n: int) -> list[tuple[float, float]]:
    xs = np.linspace(0.5, 2.5, n)
    ys = np.linspace(0.25, 2.25, n)
    return [(float(x), float(y)) for y in ys for x in xs]


# --- 1 and 3. the grid ---------------------------------------------------------------------------------


def bench_grid(config: StereoBenchConfig, *, realistic: bool) -> dict[str, Any]:
    rng = np.random.default_rng(config.seed + (1 if realistic else 0))
    rig = paper_b_rig(1280, 720)
    pair_leds = stereo_sim.paper_b_pair_leds()
    repeats = config.realistic_repeats if realistic else 1
    cases: dict[str, dict[str, list[Any]]] = {}
    for mode in ("dual", "single"):
        leds = pair_leds if mode == "dual" else pair_leds[:1]
        heard = tuple((led.beacon_scheme, led.beacon_value) for led in leds)
        for compass in ("compass 3°", "magnet +20°"):
            for _ in range(repeats):
                for x, y in _grid_points(config.grid_n):
                    pose = stereo_sim.StereoPose(
                        np.array([x, y, stereo_sim.PAPER_B_RIG_HEIGHT_M]), heading_deg=GRID_HEADING_DEG
                    )
                    options = realistic_options(rng) if realistic else None
                    pair = stereo_sim.simulate_stereo_pair(rig, leds, pose, options=options, rng=rng)
                    venue = _venue(leds, rng if realistic else None, 0.01 if realistic else 0.002)
                    bias = MAGNET_BIAS_DEG if compass.startswith("magnet") else 0.0
                    attitude = ImuAttitude(
                        heading_deg=geometry.wrap_deg(
                            GRID_HEADING_DEG + bias + rng.normal(0.0, COMPASS_SIGMA_DEG)
                        ),
                        pitch_deg=float(rng.normal(0.0, TILT_SIGMA_DEG)),
                        roll_deg=float(rng.normal(0.0, TILT_SIGMA_DEG)),
                    )
                    for method, centre in METHODS:
                        options_solve = StereoOptions(
                            method=method, centre=centre, heard_beacons=heard, row_time_s=ROW_TIME_S,  # type: ignore[arg-type]
                            heading_sigma_deg=COMPASS_SIGMA_DEG, tilt_sigma_deg=TILT_SIGMA_DEG,
                        )  # fmt: skip
                        fix = locate_stereo(
                            pair.left.image, pair.right.image, rig, venue, attitude, options_solve
                        )
                        key = f"{mode}|{compass}|{method}|{centre}"
                        whole = sum(t.left.fully_inside and t.right.fully_inside for t in pair.truth)
                        case = cases.setdefault(key, {})
                        _record(case, fix, pose.position_m, GRID_HEADING_DEG, len(leds), whole)
                        if mode == "single" and fix.success and fix.position_m is not None:
                            # Paper B eq. 4: with one lamp the planar error is |l_h| · δψ (δψ the compass error)
                            l_h = float(np.hypot(*(leds[0].position_world_m - pose.position_m)[:2]))
                            compass_error = geometry.angle_diff_deg(
                                attitude.heading_deg or 0.0, GRID_HEADING_DEG
                            )
                            case.setdefault("eq4_predicted_m", []).append(
                                l_h * math.radians(abs(compass_error))
                            )
                            case.setdefault("eq4_measured_m", []).append(
                                float(np.hypot(*(fix.position_m - pose.position_m)[:2]))
                            )
    return {
        "points": len(_grid_points(config.grid_n)) * repeats,
        "cases": {k: _summary(v) for k, v in cases.items()},
    }


def _record(
    case: dict[str, list[Any]], fix: Fix, truth_m: np.ndarray, heading_deg: float, lamps: int, whole: int
) -> None:
    """One pair's outcome. Errors are kept only for fixes that used every lamp of the case (a dual case in
    which one lamp was cut by the frame edge and the other decoded is a single-LED fix, counted apart)."""
    case.setdefault("in_view", []).append(whole == lamps)
    case.setdefault("fixes", []).append(fix.success)
    used = sum(led.used for led in fix.leds)
    if not fix.success or fix.position_m is None:
        case.setdefault("reasons", []).append(fix.no_fix_reason)
        return
    if used < lamps:
        case.setdefault("partial", []).append(True)
        return
    error = fix.position_m - truth_m
    case.setdefault("error_3d_m", []).append(float(np.linalg.norm(error)))
    case.setdefault("error_xy_m", []).append(float(np.hypot(error[0], error[1])))
    if fix.heading_deg is not None:
        case.setdefault("heading_error_deg", []).append(
            abs(geometry.angle_diff_deg(fix.heading_deg, heading_deg))
        )
    if fix.accuracy_m is not None:
        case.setdefault("covered", []).append(float(np.hypot(error[0], error[1])) <= fix.accuracy_m)


def _summary(case: dict[str, list[Any]]) -> dict[str, Any]:
    covered = case.get("covered", [])
    reasons = [r for r in case.get("reasons", []) if r]
    return {
        "n": len(case["fixes"]),
        "fix_rate": float(np.mean(case["fixes"])),
        "in_view_rate": float(np.mean(case["in_view"])),
        "fixes_with_fewer_lamps": len(case.get("partial", [])),
        "error_3d_m": summarize(case.get("error_3d_m", [])),
        "heading_error_deg": summarize(case.get("heading_error_deg", [])),
        "coverage": float(np.mean(covered)) if covered else None,
        "no_fix_reasons": sorted({r[:80] for r in reasons})[:5],
        "eq4_predicted_xy_m": summarize(case.get("eq4_predicted_m", [])),
        "eq4_measured_xy_m": summarize(case.get("eq4_measured_m", [])),
    }


def render_grid(section: dict[str, Any], title: str) -> str:
    rows = []
    for key, case in section["cases"].items():
        mode, compass, method, centre = key.split("|")
        e, h = case["error_3d_m"], case["heading_error_deg"]
        rows.append([
            mode, compass, "Paper B" if method == "paper_b" else "ours", centre, f"{case['in_view_rate'] * 100:.0f} %",
            f"{case['fix_rate'] * 100:.0f} %", case["fixes_with_fewer_lamps"],
            fmt(e["mean"], 100, 2), fmt(e["p95"], 100, 2), fmt(e["max"], 100, 2), fmt(h["mean"], 1, 2), fmt(h["max"], 1, 2),
            "—" if case["coverage"] is None else f"{case['coverage'] * 100:.0f} %",
            "—" if case["eq4_predicted_xy_m"]["n"] == 0
            else f"{fmt(case['eq4_measured_xy_m']['mean'], 100, 1)} / {fmt(case['eq4_predicted_xy_m']['mean'], 100, 1)}",
        ])  # fmt: skip
    return table(
        f"{title}: 5 × 5 points over 2 × 2 m, 2.6 m below Paper B's lamp pair (0.6 m apart), 1280 × 720 "
        f"({section['points']} pairs per row; errors in cm and heading in degrees over the fixes from every lamp; "
        "coverage = xy error ≤ accuracy_m)",
        ["LEDs", "compass", "method", "centre", "all lamps whole in view", "fixes", "of them from fewer lamps", "3-D mean", "3-D 95 %", "3-D max", "heading mean",
         "heading max", "coverage", "single: xy mean / eq. 4 (cm)"],
        rows,
    )  # fmt: skip


# --- 2. ranging -----------------------------------------------------------------------------------------


def bench_ranging(config: StereoBenchConfig) -> dict[str, Any]:
    rng = np.random.default_rng(config.seed + 2)
    lamp = stereo_sim.paper_b_pair_leds()[0]
    rows = []
    for (width, height), paper in PAPER_B_RANGING_2SIGMA_CM.items():
        rig = paper_b_rig(width, height)
        venue = _venue([lamp], None, 0.002)
        for depth_m, paper_cm in zip(RANGING_DEPTHS_M, paper, strict=True):
            depth_errors, centre_errors, realistic_errors = [], [], []
            for trial in range(2 * config.ranging_trials):
                realistic = trial % 2 == 1
                # the lamp straight above the baseline midpoint, ± a few cm so centres fall anywhere on the grid
                jitter = rng.uniform(-0.05, 0.05, 2)
                pose = stereo_sim.StereoPose(
                    np.array([lamp.position_world_m[0] + jitter[0], lamp.position_world_m[1] + jitter[1], lamp.position_world_m[2] - depth_m])
                )  # fmt: skip
                sim_options = realistic_options(rng) if realistic else None
                pair = stereo_sim.simulate_stereo_pair(rig, [lamp], pose, options=sim_options, rng=rng)
                fix = locate_stereo(
                    pair.left.image, pair.right.image, rig, venue, pose.attitude,
                    StereoOptions(heard_beacons=((lamp.beacon_scheme, lamp.beacon_value),), row_time_s=ROW_TIME_S,
                                  heading_sigma_deg=0.5),
                )  # fmt: skip
                used = [o for o in fix.leds if o.pixel_u_px is not None]
                if not fix.success or fix.position_m is None or not used or not pair.truth:
                    continue
                if realistic:
                    realistic_errors.append(float(fix.position_m[2] - pose.position_m[2]))
                    continue
                depth_errors.append(float(fix.position_m[2] - pose.position_m[2]))
                truth = pair.truth[0]
                centre_errors.append(float(used[0].pixel_u_px - truth.centre_left_px[0]))
                centre_errors.append(float(used[0].right_pixel_u_px - truth.centre_right_px[0]))
            sigma_c = float(np.std(centre_errors)) if centre_errors else float("nan")
            law_2sigma = 2 * math.sqrt(2) * sigma_c * depth_m**2 / (rig.left.fx_px * rig.baseline_m)
            rows.append({
                "width_px": width, "height_px": height, "depth_m": depth_m, "n": len(depth_errors),
                "two_sigma_m": 2 * float(np.std(depth_errors)) if len(depth_errors) > 1 else None,
                "bias_m": float(np.mean(depth_errors)) if depth_errors else None,
                "centre_sigma_px": sigma_c, "z2_law_two_sigma_m": law_2sigma, "paper_b_two_sigma_cm": paper_cm,
                "realistic_n": len(realistic_errors),
                "realistic_two_sigma_m": 2 * float(np.std(realistic_errors)) if len(realistic_errors) > 1 else None,
            })  # fmt: skip
    return {"rows": rows, "trials": config.ranging_trials}


def render_ranging(section: dict[str, Any]) -> str:
    rows = [
        [
            f"{r['width_px']}×{r['height_px']}",
            f"{r['depth_m']:.0f}",
            r["n"],
            fmt(r["two_sigma_m"], 100, 2),
            fmt(r["z2_law_two_sigma_m"], 100, 2),
            fmt(r["centre_sigma_px"], 1, 3),
            fmt(r["bias_m"], 100, 2),
            fmt(r["realistic_two_sigma_m"], 100, 2),
            fmt(r["paper_b_two_sigma_cm"], 1, 1),
        ]
        for r in section["rows"]
    ]
    return table(
        f"Ranging: 2σ depth error, one lamp straight above ({section['trials']} pairs each, and as many with a "
        "drawn real-phone image formation); Z² law = 2·√2·σ_c·Z²/(f·B)",
        [
            "resolution",
            "depth m",
            "n",
            "2σ cm (ours)",
            "2σ cm (Z² law)",
            "centre σ_c px",
            "bias cm",
            "2σ cm, realistic frames",
            "Paper B 2σ cm",
        ],
        rows,
    )


# --- 4. time --------------------------------------------------------------------------------------------


def bench_timing(config: StereoBenchConfig) -> dict[str, Any]:
    rng = np.random.default_rng(config.seed + 3)
    rig = paper_b_rig(1280, 720)
    leds = stereo_sim.paper_b_pair_leds()
    venue = _venue(leds, None, 0.002)
    heard = tuple((led.beacon_scheme, led.beacon_value) for led in leds)
    times: dict[str, list[float]] = {}
    for _ in range(config.timing_pairs):
        x, y = rng.uniform(1.0, 2.0), rng.uniform(0.75, 1.75)
        pose = stereo_sim.StereoPose(np.array([x, y, 0.5]), heading_deg=GRID_HEADING_DEG)
        pair = stereo_sim.simulate_stereo_pair(rig, leds, pose, rng=rng)
        for method, centre in (("paper_b", "weighted"), ("ours", "plain")):
            options = StereoOptions(method=method, centre=centre, heard_beacons=heard, row_time_s=ROW_TIME_S)  # type: ignore[arg-type]
            started = time.perf_counter()
            locate_stereo(pair.left.image, pair.right.image, rig, venue, pose.attitude, options)
            times.setdefault(method, []).append((time.perf_counter() - started) * 1e3)
    return {
        method: {"median_ms": statistics.median(values), "pairs_per_s": 1e3 / statistics.median(values)}
        for method, values in times.items()
    }


def render_timing(section: dict[str, Any]) -> str:
    rows = [
        ["Paper B" if method == "paper_b" else "ours", fmt(v["median_ms"], 1, 2), fmt(v["pairs_per_s"], 1, 0)]
        for method, v in section.items()
    ]
    return table(
        "Time per stereo pair, 1280 × 720, one core (detect both frames, decode, match, triangulate, solve)",
        ["method", "median ms", "pairs/s"],
        rows,
    )
