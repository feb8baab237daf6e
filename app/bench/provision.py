"""``vlp bench provision``: push a venue's LED map to emulated controllers over TCP, with injected frame loss.

Each scenario builds a fresh SQLite database with one venue of ``leds`` LEDs wired round-robin to
``controllers`` emulated controllers (:mod:`app.provisioning.emulator`, each on its own 127.0.0.1 port,
in this process), runs one provisioning job exactly as the service's runner does, and then checks every
LED against what its emulated controller *holds* (persisted and playing), not against the job's record.
A re-run of the same job (every channel already holds its configuration) is timed too.

Loss ``p`` drops each request with probability p and each reply with probability p (both directions of
the frame exchange), so roughly 2p of the exchanges time out once.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from app.bench.report import finish_run, fmt, machine_facts, table
from app.config import Settings
from app.persistence import migrate
from app.persistence.models import Controller, Led, ProvisioningItem, Venue
from app.persistence.session import make_engine, make_session_factory, session_scope
from app.provisioning.emulator import EmulatedController, Faults, TcpEndpoint
from app.provisioning.protocol import config_for_beacon
from app.services import provisioning


@dataclass(frozen=True)
class ProvisionBenchConfig:
    leds: int = 200
    controllers: int = 10
    losses: tuple[float, ...] = (0.0, 0.05)
    repeats: int = 3
    reply_timeout_s: float = 0.1
    seed: int = 20261221


PROVISION_SMOKE = ProvisionBenchConfig(leds=12, controllers=3, losses=(0.0, 0.05), repeats=1)


def run(config: ProvisionBenchConfig, out: Path) -> dict[str, Any]:
    started = time.perf_counter()
    result: dict[str, Any] = {"benchmark": "provision", "config": asdict(config), "machine": machine_facts()}
    result["scenarios"] = [bench_scenario(config, loss) for loss in config.losses]
    print(render(result))
    return finish_run(out, result, started)


def bench_scenario(config: ProvisionBenchConfig, loss: float) -> dict[str, Any]:
    runs = [_one_run(config, loss, config.seed + 1000 * repeat) for repeat in range(config.repeats)]
    return {
        "loss": loss,
        "leds": config.leds,
        "controllers": config.controllers,
        "runs": runs,
        "job_s_median": statistics.median(r["job_s"] for r in runs),
        "rerun_s_median": statistics.median(r["rerun_s"] for r in runs),
        "retries_median": statistics.median(r["retries"] for r in runs),
        "frames_dropped_median": statistics.median(r["frames_dropped"] for r in runs),
        "done_min": min(r["done"] for r in runs),
        "failed_max": max(r["failed"] for r in runs),
        "done_not_held_total": sum(r["done_not_held"] for r in runs),
        "held_not_done_total": sum(r["held_not_done"] for r in runs),
    }


def _target_of(index: int) -> tuple[str, int, int | None]:
    """LED ``index``'s beacon: alternately an extended Manchester id and a tone; every third a CDMA code."""
    if index % 2 == 0:
        return "manchester_ext", 1000 + index, index if index % 3 == 0 else None
    return "tone", 1000 + 25 * index, index if index % 3 == 0 else None


