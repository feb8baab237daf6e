"""``vlp bench pd --scene realistic``: photodiode fixes on robot runs as hard as real RSS logs.

Real RSS logs of a robot (one upward photodiode at a known height, five calibrated ceiling LEDs, 1 Hz) show
a model misfit of 5–40 % per LED with biases up to +35 % even after calibration, against 0.2–1.3 % noise,
and LEDs blocked to 5–30 % of the model for runs of epochs, often two at once. Each run here reproduces
that chain (:mod:`app.simulation.photodiode`):

1. **an installation** — the true LEDs differ from the nominal map: gain U(−15, +35) %, Lambertian order
   × U(0.75, 1.3), an azimuthal asymmetry of the beam (a ∈ U(0.05, :data:`MAX_ASYMMETRY`)) and a smooth
   diffuse multipath floor of 1–4 %;
2. **a calibration survey** — :data:`SURVEY_POINTS` points at the robot's height, receiver level, nothing
   blocked; :func:`~app.algorithms.photodiode.calibrate.calibrate_leds` fits K and m per LED and
   :func:`~app.algorithms.photodiode.calibrate.model_error_rel` gives the ε the venue states, exactly as
   ``POST /leds/calibrate`` stores them;
3. **drift between survey and run** — each LED's gain moves by N(0, :data:`GAIN_DRIFT_SIGMA`) (dimming,
   ageing, a re-aimed fixture): the survey cannot see it, the stated ε does not include it;
4. **a robot run** — :data:`EPOCHS_PER_RUN` epochs at 1 Hz along a smooth path at 0.3 m/s, the photodiode
   0.31 m above the floor (known to the solver) and tilted by an unknown ±5°, and blockage runs of 3–15 epochs
   on :data:`BLOCKED_EPOCH_FRACTION` of the epochs (1–2 LEDs at 0–30 %); noise 0.2–1.3 % per LED, the σ a
   receiver measured at rest is what the solver is told.

Two venues: the five-LED hall (LEDs on an irregular pentagon) and Paper C's room (four LEDs on a rectangle,
where two blocked LEDs leave a line whose mirror image the others must rule out). Solvers on the same
readings: ``lsq`` as the service runs it (model error ε, consensus), ``lsq`` plain (weighted least squares on
the noise σ only, no consensus — the naive known-height fit), Paper C's ``immune`` and ``trilateration``
(both with the known height; ``immune`` on every :data:`IMMUNE_EVERY`-th epoch, it costs ~0.7 s per fix).

Reported per solver: fix rate (all epochs, and those with ≥ 3 unblocked LEDs), horizontal error (mean,
median, 95 %, max; mean / median), ``accuracy_m`` coverage (share of fixes whose error ≤ the reported 95 %
radius) and fixes beyond 3 × ``accuracy_m``; on clean epochs the RMS error against the CRLB that includes
the model error (σ² = σ_noise² + (ε·P)², ε the stated one); time per fix.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.algorithms.fix import horizontal_radius_95_m
from app.algorithms.photodiode.calibrate import calibrate_leds, model_error_rel
from app.algorithms.photodiode.channel import LedEmitter, Receiver, received_power
from app.algorithms.photodiode.crlb import position_crlb
from app.algorithms.photodiode.pipeline import run_pd_solver
from app.algorithms.photodiode.solve_lsq import LsqParams
from app.bench.report import fmt, summarize, table
from app.simulation.photodiode import (
    FIVE_LED_HALL_ROBOT_HEIGHT_M,
    FIVE_LED_HALL_SIZE_M,
    PAPER_C_ROOM_SIZE_M,
    PdInstallation,
    PdRun,
    blockage_runs,
    draw_pd_installation,
    five_led_hall,
    paper_c_leds,
    paper_c_receiver,
    robot_trajectory,
    simulate_pd_run,
    survey_powers,
)

#: calibration survey points per installation (a few minutes of walking with a tripod)
SURVEY_POINTS = 40
#: robot epochs per run (1 Hz: five minutes)
EPOCHS_PER_RUN = 300
#: share of epochs with at least one blocked LED
BLOCKED_EPOCH_FRACTION = 0.2
#: most LEDs blocked at once
MAX_BLOCKED = 2
#: 1-σ relative gain drift of each LED between the survey and the run
GAIN_DRIFT_SIGMA = 0.05
#: the widest beam asymmetry drawn (simulation default 0.25): the real logs' 5–40 % spread after calibration
MAX_ASYMMETRY = 0.45
#: a fix further than this many times its accuracy_m from the truth is a confident wrong fix
CONFIDENT_FACTOR = 3.0
#: the immune algorithm (~0.7 s per fix) runs on every this-many-th epoch only
IMMUNE_EVERY = 10
#: fewest unblocked LEDs for which the fix-rate target applies
TARGET_UNBLOCKED = 3

SCENES: tuple[tuple[str, Callable[[], tuple[LedEmitter, ...]], tuple[float, float, float]], ...] = (
    ("five-LED hall, 4 × 4 × 3 m", five_led_hall, FIVE_LED_HALL_SIZE_M),
    ("Paper C room, 3 × 3 × 4 m", paper_c_leds, PAPER_C_ROOM_SIZE_M),
)  # fmt: skip
#: (label, solver, lsq params or None, uses the stated model error)
PIPELINES: tuple[tuple[str, str, LsqParams | None, bool], ...] = (
    ("lsq (ours: model error + consensus)", "lsq", LsqParams(), True),
    ("lsq plain (noise σ only, no consensus)", "lsq", LsqParams(consensus=False, max_reduced_chi2=math.inf), False),
    ("immune (Paper C)", "immune", None, False),
    ("trilateration", "trilateration", None, False),
)  # fmt: skip


@dataclass(frozen=True)
class RealisticPdConfig:
    runs_per_scene: int = 6
    epochs_per_run: int = EPOCHS_PER_RUN
    seed: int = 20261221


REALISTIC_PD_SMOKE = RealisticPdConfig(runs_per_scene=1, epochs_per_run=12)


@dataclass(frozen=True)
class CalibratedVenue:
    """What the service knows after the survey: calibrated emitters and the ε it states per LED."""

    emitters: tuple[LedEmitter, ...]
    model_error_rel: np.ndarray  #: (L,)
    survey_misfit_rel: float  #: median |measured/model − 1| over the survey


def calibrate_installation(
    installation: PdInstallation,
    receiver: Receiver,
    size_m: tuple[float, float, float],
    rng: np.random.Generator,
) -> CalibratedVenue:
    """Survey the installation at the robot's height and fit K, m, ε as ``POST /leds/calibrate`` does."""
    margin = 0.3
    points = np.column_stack([
        rng.uniform(margin, size_m[0] - margin, SURVEY_POINTS), rng.uniform(margin, size_m[1] - margin, SURVEY_POINTS),
        np.full(SURVEY_POINTS, FIVE_LED_HALL_ROBOT_HEIGHT_M),
    ])  # fmt: skip
    powers = survey_powers(installation, rng, points, receiver)
    result = calibrate_leds(points, powers, list(installation.leds))
    if not result.success:
        raise RuntimeError(f"the simulated survey did not calibrate: {result.reason}")
    emitters = tuple(
        LedEmitter(
            position_m=led.position_m,
            normal=led.normal,
            order_m=float(m),
            gain_k=float(k),
            code_index=led.code_index,
        )
        for led, k, m in zip(installation.leds, result.gain_k, result.order_m, strict=True)
    )
    model = received_power(points, emitters, receiver)
    misfit = float(np.median(np.abs(powers / model - 1.0)))
    return CalibratedVenue(emitters, model_error_rel(result.relative_rms, result.points_used), misfit)


