"""Mount every feature router under /v1.

The error responses of each operation (problem+json, per status) are declared from the routes by
:mod:`app.api.openapi` when the OpenAPI document is built, not here.
"""

from __future__ import annotations

from fastapi import APIRouter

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


def build_api_router() -> APIRouter:
    api = APIRouter(prefix="/v1")
    api.include_router(venues.router)
    api.include_router(leds.router)
    api.include_router(controllers.router)
    api.include_router(cameras.profiles)
    api.include_router(cameras.rigs)
    api.include_router(camera_calibration.router)
    api.include_router(fixes.router)
    api.include_router(navigation.router)
    api.include_router(live.router)
    api.include_router(provisioning.router)
    api.include_router(keys.router)
    return api
