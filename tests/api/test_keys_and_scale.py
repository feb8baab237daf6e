"""Key management over the API, venue scopes, expiry, rate limits, heavy-work slots, caches, metrics, audit log."""

from __future__ import annotations

import logging
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import event

from app.config import Settings
from app.main import create_app
from app.persistence.session import make_session_factory, session_scope
from app.services import api_keys
from app.services.demo import load_demo
from app.simulation.photodiode import paper_c_leds, paper_c_receiver, simulate_powers
from tests.helpers.api import assert_problem
from tests.helpers.database import Keys

VENUE = {"size_x_m": 3, "size_y_m": 3, "size_z_m": 3}


def _venue(client: TestClient, keys: Keys, name: str) -> int:
    response = client.post("/v1/venues", json={"name": name, **VENUE}, headers=keys.admin)
    assert response.status_code == 201, response.text
    return int(response.json()["id"])


def _create_key(client: TestClient, keys: Keys, **body: Any) -> dict[str, Any]:
    response = client.post("/v1/keys", json={"name": "k", **body}, headers=keys.admin)
    assert response.status_code == 201, response.text
    return response.json()


# --- key management --------------------------------------------------------------------------------


def test_an_admin_creates_lists_reads_and_revokes_keys(client: TestClient, keys: Keys) -> None:
    created = _create_key(client, keys, name="cart 7", role="device")
    assert created["key"].startswith("vlp_") and created["prefix"] == created["key"][:12]
    assert created["venue_ids"] is None and created["expires_at"] is None
    location = f"/v1/keys/{created['id']}"
    new_key = {"X-API-Key": created["key"]}
    assert client.get("/v1/venues", headers=new_key).status_code == 200  # the new key works at once
    record = client.get(location, headers=keys.admin).json()
    assert "key" not in record and record["name"] == "cart 7" and record["revoked_at"] is None
    listed = client.get("/v1/keys", headers=keys.admin).json()
    assert listed["total"] == 4 and all("key" not in item for item in listed["items"])
    assert created["key"] not in str(listed)
    assert client.delete(location, headers=keys.admin).status_code == 204
    # revoked through the API: this worker forgets the cached key at once (no TTL wait)
    assert_problem(client.get("/v1/venues", headers=new_key), 401)
    assert client.get(location, headers=keys.admin).json()["revoked_at"] is not None
    assert client.delete(location, headers=keys.admin).status_code == 204  # idempotent


def test_only_admins_manage_keys(client: TestClient, keys: Keys) -> None:
    for headers in (keys.device, keys.viewer):
        assert_problem(client.get("/v1/keys", headers=headers), 403, "admin")
        assert_problem(client.post("/v1/keys", json={"name": "x", "role": "viewer"}, headers=headers), 403)


def test_the_last_admin_key_cannot_be_revoked_over_the_api(client: TestClient, keys: Keys) -> None:
    admins = [k for k in client.get("/v1/keys", headers=keys.admin).json()["items"] if k["role"] == "admin"]
    assert len(admins) == 1
    assert_problem(client.delete(f"/v1/keys/{admins[0]['id']}", headers=keys.admin), 409, "last active admin")
    second = _create_key(client, keys, role="admin")
    assert client.delete(f"/v1/keys/{admins[0]['id']}", headers=keys.admin).status_code == 204
    assert_problem(client.get("/v1/keys", headers=keys.admin), 401)
    assert client.get("/v1/keys", headers={"X-API-Key": second["key"]}).status_code == 200


@pytest.mark.parametrize(
    ("body", "status", "detail"),
    [
        ({"role": "root"}, 422, None),
        ({"role": "admin", "venue_ids": [1]}, 422, "admin key cannot be limited"),
        ({"role": "device", "venue_ids": [999]}, 404, "999"),
        ({"role": "device", "expires_at": "2020-01-01T00:00:00Z"}, 422, "not in the future"),
        ({"role": "device", "expires_at": "2099-01-01T00:00:00"}, 422, None),  # no time zone
        ({"role": "device", "rate_limit_per_minute": 0}, 422, None),
    ],
)
def test_bad_key_requests_are_refused(
    client: TestClient, keys: Keys, body: dict[str, Any], status: int, detail: str | None
) -> None:
    _venue(client, keys, "one")
    assert_problem(client.post("/v1/keys", json={"name": "k", **body}, headers=keys.admin), status, detail)
    assert client.get("/v1/keys", headers=keys.admin).json()["total"] == 3  # nothing stored


