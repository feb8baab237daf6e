"""A provisioning job survives its server being killed (SIGKILL) mid-way: real `vlp serve` processes.

The first server runs a job against a slow emulated controller and is killed while the job is half
done. Its record then says `running` with some LEDs `done` (each one its controller confirmed) and the
rest `pending`, never `done` by assumption. A second server on the same database finds the job once
the dead worker's lease lapses, resumes it from each channel's true state, and finishes it.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from app.persistence import migrate
from app.persistence.models import Controller, Led, Venue
from app.persistence.session import make_engine, make_session_factory, session_scope
from app.provisioning.emulator import EmulatedController, Faults, TcpEndpoint
from app.provisioning.protocol import config_for_beacon
from app.services import api_keys

LEDS = 24
#: every reply 30 ms late: ~4 exchanges per LED make the job (3 commit batches of 8) last ~3 s, long enough
#: to kill it after its first batch was recorded
REPLY_DELAY_S = 0.03
LEASE_S = 1.0


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@pytest.fixture
def emulator() -> Iterator[tuple[EmulatedController, TcpEndpoint]]:
    controller = EmulatedController(LEDS, seed=5, faults=Faults(delay=1.0, delay_s=REPLY_DELAY_S))
    endpoint = TcpEndpoint(controller).start()
    yield controller, endpoint
    endpoint.stop()


def _serve(database_url: str, port: int, log: Path) -> subprocess.Popen[bytes]:
    env = {**os.environ, "VLP_CONTROLLER_TCP_ALLOW": '["127.0.0.1:1024-65535"]',
           "VLP_PROVISIONING_LEASE_S": str(LEASE_S), "VLP_LOG_LEVEL": "WARNING"}  # fmt: skip
    process = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "serve", "--port", str(port), "--database-url", database_url],
        env=env, stdout=log.open("ab"), stderr=subprocess.STDOUT,
    )  # fmt: skip
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=1).status_code == 200:
                return process
        except httpx.HTTPError:
            pass
        if process.poll() is not None:
            raise AssertionError(f"the server exited: {log.read_text()[-2000:]}")
        time.sleep(0.1)
    process.kill()
    raise AssertionError("the server did not become ready in 30 s")


def _job(port: int, key: str, location: str) -> dict[str, Any]:
    response = httpx.get(f"http://127.0.0.1:{port}{location}", headers={"X-API-Key": key}, timeout=5)
    assert response.status_code == 200, response.text
    return dict(response.json())


def test_a_job_survives_its_server_being_killed(
    tmp_path: Path, emulator: tuple[EmulatedController, TcpEndpoint]
) -> None:
    controller, endpoint = emulator
    url = f"sqlite:///{tmp_path / 'restart.sqlite3'}"
    engine = make_engine(url)
    migrate.upgrade(engine)
    with session_scope(make_session_factory(engine)) as session:
        _, key = api_keys.create_key(session, name="admin", role="admin")
        venue = Venue(name="hall", description="", size_x_m=10, size_y_m=10, size_z_m=4, y_axis_azimuth_deg=0,
                      default_beacon_scheme="manchester", map_version=1)  # fmt: skip
        box = Controller(name="box", address=endpoint.address, settings={})
        session.add_all([venue, box])
        session.flush()
        for channel in range(LEDS):
            session.add(Led(venue_id=venue.id, x_m=1 + channel, y_m=5, z_m=3.5, diameter_m=0.15,
                            beacon_scheme="manchester", beacon_value=100 + channel, controller_id=box.id,
                            channel=channel))  # fmt: skip
        session.commit()
        venue_id = venue.id
    engine.dispose()
    log = tmp_path / "serve.log"

    port = _free_port()
    first = _serve(url, port, log)
    try:
        accepted = httpx.post(f"http://127.0.0.1:{port}/v1/venues/{venue_id}/provisioning", json={},
                              headers={"X-API-Key": key}, timeout=5)  # fmt: skip
        assert accepted.status_code == 202, accepted.text
        location = accepted.headers["Location"]
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:  # until the first round's confirmations are being written
            job = _job(port, key, location)
            if job["counts"]["done"] >= 1 or job["status"] != "running":
                break
            time.sleep(0.02)
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=10)
    # read the record the dead server left, through a second server
    port = _free_port()
    second = _serve(url, port, log)
    try:
        left = _job(port, key, location)
        assert left["status"] in ("running", "succeeded")
        assert all(
            controller.persisted(item["channel"])
            == config_for_beacon("manchester", item["beacon"]["value"], None)
            for item in left["items"]
            if item["status"] == "done"
        ), "an LED was recorded done that its controller does not hold"
        if left["status"] == "succeeded":  # pragma: no cover - the first server finished before the kill
            pytest.skip("the job finished before the kill; the timing of this machine beat the test")
        assert left["counts"]["pending"] >= 1
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            job = _job(port, key, location)
            if job["status"] in ("succeeded", "failed"):
                break
            time.sleep(0.1)
        assert job["status"] == "succeeded" and job["resumed_count"] == 1, job
        assert "resumed" in job["detail"]
        for channel in range(LEDS):
            target = config_for_beacon("manchester", 100 + channel, None)
            assert controller.persisted(channel) == target and controller.playing(channel) == target
    finally:
        second.terminate()
        second.wait(timeout=10)
