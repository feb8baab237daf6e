"""Mount every feature router under /v1, as flat routes.

The error responses of each operation (problem+json, per status) are declared from the routes by
:mod:`app.api.openapi` when the OpenAPI document is built, not here.

FastAPI (≥ 0.16x) keeps an included router as a branch that it walks on every request — twice, once to
match and once to handle — and with eleven feature routers behind the ``/v1`` router that walk cost
~0.25 ms per match, several times what a photodiode fix's own request work costs. :func:`install_routes`
therefore puts each feature route on the app's own router with its full path: one flat list of
compiled regexes, tried in order, exactly what the branches resolved to.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Iterator

from fastapi import APIRouter, FastAPI
from fastapi.routing import APIRoute, APIWebSocketRoute
from starlette.routing import BaseRoute, compile_path

from app.api.routes import (
    camera_calibration,
    cameras,
    controllers,
    fixes,
    keys,
    leds,
    live,
    navigation,
    provisioning,
    venues,
)

API_PREFIX = "/v1"


def feature_routers() -> tuple[APIRouter, ...]:
    """The routers served under :data:`API_PREFIX`, in the order their routes are tried.

    The hot paths come first (fixes, routes, live), so a fix's request matches within its first few
    routes; no two routers' patterns overlap (ids are digits-only ``{…:id}``), so the order changes no
    answer, only how many patterns a request is tried against.
    """
    return (
        fixes.router, navigation.router, live.router, venues.router, leds.router, controllers.router,
        cameras.profiles, cameras.rigs, camera_calibration.router, provisioning.router, keys.router,
    )  # fmt: skip


def prefixed(routes: Iterable[BaseRoute], prefix: str) -> Iterator[BaseRoute]:
    """Copies of ``routes`` whose paths start with ``prefix`` (their regexes and formats recompiled)."""
    for route in routes:
        if not isinstance(route, APIRoute | APIWebSocketRoute):
            raise TypeError(f"cannot mount {route!r} flat: only API and WebSocket routes")
        moved = copy.copy(route)
        moved.path = prefix + route.path
        moved.path_regex, moved.path_format, moved.param_convertors = compile_path(moved.path)
        yield moved


def install_routes(app: FastAPI, routers: Iterable[APIRouter], prefix: str = "") -> None:
    """Put every route of ``routers`` on ``app``'s own router (no branch), under ``prefix``."""
    for router in routers:
        app.router.routes.extend(prefixed(router.routes, prefix))
