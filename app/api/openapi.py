"""The OpenAPI document: FastAPI's, completed with what generated clients and readers need."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from pydantic.json_schema import models_json_schema


def install_openapi(app: FastAPI) -> None:
    """Make ``app.openapi()`` build (once) and return the completed document."""
    app.openapi = lambda: build_openapi(app)  # type: ignore[method-assign]


def build_openapi(app: FastAPI) -> dict[str, Any]:
    """OpenAPI with the shared schemas that routes reference only by name (fix, LED-map bodies)."""
    if app.openapi_schema:
        return app.openapi_schema
    from app.api.schemas.fixes import FixRead
    from app.api.schemas.leds import LedMapPut

    schema = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
    _, extra = models_json_schema(
        [(FixRead, "serialization"), (LedMapPut, "validation")], ref_template="#/components/schemas/{model}"
    )
    components = schema.setdefault("components", {}).setdefault("schemas", {})
    for name, definition in extra.get("$defs", {}).items():
        components.setdefault(name, definition)
    app.openapi_schema = schema
    return schema
