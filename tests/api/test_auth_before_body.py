"""Authentication before the body: a request without a valid key is refused from its headers alone.

The wire tests run the server ``vlp serve`` runs and talk raw HTTP over sockets: the client sends the
headers and a sliver of a 60 MB body, and the refusal must arrive while the rest is still unsent. The
matrix checks every protected route with every kind of credential and a body that does not parse, so
a refusal is 401/403 and never the body's 422.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.responses import JSONResponse
from fastapi.testclient import TestClient
from sqlalchemy import event

from app.config import Settings
from app.main import create_app
from app.persistence.session import make_session_factory, session_scope
from app.services import api_keys
from tests.helpers.api import PROBLEM_JSON, assert_problem
from tests.helpers.database import Database, Keys
from tests.helpers.vlp_server import Served, closed_by_peer, read_response, vlp_server

UPLOAD_BYTES = 60_000_000
#: what the client sends of the upload's body before it waits for an answer
SENT_BODY_BYTES = 64 * 1024
#: how soon the refusal must come: a key lookup is one indexed read (~1–10 ms alone); the suite runs on every
#: core (pytest-xdist), where a PostgreSQL lookup under the other worker's load took up to 60 ms. Reading the
#: 60 MB body instead would take seconds, so 0.25 s still tells the two apart
MAX_REFUSAL_S = 0.25


@pytest.fixture
def served(settings: Settings) -> Iterator[Served]:
    with vlp_server(settings) as server:
        yield server


def _upload_head(path: str, headers: dict[str, str]) -> bytes:
    lines = [
        f"POST {path} HTTP/1.1",
        "Host: test",
        "Content-Type: multipart/form-data; boundary=frame-boundary",
        f"Content-Length: {UPLOAD_BYTES}",
        *(f"{name}: {value}" for name, value in headers.items()),
    ]
    return ("\r\n".join(lines) + "\r\n\r\n").encode()


def _refusal_of_upload(served: Served, headers: dict[str, str]) -> tuple[int, dict[str, str], bytes, float]:
    """Send the head and 64 KiB of a 60 MB camera upload; return the answer and the seconds it took.

    A small request with the same credentials goes first, so the timing leaves out the server's first
    database connection and worker thread (costs of the first request, not of the body).
    """
    _get_raw(served, "/v1/venues", headers)
    part = b'--frame-boundary\r\nContent-Disposition: form-data; name="frame"; filename="f.png"\r\n\r\n'
    connection = served.connect()
    try:
        connection.sendall(_upload_head("/v1/venues/1/fixes/camera", headers))
        started = time.perf_counter()
        connection.sendall(part + b"\0" * (SENT_BODY_BYTES - len(part)))
        status, response_headers, body = read_response(connection)
        elapsed_s = time.perf_counter() - started
        assert closed_by_peer(connection, timeout_s=2.0), "the server kept the connection open"
    finally:
        connection.close()
    return status, response_headers, body, elapsed_s


def test_unauthenticated_upload_is_refused_before_its_body(served: Served) -> None:
    status, headers, body, elapsed_s = _refusal_of_upload(served, {})
    print(f"unauthenticated 60 MB upload: 401 after {elapsed_s * 1000:.2f} ms")
    assert status == 401
    assert headers["content-type"].startswith(PROBLEM_JSON)
    assert headers["www-authenticate"] == 'ApiKey header="X-API-Key"'
    assert headers["connection"] == "close"
    problem = json.loads(body)
    assert problem["type"].endswith("/unauthenticated") and "X-API-Key" in problem["detail"]
    assert problem["instance"] == "/v1/venues/1/fixes/camera" and problem["request_id"]
    # 64 KiB of 60 MB were sent: the server answered without the body, and promptly
    assert elapsed_s < MAX_REFUSAL_S


def test_unknown_key_upload_is_refused_before_its_body(served: Served) -> None:
    status, _, body, elapsed_s = _refusal_of_upload(served, {"X-API-Key": "vlp_not-a-real-key-at-all"})
    print(f"unknown key, 60 MB upload: 401 after {elapsed_s * 1000:.2f} ms")
    assert status == 401 and "unknown" in json.loads(body)["detail"]
    assert elapsed_s < MAX_REFUSAL_S


def test_viewer_key_on_a_device_route_is_403_before_the_body(served: Served, keys: Keys) -> None:
    status, headers, body, elapsed_s = _refusal_of_upload(served, keys.viewer)
    print(f"viewer key, 60 MB upload: 403 after {elapsed_s * 1000:.2f} ms")
    assert status == 403 and headers["connection"] == "close"
    problem = json.loads(body)
    assert problem["type"].endswith("/forbidden")
    assert problem["detail"] == "this needs a key with role 'device' (or higher); yours is 'viewer'"
    assert elapsed_s < MAX_REFUSAL_S


def _get_raw(served: Served, path: str, headers: dict[str, str]) -> int:
    head = [f"GET {path} HTTP/1.1", "Host: test", *(f"{k}: {v}" for k, v in headers.items())]
    connection = served.connect()
    try:
        connection.sendall(("\r\n".join(head) + "\r\n\r\n").encode())
        return read_response(connection)[0]
    finally:
        connection.close()


def _post_raw(served: Served, path: str, body: bytes, headers: dict[str, str]) -> tuple[int, dict[str, Any]]:
    head = [f"POST {path} HTTP/1.1", "Host: test", "Content-Type: application/json"]
    head += [f"Content-Length: {len(body)}", *(f"{k}: {v}" for k, v in headers.items())]
    connection = served.connect()
    try:
        connection.sendall(("\r\n".join(head) + "\r\n\r\n").encode() + body)
        status, _, payload = read_response(connection)
    finally:
        connection.close()
    return status, json.loads(payload)


def test_garbage_json_is_401_or_403_not_its_decode_error(served: Served, keys: Keys) -> None:
    garbage = b'{"measurements": [ this is not json'
    path = "/v1/venues/1/fixes/pd"
    status, problem = _post_raw(served, path, garbage, {})
    assert (status, problem["type"].rsplit("/", 1)[1]) == (401, "unauthenticated")
    assert "errors" not in problem
    status, problem = _post_raw(served, path, garbage, keys.viewer)
    assert (status, problem["type"].rsplit("/", 1)[1]) == (403, "forbidden")
    # control: a key that may post there gets the body parsed, and its decode error
    status, problem = _post_raw(served, path, garbage, keys.device)
    assert status == 422 and problem["errors"][0]["type"] == "json_invalid"


def test_an_admitted_request_reads_its_key_once(client: TestClient, keys: Keys) -> None:
    """The gate's database read is the only one (the route's dependency reuses the admitted key), and a
    key seen once is not read again within the worker's key-cache TTL."""
    key_reads: list[str] = []

    def count(_conn: Any, _cursor: Any, statement: str, *_args: Any) -> None:
        if "FROM api_key" in statement:
            key_reads.append(statement)

    engine = client.app.state.engine  # type: ignore[attr-defined]
    event.listen(engine, "before_cursor_execute", count)
    try:
        assert client.get("/v1/venues", headers=keys.viewer).status_code == 200
        assert len(key_reads) == 1
        assert client.post("/v1/venues", json={"name": "v", **_SIZE}, headers=keys.admin).status_code == 201
        assert len(key_reads) == 2
        assert_problem(client.post("/v1/venues", json={"name": "w", **_SIZE}, headers=keys.device), 403)
        assert len(key_reads) == 3
        assert_problem(client.get("/v1/venues"), 401)  # no key: refused without a database read
        assert len(key_reads) == 3
        assert client.get("/v1/venues", headers=keys.viewer).status_code == 200  # cached
        assert_problem(client.post("/v1/venues", json={"name": "x", **_SIZE}, headers=keys.device), 403)
        assert len(key_reads) == 3
    finally:
        event.remove(engine, "before_cursor_execute", count)


