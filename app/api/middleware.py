"""ASGI middleware: request ids and access logs; request-body size limits and read deadlines.

All of it is pure ASGI (no ``BaseHTTPMiddleware``): nothing buffers a body.
"""

from __future__ import annotations

import json
import logging
import random
import re
import time
import uuid
from typing import Any

import anyio
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app import observability
from app.api.problems import (
    INTERNAL_ERROR_CODE,
    INTERNAL_ERROR_TITLE,
    PROBLEM_MEDIA_TYPE,
    error_problem_body,
    http_problem_type,
    problem_body,
)
from app.errors import PayloadTooLarge
from app.observability import request_id_var

#: scope key under which the auth gate leaves the admitted key's grant for the route's dependency
AUTHENTICATED_KEY = "vlp.authenticated_key"
#: scope key under which the auth gate leaves the role the request's route requires
REQUIRED_ROLE = "vlp.required_role"
#: scope key under which the auth gate leaves the matched route's path template (the metrics' route label)
ROUTE_TEMPLATE = "vlp.route_template"
#: methods that change nothing: an admin request with any other method is an admin write (audit log)
_READ_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})

access_logger = logging.getLogger("app.access")
audit_logger = logging.getLogger("app.audit")
error_logger = logging.getLogger("app.api")
_REQUEST_ID_PATTERN = re.compile(r"^[\w.\-]{1,128}$")


def _new_request_id() -> str:
    """A random 128-bit id as 32 hex digits (a version-4 UUID's form).

    From Python's PRNG, not ``uuid.uuid4()``: an id names a request in logs, it guards nothing, and
    ``uuid4`` asks the kernel for randomness on every call, which on this machine kind cost 7 % of a
    photodiode fix's server time.
    """
    return uuid.UUID(int=random.getrandbits(128), version=4).hex


