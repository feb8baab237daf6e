"""``vlp bench stream``: device streams and dashboards under load, and what tracking gains on a moving robot.

1. **Load** — ``vlp serve`` in its own process group (SQLite, the demo venues): one worker on the embedded
   broker, and — when Redis answers on 127.0.0.1:6379 — two workers sharing it. N simulated devices stream
   photodiode measurements over ``WS /v1/venues/{id}/stream`` at R Hz each (Paper C's room, a known height,
   40 dB; one message in flight per device, the run ends on the wall clock), while M dashboards watch the
   venue over ``WS /v1/ws`` and one more watcher subscribes and then reads nothing. The load generator is
   this process (asyncio + websockets), on the same cores as the server. Measured: fixes per second served,
   the device's send → fix-reply latency, the publish → dashboard latency (``timestamp_sent`` of each update
   against its arrival), updates each healthy dashboard received and the drops it was told of, the drops the
   stalled watcher is told of, and CPU per fix of the server's processes and of the load generator.
2. **Tracking gain** — the realistic robot runs of ``vlp bench pd --scene realistic`` (five-LED hall, model
   error, drift, tilt, 20 % of epochs with blocked LEDs): raw ``lsq`` fixes against the tracked state of
   :mod:`app.algorithms.tracking.kalman` (forward filter, as a live stream sees it; and the RTS-smoothed
   batch) on the same epochs — those with a raw fix — and, separately, the tracker's error on the no-fix
   epochs (where raw has nothing to compare) and the share of them whose truth lies inside the tracked 95 %
   ellipse. The tracker runs at its defaults (σ_a 0.2 m/s², velocity damped over 5 s), chosen on other
   seeds (7, and the synthetic runs of tests/algorithms/tracking) than this benchmark's.
"""

from __future__ import annotations

import asyncio
import json
import os
import socket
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
from app.services.broker import LOCAL_REDIS_URL, redis_answers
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


@dataclass(frozen=True)
class _LoadFixtures:
    database_url: str
    venue_id: int
    leds: list[dict[str, Any]]
    device_key: str
    viewer_key: str


def _load_fixtures(workdir: Path) -> _LoadFixtures:
    """A migrated SQLite database with the demo venues and one device and one viewer key."""
    from sqlalchemy import select

    from app.persistence import migrate
    from app.persistence.models import Venue
    from app.persistence.session import make_engine, make_session_factory, session_scope
    from app.services import api_keys
    from app.services import leds as led_service
    from app.services.demo import load_demo

    workdir.mkdir(parents=True, exist_ok=True)
    database_url = f"sqlite:///{workdir / f'stream-{uuid.uuid4().hex[:8]}.sqlite3'}"
    engine = make_engine(database_url)
    try:
        migrate.upgrade(engine)
        with session_scope(make_session_factory(engine)) as session:
            load_demo(session, make_keys=False)
            _, device_key = api_keys.create_key(session, name="bench devices", role="device")
            _, viewer_key = api_keys.create_key(session, name="bench dashboards", role="viewer")
            found = session.scalar(select(Venue.id).where(Venue.name == "Paper C room"))
            assert found is not None  # load_demo made it
            _, stored = led_service.get_led_map(session, int(found))
            leds = [{"id": led.id} for led in stored]
    finally:
        engine.dispose()
    return _LoadFixtures(database_url, int(found), leds, device_key, viewer_key)


def _group_cpu_s(pgid: int) -> float:
    """User + system CPU seconds of every process in process group ``pgid`` (a server and its workers)."""
    ticks = os.sysconf("SC_CLK_TCK")
    total = 0
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        # fields after "(comm)": state ppid pgrp session tty tpgid flags minflt cminflt majflt cmajflt utime stime
        if int(fields[2]) == pgid:
            total += int(fields[11]) + int(fields[12])
    return total / ticks


def bench_load(config: StreamBenchConfig, workdir: Path) -> dict[str, Any]:
    """N streaming devices and M dashboards against ``vlp serve`` (module docstring, 1): one worker on the
    embedded broker, and two workers sharing Redis when it answers."""
    fixtures = _load_fixtures(workdir)
    rows = [_load_row(config, fixtures, workdir, workers=1, broker_url="memory://")]
    # the two-worker row shares this machine kind's Redis; it is left out when none answers
    redis = redis_answers(LOCAL_REDIS_URL)
    if redis:
        rows.append(_load_row(config, fixtures, workdir, workers=2, broker_url=LOCAL_REDIS_URL))
    return {"rows": rows, "redis_answered": redis}