_SIZE = {"size_x_m": 1, "size_y_m": 1, "size_z_m": 1}


class _KeyStoreDown(Exception):
    """Stands for a database fault while the gate reads a key."""


class _BrokenSession:
    def scalar(self, *_args: Any, **_kwargs: Any) -> Any:
        raise _KeyStoreDown("the key store is down")

    def close(self) -> None:
        pass


def test_a_fault_while_reading_the_key_is_answered_by_the_apps_handler(
    settings: Settings, keys: Keys
) -> None:
    app = create_app(settings)

    async def key_store_down(_request: Any, _error: Exception) -> JSONResponse:
        return JSONResponse({"status": 503}, status_code=503, headers={"Retry-After": "2"})

    app.add_exception_handler(_KeyStoreDown, key_store_down)
    with TestClient(app) as client:
        app.state.session_factory = _BrokenSession
        response = client.post("/v1/venues", json={"name": "x", **_SIZE}, headers=keys.admin)
        assert (response.status_code, response.headers["retry-after"]) == (503, "2")
        app.exception_handlers.pop(_KeyStoreDown)
        # no handler for it: a bug, answered as the 500 problem (with the request id), not a crash
        problem = assert_problem(client.get("/v1/venues", headers=keys.viewer), 500)
        assert problem["type"].endswith("/internal-error") and problem["request_id"]


