"""``vlp bench stream``: device streams and dashboards under load, and what tracking gains on a moving robot.

1. **Load** — a local uvicorn server (one process, the embedded broker, SQLite) with the demo venues; N
   simulated devices stream photodiode measurements over ``WS /v1/venues/{id}/stream`` at R Hz each (Paper C's
   room, a known height, 40 dB), while M dashboards watch the venue over ``WS /v1/ws``. Measured: fixes per
   second served, the device's send → fix-reply latency, the publish → dashboard latency (``timestamp_sent``
   of each update against its arrival), updates each dashboard received, and drops reported by the broker.
2. **Tracking gain** — the realistic robot runs of ``vlp bench pd --scene realistic`` (five-LED hall, model
   error, drift, tilt, 20 % of epochs with blocked LEDs): raw ``lsq`` fixes against the tracked state of
   :mod:`app.algorithms.tracking.kalman` (forward filter, as a live stream sees it; and the RTS-smoothed
   batch), and the share of no-fix epochs whose truth lies inside the tracked 95 % ellipse.
"""

from __future__ import annotations

import asyncio
import json
import socket
import threading
import time
import uuid
from dataclasses import asdict, dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from app.algorithms.fix import horizontal_radius_95_m
from app.algorithms.photodiode.pipeline import run_pd_solver
from app.algorithms.tracking.kalman import track
from app.bench import pd_realistic
from app.bench.report import finish_run, fmt, machine_facts, summarize, table
from app.simulation import photodiode as pd_sim


@dataclass(frozen=True)
class StreamBenchConfig:
    devices: int = 200
    rate_hz: float = 10.0
    duration_s: float = 10.0
    dashboards: int = 10
    tracking_runs: int = 3
    seed: int = 20261221


STREAM_SMOKE = StreamBenchConfig(devices=3, rate_hz=5.0, duration_s=1.0, dashboards=1, tracking_runs=1)


def run(config: StreamBenchConfig, out: Path, workdir: Path) -> dict[str, Any]:
    started = time.perf_counter()
    result: dict[str, Any] = {"benchmark": "stream", "config": asdict(config), "machine": machine_facts()}
    result["load"] = bench_load(config, workdir)
    print(render_load(result["load"]))
    result["tracking"] = bench_tracking(config)
    print(render_tracking(result["tracking"]))
    return finish_run(out, result, started)


def render(result: dict[str, Any]) -> str:
    return "\n".join([render_load(result["load"]), render_tracking(result["tracking"])])


# --- 1. load ------------------------------------------------------------------------------------------


def _measurement_bodies(leds: list[dict[str, Any]], rng: np.random.Generator, n: int) -> list[str]:
    """n photodiode messages (JSON) at random points of Paper C's room at 0.75 m, 40 dB."""
    points = np.column_stack([rng.uniform(0.5, 2.5, n), rng.uniform(0.5, 2.5, n), np.full(n, 0.75)])
    samples = pd_sim.simulate_powers(
        points, pd_sim.paper_c_leds(), pd_sim.paper_c_receiver(), rng, snr_db=40.0
    )
    return [
        json.dumps(
            {
                "type": "pd",
                "known_height_m": 0.75,
                "measurements": [
                    {"led_id": led["id"], "power": float(p), "sigma": float(s)}
                    for led, p, s in zip(leds, row, sig, strict=True)
                ],
            }
        )
        for row, sig in zip(samples.measured, samples.sigmas, strict=True)
    ]


