"""Slow clients are dropped: headers within ``request_header_timeout_s``, bodies within ``request_body_timeout_s``.

The wire tests run the server ``vlp serve`` runs, with both deadlines at 1 s, and trickle bytes over raw
sockets; each measures when the server answers or hangs up. The unit tests drive
:class:`~app.api.middleware.BodyDeadlineMiddleware` with a fake client to reach the branches a real
app does not (a response already started, an app that swallows the timeout).
"""

from __future__ import annotations

import json
import selectors
import socket
import time
from collections.abc import Iterator
from typing import Any

import anyio
import httpx
import pytest

from app.api.middleware import BodyDeadlineMiddleware
from app.config import Settings
from tests.helpers.database import Keys
from tests.helpers.vlp_server import Served, closed_by_peer, read_response, vlp_server

DEADLINE_S = 1.0
#: the scheduling slack a deadline may overrun by before the test calls it missed
MARGIN_S = 0.5
SLOW_BYTE_INTERVAL_S = 0.5


@pytest.fixture
def served(settings: Settings) -> Iterator[Served]:
    fast = settings.model_copy(
        update={"request_header_timeout_s": DEADLINE_S, "request_body_timeout_s": DEADLINE_S}
    )
    with vlp_server(fast) as server:
        yield server


def _trickle(
    connection: socket.socket, data: bytes, interval_s: float, give_up_s: float = 5.0
) -> tuple[float, bytes]:
    """Send ``data`` one byte per ``interval_s`` until the server answers or hangs up.

    Returns the seconds from the first byte to the server's first answer (or its close) and the bytes
    it sent; fails if the server has not reacted after ``give_up_s``.
    """
    started = time.monotonic()
    with selectors.DefaultSelector() as selector:
        selector.register(connection, selectors.EVENT_READ)
        for index in range(len(data)):
            if time.monotonic() - started > give_up_s:
                break
            try:
                connection.send(data[index : index + 1])
            except (BrokenPipeError, ConnectionResetError):
                return time.monotonic() - started, b""
            if selector.select(timeout=interval_s):
                reacted_s = time.monotonic() - started
                return reacted_s, _drain(connection)
    raise AssertionError(
        f"the server still waits for the slow bytes after {time.monotonic() - started:.1f} s"
    )


def _drain(connection: socket.socket) -> bytes:
    received = b""
    connection.settimeout(2.0)
    try:
        while chunk := connection.recv(65536):
            received += chunk
    except (ConnectionResetError, TimeoutError):
        pass
    return received


SLOW_REQUEST = b"GET /healthz HTTP/1.1\r\nHost: test\r\nUser-Agent: " + b"s" * 200 + b"\r\n\r\n"


def test_slow_headers_are_dropped_at_the_deadline(served: Served) -> None:
    connection = served.connect()
    try:
        reacted_s, answer = _trickle(connection, SLOW_REQUEST, SLOW_BYTE_INTERVAL_S)
        closed = closed_by_peer(connection, timeout_s=1.0)
    finally:
        connection.close()
    print(f"slow headers (1 byte / {SLOW_BYTE_INTERVAL_S} s): answered and closed after {reacted_s:.3f} s")
    assert DEADLINE_S - 0.05 <= reacted_s <= DEADLINE_S + MARGIN_S
    head, _, body = answer.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 408 ")
    assert b"content-type: application/problem+json" in head and b"connection: close" in head
    problem = json.loads(body)
    assert problem["status"] == 408 and "headers did not arrive within 1 s" in problem["detail"]
    assert closed


