"""The HTTP server of ``vlp serve``: uvicorn, with a deadline on the request line and headers.

uvicorn parses the request line and headers before the app sees anything, and gives them no deadline:
a client that sends one header byte now and then (slowloris) holds its connection open for ever, and
enough such clients exhaust the server's sockets. :class:`HeaderDeadlineProtocol` is uvicorn's
httptools protocol with a timer: armed when a connection opens and when a response completes (the
next request's headers are due), cancelled when a request's headers are complete. When it fires, a
connection in the middle of a request line or headers gets a 408 problem+json and is closed; an idle
one is closed; one still writing an earlier pipelined response is closed after it. The body's deadline
is :class:`app.api.middleware.BodyDeadlineMiddleware`'s.
"""

from __future__ import annotations

import asyncio
import json
import logging
import socket
from typing import Any, ClassVar

import uvicorn
from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

from app.api.problems import PROBLEM_MEDIA_TYPE, http_problem_type, problem_body
from app.config import Settings

logger = logging.getLogger("app.api")


class HeaderDeadlineProtocol(HttpToolsProtocol):
    """uvicorn's httptools protocol that drops a connection whose headers take over ``header_timeout_s``.

    Use :func:`header_deadline_protocol` to get a subclass with the timeout set; uvicorn builds one
    instance per connection with its own arguments.
    """

    header_timeout_s: ClassVar[float] = 10.0

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._header_timer: asyncio.TimerHandle | None = None
        self._reading_headers = False

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm_header_timer()

    def on_message_begin(self) -> None:
        super().on_message_begin()
        self._reading_headers = True
        self._arm_header_timer()  # pipelined requests; otherwise the timer is already running

    def on_headers_complete(self) -> None:
        self._reading_headers = False
        self._cancel_header_timer()
        super().on_headers_complete()

    def on_response_complete(self) -> None:
        request_queued = bool(self.pipeline)
        super().on_response_complete()
        if not request_queued and not self.transport.is_closing():
            # the next request's headers (and any unread rest of this body) get the same deadline;
            # uvicorn's keep-alive timeout still closes an idle connection sooner if it is shorter
            self._arm_header_timer()

    def connection_lost(self, exc: Exception | None) -> None:
        self._cancel_header_timer()
        super().connection_lost(exc)

    def _arm_header_timer(self) -> None:
        if self._header_timer is None:
            self._header_timer = self.loop.call_later(self.header_timeout_s, self._headers_timed_out)

    def _cancel_header_timer(self) -> None:
        if self._header_timer is not None:
            self._header_timer.cancel()
            self._header_timer = None

    def _headers_timed_out(self) -> None:
        self._header_timer = None
        if self.transport.is_closing():
            return
        if self.cycle is not None and not self.cycle.response_complete:
            # an earlier (pipelined) request is still being answered: close the connection after it
            self.cycle.keep_alive = False
            return
        if self._reading_headers:
            client = f"{self.client[0]}:{self.client[1]}" if self.client else "a client"
            logger.info("dropping %s: request headers incomplete after %g s", client, self.header_timeout_s)
            self.transport.write(_header_timeout_response(self.header_timeout_s))
        self.transport.close()  # silently when no request had begun: an idle connection


class SettingsHeaderDeadlineProtocol(HeaderDeadlineProtocol):
    """The protocol of ``vlp serve --workers N``: the header deadline read from the worker's settings.

    Worker processes get uvicorn's configuration by import string (it crosses a process boundary),
    so the deadline cannot be baked into a class built at run time as :func:`header_deadline_protocol`
    does; each connection reads ``request_header_timeout_s`` from the (cached) settings instead.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        from app.config import get_settings

        self.header_timeout_s = get_settings().request_header_timeout_s  # type: ignore[misc]
        super().__init__(*args, **kwargs)


def _header_timeout_response(timeout_s: float) -> bytes:
    code, title = http_problem_type(408)
    detail = f"the request line and headers did not arrive within {timeout_s:g} s"
    payload = json.dumps(problem_body(408, code=code, title=title, detail=detail)).encode()
    head = (
        f"HTTP/1.1 408 Request Timeout\r\ncontent-type: {PROBLEM_MEDIA_TYPE}\r\n"
        f"content-length: {len(payload)}\r\nconnection: close\r\n\r\n"
    )
    return head.encode("latin-1") + payload


def header_deadline_protocol(header_timeout_s: float) -> type[HeaderDeadlineProtocol]:
    """A :class:`HeaderDeadlineProtocol` subclass that gives headers ``header_timeout_s`` seconds."""
    if not header_timeout_s > 0:
        raise ValueError(f"header_timeout_s must be positive, not {header_timeout_s!r}")
    return type(
        "HeaderDeadlineProtocol", (HeaderDeadlineProtocol,), {"header_timeout_s": float(header_timeout_s)}
    )


def server_config(app: Any, settings: Settings, **overrides: Any) -> uvicorn.Config:
    """The uvicorn configuration ``vlp serve`` runs ``app`` with (tests pass ``overrides``).

    Our ``RequestContextMiddleware`` writes the access log (with request ids), so uvicorn's is off.
    """
    options: dict[str, Any] = {
        "host": settings.host,
        "port": settings.port,
        "log_config": None,
        "access_log": False,
        "http": header_deadline_protocol(settings.request_header_timeout_s),
        "ws_per_message_deflate": settings.ws_per_message_deflate,
    }
    options.update(overrides)
    return uvicorn.Config(app, **options)


def serve(app: Any, settings: Settings, *, sockets: list[socket.socket] | None = None) -> None:
    """Serve ``app`` until interrupted (blocks)."""
    uvicorn.Server(server_config(app, settings)).run(sockets=sockets)


def serve_workers(settings: Settings, workers: int) -> None:
    """Serve with ``workers`` processes under uvicorn's supervisor (blocks; it restarts a dead worker).

    Each worker builds its own app from the environment (:func:`app.main.create_worker_app`), so the
    caller puts every setting it overrides into ``VLP_*`` variables first (``vlp serve`` does).
    """
    uvicorn.run(
        "app.main:create_worker_app",
        factory=True,
        host=settings.host,
        port=settings.port,
        workers=workers,
        http="app.api.server:SettingsHeaderDeadlineProtocol",
        ws_per_message_deflate=settings.ws_per_message_deflate,
        log_config=None,
        access_log=False,
    )
