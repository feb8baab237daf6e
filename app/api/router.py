"""Mount every feature router under /v1, each error documented as a problem+json response."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from app.api.routes import cameras, controllers, fixes, leds, navigation, venues
from app.api.schemas.common import Problem

_PROBLEM = {"model": Problem, "content": {"application/problem+json": {}}}
PROBLEM_RESPONSES: dict[int | str, dict[str, Any]] = {
    401: {"description": "Missing or invalid API key", **_PROBLEM},
    403: {"description": "The key's role may not do this", **_PROBLEM},
    404: {"description": "Unknown id", **_PROBLEM},
    409: {"description": "Conflicts with stored data (duplicate name or beacon …)", **_PROBLEM},
    413: {"description": "Body over the size limit", **_PROBLEM},
    422: {"description": "Invalid input", **_PROBLEM},
}


def build_api_router() -> APIRouter:
    api = APIRouter(prefix="/v1", responses=PROBLEM_RESPONSES)
    api.include_router(venues.router)
    api.include_router(leds.router)
    api.include_router(controllers.router)
    api.include_router(cameras.profiles)
    api.include_router(cameras.rigs)
    api.include_router(fixes.router)
    api.include_router(navigation.router)
    return api