class RequestContextMiddleware:
    """Give every request an id (the client's ``X-Request-ID`` if sane), echo it, log the request."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        incoming = _header(scope, b"x-request-id")
        request_id = incoming if incoming and _REQUEST_ID_PATTERN.match(incoming) else _new_request_id()
        token = request_id_var.set(request_id)
        started = time.perf_counter()
        status_holder = {"status": 0}

        async def send_with_id(message: Message) -> None:
            if message["type"] == "http.response.start":
                status_holder["status"] = message["status"]
                message.setdefault("headers", [])
                message["headers"] = list(message["headers"]) + [(b"x-request-id", request_id.encode())]
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        except Exception:
            # a bug: log it with the request id, answer a 500 problem that carries the id too
            error_logger.exception("unhandled error on %s %s", scope.get("method"), scope.get("path"))
            if scope["type"] != "http" or status_holder["status"]:
                raise  # the response already started: nothing sane to send
            status_holder["status"] = 500
            body = problem_body(
                500, code=INTERNAL_ERROR_CODE, title=INTERNAL_ERROR_TITLE, instance=scope.get("path"),
                detail="the server failed to handle this request; the error was logged with the request id",
            )  # fmt: skip
            await _send_problem(send_with_id, 500, body)
        finally:
            if scope["type"] == "http":
                _record(scope, status_holder["status"], time.perf_counter() - started)
                access_logger.info(
                    "%s %s %s",
                    scope.get("method"),
                    scope.get("path"),
                    status_holder["status"],
                    extra={
                        "method": scope.get("method"),
                        "path": scope.get("path"),
                        "status": status_holder["status"],
                        "duration_ms": round((time.perf_counter() - started) * 1000, 3),
                    },
                )
            request_id_var.reset(token)


def _record(scope: Scope, status: int, duration_s: float) -> None:
    """Count the request in the metrics; write the audit line of an admin write."""
    method = str(scope.get("method"))
    route = scope.get(ROUTE_TEMPLATE) or "unmatched"  # unmatched paths share one label (bounded cardinality)
    observability.HTTP_REQUESTS.labels(route, method, str(status)).inc()
    observability.HTTP_LATENCY.labels(route, method).observe(duration_s)
    if status == 429:
        observability.RATE_LIMITED.inc()
    if scope.get(REQUIRED_ROLE) == "admin" and method not in _READ_METHODS:
        grant = scope.get(AUTHENTICATED_KEY)
        audit_logger.info(
            "admin write %s %s %s", method, scope.get("path"), status,
            extra={"audit": True, "method": method, "path": scope.get("path"), "route": route,
                   "status": status, "key_id": getattr(grant, "id", None),
                   "key_name": getattr(grant, "name", None)},
        )  # fmt: skip


#: endpoints that take image uploads (multipart) and so get ``max_upload_bytes`` instead of ``max_body_bytes``
UPLOAD_PATH_SUFFIXES = ("/fixes/camera",)
#: the camera-profile calibration upload (a plain "/calibrate" suffix would also catch ``/leds/calibrate``)
UPLOAD_PATH_PATTERN = re.compile(r"^/v1/camera-profiles/\d+/calibrate$")


class BodySizeLimitMiddleware:
    """Refuse bodies over the limit with 413 — by Content-Length up front, else while streaming.

    Multipart bodies (image uploads) get ``max_upload_bytes``; everything else ``max_body_bytes``.
    """

    def __init__(self, app: ASGIApp, *, max_body_bytes: int, max_upload_bytes: int) -> None:
        self.app = app
        self.max_body_bytes = max_body_bytes
        self.max_upload_bytes = max_upload_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        content_type = (_header(scope, b"content-type") or "").lower()
        path = str(scope.get("path", ""))
        uploads_frames = path.endswith(UPLOAD_PATH_SUFFIXES) or UPLOAD_PATH_PATTERN.match(path) is not None
        limit = (
            self.max_upload_bytes
            if uploads_frames and content_type.startswith("multipart/")
            else self.max_body_bytes
        )
        declared = _header(scope, b"content-length")
        if declared is not None:
            try:
                declared_bytes = int(declared)
            except ValueError:
                code, title = http_problem_type(400)
                body = problem_body(400, code=code, title=title, detail="Content-Length is not a number")
                await _send_problem(send, 400, body)
                return
            if declared_bytes > limit:
                too_large = PayloadTooLarge(
                    f"request body of {declared_bytes} bytes is larger than the limit of {limit} bytes"
                )
                status, body = error_problem_body(too_large, instance=scope.get("path"))
                await _send_problem(send, status, body)
                return

        received = 0

        async def limited_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise HTTPException(413, f"request body larger than the limit of {limit} bytes")
            return message

        await self.app(scope, limited_receive, send)


class BodyDeadlineMiddleware:
    """End a request whose body has not fully arrived ``timeout_s`` after its headers did.

    The deadline runs from the moment the app is called (the server has parsed the headers) to the
    last body chunk. A ``receive`` that would wait past it raises a 408 ``HTTPException`` with
    ``Connection: close`` instead, which the app's handler answers as problem+json; the server then
    closes the connection instead of waiting for the rest of the body. If the app swallowed that error
    without answering, this middleware sends the 408 itself; if the response had already started,
    the request is ended without completing it, and the server closes the connection. Requests whose
    headers announce no body (no Content-Length, no Transfer-Encoding) pass through untouched.
    """

    def __init__(self, app: ASGIApp, *, timeout_s: float) -> None:
        self.app = app
        self.timeout_s = timeout_s

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or not announces_body(scope):
            await self.app(scope, receive, send)
            return
        deadline_s = anyio.current_time() + self.timeout_s
        detail = f"the request body did not arrive within {self.timeout_s:g} s"
        state = {"body_complete": False, "timed_out": False, "response_started": False}

        async def receive_before_deadline() -> Message:
            if state["body_complete"]:
                return await receive()
            message: Message | None = None
            # a deadline already past still returns a chunk the server holds (no wait, no checkpoint)
            with anyio.move_on_after(deadline_s - anyio.current_time()):
                message = await receive()
            if message is None:
                state["timed_out"] = True
                raise HTTPException(408, detail, headers={"Connection": "close"})
            if message["type"] != "http.request" or not message.get("more_body", False):
                state["body_complete"] = True
            return message

        async def send_tracking(message: Message) -> None:
            if message["type"] == "http.response.start":
                state["response_started"] = True
            await send(message)

        try:
            await self.app(scope, receive_before_deadline, send_tracking)
        except Exception:
            if not state["timed_out"]:
                raise
            if state["response_started"]:
                error_logger.warning("request body timed out after the response started; closing")
                return  # the server closes a connection whose response was not completed
        if state["timed_out"] and not state["response_started"]:
            code, title = http_problem_type(408)
            body = problem_body(408, code=code, title=title, detail=detail, instance=scope.get("path"))
            await _send_problem(send, 408, body)


async def _send_problem(send: Send, status: int, body: dict[str, Any]) -> None:
    """Send a problem body (built by :func:`app.api.problems.problem_body`) as the whole response."""
    payload = json.dumps(body).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", PROBLEM_MEDIA_TYPE.encode()),
                (b"content-length", str(len(payload)).encode()),
                (b"connection", b"close"),
            ],
        }
    )
    await send({"type": "http.response.body", "body": payload})


def _header(scope: Scope, name: bytes) -> str | None:
    for key, value in scope.get("headers", []):
        if key.lower() == name:
            return value.decode("latin-1")
    return None


def announces_body(scope: Scope) -> bool:
    """Whether the request's headers announce a body (RFC 9112 §6.3: Content-Length > 0 or chunked)."""
    for name, value in scope.get("headers", []):
        name = name.lower()
        if name == b"transfer-encoding":
            return True
        if name == b"content-length" and value.strip() not in (b"0", b""):
            return True
    return False