def _drifted(installation: PdInstallation, rng: np.random.Generator) -> PdInstallation:
    drift = rng.normal(0.0, GAIN_DRIFT_SIGMA, installation.count)
    return dataclasses.replace(installation, gain_bias=(1.0 + installation.gain_bias) * (1.0 + drift) - 1.0)


def simulate_robot_run(
    leds: tuple[LedEmitter, ...],
    size_m: tuple[float, float, float],
    rng: np.random.Generator,
    epochs: int,
    *,
    max_blocked: int,
    drift: bool,
) -> tuple[CalibratedVenue, PdRun]:
    """An installation of ``leds``, its calibration survey and a robot run (module docstring, steps 1–4);
    ``drift`` moves the LEDs' gains between the survey and the run (step 3)."""
    receiver = paper_c_receiver()
    installation = draw_pd_installation(leds, rng, asymmetry_range=(0.05, MAX_ASYMMETRY))
    venue = calibrate_installation(installation, receiver, size_m, rng)
    positions, R_world_device = robot_trajectory(rng, size_m, epochs, FIVE_LED_HALL_ROBOT_HEIGHT_M)
    attenuation = blockage_runs(rng, epochs, len(leds), BLOCKED_EPOCH_FRACTION, max_blocked)
    truth = _drifted(installation, rng) if drift else installation
    run = simulate_pd_run(
        truth, positions, receiver, rng, R_world_device=R_world_device, attenuation=attenuation
    )
    return venue, run