def test_a_venue_scoped_key_reaches_only_its_venues(client: TestClient, keys: Keys) -> None:
    mine, other = _venue(client, keys, "mine"), _venue(client, keys, "other")
    scoped = {"X-API-Key": _create_key(client, keys, role="viewer", venue_ids=[mine])["key"]}
    assert client.get(f"/v1/venues/{mine}", headers=scoped).status_code == 200
    assert_problem(client.get(f"/v1/venues/{other}", headers=scoped), 403, f"limited to venue(s) {mine}")
    assert_problem(client.get(f"/v1/venues/{other}/leds", headers=scoped), 403)
    with client.websocket_connect("/v1/ws", headers=scoped) as socket:
        socket.send_json({"event": "subscribe", "topic": "location_updates", "params": {"venue_id": other}})
        assert "may not watch" in socket.receive_json()["detail"]
        socket.send_json({"event": "subscribe", "topic": "location_updates", "params": {"venue_id": mine}})
        assert socket.receive_json()["event"] == "subscribed"
    # deleting the venue empties the scope: the key then reaches no venue (not every venue)
    assert client.delete(f"/v1/venues/{mine}", headers=keys.admin).status_code == 204
    assert_problem(client.get(f"/v1/venues/{other}", headers=scoped), 403, "none")


def test_a_device_key_scoped_elsewhere_cannot_open_a_venues_stream(client: TestClient, keys: Keys) -> None:
    mine, other = _venue(client, keys, "mine"), _venue(client, keys, "other")
    scoped = {"X-API-Key": _create_key(client, keys, role="device", venue_ids=[mine])["key"]}
    from starlette.websockets import WebSocketDisconnect

    with (
        pytest.raises(WebSocketDisconnect) as closed,
        client.websocket_connect(f"/v1/venues/{other}/stream?device_id=d", headers=scoped) as socket,
    ):
        socket.receive_json()
    assert closed.value.code == 4403


def test_an_expired_key_is_refused_even_when_cached(settings: Settings, keys: Keys, database: Any) -> None:
    with session_scope(make_session_factory(database.engine)) as session:
        row, key = api_keys.create_key(
            session, name="soon", role="viewer", expires_at=datetime.now(UTC) + timedelta(seconds=60)
        )
        row_id = row.id
    with TestClient(create_app(settings)) as client:
        assert client.get("/v1/venues", headers={"X-API-Key": key}).status_code == 200  # now cached
        cache: api_keys.KeyCache = client.app.state.key_cache  # type: ignore[attr-defined]
        grant = cache.get(api_keys.hash_key(key))
        assert grant is not None and grant.id == row_id
        # the cached grant carries the expiry; move it into the past as time would
        expired = api_keys.KeyGrant(
            **{**grant.__dict__, "expires_at": datetime.now(UTC) - timedelta(seconds=1)}
        )
        cache.put(expired)
        assert_problem(client.get("/v1/venues", headers={"X-API-Key": key}), 401, "expired")


# --- rate limits and heavy-work slots ----------------------------------------------------------------


def test_a_key_over_its_rate_limit_gets_429_with_retry_after(settings: Settings, keys: Keys) -> None:
    with TestClient(create_app(settings.model_copy(update={"rate_limit_per_minute": 3}))) as client:
        answers = [client.get("/v1/venues", headers=keys.viewer) for _ in range(4)]
        assert [a.status_code for a in answers[:3]] == [200, 200, 200]
        problem = assert_problem(answers[3], 429, "3 requests per minute")
        assert 1 <= int(answers[3].headers["retry-after"]) <= 60
        assert problem["type"].endswith("rate-limited")
        # budgets are per key: another key is not affected
        assert client.get("/v1/venues", headers=keys.device).status_code == 200
        # a key's own limit overrides the default
        generous = _create_key(client, keys, role="viewer", rate_limit_per_minute=10)
        statuses = [
            client.get("/v1/venues", headers={"X-API-Key": generous["key"]}).status_code for _ in range(6)
        ]
        assert statuses == [200] * 6


def test_a_full_worker_refuses_heavy_work_with_503_before_reading_the_body(
    client: TestClient, keys: Keys
) -> None:
    slots = client.app.state.heavy_slots  # type: ignore[attr-defined]
    slots.in_flight = slots.capacity  # as if `capacity` camera fixes were running
    try:
        response = client.post(
            "/v1/venues/1/fixes/camera", files={"frame": b"x" * 1000, "params": b"{}"}, headers=keys.device
        )
        assert_problem(response, 503, "already running")
        assert response.headers["retry-after"] == "1"
        assert response.headers.get("connection") == "close"  # the unread body is not waited for
        assert client.get("/healthz").status_code == 200  # light routes are not bounded
        assert client.get("/v1/venues", headers=keys.viewer).status_code == 200
    finally:
        slots.in_flight = 0
    # with a free slot the same request reaches the route (404: no venue 1)
    response = client.post(
        "/v1/venues/1/fixes/camera", files={"frame": b"x" * 1000, "params": b"{}"}, headers=keys.device
    )
    assert response.status_code in (404, 422)
    assert slots.in_flight == 0  # released after the answer


