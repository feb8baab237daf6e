"""The deployment topology as native processes: two servers sharing PostgreSQL and Redis.

There is no container engine here, so the compose/Kubernetes topology (N stateless API replicas, a
migration job, PostgreSQL and Redis as the only shared state) is run as processes on this machine:

* ``vlp db upgrade`` migrates a fresh PostgreSQL schema (the migration job);
* server A runs ``vlp serve --workers 2``, server B ``vlp serve`` (one worker), both on that schema and
  on Redis;
* a fix posted to A reaches a watcher subscribed on B; a key revoked on A is refused by B at once,
  although B had it cached; ``/metrics`` on A sums its two workers.

Runs when both PostgreSQL (``VLP_TEST_POSTGRES_URL``) and Redis (127.0.0.1:6379) answer, as ``.ci/run``
arranges on this machine kind.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from websockets.sync.client import connect

from app.persistence.session import make_engine, make_session_factory, session_scope
from app.services import api_keys
from app.services.broker import LOCAL_REDIS_URL, redis_answers
from app.services.demo import load_demo
from app.simulation.photodiode import paper_c_leds, paper_c_receiver, simulate_powers
from tests.helpers.backends import POSTGRES_URL, postgres_schema
from tests.helpers.live_server import free_port

REDIS_URL = LOCAL_REDIS_URL


pytestmark = pytest.mark.skipif(
    not (POSTGRES_URL and redis_answers(REDIS_URL)),
    reason="needs PostgreSQL (VLP_TEST_POSTGRES_URL) and Redis on 127.0.0.1:6379",
)


def _vlp(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "app.cli", *args],
        check=False,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.fixture(scope="module")
def schema_url() -> Iterator[str]:
    with postgres_schema("vlp_topology") as url:
        yield url


class Server:
    def __init__(self, url: str, process: subprocess.Popen[bytes], log: Path) -> None:
        self.url, self.process, self.log = url, process, log


def _start(database_url: str, workers: int, log: Path) -> Server:
    port = free_port()
    env = {**os.environ, "VLP_DATABASE_URL": database_url, "VLP_BROKER_URL": REDIS_URL,
           "VLP_LOG_LEVEL": "WARNING", "VLP_API_KEY_CACHE_TTL_S": "300",
           "VLP_VENUE_CACHE_CHECK_S": "300"}  # fmt: skip
    env.pop("PROMETHEUS_MULTIPROC_DIR", None)
    process = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "serve", "--port", str(port), "--workers", str(workers)],
        env=env, stdout=log.open("ab"), stderr=subprocess.STDOUT, start_new_session=True,
    )  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"{url}/readyz", timeout=1).status_code == 200:
                return Server(url, process, log)
        except httpx.HTTPError:
            pass
        if process.poll() is not None:
            raise AssertionError(f"the server exited: {log.read_text()[-3000:]}")
        time.sleep(0.2)
    os.killpg(process.pid, signal.SIGKILL)
    raise AssertionError(f"the server did not become ready in 60 s: {log.read_text()[-3000:]}")


def _stop(server: Server) -> None:
    if server.process.poll() is None:
        os.killpg(server.process.pid, signal.SIGTERM)
        try:
            server.process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(server.process.pid, signal.SIGKILL)
            server.process.wait()


@pytest.fixture(scope="module")
def topology(schema_url: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    env = {**os.environ, "VLP_DATABASE_URL": schema_url}
    # the migration job, run twice as two replicas' init steps would: the second finds head
    for _ in range(2):
        upgraded = _vlp("db", "upgrade", env=env)
        assert upgraded.returncode == 0, upgraded.stderr
    engine = make_engine(schema_url)
    with session_scope(make_session_factory(engine)) as session:
        load_demo(session, make_keys=False)
        keys = {
            role: api_keys.create_key(session, name=f"topology {role}", role=role)[1]
            for role in api_keys.ROLES
        }
    engine.dispose()
    logs = tmp_path_factory.mktemp("topology")
    a = _start(schema_url, 2, logs / "a.log")
    b = _start(schema_url, 1, logs / "b.log")
    try:
        yield {"a": a, "b": b, "keys": keys}
    finally:
        _stop(a)
        _stop(b)


def _headers(key: str) -> dict[str, str]:
    return {"X-API-Key": key}


def _pd_fix_body(venue_leds: list[dict[str, Any]], device_id: str) -> dict[str, Any]:
    samples = simulate_powers(
        np.array([[1.0, 2.0, 0.75]]),
        paper_c_leds(),
        paper_c_receiver(),
        np.random.default_rng(11),
        snr_db=40.0,
    )
    return {
        "device_id": device_id,
        "measurements": [
            {"led_id": led["id"], "power": float(p), "sigma": float(s)}
            for led, p, s in zip(venue_leds, samples.measured[0], samples.sigmas[0], strict=True)
        ],
    }


def test_a_fix_posted_to_one_server_reaches_a_watcher_on_the_other(topology: dict[str, Any]) -> None:
    a, b, keys = topology["a"], topology["b"], topology["keys"]
    venues = httpx.get(f"{a.url}/v1/venues", headers=_headers(keys["viewer"])).json()["items"]
    room = next(v for v in venues if v["name"] == "Paper C room")
    leds = httpx.get(f"{a.url}/v1/venues/{room['id']}/leds", headers=_headers(keys["viewer"])).json()["leds"]
    device = f"topology-{uuid.uuid4().hex[:8]}"
    ws_url = b.url.replace("http://", "ws://") + "/v1/ws"
    with connect(ws_url, additional_headers=_headers(keys["viewer"]), open_timeout=10) as watcher:
        watcher.send(json.dumps({"event": "subscribe", "topic": "location_updates",
                                 "params": {"venue_id": room["id"], "device_id": device}}))  # fmt: skip
        assert json.loads(watcher.recv(timeout=10))["event"] == "subscribed"
        response = httpx.post(
            f"{a.url}/v1/venues/{room['id']}/fixes/pd", json=_pd_fix_body(leds, device),
            headers=_headers(keys["device"]), timeout=10,
        )  # fmt: skip
        assert response.status_code == 200, response.text
        fix = response.json()
        update = json.loads(watcher.recv(timeout=10))
    assert update["event"] == "message" and update["payload"][0]["provider_id"] == device
    # the watcher on B sees the position A computed (omlox Location: GeoJSON point, x/y in metres)
    coordinates = update["payload"][0]["position"]["coordinates"]
    assert coordinates[:2] == pytest.approx([fix["position"]["x_m"], fix["position"]["y_m"]], abs=1e-6)


def test_a_key_revoked_on_one_server_is_refused_by_the_other_at_once(topology: dict[str, Any]) -> None:
    a, b, keys = topology["a"], topology["b"], topology["keys"]
    created = httpx.post(
        f"{a.url}/v1/keys", json={"name": "short-lived", "role": "viewer"}, headers=_headers(keys["admin"])
    )
    assert created.status_code == 201, created.text
    new_key, key_id = created.json()["key"], created.json()["id"]
    # B (and each of A's workers that answers) checks the key once and caches it for 300 s
    for _ in range(4):
        assert httpx.get(f"{b.url}/v1/venues", headers=_headers(new_key)).status_code == 200
        assert httpx.get(f"{a.url}/v1/venues", headers=_headers(new_key)).status_code == 200
    assert httpx.delete(f"{a.url}/v1/keys/{key_id}", headers=_headers(keys["admin"])).status_code == 204
    # the revocation travels through Redis: within a second, far inside the 300 s cache TTL
    deadline = time.monotonic() + 1.0
    statuses: list[int] = []
    while time.monotonic() < deadline:
        statuses = [
            httpx.get(f"{server.url}/v1/venues", headers=_headers(new_key)).status_code
            for server in (b, a, a, a)
        ]
        if set(statuses) == {401}:
            break
        time.sleep(0.05)
    assert set(statuses) == {401}, statuses


def test_a_map_written_on_one_server_is_used_by_the_other_at_once(topology: dict[str, Any]) -> None:
    """B caches the LED map for 300 s; an LED moved through A reaches B's next fix through Redis."""
    a, b, keys = topology["a"], topology["b"], topology["keys"]
    venues = httpx.get(f"{a.url}/v1/venues", headers=_headers(keys["viewer"])).json()["items"]
    room = next(v for v in venues if v["name"] == "Paper C room")
    leds = httpx.get(f"{a.url}/v1/venues/{room['id']}/leds", headers=_headers(keys["viewer"])).json()["leds"]
    url, body = f"{b.url}/v1/venues/{room['id']}/fixes/pd", _pd_fix_body(leds, "map-watcher")
    before = httpx.post(url, json=body, headers=_headers(keys["device"])).json()["position"]
    led = leds[0]
    patch = httpx.patch(
        f"{a.url}/v1/venues/{room['id']}/leds/{led['id']}", json={"x_m": led["x_m"] + 0.2},
        headers={**_headers(keys["admin"]), "If-Match": "*"},
    )  # fmt: skip
    assert patch.status_code == 200, patch.text
    try:
        deadline, after = time.monotonic() + 1.0, before
        while after == before and time.monotonic() < deadline:
            after = httpx.post(url, json=body, headers=_headers(keys["device"])).json()["position"]
        assert after != before  # B solved on the moved LED within a second, not after its 300 s
    finally:
        httpx.patch(
            f"{a.url}/v1/venues/{room['id']}/leds/{led['id']}", json={"x_m": led["x_m"]},
            headers={**_headers(keys["admin"]), "If-Match": "*"},
        )  # fmt: skip


def test_metrics_of_a_two_worker_server_sum_its_workers(topology: dict[str, Any]) -> None:
    a = topology["a"]
    before = _healthz_count(httpx.get(f"{a.url}/metrics").text)
    for _ in range(40):  # new connections: uvicorn's workers share the listening socket
        assert httpx.get(f"{a.url}/healthz").status_code == 200
    after = _healthz_count(httpx.get(f"{a.url}/metrics").text)
    assert after - before == 40


def _healthz_count(metrics: str) -> float:
    return sum(
        float(line.rsplit(" ", 1)[1])
        for line in metrics.splitlines()
        if line.startswith("vlp_http_requests_total{") and 'route="/healthz"' in line
    )