def test_auth_disabled_lets_keyless_requests_through_to_the_body(settings: Settings) -> None:
    with TestClient(create_app(settings.model_copy(update={"auth_enabled": False}))) as client:
        response = client.post(
            "/v1/venues/1/fixes/pd", content=b"{not json", headers={"Content-Type": "application/json"}
        )
        assert_problem(response, 422)
        assert client.post("/v1/venues", json={"name": "open", **_SIZE}).status_code == 201


def test_health_docs_and_cors_preflight_need_no_key(client: TestClient) -> None:
    for path in ("/healthz", "/readyz", "/openapi.json", "/docs", "/redoc"):
        assert client.get(path).status_code == 200, path
    preflight = client.options(
        "/v1/venues/1/fixes/camera",
        headers={"Origin": "https://dashboard.example", "Access-Control-Request-Method": "POST"},
    )
    assert preflight.status_code == 200
    assert preflight.headers["access-control-allow-origin"] == "*"
    # the refusal itself is readable by a browser: CORS runs before the gate
    refused = client.post("/v1/venues/1/fixes/pd", json={}, headers={"Origin": "https://dashboard.example"})
    assert_problem(refused, 401)
    assert refused.headers["access-control-allow-origin"] == "*"


def test_unknown_paths_and_methods_are_not_turned_into_401(client: TestClient) -> None:
    assert client.get("/v1/nothing-here").status_code == 404
    assert client.put("/v1/venues").status_code == 405


# --- the matrix: every protected route × every kind of credential --------------------------------------