def _load_row(
    config: StreamBenchConfig, fixtures: _LoadFixtures, workdir: Path, workers: int, broker_url: str
) -> dict[str, Any]:
    """One server (``workers`` processes on ``broker_url``) under the devices, dashboards and a stalled watcher."""
    import websockets

    from app.bench.http import Server

    rng = np.random.default_rng(config.seed)
    bodies = _measurement_bodies(fixtures.leds, rng, 64)
    reply_ms: list[float] = []
    watch_ms: list[float] = []
    received = [0] * config.dashboards
    dropped = [0] * config.dashboards
    sent = 0
    fixes = 0
    headers_device = {"X-API-Key": fixtures.device_key}
    headers_viewer = {"X-API-Key": fixtures.viewer_key}
    subscribe = json.dumps(
        {"event": "subscribe", "topic": "location_updates", "params": {"venue_id": fixtures.venue_id}}
    )

    async def device(base: str, index: int, t_end: float) -> None:
        nonlocal fixes, sent
        url = f"{base}/venues/{fixtures.venue_id}/stream?device_id=bench-{index}"
        async with websockets.connect(url, additional_headers=headers_device, max_queue=None) as ws:
            period = 1.0 / config.rate_hz
            due = time.perf_counter() + (index % 10) * period / 10
            k = 0
            while True:
                # a device sends at its rate; one that falls behind sends its next as soon as it has its reply
                # (one message in flight, no catch-up burst); the run ends on the wall clock
                await asyncio.sleep(max(0.0, due - time.perf_counter()))
                start = time.perf_counter()
                if start > t_end:
                    return
                await ws.send(bodies[(index + k) % len(bodies)])
                sent += 1
                reply = json.loads(await ws.recv())
                reply_ms.append((time.perf_counter() - start) * 1000.0)
                fixes += reply.get("type") == "fix"
                k += 1
                due = max(due + period, time.perf_counter())

    async def dashboard(base: str, index: int, stop: asyncio.Event, ready: asyncio.Event) -> None:
        async with websockets.connect(f"{base}/ws", additional_headers=headers_viewer, max_queue=None) as ws:
            await ws.send(subscribe)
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
                    sent_at = datetime.fromisoformat(location["timestamp_sent"])
                    watch_ms.append((now - sent_at).total_seconds() * 1000.0)
                    received[index] += 1
                dropped[index] = message.get("params", {}).get("dropped", dropped[index])

    async def stalled(base: str, stop: asyncio.Event, ready: asyncio.Event) -> int:
        """A watcher that subscribes and then reads nothing until the end; returns the drops it is told of."""
        # a small receive buffer, as a phone on a poor link has: the server's sends then stall within the run
        # instead of first filling megabytes of loopback buffers
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        sock.connect(("127.0.0.1", port))
        async with websockets.connect(
            f"{base}/ws", additional_headers=headers_viewer, max_queue=1, sock=sock
        ) as ws:
            await ws.send(subscribe)
            await ws.recv()
            ready.set()
            await stop.wait()
            told = 0
            deadline = time.perf_counter() + 5.0
            while time.perf_counter() < deadline:  # the backlog, then the messages that carry the count
                try:
                    message = json.loads(await asyncio.wait_for(ws.recv(), 0.5))
                except TimeoutError:
                    break
                told = max(told, int(message.get("params", {}).get("dropped", 0)))
            return told

    async def main(base: str) -> tuple[float, int, float, float]:
        stop = asyncio.Event()
        readies = [asyncio.Event() for _ in range(config.dashboards + 1)]
        watchers = [
            asyncio.create_task(dashboard(base, i, stop, readies[i])) for i in range(config.dashboards)
        ]
        slow = asyncio.create_task(stalled(base, stop, readies[-1]))
        await asyncio.wait_for(asyncio.gather(*(r.wait() for r in readies)), 20)
        await asyncio.sleep(0.3)  # every subscription is live (and on Redis, every worker's reader)
        # CPU is counted over the device phase only (not the set-up, the tail or the stalled watcher's drain)
        cpu_before, client_before = _group_cpu_s(pgid), time.process_time()
        t0 = time.perf_counter()
        await asyncio.gather(*(device(base, i, t0 + config.duration_s) for i in range(config.devices)))
        elapsed = time.perf_counter() - t0
        server_cpu_s, client_cpu_s = _group_cpu_s(pgid) - cpu_before, time.process_time() - client_before
        await asyncio.sleep(1.0)  # the last updates reach the dashboards
        stop.set()
        await asyncio.gather(*watchers)
        return elapsed, await slow, server_cpu_s, client_cpu_s

    env = {"VLP_BROKER_URL": broker_url, "VLP_RATE_LIMIT_PER_MINUTE": "0"}
    with Server(workers, fixtures.database_url, workdir, None, extra_env=env) as server:
        assert server.process is not None
        pgid, port = server.process.pid, server.port
        base = f"ws://127.0.0.1:{port}/v1"
        elapsed, stalled_dropped, server_cpu_s, client_cpu_s = asyncio.run(main(base))
    offered = config.devices * config.rate_hz
    return {
        "workers": workers, "broker": broker_url.split(":", 1)[0],
        "devices": config.devices, "rate_hz": config.rate_hz, "dashboards": config.dashboards,
        "offered_fixes_s": offered, "served_fixes_s": fixes / elapsed if elapsed > 0 else None, "fixes": fixes,
        "sent": sent, "reply_ms": summarize(reply_ms), "dashboard_latency_ms": summarize(watch_ms),
        "p99_dashboard_latency_ms": float(np.percentile(watch_ms, 99)) if watch_ms else None,
        "updates_per_dashboard": summarize([float(r) for r in received]), "drops": int(sum(dropped)),
        "stalled_watcher_drops": stalled_dropped,
        "server_cpu_ms_per_fix": server_cpu_s * 1000.0 / fixes if fixes else None,
        "client_cpu_ms_per_fix": client_cpu_s * 1000.0 / fixes if fixes else None,
    }  # fmt: skip