def bench_load(config: StreamBenchConfig, workdir: Path) -> dict[str, Any]:
    """N streaming devices and M dashboards against one local server (module docstring, 1)."""
    import uvicorn
    import websockets

    from app.config import Settings
    from app.main import create_app
    from app.persistence import migrate
    from app.persistence.session import make_engine, make_session_factory, session_scope
    from app.services import api_keys
    from app.services import leds as led_service
    from app.services.demo import load_demo

    workdir.mkdir(parents=True, exist_ok=True)
    database = workdir / f"stream-{uuid.uuid4().hex[:8]}.sqlite3"
    settings = Settings(database_url=f"sqlite:///{database}", log_json=True, log_level="WARNING")
    engine = make_engine(settings.database_url)
    migrate.upgrade(engine)
    with session_scope(make_session_factory(engine)) as session:
        load_demo(session, make_keys=False)
        _, device_key = api_keys.create_key(session, name="bench devices", role="device")
        _, viewer_key = api_keys.create_key(session, name="bench dashboards", role="viewer")
        from sqlalchemy import select

        from app.persistence.models import Venue

        found = session.scalar(select(Venue.id).where(Venue.name == "Paper C room"))
        assert found is not None  # load_demo made it
        venue_id = int(found)
        _, stored = led_service.get_led_map(session, venue_id)
        leds = [{"id": led.id} for led in stored]
    engine.dispose()
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(create_app(settings), host="127.0.0.1", port=port, log_level="warning",
                                           access_log=False, ws_max_queue=1024))  # fmt: skip
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.time() + 20
    while not server.started and time.time() < deadline:
        time.sleep(0.05)
    rng = np.random.default_rng(config.seed)
    bodies = _measurement_bodies(leds, rng, 64)
    base = f"ws://127.0.0.1:{port}/v1"
    reply_ms: list[float] = []
    watch_ms: list[float] = []
    received = [0] * config.dashboards
    dropped = [0] * config.dashboards
    fixes = 0

    async def device(index: int) -> None:
        nonlocal fixes
        url = f"{base}/venues/{venue_id}/stream?device_id=bench-{index}"
        async with websockets.connect(url, additional_headers={"X-API-Key": device_key}) as ws:
            period = 1.0 / config.rate_hz
            start = time.perf_counter() + (index % 10) * period / 10
            k = 0
            while True:
                due = start + k * period
                if due - start > config.duration_s:
                    return
                await asyncio.sleep(max(0.0, due - time.perf_counter()))
                sent = time.perf_counter()
                await ws.send(bodies[(index + k) % len(bodies)])
                reply = json.loads(await ws.recv())
                reply_ms.append((time.perf_counter() - sent) * 1000.0)
                fixes += reply.get("type") == "fix"
                k += 1

    async def dashboard(index: int, stop: asyncio.Event) -> None:
        async with websockets.connect(f"{base}/ws", additional_headers={"X-API-Key": viewer_key}) as ws:
            await ws.send(
                json.dumps(
                    {"event": "subscribe", "topic": "location_updates", "params": {"venue_id": venue_id}}
                )
            )
            await ws.recv()
            ready.set()
            while not stop.is_set():
                try:
                    raw = await asyncio.wait_for(ws.recv(), 0.5)
                except TimeoutError:
                    continue
                now = datetime.now().astimezone()
                message = json.loads(raw)
                for location in message.get("payload", []):
                    sent = datetime.fromisoformat(location["timestamp_sent"])
                    watch_ms.append((now - sent).total_seconds() * 1000.0)
                    received[index] += 1
                dropped[index] = message.get("params", {}).get("dropped", dropped[index])

    async def main() -> float:
        stop = asyncio.Event()
        watchers = [asyncio.create_task(dashboard(i, stop)) for i in range(config.dashboards)]
        await asyncio.wait_for(ready.wait(), 10)
        await asyncio.sleep(0.3)  # every dashboard subscribed
        t0 = time.perf_counter()
        await asyncio.gather(*(device(i) for i in range(config.devices)))
        elapsed = time.perf_counter() - t0
        await asyncio.sleep(1.0)  # the last updates reach the dashboards
        stop.set()
        await asyncio.gather(*watchers)
        return elapsed

    ready = asyncio.Event()
    try:
        elapsed = asyncio.run(main())
    finally:
        server.should_exit = True
        thread.join(timeout=10)
    offered = config.devices * config.rate_hz
    return {
        "devices": config.devices, "rate_hz": config.rate_hz, "dashboards": config.dashboards,
        "offered_fixes_s": offered, "served_fixes_s": fixes / elapsed if elapsed > 0 else None, "fixes": fixes,
        "reply_ms": summarize(reply_ms), "dashboard_latency_ms": summarize(watch_ms),
        "p99_dashboard_latency_ms": float(np.percentile(watch_ms, 99)) if watch_ms else None,
        "updates_per_dashboard": summarize([float(r) for r in received]), "drops": int(sum(dropped)),
    }  # fmt: skip


def render_load(section: dict[str, Any]) -> str:
    row = [
        section["devices"], fmt(section["rate_hz"], 1, 0), section["dashboards"], fmt(section["offered_fixes_s"], 1, 0),
        fmt(section["served_fixes_s"], 1, 0), fmt(section["reply_ms"]["median"], 1, 1), fmt(section["reply_ms"]["p95"], 1, 1),
        fmt(section["dashboard_latency_ms"]["median"], 1, 1), fmt(section["p99_dashboard_latency_ms"], 1, 1),
        fmt(section["updates_per_dashboard"]["median"], 1, 0), section["drops"],
    ]  # fmt: skip
    return table(
        "Stream load: photodiode device streams and dashboards, one process, embedded broker",
        ["devices", "Hz each", "dashboards", "offered fixes/s", "served fixes/s", "reply ms median", "reply ms p95",
         "dashboard ms median", "dashboard ms p99", "updates per dashboard", "drops"],
        [row],
    )  # fmt: skip


