"""Provisioning over HTTP: jobs (202, Location, progress), identify (200 / 502 / 504), the address allowlist
at registration, and a job a crashed worker left behind resumed when the service starts."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from datetime import timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.config import Settings
from app.main import create_app
from app.persistence.base import utc_now
from app.persistence.models import ProvisioningJob
from app.persistence.session import make_session_factory, session_scope
from app.provisioning.emulator import EmulatedController, Faults, TcpEndpoint
from app.provisioning.protocol import config_for_beacon
from app.services import provisioning
from tests.helpers.database import Database, Keys

VENUE = {"name": "hall", "size_x_m": 10, "size_y_m": 10, "size_z_m": 4}


def _settings(database: Database) -> Settings:
    return Settings(
        database_url=database.url, log_json=False, bootstrap_admin_key=None, auth_enabled=True,
        controller_tcp_allow=["127.0.0.1:1024-65535"], controller_reply_timeout_s=0.1, controller_attempts=3,
        provisioning_lease_s=0.5,
    )  # fmt: skip


@pytest.fixture
def emulator() -> Iterator[tuple[EmulatedController, TcpEndpoint]]:
    controller = EmulatedController(4, model="FPGA-4", firmware="2.0.1", seed=7, faults=Faults())
    endpoint = TcpEndpoint(controller).start()
    yield controller, endpoint
    endpoint.stop()


@pytest.fixture
def app_client(database: Database) -> Iterator[TestClient]:
    with TestClient(create_app(_settings(database))) as client:
        yield client


def _venue(client: TestClient, keys: Keys, address: str) -> tuple[int, int, list[int]]:
    venue = client.post("/v1/venues", json=VENUE, headers=keys.admin).json()
    box = client.post("/v1/controllers", json={"name": "box", "address": address}, headers=keys.admin)
    assert box.status_code == 201, box.text
    led_ids = []
    for channel in range(3):
        led = {"label": f"L{channel}", "x_m": 2 + channel, "y_m": 5, "z_m": 3.5, "diameter_m": 0.15,
               "beacon": {"scheme": "manchester", "value": 40 + channel}, "controller_id": box.json()["id"],
               "channel": channel}  # fmt: skip
        created = client.post(f"/v1/venues/{venue['id']}/leds", json=led, headers=keys.admin)
        assert created.status_code == 201, created.text
        led_ids.append(created.json()["id"])
    return venue["id"], box.json()["id"], led_ids


def _wait(client: TestClient, keys: Keys, location: str, timeout_s: float = 15.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        job = client.get(location, headers=keys.admin).json()
        if job["status"] in ("succeeded", "failed"):
            return job
        time.sleep(0.05)
    raise AssertionError(f"job at {location} did not finish in {timeout_s} s")


def test_a_job_is_accepted_runs_and_reports_per_led_and_per_controller(
    app_client: TestClient, keys: Keys, emulator: tuple[EmulatedController, TcpEndpoint]
) -> None:
    controller, endpoint = emulator
    venue_id, box_id, led_ids = _venue(app_client, keys, endpoint.address)
    accepted = app_client.post(f"/v1/venues/{venue_id}/provisioning", json={}, headers=keys.admin)
    assert accepted.status_code == 202, accepted.text
    assert accepted.json()["status"] in ("queued", "running")
    location = accepted.headers["Location"]
    assert location == f"/v1/venues/{venue_id}/provisioning/{accepted.json()['id']}"
    job = _wait(app_client, keys, location)
    assert job["status"] == "succeeded" and job["counts"] == {
        "pending": 0,
        "done": 3,
        "failed": 0,
        "skipped": 0,
    }
    assert job["controllers"] == [
        {"controller_id": box_id, "pending": 0, "done": 3, "failed": 0, "skipped": 0}
    ]
    assert [item["led_id"] for item in job["items"]] == led_ids
    assert all(item["confirmed_at"] and item["slot_time_ns"] == 80_000 for item in job["items"])
    for channel in range(3):  # the controller holds what the map says
        assert controller.persisted(channel) == config_for_beacon("manchester", 40 + channel, None)
    listing = app_client.get(f"/v1/venues/{venue_id}/provisioning", headers=keys.admin).json()
    assert listing["total"] == 1 and listing["items"][0]["items"] is None
    # a subset job with no body and one with led_ids
    subset = app_client.post(
        f"/v1/venues/{venue_id}/provisioning", json={"led_ids": led_ids[:1]}, headers=keys.admin
    )
    again = _wait(app_client, keys, subset.headers["Location"])
    assert [(i["led_id"], i["already_held"], i["attempts"]) for i in again["items"]] == [
        (led_ids[0], True, 0)
    ]
    assert app_client.post(f"/v1/venues/{venue_id}/provisioning", headers=keys.admin).status_code == 202


def test_bad_job_requests_are_clear_problems(
    app_client: TestClient, keys: Keys, emulator: tuple[EmulatedController, TcpEndpoint]
) -> None:
    venue_id, _, led_ids = _venue(app_client, keys, emulator[1].address)
    other = app_client.post("/v1/venues", json={**VENUE, "name": "other"}, headers=keys.admin).json()["id"]
    unknown = app_client.post(
        f"/v1/venues/{other}/provisioning", json={"led_ids": led_ids}, headers=keys.admin
    )
    assert unknown.status_code == 422 and unknown.headers["content-type"] == "application/problem+json"
    assert f"venue {other}" in unknown.json()["detail"]
    assert app_client.post("/v1/venues/999999/provisioning", json={}, headers=keys.admin).status_code == 404
    assert app_client.get(f"/v1/venues/{other}/provisioning/1", headers=keys.admin).status_code == 404
    empty = app_client.post(f"/v1/venues/{venue_id}/provisioning", json={"led_ids": []}, headers=keys.admin)
    assert empty.status_code == 422
    assert (
        app_client.post(f"/v1/venues/{venue_id}/provisioning", json={}, headers=keys.device).status_code
        == 403
    )


def test_identify_answers_the_controllers_identity_or_a_distinct_error(
    app_client: TestClient, keys: Keys, emulator: tuple[EmulatedController, TcpEndpoint]
) -> None:
    controller, endpoint = emulator
    _, box_id, _ = _venue(app_client, keys, endpoint.address)
    identity = app_client.post(f"/v1/controllers/{box_id}/identify", headers=keys.admin)
    assert identity.status_code == 200, identity.text
    assert identity.json() | {"round_trip_ms": 0} == {
        "controller_id": box_id, "address": endpoint.address, "model": "FPGA-4", "firmware": "2.0.1",
        "channels": 4, "round_trip_ms": 0,
    }  # fmt: skip
    controller.faults.drop_request = 1.0  # silent: 504
    silent = app_client.post(f"/v1/controllers/{box_id}/identify", headers=keys.admin)
    assert silent.status_code == 504 and silent.json()["type"].endswith("controller-timeout")
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        dead = f"socket://127.0.0.1:{probe.getsockname()[1]}"
        app_client.patch(f"/v1/controllers/{box_id}", json={"address": dead}, headers=keys.admin)
        refused = app_client.post(f"/v1/controllers/{box_id}/identify", headers=keys.admin)
    assert refused.status_code == 502 and "cannot open" in refused.json()["detail"]
    assert app_client.post("/v1/controllers/999999/identify", headers=keys.admin).status_code == 404


@pytest.mark.parametrize(
    "address",
    ["socket://127.0.0.1:6379", "socket://127.0.0.1:80", "socket://10.1.2.3:4001", "/dev/sda", "/dev/ttyS0"],
)
def test_registering_a_controller_outside_the_allowlist_is_refused(
    client: TestClient, keys: Keys, address: str
) -> None:
    # the default allowlist: USB/ACM serial devices and 127.0.0.1:4001-4099 (vlp controller-sim)
    response = client.post("/v1/controllers", json={"name": "x", "address": address}, headers=keys.admin)
    assert response.status_code == 422, response.text
    assert "VLP_CONTROLLER_" in response.json()["detail"]
    assert client.post("/v1/controllers", json={"name": "ok", "address": "socket://127.0.0.1:4001"},
                       headers=keys.admin).status_code == 201  # fmt: skip


def test_a_job_a_crashed_worker_left_is_resumed_when_the_service_starts(
    database: Database, keys: Keys, emulator: tuple[EmulatedController, TcpEndpoint]
) -> None:
    controller, endpoint = emulator
    with TestClient(create_app(_settings(database))) as client:
        venue_id, _, _ = _venue(client, keys, endpoint.address)
    # a job left "running" by a worker that died (its lease lapsed), as a kill -9 would leave it
    factory = make_session_factory(database.engine)
    with session_scope(factory) as session:
        job_id = provisioning.create_job(session, venue_id, None).id
        job = session.get(ProvisioningJob, job_id)
        assert job is not None
        job.status, job.lease_owner = "running", "dead-host:1:0"
        job.lease_expires_at = utc_now() - timedelta(seconds=1)
        session.commit()
    with TestClient(create_app(_settings(database))) as client:
        job_json = _wait(client, keys, f"/v1/venues/{venue_id}/provisioning/{job_id}")
    assert job_json["status"] == "succeeded" and job_json["resumed_count"] == 1
    assert "resumed" in job_json["detail"]
    assert all(controller.persisted(ch) is not None for ch in range(3))