# --- caches ----------------------------------------------------------------------------------------


def _pd_body(room: dict[str, Any], position: tuple[float, float, float]) -> dict[str, Any]:
    samples = simulate_powers(
        np.array([position]), paper_c_leds(), paper_c_receiver(), np.random.default_rng(7), snr_db=40.0
    )
    return {
        "measurements": [
            {"led_id": led["id"], "power": float(p), "sigma": float(s)}
            for led, p, s in zip(room["leds"], samples.measured[0], samples.sigmas[0], strict=True)
        ]
    }


def test_the_venue_snapshot_is_reused_until_the_map_changes(
    client: TestClient, keys: Keys, room_c: dict
) -> None:
    statements: list[str] = []

    def record(_conn: Any, _cursor: Any, statement: str, *_args: Any) -> None:
        statements.append(statement)

    venue_id = room_c["venue"]["id"]
    url = f"/v1/venues/{venue_id}/fixes/pd"
    body = _pd_body(room_c, (1.0, 2.0, 0.75))
    engine = client.app.state.engine  # type: ignore[attr-defined]
    event.listen(engine, "before_cursor_execute", record)
    try:
        first = client.post(url, json=body, headers=keys.device)
        assert first.status_code == 200 and first.json()["position"] is not None
        assert any("FROM led" in s for s in statements)  # the first fix reads the map
        statements.clear()
        again = client.post(url, json=body, headers=keys.device)
        assert again.json()["position"] == first.json()["position"]
        # … the second none at all: the snapshot was checked less than VLP_VENUE_CACHE_CHECK_S (1 s) ago
        assert not any("FROM led" in s or "FROM venue" in s for s in statements)
        # move LED 1 by 20 cm: the next fix reads the new map (and so lands elsewhere)
        led = room_c["leds"][0]
        moved = {k: led[k] for k in ("x_m", "y_m", "z_m")} | {"x_m": led["x_m"] + 0.2}
        patch = client.patch(
            f"/v1/venues/{venue_id}/leds/{led['id']}", json=moved, headers={**keys.admin, "If-Match": "*"}
        )
        assert patch.status_code == 200, patch.text
        statements.clear()
        after = client.post(url, json=body, headers=keys.device).json()
        assert any("FROM led" in s for s in statements)
        assert after["position"] != first.json()["position"]
    finally:
        event.remove(engine, "before_cursor_execute", record)


def test_without_the_check_interval_each_fix_reads_only_the_venues_version(
    settings: Settings, keys: Keys, database: Any
) -> None:
    """A map written behind the API's back (here: the service directly) is seen by the next check."""
    with TestClient(create_app(settings.model_copy(update={"venue_cache_check_s": 0.0}))) as client:
        with session_scope(make_session_factory(database.engine)) as session:
            load_demo(session, make_keys=False)
        venue = next(
            v
            for v in client.get("/v1/venues", headers=keys.viewer).json()["items"]
            if v["name"] == "Paper C room"
        )
        room = {"leds": client.get(f"/v1/venues/{venue['id']}/leds", headers=keys.viewer).json()["leds"]}
        url, body = f"/v1/venues/{venue['id']}/fixes/pd", _pd_body(room, (1.0, 2.0, 0.75))
        statements: list[str] = []
        engine = client.app.state.engine  # type: ignore[attr-defined]
        event.listen(engine, "before_cursor_execute", lambda *a: statements.append(a[2]))
        first = client.post(url, json=body, headers=keys.device).json()
        statements.clear()
        assert client.post(url, json=body, headers=keys.device).json()["position"] == first["position"]
        assert sum("FROM venue" in s for s in statements) == 1 and not any(
            "FROM led" in s for s in statements
        )
        with session_scope(make_session_factory(database.engine)) as session:
            from app.services import leds as led_service

            led_service.update_led(
                session, venue["id"], room["leds"][0]["id"], {"x_m": room["leds"][0]["x_m"] + 0.2}
            )
        statements.clear()
        moved = client.post(url, json=body, headers=keys.device).json()
        assert any("FROM led" in s for s in statements) and moved["position"] != first["position"]