#: the role each route needs, written down from the README's Auth section (not read from the app)
EXPECTED_ROLE: dict[tuple[str, str], str] = {
    ("GET", "/v1/keys"): "admin",
    ("POST", "/v1/keys"): "admin",
    ("GET", "/v1/keys/{key_id}"): "admin",
    ("DELETE", "/v1/keys/{key_id}"): "admin",
    ("GET", "/v1/venues/{venue_id}/events"): "viewer",
    ("GET", "/v1/venues/{venue_id}/devices"): "viewer",
    ("POST", "/v1/venues/{venue_id}/tracks"): "device",
    ("POST", "/v1/venues/{venue_id}/provisioning"): "admin",
    ("POST", "/v1/venues/{venue_id}/fixes/stereo"): "device",
    ("GET", "/v1/venues/{venue_id}/provisioning"): "admin",
    ("GET", "/v1/venues/{venue_id}/provisioning/{job_id}"): "admin",
    ("POST", "/v1/controllers/{controller_id}/identify"): "admin",
    ("GET", "/v1/venues"): "viewer",
    ("POST", "/v1/venues"): "admin",
    ("GET", "/v1/venues/{venue_id}"): "viewer",
    ("PATCH", "/v1/venues/{venue_id}"): "admin",
    ("DELETE", "/v1/venues/{venue_id}"): "admin",
    ("GET", "/v1/venues/{venue_id}/leds"): "viewer",
    ("PUT", "/v1/venues/{venue_id}/leds"): "admin",
    ("POST", "/v1/venues/{venue_id}/leds"): "admin",
    ("POST", "/v1/venues/{venue_id}/leds/calibrate"): "admin",
    ("GET", "/v1/venues/{venue_id}/leds/{led_id}"): "viewer",
    ("PATCH", "/v1/venues/{venue_id}/leds/{led_id}"): "admin",
    ("DELETE", "/v1/venues/{venue_id}/leds/{led_id}"): "admin",
    ("GET", "/v1/controllers"): "admin",
    ("POST", "/v1/controllers"): "admin",
    ("GET", "/v1/controllers/{controller_id}"): "admin",
    ("PATCH", "/v1/controllers/{controller_id}"): "admin",
    ("DELETE", "/v1/controllers/{controller_id}"): "admin",
    ("GET", "/v1/camera-profiles"): "viewer",
    ("POST", "/v1/camera-profiles"): "admin",
    ("GET", "/v1/camera-profiles/{profile_id}"): "viewer",
    ("PATCH", "/v1/camera-profiles/{profile_id}"): "admin",
    ("DELETE", "/v1/camera-profiles/{profile_id}"): "admin",
    ("GET", "/v1/stereo-rigs"): "viewer",
    ("POST", "/v1/stereo-rigs"): "admin",
    ("GET", "/v1/stereo-rigs/{rig_id}"): "viewer",
    ("PATCH", "/v1/stereo-rigs/{rig_id}"): "admin",
    ("DELETE", "/v1/stereo-rigs/{rig_id}"): "admin",
    ("POST", "/v1/venues/{venue_id}/fixes/camera"): "device",
    ("POST", "/v1/camera-profiles/{profile_id}/calibrate"): "admin",
    ("POST", "/v1/venues/{venue_id}/fixes/pd"): "device",
    ("GET", "/v1/venues/{venue_id}/paths"): "viewer",
    ("PUT", "/v1/venues/{venue_id}/paths"): "admin",
    ("POST", "/v1/venues/{venue_id}/paths/generate"): "admin",
    ("POST", "/v1/venues/{venue_id}/routes"): "viewer",
}
CREDENTIALS = ("none", "unknown", "revoked", "viewer", "device", "admin")
ROLE_OF_CREDENTIAL = {"viewer": "viewer", "device": "device", "admin": "admin"}


def _operations(app_openapi: dict[str, Any]) -> set[tuple[str, str]]:
    return {
        (method.upper(), path)
        for path, item in app_openapi["paths"].items()
        for method, operation in item.items()
        if "security" in operation
    }


def test_the_matrix_covers_every_protected_route(client: TestClient) -> None:
    assert _operations(client.app.openapi()) == set(EXPECTED_ROLE)  # type: ignore[attr-defined]


def test_every_route_refuses_every_wrong_credential_before_the_body(
    client: TestClient, keys: Keys, database: Database
) -> None:
    factory = make_session_factory(database.engine)
    with session_scope(factory) as session:
        row, revoked = api_keys.create_key(session, name="gone", role="admin")
        api_keys.revoke_key(session, str(row.id))
    headers_of = {
        "none": {},
        "unknown": {"X-API-Key": "vlp_" + "x" * 43},
        "revoked": {"Authorization": f"Bearer {revoked}"},
        "viewer": keys.viewer,
        "device": keys.device,
        "admin": keys.admin,
    }
    cells = 0
    for (method, path), role in EXPECTED_ROLE.items():
        url = path.replace("{venue_id}", "1").replace("{led_id}", "1")
        url = url.replace("{controller_id}", "1").replace("{profile_id}", "1").replace("{rig_id}", "1")
        url = url.replace("{job_id}", "1").replace("{key_id}", "1")
        for credential in CREDENTIALS:
            response = client.request(
                method,
                url,
                content=b"{ not json",
                headers={"Content-Type": "application/json", "If-Match": "*", **headers_of[credential]},
            )
            where = f"{method} {path} with {credential}"
            if credential in ("none", "unknown", "revoked"):
                detail = {"none": "X-API-Key", "unknown": "unknown", "revoked": "revoked"}[credential]
                assert response.status_code == 401, where
                assert detail in response.json()["detail"], where
            elif ROLE_OF_CREDENTIAL[credential] not in api_keys.GRANTS[role]:
                assert response.status_code == 403, where
                assert f"role {role!r}" in response.json()["detail"], where
            else:
                assert response.status_code not in (401, 403), where
            cells += 1
    assert cells == len(EXPECTED_ROLE) * len(CREDENTIALS)
