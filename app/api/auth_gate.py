"""Authentication before the body: a request without a valid key for its route is refused from its headers.

FastAPI reads and parses a request body (up to ``max_upload_bytes`` of multipart) before it solves the
route's dependencies, so an API-key dependency alone lets a stranger upload a whole body and learn the
schema's decode errors. :class:`AuthGateMiddleware` runs first: it finds the route the request is for,
looks up the role that route's key dependency requires (:func:`app.api.deps.require_role` registers each
one here), checks the key in the ``X-API-Key`` or ``Authorization: Bearer`` header (a database read, run
in a worker thread) and answers 401/403 before the app — and so before any body byte is read. The answer
is rendered by the app's own exception handlers, so it is the same problem+json the dependency would
give. An admitted request carries its key row in the scope, and the route's dependency reuses it instead
of querying again.

Routes without a key dependency (health, docs, the OpenAPI document), paths no route serves (404),
methods a path does not allow (405) and CORS preflights (answered by the CORS middleware, which runs
before this one) pass through untouched, as does everything when ``auth_enabled`` is off.
"""

from __future__ import annotations

import inspect
import re
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import anyio.to_thread
import fastapi.routing
from fastapi.dependencies.models import Dependant
from fastapi.security.utils import get_authorization_scheme_param
from sqlalchemy.orm import Session, sessionmaker
from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import Headers
from starlette.requests import Request
from starlette.responses import Response
from starlette.routing import BaseRoute
from starlette.types import ASGIApp, Receive, Scope, Send

from app.api.middleware import announces_body
from app.persistence.models import ApiKey
from app.services import api_keys

#: scope key under which the gate leaves the admitted key row for the route's dependency
AUTHENTICATED_KEY = "vlp.authenticated_key"
API_KEY_HEADER = "X-API-Key"

#: key dependency (the function :func:`app.api.deps.require_role` builds) -> the role it requires
_ROLE_OF_DEPENDENCY: dict[Callable[..., Any], str] = {}


def register_role_dependency(dependency: Callable[..., Any], role: str) -> None:
    """Tell the gate that a route depending on ``dependency`` needs a key whose role grants ``role``."""
    if role not in api_keys.GRANTS:
        raise ValueError(f"unknown role {role!r}")
    _ROLE_OF_DEPENDENCY[dependency] = role


def presented_key(headers: Headers) -> str | None:
    """The API key a request presents: ``X-API-Key``, else an ``Authorization: Bearer`` token, else None.

    The same reading as FastAPI's ``APIKeyHeader`` and ``HTTPBearer`` (which document the scheme in the
    OpenAPI document): an empty header counts as absent, a non-bearer scheme is ignored.
    """
    header_key = headers.get(API_KEY_HEADER)
    if header_key:
        return header_key
    authorization = headers.get("Authorization")
    scheme, credentials = get_authorization_scheme_param(authorization)
    if scheme.lower() == "bearer" and credentials:
        return credentials
    return None


def dependency_role(dependant: Dependant | None) -> str | None:
    """The strictest role any key dependency in ``dependant``'s tree requires, or None (an open route)."""
    return api_keys.strictest_role(_roles_in(dependant))


def _roles_in(dependant: Dependant | None) -> Iterator[str]:
    if dependant is None:
        return
    for sub in dependant.dependencies:
        role = _ROLE_OF_DEPENDENCY.get(sub.call) if sub.call is not None else None
        if role is not None:
            yield role
        yield from _roles_in(sub)


@dataclass(frozen=True)
class RouteRole:
    """One route as the gate sees it: its full-path pattern, its methods (None: any) and required role."""

    path_regex: re.Pattern[str]
    methods: frozenset[str] | None
    role: str | None


def route_roles(routes: Iterable[BaseRoute]) -> list[RouteRole]:
    """Every route of an app, flattened through included routers, in the order the router tries them."""
    # FastAPI >= 0.16x keeps included routers as branches; iter_route_contexts flattens them (with the
    # routers' prefixes and dependencies applied). Older versions store flat routes.
    flatten: Callable[[Any], Iterable[Any]] = getattr(fastapi.routing, "iter_route_contexts", iter)
    table = []
    for route in flatten(list(routes)):
        path_regex = getattr(route, "path_regex", None)
        if path_regex is None:  # a mount or host: a sub-application that authenticates by itself
            continue
        methods = getattr(route, "methods", None)
        table.append(
            RouteRole(
                path_regex=path_regex,
                methods=None if methods is None else frozenset(methods),
                role=dependency_role(getattr(route, "dependant", None)),
            )
        )
    return table


def required_role(table: list[RouteRole], scope: Scope) -> str | None:
    """The role the route serving ``scope`` needs: the first route whose path and method both match.

    None when the route is open, or when no route fully matches (the app answers 404/405 without
    reading the body).
    """
    path = scope["path"]
    root_path = scope.get("root_path", "")
    if root_path and path.startswith(root_path):
        path = path[len(root_path) :]
    method = scope["method"]
    for route in table:
        if route.path_regex.match(path) and (route.methods is None or method in route.methods):
            return route.role
    return None


def _authorize_in_new_session(factory: sessionmaker[Session], key: str, role: str) -> ApiKey:
    session = factory()
    try:
        return api_keys.authorize(session, key, role)
    finally:
        session.close()


class AuthGateMiddleware:
    """Refuse a request whose key does not grant its route's role, before the app reads any body."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app
        self._tables: dict[int, tuple[Starlette, list[RouteRole]]] = {}

    def _table(self, application: Starlette) -> list[RouteRole]:
        # built at startup (or on the first request), once every router is included; one per application
        cached = self._tables.get(id(application))
        if cached is None or cached[0] is not application:
            cached = (application, route_roles(application.routes))
            self._tables[id(application)] = cached
        return cached[1]

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            if scope["type"] == "lifespan":
                self._table(scope["app"])  # every router is included by now; spare the first request
            await self.app(scope, receive, send)
            return
        application: Starlette = scope["app"]
        if not application.state.settings.auth_enabled:
            await self.app(scope, receive, send)
            return
        role = required_role(self._table(application), scope)
        if role is None:
            await self.app(scope, receive, send)
            return
        try:
            key = api_keys.require_key(presented_key(Headers(scope=scope)))  # no key: 401, no database
            factory = application.state.session_factory
            row = await anyio.to_thread.run_sync(_authorize_in_new_session, factory, key, role)
        except Exception as error:  # noqa: BLE001 -- the app's handlers answer it, or it is re-raised
            await _answer_with_app_handler(application, scope, receive, send, error)
            return
        scope[AUTHENTICATED_KEY] = row
        await self.app(scope, receive, send)


async def _answer_with_app_handler(
    application: Starlette, scope: Scope, receive: Receive, send: Send, error: Exception
) -> None:
    """Answer ``error`` as the app's exception handler for it would; re-raise when it has none.

    The handler gets a request without a receive channel: it cannot read the body. A request that
    announced a body gets ``Connection: close``, so the server does not wait for the unread bytes.
    """
    handler = _handler_for(application, error)
    if handler is None:
        raise error
    request = Request(scope)
    if inspect.iscoroutinefunction(handler):
        response = await handler(request, error)
    else:
        response = await run_in_threadpool(handler, request, error)
    assert isinstance(response, Response)
    if announces_body(scope):
        response.headers["connection"] = "close"
    await response(scope, receive, send)


def _handler_for(application: Starlette, error: Exception) -> Callable[..., Any] | None:
    handlers = application.exception_handlers
    for error_type in type(error).__mro__:
        if error_type in handlers:
            return handlers[error_type]
    return None