# --- 2. tracking gain ----------------------------------------------------------------------------------


def bench_tracking(config: StreamBenchConfig) -> dict[str, Any]:
    """Raw lsq fixes vs the tracked state on realistic robot runs (module docstring, 2)."""
    rng = np.random.default_rng(config.seed)
    leds, size = pd_sim.five_led_hall(), pd_sim.FIVE_LED_HALL_SIZE_M
    receiver = pd_sim.paper_c_receiver()
    raw_errors: list[float] = []
    filtered_errors: list[float] = []
    smoothed_errors: list[float] = []
    gap_inside: list[bool] = []
    epochs = 0
    no_fix = 0
    for _ in range(config.tracking_runs):
        n = pd_realistic.EPOCHS_PER_RUN
        venue, run = pd_realistic.simulate_robot_run(leds, size, rng, n, max_blocked=3, drift=False)
        fixes: list[np.ndarray | None] = []
        covs: list[np.ndarray | None] = []
        for k in range(n):
            result = run_pd_solver(
                "lsq", run.measured[k], venue.emitters, receiver, sigmas=run.sigmas[k],
                height_m=pd_sim.FIVE_LED_HALL_ROBOT_HEIGHT_M, R_world_device=None, room_size_m=size,
                z_range_m=(0.0, 2.5), model_error_rel=venue.model_error_rel,
            )  # fmt: skip
            ok = result.success and result.position_m is not None and result.covariance_m2 is not None
            fixes.append(result.position_m if ok else None)
            covs.append(result.covariance_m2 if ok else None)
        tracked = track([float(k) for k in range(n)], fixes, covs)
        offset = n - len(tracked.filtered)  # epochs before the first fix are not tracked
        for k in range(offset, n):
            truth = run.positions_m[k, :2]
            f, s = tracked.filtered[k - offset], tracked.smoothed[k - offset]
            epochs += 1
            filtered_errors.append(float(np.linalg.norm(f.s[:2] - truth)))
            smoothed_errors.append(float(np.linalg.norm(s.s[:2] - truth)))
            fix_k = fixes[k]
            if fix_k is not None:
                raw_errors.append(float(np.linalg.norm(fix_k[:2] - truth)))
            else:
                no_fix += 1
                gap_inside.append(
                    float(np.linalg.norm(f.s[:2] - truth)) <= horizontal_radius_95_m(f.covariance_m2)
                )
    raw, filt, smooth = (summarize(e) for e in (raw_errors, filtered_errors, smoothed_errors))
    return {
        "runs": config.tracking_runs, "epochs": epochs, "no_fix_epochs": no_fix,
        "raw_error_m": raw, "tracked_error_m": filt, "smoothed_error_m": smooth,
        "tracked_gain": 1.0 - filt["mean"] / raw["mean"] if raw["mean"] and filt["mean"] is not None else None,
        "smoothed_gain": 1.0 - smooth["mean"] / raw["mean"] if raw["mean"] and smooth["mean"] is not None else None,
        "no_fix_coverage": float(np.mean(gap_inside)) if gap_inside else None,
    }  # fmt: skip


def _change(gain: float | None) -> str:
    """A gain (1 − tracked/raw) as the signed change of the mean error, e.g. "−35 %" or "+12 %"."""
    return "—" if gain is None else f"{-gain * 100:+.0f} %".replace("-", "−")


def render_tracking(section: dict[str, Any]) -> str:
    rows = []
    for label, key in (("raw lsq fixes", "raw_error_m"), ("tracked (forward filter)", "tracked_error_m"),
                       ("smoothed (RTS, batch)", "smoothed_error_m")):  # fmt: skip
        e = section[key]
        rows.append(
            [
                label,
                e["n"],
                fmt(e["mean"], 100),
                fmt(e["median"], 100),
                fmt(e["p95"], 100),
                fmt(e["max"], 100),
            ]
        )
    return table(
        f"Tracking gain on realistic robot runs ({section['runs']} × {pd_realistic.EPOCHS_PER_RUN} epochs, "
        f"{section['no_fix_epochs']} without a fix): mean error {_change(section['tracked_gain'])} tracked, "
        f"{_change(section['smoothed_gain'])} smoothed, against the raw fixes; truth inside the tracked 95 % radius on no-fix "
        f"epochs: {fmt(section['no_fix_coverage'], 100, 0)} %; errors in cm",
        ["estimate", "n", "mean", "median", "95 %", "max"],
        rows,
    )
