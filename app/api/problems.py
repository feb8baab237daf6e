"""RFC 9457 problem details: the one place where errors become HTTP responses.

Each domain-error family maps to one status; validation errors to 422; Starlette's HTTP errors
(unknown route, wrong method, body too large) keep their status. Anything else is a bug:
``RequestContextMiddleware`` logs it with its traceback and the request id and answers a 500 problem
that does not leak internals.
"""

from __future__ import annotations

from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from app import errors
from app.observability import request_id_var

PROBLEM_MEDIA_TYPE = "application/problem+json"
PROBLEM_TYPE_BASE = "https://vlp.dev/problems/"
#: the problem type of a bug (an unhandled exception), answered by ``RequestContextMiddleware``
INTERNAL_ERROR_CODE = "internal-error"
INTERNAL_ERROR_TITLE = "Internal server error"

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
    headers = {"WWW-Authenticate": 'ApiKey header="X-API-Key"'} if status == 401 else None
    return JSONResponse(body, status_code=status, media_type=PROBLEM_MEDIA_TYPE, headers=headers)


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
    code, title = http_problem_type(error.status_code)
    detail = error.detail if isinstance(error.detail, str) else title
    return problem_response(
        error.status_code,
        code=code,
        title=title,
        detail=detail,
        instance=request.url.path,
        headers=getattr(error, "headers", None),
    )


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
