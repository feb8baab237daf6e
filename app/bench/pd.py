"""``vlp bench pd``: Paper C's experiment — immune (Paper C), lsq (ours) and trilateration on the same
noisy measurements.

Scene: Paper C Table 1 — 3 × 3 × 4 m room, 5 W LEDs at the ceiling corners, θ½ = 60° (m = 1), PD area
1 cm², FOV 90°, Ts = G = 1. Test points: its 200-point grid, 8 heights 0.25–2.0 m (step 0.25) × 25 points
(x, y ∈ {0.5, 1.0, 1.5, 2.0, 2.5} m). Noise: zero-mean Gaussian on each LED's power at a stated
**electrical SNR** per LED, σ_P = P · 10^(−SNR/20) (Paper C eq. 8 read as an electrical SNR; the paper
gives no number, so several are run). The same draws feed every solver; the CRLB is computed at each
true point from the same σ.

Height prior: four LEDs at the corners of a rectangle give every point an exact "twin" with identical
powers (British-flag theorem; :mod:`app.algorithms.photodiode.solve_lsq`). Every solver therefore gets the
same search box, z ∈ [0, 2.25] m (a receiver carried below 2.25 m); lsq reports a twin it cannot rule out
as a no-fix instead of guessing. A second table gives lsq and trilateration with a known height.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.algorithms.photodiode.crlb import position_crlb
from app.algorithms.photodiode.pipeline import run_pd_solver
from app.bench import pd_realistic
from app.bench.report import finish_run, fmt, machine_facts, summarize, table
from app.simulation.photodiode import paper_c_leds, paper_c_receiver, paper_c_test_grid, simulate_powers

SOLVERS = ("immune", "lsq", "trilateration")
ROOM_M = (3.0, 3.0, 4.0)
Z_PRIOR_M = (0.0, 2.25)


@dataclass(frozen=True)
class PdBenchConfig:
    snrs_db: tuple[float, ...] = (40.0, 50.0, 60.0)
    points_per_height: int = 25  # all of Paper C's grid; smaller for a smoke run
    heights: int = 8
    seed: int = 20181006


SMOKE = PdBenchConfig(snrs_db=(40.0,), points_per_height=2, heights=2)


def run(
    config: PdBenchConfig | None, out: Path, *, realistic: pd_realistic.RealisticPdConfig | None = None
) -> dict[str, Any]:
    """Paper C's grid (``config``) and/or the realistic robot runs (``realistic``); JSON to ``out``."""
    started = time.perf_counter()
    result: dict[str, Any] = {"benchmark": "pd", "machine": machine_facts()}
    if config is not None:
        result.update(run_paper_c(config))
    if realistic is not None:
        result["realistic"] = pd_realistic.bench_realistic_pd(realistic)
        print(pd_realistic.render_realistic_pd(result["realistic"]))
    return finish_run(out, result, started)