def test_a_slowloris_crowd_is_dropped_and_others_are_still_served(served: Served) -> None:
    crowd = [served.connect() for _ in range(60)]
    try:
        started = time.monotonic()
        deadline = started + DEADLINE_S + MARGIN_S + 1.0
        open_connections = set(range(len(crowd)))
        closed_after_s: list[float] = []
        sent = 0
        served_meanwhile = False
        while open_connections and time.monotonic() < deadline:
            for index in list(open_connections):
                try:
                    crowd[index].send(SLOW_REQUEST[sent : sent + 1])
                except (BrokenPipeError, ConnectionResetError):
                    open_connections.discard(index)
                    closed_after_s.append(time.monotonic() - started)
            sent += 1
            if not served_meanwhile:  # a normal client is answered while the crowd holds its sockets
                assert httpx.get(served.url + "/healthz", timeout=2.0).status_code == 200
                served_meanwhile = True
            readable = _readable(crowd, open_connections, SLOW_BYTE_INTERVAL_S)
            for index in readable:
                if closed_by_peer(crowd[index], timeout_s=0.5):
                    open_connections.discard(index)
                    closed_after_s.append(time.monotonic() - started)
    finally:
        for connection in crowd:
            connection.close()
    print(
        f"slowloris: {len(crowd) - len(open_connections)} of {len(crowd)} dropped, "
        f"the last after {max(closed_after_s, default=float('nan')):.3f} s"
    )
    assert not open_connections, f"{len(open_connections)} slow connections are still open"
    assert max(closed_after_s) <= DEADLINE_S + MARGIN_S + 0.5
    assert served_meanwhile


def _readable(connections: list[socket.socket], indices: set[int], timeout_s: float) -> list[int]:
    with selectors.DefaultSelector() as selector:
        for index in indices:
            selector.register(connections[index], selectors.EVENT_READ, index)
        return [key.data for key, _ in selector.select(timeout=timeout_s)]


def test_an_idle_connection_is_closed_silently(served: Served) -> None:
    connection = served.connect()
    try:
        started = time.monotonic()
        received = _drain_until_closed(connection, DEADLINE_S + MARGIN_S + 1.0)
        closed_after_s = time.monotonic() - started
    finally:
        connection.close()
    print(f"idle connection closed after {closed_after_s:.3f} s")
    assert received == b""
    assert DEADLINE_S - 0.05 <= closed_after_s <= DEADLINE_S + MARGIN_S


def _drain_until_closed(connection: socket.socket, timeout_s: float) -> bytes:
    connection.settimeout(timeout_s)
    received = b""
    while chunk := connection.recv(65536):
        received += chunk
    return received


def test_prompt_requests_on_a_kept_alive_connection_are_not_cut(served: Served) -> None:
    """Each request gets its own deadline: three prompt requests 0.6 s apart span 1.2 s and all pass."""
    connection = served.connect()
    try:
        for _ in range(3):
            connection.sendall(b"GET /healthz HTTP/1.1\r\nHost: test\r\n\r\n")
            status, headers, _ = read_response(connection)
            assert status == 200 and headers.get("connection") != "close"
            time.sleep(0.6)
    finally:
        connection.close()


def _pd_request_head(keys: Keys, content_length: int) -> bytes:
    lines = [
        "POST /v1/venues/1/fixes/pd HTTP/1.1",
        "Host: test",
        "Content-Type: application/json",
        f"Content-Length: {content_length}",
        f"X-API-Key: {keys.device['X-API-Key']}",
    ]
    return ("\r\n".join(lines) + "\r\n\r\n").encode()


def test_a_slow_body_is_cut_at_the_deadline(served: Served, keys: Keys) -> None:
    body = json.dumps({"measurements": [{"led_id": 1, "power_w": 1e-6}] * 20}).encode()
    connection = served.connect()
    try:
        connection.sendall(_pd_request_head(keys, len(body)))
        reacted_s, answer = _trickle(connection, body, 0.25)
        closed = closed_by_peer(connection, timeout_s=1.0)
    finally:
        connection.close()
    print(f"slow body (1 byte / 0.25 s): 408 after {reacted_s:.3f} s")
    assert DEADLINE_S - 0.05 <= reacted_s <= DEADLINE_S + MARGIN_S
    head, _, payload = answer.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 408 ")
    assert b"connection: close" in head and b"content-type: application/problem+json" in head
    problem = json.loads(payload)
    assert problem["type"].endswith("/request-timeout")
    assert problem["detail"] == "the request body did not arrive within 1 s" and problem["request_id"]
    assert closed


