"""RFC 9457 problem details: the one place where errors become HTTP responses.

Each domain-error family maps to one status; validation errors to 422; Starlette's HTTP errors
(unknown route, wrong method, body too large) keep their status, and a 405 lists every method the path
has in ``Allow``. Database faults the client should retry (unreachable, locked, too slow, pool
exhausted: :func:`app.persistence.faults.classify_database_error`) become 503 ``service-unavailable``
with ``Retry-After``; a JSON body nested deeper than the parser goes is 400 ``json-too-deep``. Anything
else is a bug: ``RequestContextMiddleware`` logs it with its traceback and the request id and answers a
500 problem that does not leak internals.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable, Iterable, Sequence
from http import HTTPStatus
from typing import Any

import fastapi.routing
from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy import exc as sa_exc
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import BaseRoute

from app import errors
from app.observability import request_id_var
from app.persistence.faults import classify_database_error

logger = logging.getLogger("app.api")

PROBLEM_MEDIA_TYPE = "application/problem+json"
PROBLEM_TYPE_BASE = "https://vlp.dev/problems/"
#: the problem type of a bug (an unhandled exception), answered by ``RequestContextMiddleware``
INTERNAL_ERROR_CODE = "internal-error"
INTERNAL_ERROR_TITLE = "Internal server error"
#: the problem type of a JSON body nested deeper than the parser can follow
JSON_TOO_DEEP_CODE = "json-too-deep"
JSON_TOO_DEEP_TITLE = "JSON nested too deeply"
#: ``Retry-After`` of a 503 when the app's settings do not say (they always do in the service)
DEFAULT_RETRY_AFTER_S = 2
#: the order methods are listed in ``Allow``; others follow alphabetically
_METHOD_ORDER = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS")

STATUS_BY_ERROR: tuple[tuple[type[errors.VlpError], int], ...] = (
    (errors.NotFound, 404),
    (errors.Conflict, 409),
    (errors.PreconditionFailed, 412),
    (errors.PreconditionRequired, 428),
    (errors.InvalidInput, 422),
    (errors.PayloadTooLarge, 413),
    (errors.UnsupportedMediaType, 415),
    (errors.Unauthenticated, 401),
    (errors.Forbidden, 403),
    (errors.ServiceUnavailable, 503),
    (errors.TooManyRequests, 429),
    (errors.ControllerTimedOut, 504),
    (errors.ControllerFault, 502),
)


def problem_body(
    status: int, *, code: str, title: str, detail: str, instance: str | None = None, **extra: Any
) -> dict[str, Any]:
    """The one builder of an RFC 9457 problem body (JSON-ready); the handlers and the middleware use it.

    ``type`` is :data:`PROBLEM_TYPE_BASE` + ``code``; the current request id is added; ``extra`` members
    that are None are left out.
    """
    body: dict[str, Any] = {
        "type": PROBLEM_TYPE_BASE + code,
        "title": title,
        "status": status,
        "detail": detail,
    }
    if instance:
        body["instance"] = instance
    request_id = request_id_var.get()
    if request_id:
        body["request_id"] = request_id
    body.update({k: v for k, v in extra.items() if v is not None})
    return jsonable_encoder(body)


def error_problem_body(error: errors.VlpError, *, instance: str | None = None) -> tuple[int, dict[str, Any]]:
    """Status and problem body of a domain error."""
    status = status_for(error)
    body = problem_body(
        status, code=error.code, title=error.title, detail=error.detail, instance=instance, **error.extra
    )
    return status, body


def problem_response(
    status: int,
    *,
    code: str,
    title: str,
    detail: str,
    instance: str | None = None,
    headers: dict[str, str] | None = None,
    **extra: Any,
) -> JSONResponse:
    """A problem+json response with the body of :func:`problem_body`."""
    body = problem_body(status, code=code, title=title, detail=detail, instance=instance, **extra)
    return JSONResponse(body, status_code=status, media_type=PROBLEM_MEDIA_TYPE, headers=headers)


def status_for(error: errors.VlpError) -> int:
    for error_type, status in STATUS_BY_ERROR:
        if isinstance(error, error_type):
            return status
    return 400


async def _vlp_error(request: Request, error: Exception) -> JSONResponse:
    assert isinstance(error, errors.VlpError)
    status, body = error_problem_body(error, instance=request.url.path)
    headers: dict[str, str] | None = None
    if status == 401:
        headers = {"WWW-Authenticate": 'ApiKey header="X-API-Key"'}
    elif isinstance(error, errors.ServiceUnavailable):
        retry_after_s = error.retry_after_s
        if retry_after_s is None:
            retry_after_s = _configured_retry_after_s(request)
        headers = {"Retry-After": str(retry_after_s)}
    elif isinstance(error, errors.TooManyRequests):
        headers = {"Retry-After": str(error.retry_after_s)}
    return JSONResponse(body, status_code=status, media_type=PROBLEM_MEDIA_TYPE, headers=headers)


def _configured_retry_after_s(request: Request) -> int:
    settings = getattr(request.app.state, "settings", None)
    return int(getattr(settings, "database_retry_after_s", DEFAULT_RETRY_AFTER_S))


async def _database_error(request: Request, error: Exception) -> JSONResponse:
    """A database fault → 503 ``service-unavailable`` with ``Retry-After``; any other database error is a bug.

    Bugs (bad SQL, a missing table, an unexpected constraint) are raised on, so the request-context
    middleware logs them and answers 500.
    """
    fault = classify_database_error(error)
    if fault is None:
        raise error
    original = getattr(error, "orig", None)
    logger.warning(
        "database unavailable on %s %s: %s",
        request.method,
        request.url.path,
        fault.detail,
        extra={
            "reason": fault.reason,
            "error": type(original or error).__name__,
            "sqlstate": getattr(original, "sqlstate", None) or getattr(original, "sqlite_errorname", None),
        },
    )
    unavailable = errors.ServiceUnavailable(
        f"the database is unavailable: {fault.detail}; retry later",
        retry_after_s=_configured_retry_after_s(request),
        reason=fault.reason,
    )
    return await _vlp_error(request, unavailable)


def json_too_deep_response(request: Request) -> JSONResponse:
    """The 400 problem of a JSON body whose arrays and objects nest deeper than the parser follows."""
    return problem_response(
        400,
        code=JSON_TOO_DEEP_CODE,
        title=JSON_TOO_DEEP_TITLE,
        detail=(
            "the JSON body nests arrays and objects deeper than the parser allows "
            f"(fewer than {sys.getrecursionlimit()} levels)"
        ),
        instance=request.url.path,
    )


def is_json_depth_error(error: BaseException) -> bool:
    """Whether ``error`` is the :class:`RecursionError` of the ``json`` module parsing a too-deep document.

    The C decoder counts its nesting against the interpreter's recursion limit and raises
    :class:`RecursionError` at it (no stack overflow); any other :class:`RecursionError` is a bug.
    """
    if not isinstance(error, RecursionError):
        return False
    if "decoding a JSON" in str(error):
        return True
    traceback = error.__traceback__
    while traceback is not None:
        if traceback.tb_frame.f_globals.get("__name__") == "json.decoder":  # decoding, not encoding
            return True
        traceback = traceback.tb_next
    return False


async def _recursion_error(request: Request, error: Exception) -> JSONResponse:
    """A request body parsed with ``json.loads`` (e.g. the LED map) that nests too deeply → 400."""
    if not is_json_depth_error(error):
        raise error
    return json_too_deep_response(request)


async def _validation_error(request: Request, error: Exception) -> JSONResponse:
    assert isinstance(error, RequestValidationError)
    items = []
    for item in error.errors():
        location = [str(part) for part in item.get("loc", ())]
        items.append({"location": location, "message": item.get("msg", ""), "type": item.get("type", "")})
    summary = "; ".join(f"{'.'.join(i['location'])}: {i['message']}" for i in items[:5])
    return problem_response(
        422,
        code="validation-error",
        title="Request failed validation",
        detail=summary or "the request is not valid",
        instance=request.url.path,
        errors=items,
    )


async def _http_error(request: Request, error: Exception) -> JSONResponse:
    assert isinstance(error, StarletteHTTPException)
    if error.status_code == 400 and is_json_depth_error(error.__cause__ or error):
        return json_too_deep_response(request)  # FastAPI's own body parsing hit the depth limit
    code, title = http_problem_type(error.status_code)
    detail = error.detail if isinstance(error.detail, str) else title
    headers = dict(error.headers or {})
    if error.status_code == 405:
        allowed = allowed_methods(request)
        if allowed:
            headers["Allow"] = ", ".join(allowed)
            detail = f"{request.method} is not allowed here; allowed: {headers['Allow']}"
    return problem_response(
        error.status_code,
        code=code,
        title=title,
        detail=detail,
        instance=request.url.path,
        headers=headers or None,
    )


def allowed_methods(request: Request) -> list[str]:
    """Every method some route of the app serves at this request's path (for ``Allow`` on a 405).

    Starlette's 405 names only the methods of the first route whose path matched; a path served by
    several routes (``GET``, ``PUT`` and ``POST`` on ``/venues/{id}/leds``) needs them all.
    """
    path = request.scope.get("path", "")
    root_path = request.scope.get("root_path", "")
    if root_path and path.startswith(root_path):
        path = path[len(root_path) :] or "/"
    methods: set[str] = set()
    for route in _flat_routes(request.app.router.routes):
        path_regex = getattr(route, "path_regex", None)
        route_methods = getattr(route, "methods", None)
        if path_regex is not None and route_methods and path_regex.match(path):
            methods |= set(route_methods)
    rank = {method: i for i, method in enumerate(_METHOD_ORDER)}
    return sorted(methods, key=lambda method: (rank.get(method, len(rank)), method))


def _flat_routes(routes: Sequence[BaseRoute]) -> Iterable[Any]:
    """The app's routes with included routers flattened (FastAPI >= 0.16x keeps them as branches)."""
    flatten: Callable[[Sequence[BaseRoute]], Iterable[Any]] = getattr(
        fastapi.routing, "iter_route_contexts", iter
    )
    return flatten(list(routes))


def http_problem_type(status: int) -> tuple[str, str]:
    """Problem ``code`` and ``title`` of a plain HTTP error: its reason phrase ("Not Found" → "not-found").

    413 shares the domain type of :class:`~app.errors.PayloadTooLarge`, however it was detected.
    """
    if status == 413:
        return errors.PayloadTooLarge.code, errors.PayloadTooLarge.title
    phrase = HTTPStatus(status).phrase
    return phrase.lower().replace(" ", "-"), phrase


def install_problem_handlers(app: FastAPI) -> None:
    app.add_exception_handler(errors.VlpError, _vlp_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(sa_exc.DBAPIError, _database_error)
    app.add_exception_handler(sa_exc.TimeoutError, _database_error)
    app.add_exception_handler(RecursionError, _recursion_error)