def bench_run(
    leds: tuple[LedEmitter, ...], size_m: tuple[float, float, float], rng: np.random.Generator, epochs: int
) -> list[dict[str, Any]]:
    """One installation, survey and robot run: a record per epoch and solver."""
    receiver = paper_c_receiver()
    venue, run = simulate_robot_run(leds, size_m, rng, epochs, max_blocked=MAX_BLOCKED, drift=True)
    height = FIVE_LED_HALL_ROBOT_HEIGHT_M
    # the run's actual model error per LED (an oracle): RMS of measured / model − 1 at the truth over the clean
    # epochs, less the noise — what the survey's ε would have to be to describe this run
    clean = np.all(run.attenuation == 1.0, axis=1)
    model_at_truth = received_power(run.positions_m, venue.emitters, receiver)
    ratio = run.measured[clean] / model_at_truth[clean] - 1.0
    actual_error = np.sqrt(np.maximum(np.mean(ratio**2, axis=0) - run.noise_rel**2, 0.0))
    records = []
    for n in range(epochs):
        truth = run.positions_m[n]
        blocked = int(np.sum(run.attenuation[n] < 1.0))
        # the CRLB with the model error at the truth, as the service states it (level receiver: the tilt is
        # unknown to every solver)
        model = received_power(truth, venue.emitters, receiver)[0]
        sigma_total = np.sqrt(run.sigmas[n] ** 2 + (venue.model_error_rel * model) ** 2)
        crlb = position_crlb(truth, venue.emitters, receiver, sigma_total, known_height=True).rms_m
        sigma_actual = np.sqrt(run.sigmas[n] ** 2 + (actual_error * model) ** 2)
        crlb_actual = position_crlb(truth, venue.emitters, receiver, sigma_actual, known_height=True).rms_m
        record: dict[str, Any] = {"blocked": blocked, "unblocked": len(leds) - blocked, "crlb_m": crlb,
                                  "crlb_actual_m": crlb_actual, "survey_misfit": venue.survey_misfit_rel,
                                  "stated_error": float(np.median(venue.model_error_rel)),
                                  "actual_error": float(np.median(actual_error))}  # fmt: skip
        for label, solver, params, with_model_error in PIPELINES:
            if solver == "immune" and n % IMMUNE_EVERY:
                continue
            start = time.perf_counter()
            result = run_pd_solver(
                solver, run.measured[n], venue.emitters, receiver,  # type: ignore[arg-type]
                sigmas=run.sigmas[n] if solver == "lsq" else None, height_m=height, R_world_device=None,
                room_size_m=size_m, z_range_m=(0.0, 2.5), seed=int(rng.integers(2**31)),
                model_error_rel=venue.model_error_rel if with_model_error else None, lsq_params=params,
            )  # fmt: skip
            ms = (time.perf_counter() - start) * 1000.0
            entry: dict[str, Any] = {"ms": ms, "reason": result.reason if not result.success else None}
            if result.success and result.position_m is not None:
                entry["error_m"] = float(np.hypot(*(result.position_m[:2] - truth[:2])))
                entry["accuracy_m"] = (
                    horizontal_radius_95_m(result.covariance_m2) if result.covariance_m2 is not None else None
                )
            records.append({**record, "pipeline": label, **entry})
    return records


def bench_realistic_pd(config: RealisticPdConfig) -> dict[str, Any]:
    """Every scene × run (module docstring); per-scene summaries."""
    rng = np.random.default_rng(config.seed)
    scenes = []
    for name, factory, size_m in SCENES:
        leds = factory()
        records: list[dict[str, Any]] = []
        misfits, stated, actual = [], [], []
        for _ in range(config.runs_per_scene):
            run_records = bench_run(leds, size_m, rng, config.epochs_per_run)
            misfits.append(run_records[0]["survey_misfit"])
            stated.append(run_records[0]["stated_error"])
            actual.append(run_records[0]["actual_error"])
            records.extend(run_records)
        scenes.append({"scene": name, "runs": config.runs_per_scene, "epochs": config.epochs_per_run,
                       "survey_misfit_median": float(np.median(misfits)),
                       "stated_model_error_median": float(np.median(stated)),
                       "actual_model_error_median": float(np.median(actual)),
                       "rows": summarize_pipelines(records)})  # fmt: skip
    return {"config": dataclasses.asdict(config), "scenes": scenes}