def test_a_body_that_arrives_in_time_is_read(served: Served, keys: Keys) -> None:
    """Control: the same body in three chunks 0.2 s apart (0.4 s in all) reaches the route."""
    body = b'{"measurements": [ not json'  # parsed, so its decode error proves the route read it all
    connection = served.connect()
    try:
        connection.sendall(_pd_request_head(keys, len(body)))
        for start in range(0, len(body), 10):
            time.sleep(0.2)
            connection.sendall(body[start : start + 10])
        status, _, payload = read_response(connection)
    finally:
        connection.close()
    assert status == 422 and json.loads(payload)["errors"][0]["type"] == "json_invalid"


# --- the middleware's own branches ---------------------------------------------------------------------

_SCOPE: dict[str, Any] = {
    "type": "http",
    "method": "POST",
    "path": "/upload",
    "headers": [(b"content-length", b"10")],
}


def _run_with_stalled_client(app: Any, timeout_s: float = 0.1) -> tuple[list[dict[str, Any]], float]:
    """Run ``BodyDeadlineMiddleware(app)`` against a client that sends 5 of 10 body bytes, then stalls."""
    sent: list[dict[str, Any]] = []
    chunks = [{"type": "http.request", "body": b"12345", "more_body": True}]

    async def receive() -> dict[str, Any]:
        if chunks:
            return chunks.pop()
        await anyio.sleep_forever()
        raise AssertionError("unreachable")

    async def send(message: dict[str, Any]) -> None:
        sent.append(message)

    async def main() -> float:
        started = anyio.current_time()
        with anyio.fail_after(5):
            await BodyDeadlineMiddleware(app, timeout_s=timeout_s)(dict(_SCOPE), receive, send)
        return anyio.current_time() - started

    return sent, anyio.run(main)


def test_middleware_sends_408_when_the_app_swallows_the_timeout() -> None:
    async def app(scope: Any, receive: Any, send: Any) -> None:
        try:
            while (await receive()).get("more_body"):
                pass
        except Exception:  # noqa: BLE001, S110 -- an app that hides the error: the middleware still answers
            pass

    sent, elapsed_s = _run_with_stalled_client(app)
    assert 0.1 <= elapsed_s < 1.0
    assert sent[0]["status"] == 408 and (b"connection", b"close") in sent[0]["headers"]
    assert json.loads(sent[1]["body"])["type"].endswith("/request-timeout")


def test_middleware_ends_a_started_response_without_completing_it() -> None:
    async def app(scope: Any, receive: Any, send: Any) -> None:
        await send({"type": "http.response.start", "status": 200, "headers": []})
        while (await receive()).get("more_body"):
            pass
        await send({"type": "http.response.body", "body": b"done"})

    sent, elapsed_s = _run_with_stalled_client(app)
    assert 0.1 <= elapsed_s < 1.0
    # only the start went out: the server closes a connection whose response was left incomplete
    assert [message["type"] for message in sent] == ["http.response.start"]


def test_middleware_leaves_bodyless_requests_alone() -> None:
    seen: list[Any] = []

    async def app(scope: Any, receive: Any, send: Any) -> None:
        seen.append(receive)

    async def receive() -> dict[str, Any]:
        return {"type": "http.request", "body": b"", "more_body": False}

    async def send(message: dict[str, Any]) -> None:
        pass

    scope = {**_SCOPE, "method": "GET", "headers": []}
    anyio.run(BodyDeadlineMiddleware(app, timeout_s=0.1), scope, receive, send)
    assert seen == [receive]


def test_header_deadline_protocol_needs_a_positive_timeout() -> None:
    from app.api.server import header_deadline_protocol

    assert header_deadline_protocol(2.5).header_timeout_s == 2.5
    with pytest.raises(ValueError, match="positive"):
        header_deadline_protocol(0)
