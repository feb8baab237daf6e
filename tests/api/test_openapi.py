"""The committed openapi/openapi.json must be what the app generates (run `vlp openapi` to refresh)."""

from __future__ import annotations

import json
from pathlib import Path

from app.cli import DEFAULT_OPENAPI_PATH, render_openapi
from app.config import Settings
from app.main import create_app


def test_committed_openapi_matches_the_app() -> None:
    generated = render_openapi(create_app(Settings()).openapi())
    committed = Path(DEFAULT_OPENAPI_PATH).read_text()
    assert committed == generated, "openapi/openapi.json is stale: run `vlp openapi` and commit the result"


def test_openapi_documents_problems_and_the_fix_schema() -> None:
    spec = json.loads(Path(DEFAULT_OPENAPI_PATH).read_text())
    schemas = spec["components"]["schemas"]
    assert {"FixRead", "Problem", "LedMapPut", "ObservedLed", "Uncertainty"} <= set(schemas)
    put = spec["paths"]["/v1/venues/{venue_id}/leds"]["put"]
    assert {"application/json", "text/csv"} <= set(put["requestBody"]["content"])
    assert "application/problem+json" in put["responses"]["409"]["content"]