def _one_run(config: ProvisionBenchConfig, loss: float, seed: int) -> dict[str, Any]:
    per_controller = -(-config.leds // config.controllers)
    emulators = [
        EmulatedController(
            per_controller, seed=seed + i, faults=Faults(drop_request=loss, drop_reply=loss), model="VLP-EMU"
        )
        for i in range(config.controllers)
    ]
    endpoints = [TcpEndpoint(emulator).start() for emulator in emulators]
    try:
        with tempfile.TemporaryDirectory(prefix="vlp-bench-provision-") as tmp:
            url = f"sqlite:///{Path(tmp) / 'provision.sqlite3'}"
            engine = make_engine(url)
            migrate.upgrade(engine)
            factory = make_session_factory(engine)
            venue_id, wiring = _build_venue(factory, endpoints, config.leds, per_controller)
            settings = Settings(
                database_url=url,
                controller_tcp_allow=["127.0.0.1:1024-65535"],
                controller_reply_timeout_s=config.reply_timeout_s,
                log_json=True,
                log_level="WARNING",
            )
            runner = provisioning.ProvisioningRunner(factory, settings)
            job_s, items = _timed_job(runner, factory, venue_id)
            retries = runner.link_totals.retries
            rerun_s, rerun_items = _timed_job(runner, factory, venue_id)
            engine.dispose()
    finally:
        for endpoint in endpoints:
            endpoint.stop()
    done_not_held = held_not_done = 0
    for led_index, (controller_index, channel) in wiring.items():
        scheme, value, cdma = _target_of(led_index)
        target = config_for_beacon(scheme, value, cdma)
        emulator = emulators[controller_index]
        holds = emulator.persisted(channel) == target and emulator.playing(channel) == target
        status = items[led_index]
        done_not_held += status == "done" and not holds
        held_not_done += status != "done" and holds
    return {
        "job_s": job_s,
        "rerun_s": rerun_s,
        "retries": retries,
        "frames_dropped": sum(e.counts.dropped_requests + e.counts.dropped_replies for e in emulators),
        "done": sum(status == "done" for status in items.values()),
        "failed": sum(status == "failed" for status in items.values()),
        "rerun_already_held": sum(rerun_items[k] == "done" for k in rerun_items),
        "done_not_held": done_not_held,
        "held_not_done": held_not_done,
    }


def _build_venue(
    factory: Any, endpoints: list[TcpEndpoint], n_leds: int, per_controller: int
) -> tuple[int, dict[int, tuple[int, int]]]:
    wiring: dict[int, tuple[int, int]] = {}
    with session_scope(factory) as session:
        venue = Venue(
            name="bench hall", description="", size_x_m=60.0, size_y_m=60.0, size_z_m=4.0, y_axis_azimuth_deg=0.0,
            default_beacon_scheme="manchester_ext", map_version=1,
        )  # fmt: skip
        session.add(venue)
        session.flush()
        controllers = [
            Controller(name=f"box {i + 1}", address=endpoint.address, settings={})
            for i, endpoint in enumerate(endpoints)
        ]
        session.add_all(controllers)
        session.flush()
        for k in range(n_leds):
            controller_index, channel = k % len(controllers), k // len(controllers)
            scheme, value, cdma = _target_of(k)
            session.add(
                Led(
                    venue_id=venue.id,
                    label=f"L{k}",
                    x_m=0.5 + (k % 50),
                    y_m=0.5 + (k // 50),
                    z_m=3.5,
                    diameter_m=0.15,
                    beacon_scheme=scheme,
                    beacon_value=value,
                    cdma_code_index=cdma,
                    controller_id=controllers[controller_index].id,
                    channel=channel,
                )
            )
            wiring[k] = (controller_index, channel)
        session.commit()
        assert max(channel for _, channel in wiring.values()) < per_controller
        return venue.id, wiring


def _timed_job(
    runner: provisioning.ProvisioningRunner, factory: Any, venue_id: int
) -> tuple[float, dict[int, str]]:
    with session_scope(factory) as session:
        job_id = provisioning.create_job(session, venue_id, None).id
    started = time.perf_counter()
    runner.run(job_id)
    elapsed = time.perf_counter() - started
    with session_scope(factory) as session:
        rows = (
            session.query(ProvisioningItem.led_label, ProvisioningItem.status).filter_by(job_id=job_id).all()
        )
    return elapsed, {int(label.removeprefix("L")): status for label, status in rows}


def render(result: dict[str, Any]) -> str:
    rows = [
        [
            f"{s['loss'] * 100:.0f} %", s["leds"], s["controllers"], fmt(s["job_s_median"], 1, 2),
            fmt(s["rerun_s_median"], 1, 2), fmt(s["retries_median"], 1, 0), fmt(s["frames_dropped_median"], 1, 0),
            f"{s['done_min']} / {s['leds']}", s["failed_max"], s["done_not_held_total"], s["held_not_done_total"],
        ]
        for s in result["scenarios"]
    ]  # fmt: skip
    repeats = result["config"]["repeats"]
    return table(
        f"Provisioning over TCP to emulated controllers (median of {repeats} runs; loss per frame, each direction)",
        ["loss", "LEDs", "controllers", "job s", "re-run s", "retries", "frames dropped", "verified (min)",
         "failed (max)", "done but not held", "held but not done"],
        rows,
    )  # fmt: skip
