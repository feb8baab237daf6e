"""The server ``vlp serve`` runs (uvicorn with :mod:`app.api.server`'s protocol), in a thread, plus raw sockets.

Tests of what happens on the wire — a refusal before the body, a header or body deadline — need the
real HTTP protocol, not the TestClient's in-process transport.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import uvicorn

from app.api.server import server_config
from app.config import Settings
from app.main import create_app


@dataclass(frozen=True)
class Served:
    """Where a test server listens."""

    host: str
    port: int

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def connect(self, timeout_s: float = 5.0) -> socket.socket:
        """A fresh TCP connection to the server."""
        return socket.create_connection((self.host, self.port), timeout=timeout_s)


@contextmanager
def vlp_server(settings: Settings) -> Iterator[Served]:
    """Serve ``create_app(settings)`` as ``vlp serve`` would, on a free loopback port; stop afterwards."""
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    listener.bind(("127.0.0.1", 0))
    host, port = listener.getsockname()
    config = server_config(create_app(settings), settings, host=host, port=port, log_level="warning")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [listener]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("the test server did not start")
        time.sleep(0.01)
    try:
        yield Served(host, port)
    finally:
        server.should_exit = True
        thread.join(timeout=10)
        listener.close()


def read_response_head(connection: socket.socket) -> tuple[int, dict[str, str], bytes]:
    """Read up to the end of a response's headers: status, headers (lower-case names), bytes read past them."""
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = connection.recv(65536)
        if not chunk:
            raise ConnectionError(f"connection closed before a complete response head: {data!r}")
        data += chunk
    head, _, rest = data.partition(b"\r\n\r\n")
    status_line, *header_lines = head.decode("latin-1").split("\r\n")
    headers = {}
    for line in header_lines:
        name, _, value = line.partition(":")
        headers[name.strip().lower()] = value.strip()
    return int(status_line.split()[1]), headers, rest


def read_response(connection: socket.socket) -> tuple[int, dict[str, str], bytes]:
    """Read one whole response with a Content-Length body."""
    status, headers, body = read_response_head(connection)
    length = int(headers.get("content-length", "0"))
    while len(body) < length:
        chunk = connection.recv(65536)
        if not chunk:
            break
        body += chunk
    return status, headers, body


def closed_by_peer(connection: socket.socket, timeout_s: float) -> bool:
    """Whether the server closes ``connection`` within ``timeout_s`` (EOF or reset; other bytes are drained)."""
    connection.settimeout(timeout_s)
    end = time.monotonic() + timeout_s
    try:
        while time.monotonic() < end:
            if connection.recv(65536) == b"":
                return True
    except (ConnectionResetError, BrokenPipeError):
        return True
    except TimeoutError:
        return False
    return False