def run_paper_c(config: PdBenchConfig) -> dict[str, Any]:
    """Paper C's 200-point grid at each SNR, then the timing table (printed as it goes)."""
    rng = np.random.default_rng(config.seed)
    leds = list(paper_c_leds())
    receiver = paper_c_receiver()
    grid = paper_c_test_grid().reshape(8, 25, 3)[: config.heights, : config.points_per_height].reshape(-1, 3)
    result: dict[str, Any] = {"config": config.__dict__, "snr": []}
    for snr in config.snrs_db:
        samples = simulate_powers(grid, tuple(leds), receiver, rng, snr_db=snr)
        per_point: list[dict[str, Any]] = []
        for k, truth in enumerate(grid):
            powers, sigmas = samples.measured[k], samples.sigmas[k]
            crlb = position_crlb(truth, leds, receiver, sigmas).rms_m
            crlb_2d = position_crlb(truth, leds, receiver, sigmas, known_height=True).rms_m
            record: dict[str, Any] = {"z_m": float(truth[2]), "crlb_m": crlb, "crlb_2d_m": crlb_2d}
            for solver in SOLVERS:
                t0 = time.perf_counter()
                fix = run_pd_solver(
                    solver, powers, leds, receiver, sigmas=sigmas, height_m=None, R_world_device=None,  # type: ignore[arg-type]
                    room_size_m=ROOM_M, z_range_m=Z_PRIOR_M, seed=int(rng.integers(2**31)),
                )  # fmt: skip
                ms = (time.perf_counter() - t0) * 1000
                error = (
                    float(np.linalg.norm(fix.position_m - truth))
                    if fix.success and fix.position_m is not None
                    else None
                )
                record[solver] = {"error_m": error, "ms": ms, "evaluations": fix.function_evaluations}
            for solver in ("lsq", "trilateration"):
                t0 = time.perf_counter()
                fix = run_pd_solver(
                    solver, powers, leds, receiver, sigmas=sigmas, height_m=float(truth[2]), R_world_device=None,  # type: ignore[arg-type]
                    room_size_m=ROOM_M, z_range_m=Z_PRIOR_M,
                )  # fmt: skip
                ms = (time.perf_counter() - t0) * 1000
                error = (
                    float(np.linalg.norm(fix.position_m[:2] - truth[:2]))
                    if fix.success and fix.position_m is not None
                    else None
                )
                record[f"{solver}_known_z"] = {"error_m": error, "ms": ms}
            per_point.append(record)
        result["snr"].append({"snr_db": snr, **_summaries(per_point)})
        print(render_snr(result["snr"][-1]))
    result["timing"] = bench_timing(
        grid, leds, receiver, rng, snr_db=config.snrs_db[len(config.snrs_db) // 2]
    )
    print(render_timing(result["timing"]))
    return result


def bench_timing(
    grid: np.ndarray, leds: list, receiver: Any, rng: np.random.Generator, *, snr_db: float
) -> dict[str, Any]:
    """Time per fix of each solver on its own: one solver over all points, then the next.

    (The accuracy loop above interleaves the solvers per point; lsq timed there, right after each
    120 ms immune run, reads ~40 % slower — the cause is not pinned down.)
    """
    samples = simulate_powers(grid, tuple(leds), receiver, rng, snr_db=snr_db)
    rows = []
    for solver, known_z in (("lsq", False), ("lsq", True), ("trilateration", False), ("immune", False)):
        times = []
        for k, truth in enumerate(grid):
            t0 = time.perf_counter()
            run_pd_solver(
                solver, samples.measured[k], leds, receiver, sigmas=samples.sigmas[k],  # type: ignore[arg-type]
                height_m=float(truth[2]) if known_z else None, R_world_device=None, room_size_m=ROOM_M,
                z_range_m=Z_PRIOR_M, seed=k,
            )  # fmt: skip
            times.append((time.perf_counter() - t0) * 1000)
        rows.append({"solver": solver + (" (known z)" if known_z else ""), "ms": summarize(times)})
    return {"snr_db": snr_db, "points": len(grid), "rows": rows}


def render(result: dict[str, Any]) -> str:
    """Every table of a ``vlp bench pd`` run, from its JSON (as printed during the run)."""
    parts = [render_snr(section) for section in result.get("snr", [])]
    if "timing" in result:
        parts.append(render_timing(result["timing"]))
    if "realistic" in result:
        parts.append(pd_realistic.render_realistic_pd(result["realistic"]))
    return "\n".join(parts)


def render_timing(section: dict[str, Any]) -> str:
    rows = [[r["solver"], fmt(r["ms"]["median"], 1, 3), fmt(r["ms"]["p95"], 1, 3), fmt(r["ms"]["max"], 1, 3)]
            for r in section["rows"]]  # fmt: skip
    return table(
        f"PD time per fix, each solver timed on its own ({section['points']} points, {section['snr_db']:.0f} dB), ms",
        ["solver", "median", "p95", "max"],
        rows,
    )


def _summaries(points: list[dict[str, Any]]) -> dict[str, Any]:
    heights = sorted({p["z_m"] for p in points})
    by_height = []
    for z in heights:
        chosen = [p for p in points if p["z_m"] == z]
        row: dict[str, Any] = {
            "z_m": z,
            "points": len(chosen),
            "crlb_m": summarize([p["crlb_m"] for p in chosen]),
        }
        for solver in (*SOLVERS, "lsq_known_z", "trilateration_known_z"):
            errors = [p[solver]["error_m"] for p in chosen if p[solver]["error_m"] is not None]
            row[solver] = {"fix_rate": len(errors) / len(chosen), "error_m": summarize(errors)}
        by_height.append(row)
    overall: dict[str, Any] = {"points": len(points), "crlb_m": summarize([p["crlb_m"] for p in points]),
                               "crlb_2d_m": summarize([p["crlb_2d_m"] for p in points])}  # fmt: skip
    for solver in (*SOLVERS, "lsq_known_z", "trilateration_known_z"):
        errors = [p[solver]["error_m"] for p in points if p[solver]["error_m"] is not None]
        overall[solver] = {
            "fix_rate": len(errors) / len(points),
            "error_m": summarize(errors),
            "ms": summarize([p[solver]["ms"] for p in points]),
        }
    # the ratio the target is about, on points where both gave a fix
    both = [p for p in points if p["lsq"]["error_m"] is not None and p["immune"]["error_m"] is not None]
    overall["lsq_over_immune_mean_error_same_points"] = (
        float(np.mean([p["lsq"]["error_m"] for p in both]) / np.mean([p["immune"]["error_m"] for p in both]))
        if both else None
    )  # fmt: skip
    # points where the bound is infinite (the Jacobian is singular where a point meets its twin) are left out
    fixed = [p for p in points if p["lsq"]["error_m"] is not None and np.isfinite(p["crlb_m"])]
    overall["lsq_rms_over_crlb_rms"] = (
        float(np.sqrt(np.mean([p["lsq"]["error_m"] ** 2 for p in fixed])) / np.sqrt(np.mean([p["crlb_m"] ** 2 for p in fixed])))
        if fixed else None
    )  # fmt: skip
    return {"by_height": by_height, "overall": overall}


def render_snr(section: dict[str, Any]) -> str:
    rows = []
    for row in section["by_height"]:
        cells = [f"{row['z_m']:.2f}", fmt(row["crlb_m"]["mean"], 100)]
        for solver in (*SOLVERS, "lsq_known_z"):
            s = row[solver]
            cells.append(f"{fmt(s['error_m']['mean'], 100)} / {fmt(s['error_m']['p95'], 100)} / "
                         f"{fmt(s['error_m']['max'], 100)} ({fmt(s['fix_rate'], 100, 0)} %)")  # fmt: skip
        rows.append(cells)
    o = section["overall"]
    cells = ["all", fmt(o["crlb_m"]["mean"], 100)]
    for solver in (*SOLVERS, "lsq_known_z"):
        s = o[solver]
        cells.append(f"{fmt(s['error_m']['mean'], 100)} / {fmt(s['error_m']['p95'], 100)} / "
                     f"{fmt(s['error_m']['max'], 100)} ({fmt(s['fix_rate'], 100, 0)} %)")  # fmt: skip
    rows.append(cells)
    timing = ", ".join(f"{s} {fmt(o[s]['ms']['median'], 1, 2)} ms" for s in (*SOLVERS, "lsq_known_z"))
    ratio = o["lsq_over_immune_mean_error_same_points"]
    crlb_ratio = o["lsq_rms_over_crlb_rms"]
    title = (f"PD error at SNR {section['snr_db']:.0f} dB, cm: mean / 95 % / max (fix rate) — median time per fix: "
             f"{timing}; lsq/immune mean error {fmt(ratio, 1, 3)}; lsq RMS / CRLB RMS {fmt(crlb_ratio, 1, 2)}")  # fmt: skip
    return table(
        title,
        ["height m", "CRLB mean", "immune (Paper C)", "lsq (ours)", "trilateration", "lsq, known z (2-D)"],
        rows,
    )