def test_a_route_reuses_the_validated_graph_until_it_changes(client: TestClient, keys: Keys) -> None:
    venue_id = _venue(client, keys, "hall")
    nodes = [{"key": f"n{i}", "x_m": 0.5 + 0.2 * i, "y_m": 1.0} for i in range(10)]
    edges = [{"from_key": f"n{i}", "to_key": f"n{i + 1}"} for i in range(9)]
    put = client.put(
        f"/v1/venues/{venue_id}/paths", json={"nodes": nodes, "edges": edges}, headers=keys.admin
    )
    assert put.status_code == 200, put.text
    statements: list[str] = []
    engine = client.app.state.engine  # type: ignore[attr-defined]
    event.listen(engine, "before_cursor_execute", lambda *a: statements.append(a[2]))
    request = {"from": {"x_m": 0.5, "y_m": 1.0}, "to": {"node": "n9"}}
    first = client.post(f"/v1/venues/{venue_id}/routes", json=request, headers=keys.viewer)
    assert first.status_code == 200, first.text
    assert any("FROM path_node" in s for s in statements)
    statements.clear()
    assert (
        client.post(f"/v1/venues/{venue_id}/routes", json=request, headers=keys.viewer).json() == first.json()
    )
    assert not any("FROM path_node" in s for s in statements)
    # a new graph (shorter): the next route uses it
    put = client.put(
        f"/v1/venues/{venue_id}/paths", json={"nodes": nodes[:5], "edges": edges[:4]}, headers=keys.admin
    )
    assert put.status_code == 200
    assert_problem(client.post(f"/v1/venues/{venue_id}/routes", json=request, headers=keys.viewer), 404, "n9")


# --- metrics and audit -------------------------------------------------------------------------------


def _metric(text: str, name: str, **labels: str) -> float:
    for line in text.splitlines():
        if line.startswith(name + "{") and all(f'{k}="{v}"' in line for k, v in labels.items()):
            return float(line.rsplit(" ", 1)[1])
    return 0.0


def test_metrics_count_requests_and_fixes(client: TestClient, keys: Keys, room_c: dict) -> None:
    before = client.get("/metrics").text
    url = f"/v1/venues/{room_c['venue']['id']}/fixes/pd"
    assert client.post(url, json=_pd_body(room_c, (1.0, 2.0, 0.75)), headers=keys.device).status_code == 200
    assert_problem(client.get("/v1/venues", headers={"X-API-Key": "vlp_unknown-key-000000000000"}), 401)
    response = client.get("/metrics")
    assert response.status_code == 200 and response.headers["content-type"].startswith("text/plain")
    after = response.text
    route = "/v1/venues/{venue_id}/fixes/pd"
    for name, labels, grew_by in [
        ("vlp_http_requests_total", {"route": route, "method": "POST", "status": "200"}, 1),
        ("vlp_http_requests_total", {"route": "/v1/venues", "method": "GET", "status": "401"}, 1),
        ("vlp_fixes_total", {"modality": "pd", "outcome": "fix"}, 1),
        ("vlp_solver_duration_seconds_count", {"modality": "pd"}, 1),
        ("vlp_http_request_duration_seconds_count", {"route": route, "method": "POST"}, 1),
    ]:
        assert _metric(after, name, **labels) - _metric(before, name, **labels) == grew_by, (name, labels)
    assert "vlp_heavy_requests_in_flight" in after and "vlp_broker_dropped_total" in after


def test_metrics_can_be_switched_off(settings: Settings) -> None:
    with TestClient(create_app(settings.model_copy(update={"metrics_enabled": False}))) as client:
        assert_problem(client.get("/metrics"), 404, "switched off")


def test_every_admin_write_leaves_an_audit_line_with_the_key_id(
    client: TestClient, keys: Keys, caplog: pytest.LogCaptureFixture
) -> None:
    admin_id = next(
        k["id"] for k in client.get("/v1/keys", headers=keys.admin).json()["items"] if k["role"] == "admin"
    )
    with caplog.at_level(logging.INFO, logger="app.audit"):
        venue_id = _venue(client, keys, "audited")
        client.get(f"/v1/venues/{venue_id}", headers=keys.admin)  # a read: no audit line
        assert_problem(client.delete(f"/v1/venues/{venue_id}", headers=keys.device), 403)  # refused: audited
    audit = [r for r in caplog.records if r.name == "app.audit"]
    assert [(r.method, r.status, r.key_id) for r in audit] == [("POST", 201, admin_id), ("DELETE", 403, None)]  # type: ignore[attr-defined]
    assert audit[0].path == "/v1/venues"  # type: ignore[attr-defined]
