"""Health endpoints, request ids, and the shape of every error."""

from __future__ import annotations

import logging

import pytest
from fastapi.testclient import TestClient

from app.config import Settings
from app.main import create_app
from tests.helpers.api import assert_problem
from tests.helpers.database import Keys


def test_healthz_and_readyz(client: TestClient) -> None:
    assert client.get("/healthz").json()["status"] == "ok"
    ready = client.get("/readyz").json()
    assert ready["status"] == "ready" and ready["schema_revision"]


def test_readyz_reports_an_unmigrated_database(tmp_path) -> None:
    settings = Settings(database_url=f"sqlite:///{tmp_path / 'empty.sqlite3'}")
    with TestClient(create_app(settings)) as client:
        response = client.get("/readyz")
    assert response.status_code == 503 and response.json()["database"] == "not migrated"
    assert "vlp db upgrade" in response.json()["reason"] and response.headers["retry-after"]


def test_request_id_is_echoed_and_put_in_problems(client: TestClient) -> None:
    response = client.get("/v1/venues", headers={"X-Request-ID": "abc-123"})
    assert response.headers["x-request-id"] == "abc-123"
    assert response.json()["request_id"] == "abc-123"
    generated = client.get("/healthz", headers={"X-Request-ID": "bad id with spaces"})
    assert (
        generated.headers["x-request-id"] != "bad id with spaces"
        and len(generated.headers["x-request-id"]) == 32
    )


def test_unknown_route_and_method_are_problems(client: TestClient, keys: Keys) -> None:
    assert_problem(client.get("/v1/nothing-here", headers=keys.viewer), 404)
    assert_problem(client.put("/v1/venues", headers=keys.admin), 405)


def test_unexpected_errors_are_logged_500_problems(
    settings: Settings, caplog: pytest.LogCaptureFixture, monkeypatch
) -> None:
    from app.services import venues

    def broken(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(venues, "list_venues", broken)
    app = create_app(settings.model_copy(update={"auth_enabled": False}))
    with (
        TestClient(app, raise_server_exceptions=False) as client,
        caplog.at_level(logging.ERROR, logger="app.api"),
    ):
        response = client.get("/v1/venues", headers={"X-Request-ID": "req-500"})
    problem = assert_problem(response, 500)
    assert "boom" not in problem["detail"]  # internals are not leaked
    assert problem["request_id"] == "req-500" and response.headers["x-request-id"] == "req-500"
    assert any("unhandled error" in r.getMessage() and r.exc_info for r in caplog.records)


def test_json_log_lines_carry_the_request_id() -> None:
    import json

    from app.observability import JsonFormatter, request_id_var

    token = request_id_var.set("rid-42")
    try:
        record = logging.LogRecord("app", logging.INFO, __file__, 1, "hello %s", ("there",), None)
        record.path = "/x"
        line = json.loads(JsonFormatter().format(record))
    finally:
        request_id_var.reset(token)
    assert line["message"] == "hello there" and line["request_id"] == "rid-42" and line["path"] == "/x"


def test_cors_headers_for_browser_dashboards(client: TestClient) -> None:
    response = client.options(
        "/v1/venues", headers={"Origin": "http://dash.local", "Access-Control-Request-Method": "GET"}
    )
    assert response.headers["access-control-allow-origin"] in ("*", "http://dash.local")
