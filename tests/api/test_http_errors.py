"""HTTP-level errors: a complete ``Allow`` on every 405, and JSON bodies nested too deeply for the parser."""

from __future__ import annotations

import re
import sys
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.config import Settings
from app.main import create_app
from tests.helpers.api import assert_problem, led
from tests.helpers.database import Keys

METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS")
#: far deeper than any parser recursion limit: 200 kB, well under the body size limit
DEEP_LIST = "[" * 100_000 + "]" * 100_000


def _allow(response: Any) -> list[str]:
    return [method.strip() for method in response.headers["allow"].split(",")]


def _documented_methods(openapi: dict[str, Any], path: str) -> set[str]:
    """Every method the OpenAPI document gives a path template that ``path`` fills (ids are digits)."""
    methods: set[str] = set()
    for template, operations in openapi["paths"].items():
        if re.fullmatch(re.sub(r"\{[^}]+\}", "[0-9]+", template), path):
            methods |= {method.upper() for method in operations if method.upper() in METHODS}
    return methods


def test_405_lists_every_method_of_a_path_served_by_several_routes(client: TestClient, keys: Keys) -> None:
    response = client.delete("/v1/venues/1/leds", headers=keys.admin)
    problem = assert_problem(response, 405)
    # GET, PUT and POST on this path are three routes; Starlette alone names only the first one's methods
    assert {"GET", "POST", "PUT"} <= set(_allow(response)) and "DELETE" not in _allow(response)
    assert "DELETE" in problem["detail"]
    head_served = client.head("/v1/venues/1/leds", headers=keys.viewer).status_code != 405
    assert _allow(response) == ["GET"] + ["HEAD"] * head_served + ["POST", "PUT"]  # in a fixed order
    assert {"GET", "PATCH", "DELETE"} <= set(_allow(client.post("/v1/venues/1", headers=keys.admin)))


def test_every_405_of_the_api_carries_the_complete_allow_header(client: TestClient, keys: Keys) -> None:
    """Ground truth by probing: ``Allow`` names exactly the methods the path does not answer 405 to."""
    openapi = client.app.openapi()  # type: ignore[attr-defined]
    refusals = 0
    for template in openapi["paths"]:
        path = re.sub(r"\{[^}]+\}", "1", template)  # no record exists: nothing is changed
        answers = {method: client.request(method, path, headers=keys.admin) for method in METHODS}
        served = {method for method, response in answers.items() if response.status_code != 405}
        assert _documented_methods(openapi, path) <= served, path
        for method, response in answers.items():
            if response.status_code == 405:
                if method != "HEAD":  # a HEAD answer carries no body
                    assert_problem(response, 405)
                assert set(_allow(response)) == served, (method, path, response.headers["allow"])
                refusals += 1
    assert refusals > 40  # every path was probed with the methods it does not serve


@pytest.fixture
def venue_id(client: TestClient, keys: Keys) -> int:
    created = client.post(
        "/v1/venues",
        json={"name": "deep", "size_x_m": 3.2, "size_y_m": 3.0, "size_z_m": 2.65},
        headers=keys.admin,
    )
    assert created.status_code == 201, created.text
    put = client.put(
        f"/v1/venues/{created.json()['id']}/leds",
        json={"leds": [led(0.465, 0.578, 1, label="LED 1")]},
        headers={**keys.admin, "If-Match": "*"},
    )
    assert put.status_code == 200, put.text
    return int(created.json()["id"])


def _too_deep(response: Any) -> None:
    problem = assert_problem(response, 400)
    assert problem["type"].endswith("/json-too-deep") and problem["title"] == "JSON nested too deeply"


@pytest.mark.parametrize(
    "body",
    [DEEP_LIST, '{"leds": ' + DEEP_LIST + "}", '{"leds": [{"label": ' + DEEP_LIST + "}]}"],
    ids=["bare-list", "leds-member", "inside-an-led"],
)
def test_a_100k_deep_led_map_is_400_and_changes_nothing(
    client: TestClient, keys: Keys, venue_id: int, body: str
) -> None:
    url = f"/v1/venues/{venue_id}/leds"
    before = client.get(url, headers=keys.viewer)
    response = client.put(
        url, content=body, headers={**keys.admin, "If-Match": "*", "Content-Type": "application/json"}
    )
    _too_deep(response)
    after = client.get(url, headers=keys.viewer)
    assert after.headers["etag"] == before.headers["etag"] and after.json() == before.json()


def test_deep_json_to_endpoints_fastapi_parses_is_the_same_400(
    client: TestClient, keys: Keys, venue_id: int
) -> None:
    json_headers = {**keys.admin, "Content-Type": "application/json"}
    _too_deep(client.post("/v1/venues", content=DEEP_LIST, headers=json_headers))
    _too_deep(client.patch(f"/v1/venues/{venue_id}", content=DEEP_LIST, headers=json_headers))
    _too_deep(client.post(f"/v1/venues/{venue_id}/fixes/pd", content=DEEP_LIST, headers=json_headers))
    assert client.get(f"/v1/venues/{venue_id}", headers=keys.viewer).json()["name"] == "deep"


def test_moderately_nested_json_still_reaches_validation(
    client: TestClient, keys: Keys, venue_id: int
) -> None:
    nested = "[" * 50 + "]" * 50  # parses fine; it is just not an LED map
    response = client.put(
        f"/v1/venues/{venue_id}/leds",
        content='{"leds": ' + nested + "}",
        headers={**keys.admin, "If-Match": "*", "Content-Type": "application/json"},
    )
    assert_problem(response, 422)


def test_a_recursion_error_that_is_not_json_parsing_stays_a_500(settings: Settings, monkeypatch) -> None:
    from app.services import venues

    def runaway(*args: Any, **kwargs: Any) -> Any:
        return runaway(*args, **kwargs)

    monkeypatch.setattr(venues, "list_venues", runaway)
    app = create_app(settings.model_copy(update={"auth_enabled": False}))
    with TestClient(app, raise_server_exceptions=False) as client:
        response = client.get("/v1/venues")
    problem = assert_problem(response, 500)
    assert problem["type"].endswith("/internal-error")
    assert sys.getrecursionlimit() >= 1000  # the parser's depth limit the 400 detail quotes