def summarize_pipelines(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    rows = []
    for label, *_ in PIPELINES:
        mine = [r for r in records if r["pipeline"] == label]
        fixed = [r for r in mine if "error_m" in r]
        target = [r for r in mine if r["unblocked"] >= TARGET_UNBLOCKED]
        clean = [r for r in fixed if r["blocked"] == 0 and math.isfinite(r["crlb_m"])]
        with_acc = [r for r in fixed if r.get("accuracy_m") is not None]
        errors = summarize([r["error_m"] for r in fixed])
        reasons: dict[str, int] = {}
        for r in mine:
            if r["reason"] is not None and "error_m" not in r:
                key = r["reason"].split(":")[0][:60]
                reasons[key] = reasons.get(key, 0) + 1
        rows.append({
            "pipeline": label,
            "epochs": len(mine),
            "fix_rate": len(fixed) / len(mine) if mine else None,
            "fix_rate_unblocked_ge3": sum("error_m" in r for r in target) / len(target) if target else None,
            "fix_rate_blocked": (sum("error_m" in r for r in mine if r["blocked"]) / max(1, sum(1 for r in mine if r["blocked"]))),
            "error_m": errors,
            "mean_over_median": (
                float(errors["mean"]) / float(errors["median"])
                if errors["mean"] is not None and errors["median"]
                else None
            ),
            "coverage": (sum(r["error_m"] <= r["accuracy_m"] for r in with_acc) / len(with_acc)) if with_acc else None,
            "beyond_3x": sum(r["error_m"] > CONFIDENT_FACTOR * r["accuracy_m"] for r in with_acc) if with_acc else None,
            "clean_rms_over_crlb": (
                math.sqrt(np.mean([r["error_m"] ** 2 for r in clean])) / math.sqrt(np.mean([r["crlb_m"] ** 2 for r in clean]))
                if clean else None
            ),
            "clean_rms_over_crlb_actual": (
                math.sqrt(np.mean([r["error_m"] ** 2 for r in clean]))
                / math.sqrt(np.mean([r["crlb_actual_m"] ** 2 for r in clean]))
                if clean else None
            ),
            "ms": summarize([r["ms"] for r in mine]),
            "no_fix_reasons": dict(sorted(reasons.items(), key=lambda kv: -kv[1])[:4]),
        })  # fmt: skip
    return rows


def render_realistic_pd(section: dict[str, Any]) -> str:
    parts = []
    for scene in section["scenes"]:
        rows = []
        for r in scene["rows"]:
            e = r["error_m"]
            rows.append([
                r["pipeline"], fmt(r["fix_rate"], 100, 1), fmt(r["fix_rate_unblocked_ge3"], 100, 1),
                fmt(e["mean"], 100), fmt(e["median"], 100), fmt(e["p95"], 100), fmt(e["max"], 100),
                fmt(r["mean_over_median"], 1, 2), fmt(r["coverage"], 100, 1), fmt(r["beyond_3x"]),
                fmt(r["clean_rms_over_crlb"], 1, 2), fmt(r["clean_rms_over_crlb_actual"], 1, 2),
                fmt(r["ms"]["median"], 1, 2),
            ])  # fmt: skip
        parts.append(table(
            f"Realistic PD — {scene['scene']}: {scene['runs']} runs × {scene['epochs']} epochs, known height 0.31 m, "
            f"{BLOCKED_EPOCH_FRACTION:.0%} of epochs with 1–{MAX_BLOCKED} LEDs blocked (survey misfit after "
            f"calibration: median {scene['survey_misfit_median']:.1%}; model error stated ε "
            f"{scene['stated_model_error_median']:.1%}, actual in the runs {scene['actual_model_error_median']:.1%}); "
            "errors in cm",
            ["pipeline", "fix rate %", "fix rate ≥ 3 clear %", "mean", "median", "95 %", "max", "mean/median",
             "coverage %", "> 3× acc", "clean RMS/CRLB (stated ε)", "clean RMS/CRLB (actual)", "ms median"],
            rows,
        ))  # fmt: skip
    return "\n".join(parts)
