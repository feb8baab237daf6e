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
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app import observability
from app.api.middleware import AUTHENTICATED_KEY, REQUIRED_ROLE, ROUTE_TEMPLATE, announces_body
from app.errors import ServiceUnavailable
from app.services import api_keys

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
    #: the route's path template (``/v1/venues/{venue_id}/fixes/pd``): the metrics' route label
    template: str = ""
    #: an image fix or calibration: admitted only while the worker has a free heavy slot
    heavy: bool = False
    #: a write (non-GET) on a venue's path that leaves its map alone (a fix, a route, a track)
    keeps_map: bool = False


#: a path parameter's convertor (``{venue_id:id}``), left out of the metrics' route label
_CONVERTOR = re.compile(r":\w+}")
#: attribute :func:`heavy_work` sets on an endpoint
_HEAVY_ATTRIBUTE = "vlp_heavy_work"


def heavy_work(endpoint: Callable[..., Any]) -> Callable[..., Any]:
    """Mark a route's endpoint as heavy (an image decode or a calibration): bounded per worker."""
    setattr(endpoint, _HEAVY_ATTRIBUTE, True)
    return endpoint


#: attribute :func:`keeps_map` sets on an endpoint
_KEEPS_MAP_ATTRIBUTE = "vlp_keeps_map"


def keeps_map(endpoint: Callable[..., Any]) -> Callable[..., Any]:
    """Mark a POST on a venue's path that changes nothing of the venue (a fix, a route): no cache eviction.

    Every other non-GET request on a ``/venues/{venue_id}/…`` path evicts the venue from every worker's
    snapshot cache when it is answered (:class:`AuthGateMiddleware`), so a map write is seen at once.
    """
    setattr(endpoint, _KEEPS_MAP_ATTRIBUTE, True)
    return endpoint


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
                template=_CONVERTOR.sub("}", str(getattr(route, "path", ""))),
                heavy=bool(getattr(getattr(route, "endpoint", None), _HEAVY_ATTRIBUTE, False)),
                keeps_map=bool(getattr(getattr(route, "endpoint", None), _KEEPS_MAP_ATTRIBUTE, False)),
            )
        )
    return table


#: what :func:`match_route` answers when no route matches: open, no venue, not heavy
_NO_ROUTE = RouteRole(path_regex=re.compile(r"(?!)"), methods=None, role=None)


def match_route(table: list[RouteRole], scope: Scope) -> tuple[RouteRole, int | None]:
    """The first route whose path and method both match ``scope``, and its ``venue_id`` path parameter.

    An open route (role None) when no route fully matches: the app answers 404/405 without reading
    the body.
    """
    path = scope["path"]
    root_path = scope.get("root_path", "")
    if root_path and path.startswith(root_path):
        path = path[len(root_path) :]
    method = scope["method"]
    for route in table:
        matched = route.path_regex.match(path)
        if matched and (route.methods is None or method in route.methods):
            venue = matched.groupdict().get("venue_id")
            venue_id = int(venue) if venue is not None and venue.isdigit() and len(venue) <= 18 else None
            return route, venue_id
    return _NO_ROUTE, None


def _authorize_in_new_session(
    factory: sessionmaker[Session], key: str, role: str, cache: api_keys.KeyCache | None
) -> api_keys.KeyGrant:
    session = factory()
    try:
        return api_keys.authorize(session, key, role, cache)
    finally:
        session.close()


async def admit(application: Starlette, key: str | None, role: str) -> api_keys.KeyGrant:
    """The grant of ``key`` for ``role``: from the worker's key cache, else read in a worker thread.

    Raises the :func:`app.services.api_keys.authorize` errors (401/403).
    """
    key = api_keys.require_key(key)  # no key: 401, no database
    cache: api_keys.KeyCache | None = getattr(application.state, "key_cache", None)
    if cache is not None:
        cached = cache.get(api_keys.hash_key(key))
        if cached is not None:
            return api_keys.check_grant(cached, role)
    factory = application.state.session_factory
    return await anyio.to_thread.run_sync(_authorize_in_new_session, factory, key, role, cache)


class AuthGateMiddleware:
    """Refuse a request whose key does not grant its route's role, before the app reads any body.

    It also refuses a venue-scoped key on another venue's route (403) and a key over its rate limit
    (429 with ``Retry-After``), and leaves the route's required role in the scope (for the audit log).
    """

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
        route, venue_id = match_route(self._table(application), scope)
        scope[ROUTE_TEMPLATE] = route.template
        if route.role is not None and application.state.settings.auth_enabled:
            scope[REQUIRED_ROLE] = route.role
            try:
                grant = await admit(application, presented_key(Headers(scope=scope)), route.role)
                if venue_id is not None:
                    api_keys.check_venue(grant, venue_id)
                limiter = getattr(application.state, "rate_limiter", None)
                if limiter is not None:
                    await limiter.check(grant)
            except Exception as error:  # noqa: BLE001 -- the app's handlers answer it, or it is re-raised
                await _answer_with_app_handler(application, scope, receive, send, error)
                return
            scope[AUTHENTICATED_KEY] = grant
        if venue_id is not None and not route.keeps_map and scope["method"] not in _READ_METHODS:
            send = _evicting_on_answer(application, venue_id, send)
        slots: HeavySlots | None = getattr(application.state, "heavy_slots", None)
        if not route.heavy or slots is None:
            await self.app(scope, receive, send)
            return
        if not slots.try_acquire():
            busy = ServiceUnavailable(
                f"this worker is already running {slots.capacity} image fixes or calibrations; retry shortly",
                retry_after_s=slots.retry_after_s, reason="worker-busy",
            )  # fmt: skip
            await _answer_with_app_handler(application, scope, receive, send, busy)
            return
        try:
            await self.app(scope, receive, send)
        finally:
            slots.release()


_READ_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


def _evicting_on_answer(application: Starlette, venue_id: int, send: Send) -> Send:
    """``send``, which first drops the venue from the snapshot caches when the (possible) write is answered.

    Evicted as the response starts — after the write committed, before the client can send its next
    request — through the broker's control channel: in this worker before the publish returns, in every
    other one as the message arrives.
    """

    async def send_and_evict(message: Message) -> None:
        broker = getattr(application.state, "broker", None)
        if message["type"] == "http.response.start" and broker is not None:  # a Redis publish: off the loop
            notice = {"kind": VENUE_CHANGED, "venue_id": venue_id}
            await anyio.to_thread.run_sync(broker.publish_control, notice)
        await send(message)

    return send_and_evict


#: the control-channel message kind that tells every worker to drop a venue from its snapshot cache
VENUE_CHANGED = "venue_changed"


class HeavySlots:
    """A worker's budget of heavy requests in flight (event-loop thread only: a plain counter)."""

    def __init__(self, capacity: int, retry_after_s: int) -> None:
        self.capacity = capacity
        self.retry_after_s = retry_after_s
        self.in_flight = 0

    def try_acquire(self) -> bool:
        if self.in_flight >= self.capacity:
            observability.HEAVY_REFUSED.inc()
            return False
        self.in_flight += 1
        observability.HEAVY_IN_FLIGHT.inc()
        return True

    def release(self) -> None:
        self.in_flight -= 1
        observability.HEAVY_IN_FLIGHT.dec()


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