def render_load(section: dict[str, Any]) -> str:
    rows = [
        [
            row["workers"], row["broker"], row["devices"], fmt(row["rate_hz"], 1, 0), row["dashboards"],
            fmt(row["offered_fixes_s"], 1, 0), fmt(row["served_fixes_s"], 1, 0), fmt(row["reply_ms"]["median"], 1, 1),
            fmt(row["reply_ms"]["p95"], 1, 1), fmt(row["dashboard_latency_ms"]["median"], 1, 1),
            fmt(row["p99_dashboard_latency_ms"], 1, 1), fmt(row["updates_per_dashboard"]["median"], 1, 0),
            row["drops"], row["stalled_watcher_drops"], fmt(row["server_cpu_ms_per_fix"], 1, 2),
            fmt(row["client_cpu_ms_per_fix"], 1, 2),
        ]
        for row in section["rows"]
    ]  # fmt: skip
    note = "" if section.get("redis_answered", True) else " (no Redis answered: no two-worker row)"
    return table(
        "Stream load: photodiode device streams and dashboards against `vlp serve` (SQLite); the load generator "
        f"runs in its own process on the same cores; CPU over the streaming phase, Redis's own not counted{note}",
        ["workers", "broker", "devices", "Hz each", "dashboards", "offered fixes/s", "served fixes/s",
         "reply ms median", "reply ms p95", "dashboard ms median", "dashboard ms p99", "updates per dashboard",
         "drops (healthy)", "drops (stalled watcher)", "server CPU ms/fix", "client CPU ms/fix"],
        rows,
    )  # fmt: skip


# --- 2. tracking gain ----------------------------------------------------------------------------------


def bench_tracking(config: StreamBenchConfig) -> dict[str, Any]:
    """Raw lsq fixes vs the tracked state on realistic robot runs (module docstring, 2)."""
    rng = np.random.default_rng(config.seed)
    leds, size = pd_sim.five_led_hall(), pd_sim.FIVE_LED_HALL_SIZE_M
    receiver = pd_sim.paper_c_receiver()
    raw_errors: list[float] = []
    filtered_errors: list[float] = []  # epochs with a raw fix: the like-for-like comparison
    smoothed_errors: list[float] = []
    gap_filtered: list[float] = []  # epochs without a raw fix (the tracker alone has an estimate)
    gap_smoothed: list[float] = []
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
            fix_k = fixes[k]
            if fix_k is not None:
                raw_errors.append(float(np.linalg.norm(fix_k[:2] - truth)))
                filtered_errors.append(float(np.linalg.norm(f.s[:2] - truth)))
                smoothed_errors.append(float(np.linalg.norm(s.s[:2] - truth)))
            else:
                no_fix += 1
                gap_filtered.append(float(np.linalg.norm(f.s[:2] - truth)))
                gap_smoothed.append(float(np.linalg.norm(s.s[:2] - truth)))
                gap_inside.append(
                    float(np.linalg.norm(f.s[:2] - truth)) <= horizontal_radius_95_m(f.covariance_m2)
                )
    raw, filt, smooth = (summarize(e) for e in (raw_errors, filtered_errors, smoothed_errors))
    return {
        "runs": config.tracking_runs, "epochs": epochs, "no_fix_epochs": no_fix,
        "raw_error_m": raw, "tracked_error_m": filt, "smoothed_error_m": smooth,
        "gap_tracked_error_m": summarize(gap_filtered), "gap_smoothed_error_m": summarize(gap_smoothed),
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
                       ("smoothed (RTS, batch)", "smoothed_error_m"),
                       ("no-fix epochs: tracked", "gap_tracked_error_m"),
                       ("no-fix epochs: smoothed", "gap_smoothed_error_m")):  # fmt: skip
        if key not in section:
            continue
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
        f"{section['no_fix_epochs']} without a fix): on the epochs with a raw fix, mean error "
        f"{_change(section['tracked_gain'])} tracked, {_change(section['smoothed_gain'])} smoothed, against the raw "
        f"fixes; truth inside the tracked 95 % radius on no-fix epochs: {fmt(section['no_fix_coverage'], 100, 0)} %; "
        "errors in cm",
        ["estimate", "n", "mean", "median", "95 %", "max"],
        rows,
    )
