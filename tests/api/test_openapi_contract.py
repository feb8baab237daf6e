"""The OpenAPI document tells the truth about the service, checked against the service itself.

Readable, unique operationIds; every error a problem+json ``Problem``; each operation's declared error
statuses are what its route implies (a pinned sample) and really happen (provoked live); 503 with
``Retry-After`` on every operation when the database is down; PATCH fields nullable exactly where the
server accepts null (sent live, field by field); ETag declared exactly where it is sent; the If-Match
pattern equal to what the parser reads; the camera upload's JSON part; typed health bodies.
"""

from __future__ import annotations

import itertools
import random
import re
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from pydantic import BaseModel, ValidationError

from app.api import openapi as api_openapi
from app.api.http_semantics import parse_entity_tags
from app.api.schemas.common import Problem
from app.config import Settings
from app.errors import InvalidInput
from app.main import create_app
from tests.helpers.api import PIXEL_FRONT, PROBLEM_JSON, led
from tests.helpers.database import Keys

PROBLEM_REF = "#/components/schemas/Problem"
VERB_NOUN = re.compile(
    r"^(list|get|head|create|update|replace|delete|calibrate|generate|plan|watch|smooth|identify|revoke)[A-Z][A-Za-z0-9]*$"
)


@pytest.fixture(scope="module")
def spec() -> dict[str, Any]:
    """The document the app serves (tests/api/test_openapi.py keeps the committed copy equal to it)."""
    return create_app(Settings()).openapi()


def all_operations(spec: dict[str, Any]) -> Iterator[tuple[str, str, dict[str, Any]]]:
    for path, item in spec["paths"].items():
        for method, operation in item.items():
            yield path, method, operation


def operation_for(spec: dict[str, Any], method: str, url_path: str) -> dict[str, Any]:
    """The operation serving ``method url_path``: literal segments beat parameters (``/leds/calibrate``)."""
    templates = sorted(spec["paths"], key=lambda t: t.count("{"))
    for template in templates:
        if re.fullmatch(re.sub(r"\{[^}]+\}", "[^/]+", template), url_path):
            operation = spec["paths"][template].get(method.lower())
            if operation is not None:
                return operation
    raise AssertionError(f"the document has no operation for {method} {url_path}")


def accepts_null(schema: dict[str, Any]) -> bool:
    if schema.get("type") == "null" or "null" in (schema.get("type") or []):
        return True
    return any(accepts_null(branch) for branch in schema.get("anyOf", []) + schema.get("oneOf", []))


# --- the document itself ------------------------------------------------------------------------------


def test_operation_ids_are_camel_case_verb_noun_and_unique(spec: dict[str, Any]) -> None:
    ids = [operation["operationId"] for _, _, operation in all_operations(spec)]
    assert len(ids) == len(set(ids)), sorted(i for i in ids if ids.count(i) > 1)
    assert [i for i in ids if not VERB_NOUN.match(i)] == []
    # every route is named in the table (none fell back to its function name)
    names = {route.name for route in api_openapi.api_routes(create_app(Settings()).routes)}
    assert names - set(api_openapi.OPERATION_IDS) == set()
    assert set(api_openapi.OPERATION_IDS) - names == set(), "stale OPERATION_IDS entries"
    # the keyed tables name only real operations
    for table in (api_openapi.SERVICE_ERRORS, api_openapi.ETAG_RESPONSES, api_openapi.BODY_SCHEMA_NAMES):
        assert set(table) <= set(ids)
    assert {key for key, _ in api_openapi.UNTYPED_BODIES} <= set(ids)
    assert spec["paths"]["/v1/venues"]["get"]["operationId"] == "listVenues"
    assert spec["paths"]["/v1/venues/{venue_id}/fixes/camera"]["post"]["operationId"] == "createCameraFix"


def test_generated_schema_names_are_readable(spec: dict[str, Any]) -> None:
    names = set(spec["components"]["schemas"])
    assert [n for n in names if n.startswith(("Body_", "Response_")) or "__" in n] == []
    assert {"CameraFixUpload", "CameraFixRequest", "Problem", "Liveness", "Readiness", "NotReady"} <= names
    assert not {"HTTPValidationError", "ValidationError"} & names  # replaced by Problem everywhere


def test_every_error_response_is_a_problem(spec: dict[str, Any]) -> None:
    own_bodies = {(key, status) for key, status in api_openapi.UNTYPED_BODIES if status >= 400}
    for path, method, operation in all_operations(spec):
        for status, response in operation["responses"].items():
            if int(status) < 400:
                continue
            where = f"{method.upper()} {path} {status}"
            if (operation["operationId"], int(status)) in own_bodies:
                assert list(response["content"]) == ["application/json"], where
                continue
            assert response["content"] == {PROBLEM_JSON: {"schema": {"$ref": PROBLEM_REF}}}, where
            assert response["description"], where
        if "401" in operation["responses"]:
            assert "WWW-Authenticate" in operation["responses"]["401"]["headers"]
        if "503" in operation["responses"]:
            assert "Retry-After" in operation["responses"]["503"]["headers"]


def test_declared_error_statuses_follow_the_routes(spec: dict[str, Any]) -> None:
    """A pinned sample: each set is what the route's code can answer (see route_error_statuses)."""
    declared = {
        operation["operationId"]: {int(s) for s in operation["responses"] if int(s) >= 400}
        for _, _, operation in all_operations(spec)
    }
    assert declared["getLiveness"] == set()
    assert declared["getReadiness"] == {503}
    assert declared["listVenues"] == {401, 422, 429, 503}  # viewer: every role may, so never 403
    assert declared["listControllers"] == {401, 403, 422, 429, 503}  # admin only
    assert declared["getVenue"] == {401, 403, 404, 422, 429, 503}  # 403: a key scoped to other venues
    assert declared["createVenue"] == {400, 401, 403, 408, 409, 413, 422, 429, 503}
    assert declared["deleteVenue"] == {401, 403, 404, 422, 429, 503}
    assert declared["deleteController"] == {401, 403, 404, 409, 422, 429, 503}
    assert declared["getLedMap"] == {401, 403, 404, 412, 422, 429, 503}
    assert declared["replaceLedMap"] == {400, 401, 403, 404, 408, 409, 412, 413, 415, 422, 428, 429, 503}
    assert declared["deleteLed"] == {401, 403, 404, 412, 422, 429, 503}
    assert declared["createCameraFix"] == {
        400,
        401,
        403,
        404,
        408,
        413,
        422,
        429,
        503,
    }  # 503 also: worker full
    assert declared["planRoute"] == {400, 401, 403, 404, 408, 413, 422, 429, 503}
    assert declared["getMetrics"] == {404}  # switched off
    assert declared["revokeApiKey"] == {401, 403, 404, 409, 422, 429, 503}
    # 428 only where a missing If-Match is refused, and there If-Match is a required parameter
    assert [i for i, statuses in declared.items() if 428 in statuses] == ["replaceLedMap"]
    put = spec["paths"]["/v1/venues/{venue_id}/leds"]["put"]
    if_match = next(p for p in put["parameters"] if p["name"] == "If-Match")
    assert if_match["required"] is True and if_match["schema"]["type"] == "string"


def test_if_match_pattern_is_what_the_server_reads(spec: dict[str, Any]) -> None:
    """Random header values: the declared pattern matches exactly those the parser accepts."""
    get = spec["paths"]["/v1/venues/{venue_id}/leds"]["get"]
    pattern = next(p for p in get["parameters"] if p["name"] == "If-Match")["schema"]["pattern"]
    compiled = re.compile(pattern)
    pieces = [
        '"',
        "W/",
        ",",
        " ",
        "\t",
        "*",
        "m",
        "1",
        "0",
        "-json",
        "x",
        "\x7f",
        "\x80",
        '"m12-csv"',
        'W/"a"',
    ]
    rng = random.Random(20261216)
    values = ["", "*", " * ", '"m1-json"', 'W/"m1-json", "m2-csv"', ', "m1-json" ,', "7", '"a""b"', '"1", *']
    values += ["".join(rng.choice(pieces) for _ in range(rng.randint(1, 7))) for _ in range(20_000)]
    for value in values:
        try:
            parse_entity_tags("If-Match", value, strict=True)
            accepted = True
        except InvalidInput:
            accepted = False
        assert accepted == bool(compiled.match(value)), repr(value)


def test_camera_upload_declares_its_json_part(spec: dict[str, Any]) -> None:
    body = spec["paths"]["/v1/venues/{venue_id}/fixes/camera"]["post"]["requestBody"]["content"]
    media = body["multipart/form-data"]
    assert media["schema"] == {"$ref": "#/components/schemas/CameraFixUpload"}
    assert media["encoding"]["params"] == {"contentType": "application/json"}
    upload = spec["components"]["schemas"]["CameraFixUpload"]
    assert set(upload["required"]) == {"frame", "params"}
    assert upload["properties"]["params"]["$ref"] == "#/components/schemas/CameraFixRequest"
    assert "default" not in upload["properties"]["params"]
    assert upload["properties"]["frame"]["format"] == "binary"


def test_success_responses_are_typed(spec: dict[str, Any]) -> None:
    for path, method, operation in all_operations(spec):
        for status, response in operation["responses"].items():
            if not status.startswith("2") or status == "204":
                continue
            assert response.get("content"), f"{method} {path} {status}"
            for media_type, media in response["content"].items():
                schema = media.get("schema", {})
                typed = "$ref" in schema or schema.get("type") in ("object", "array", "string")
                assert typed and "additionalProperties" not in schema, (
                    f"{method} {path} {status} {media_type}"
                )
    led_map = spec["paths"]["/v1/venues/{venue_id}/leds"]
    assert led_map["get"]["responses"]["200"]["content"]["text/csv"]["schema"]["type"] == "string"
    assert led_map["put"]["requestBody"]["content"]["text/csv"]["schema"]["type"] == "string"


# --- against the service ------------------------------------------------------------------------------


def _assert_declared(spec: dict[str, Any], response: Any, status: int) -> None:
    request = response.request
    operation = operation_for(spec, request.method, request.url.path)
    assert response.status_code == status, (request.method, request.url.path, response.text)
    assert str(status) in operation["responses"], f"{operation['operationId']} does not declare {status}"
    if status >= 400:
        assert response.headers["content-type"].startswith(PROBLEM_JSON)
        Problem.model_validate(response.json())


def test_provoked_errors_are_declared(
    spec: dict[str, Any], client: TestClient, keys: Keys, venue: dict[str, Any], settings: Settings
) -> None:
    vid = venue["id"]
    leds = client.get(f"/v1/venues/{vid}/leds", headers=keys.viewer)
    led_id = leds.json()["leds"][0]["id"]
    json_type = {"content-type": "application/json"}
    cases = [
        (client.post("/v1/venues", content=b'{"name": "\xff"}', headers={**keys.admin, **json_type}), 400),
        (client.get("/v1/venues"), 401),
        (client.delete(f"/v1/venues/{vid}", headers=keys.viewer), 403),
        (client.post("/v1/venues/9999/routes", json={"from": {"x_m": 1, "y_m": 1}, "to": {"led_id": 1}}, headers=keys.viewer), 404),
        (client.post("/v1/venues", json={"name": "lab", "size_x_m": 1, "size_y_m": 1, "size_z_m": 1}, headers=keys.admin), 409),
        (client.patch(f"/v1/venues/{vid}/leds/{led_id}", json={"label": "x"}, headers={**keys.admin, "If-Match": '"m999-json"'}), 412),
        (client.put(f"/v1/venues/{vid}/leds", content=b"<leds/>", headers={**keys.admin, "If-Match": "*", "content-type": "application/xml"}), 415),
        (client.get("/v1/venues?limit=0", headers=keys.viewer), 422),
        (client.get(f"/v1/venues/{vid}/leds", headers={**keys.viewer, "If-Match": "7"}), 422),
        (client.put(f"/v1/venues/{vid}/leds", json={"leds": []}, headers=keys.admin), 428),
        (client.get(f"/v1/venues/{vid}/leds", headers={**keys.viewer, "If-None-Match": leds.headers["etag"]}), 304),
    ]  # fmt: skip
    for response, status in cases:
        _assert_declared(spec, response, status)
    small = settings.model_copy(update={"max_body_bytes": 1024})
    with TestClient(create_app(small)) as limited:
        body = {"name": "big", "description": "x" * 2000, "size_x_m": 1, "size_y_m": 1, "size_z_m": 1}
        _assert_declared(spec, limited.post("/v1/venues", json=body, headers=keys.admin), 413)


def test_every_database_operation_answers_503_with_retry_after_when_the_database_is_down(
    spec: dict[str, Any], keys: Keys, tmp_path: Any
) -> None:
    down = Settings(database_url=f"sqlite:///{tmp_path}/missing/dir/db.sqlite3", log_json=False,
                    bootstrap_admin_key=None, database_retry_after_s=7)  # fmt: skip
    with TestClient(create_app(down), raise_server_exceptions=False) as client:
        for path, method, operation in all_operations(spec):
            url = re.sub(r"\{[^}]+\}", "1", path)
            response = client.request(method.upper(), url, headers=keys.admin)
            if "503" not in operation["responses"]:
                assert response.status_code != 503, (method, path)
                continue
            assert response.status_code == 503, (method, path, response.text)
            assert response.headers["retry-after"] == "7", (method, path)
            if operation["operationId"] != "getReadiness":
                _assert_declared(spec, response, 503)


def _resources(client: TestClient, keys: Keys, venue: dict[str, Any]) -> dict[str, int]:
    """One stored record of each kind a PATCH changes, by the path parameter that names it."""
    led_id = client.get(f"/v1/venues/{venue['id']}/leds", headers=keys.viewer).json()["leds"][0]["id"]
    # a photodiode parameter too, so that the LED's beacon may be cleared (it stays usable)
    pd = client.patch(f"/v1/venues/{venue['id']}/leds/{led_id}", json={"tx_power_w": 1.0}, headers=keys.admin)
    assert pd.status_code == 200, pd.text
    controller = client.post("/v1/controllers", json={"name": "c", "address": "loop://"}, headers=keys.admin)
    left = client.post("/v1/camera-profiles", json=PIXEL_FRONT, headers=keys.admin)
    right = client.post("/v1/camera-profiles", json={**PIXEL_FRONT, "name": "right"}, headers=keys.admin)
    rig = client.post(
        "/v1/stereo-rigs",
        json={"name": "rig", "left_camera_id": left.json()["id"], "right_camera_id": right.json()["id"],
              "t_right_left_m": [0.12, 0, 0]},
        headers=keys.admin,
    )  # fmt: skip
    for created in (controller, left, right, rig):
        assert created.status_code == 201, created.text
    return {"venue_id": venue["id"], "led_id": led_id, "controller_id": controller.json()["id"],
            "profile_id": left.json()["id"], "rig_id": rig.json()["id"]}  # fmt: skip


def _resolve(spec: dict[str, Any], schema: dict[str, Any]) -> dict[str, Any]:
    ref = schema.get("$ref")
    return spec["components"]["schemas"][ref.rsplit("/", 1)[-1]] if ref else schema


def test_patch_fields_are_nullable_exactly_where_null_is_accepted(
    spec: dict[str, Any], client: TestClient, keys: Keys, venue: dict[str, Any]
) -> None:
    ids = _resources(client, keys, venue)
    checked = 0
    for path, method, operation in all_operations(spec):
        if method != "patch":
            continue
        url = path.format(**ids)
        body = _resolve(spec, operation["requestBody"]["content"]["application/json"]["schema"])
        assert body.get("required", []) == [], path
        for field, prop in body["properties"].items():
            before = client.get(url, headers=keys.viewer).json()
            response = client.patch(url, json={field: None}, headers=keys.admin)
            if accepts_null(prop):
                assert response.status_code == 200, (path, field, response.text)
            else:
                assert response.status_code == 422 and field in response.json()["detail"], (path, field)
            if field == "beacon" and before.get("beacon") is not None:
                # an LED without a beacon must keep a photodiode parameter: give the beacon back, so
                # clearing tx_power_w next is tried on an LED that stays usable
                restored = client.patch(url, json={"beacon": before["beacon"]}, headers=keys.admin)
                assert restored.status_code == 200, restored.text
            checked += 1
    assert checked >= 40  # venues, LEDs, controllers, camera profiles, stereo rigs: every field


def test_etag_is_declared_exactly_where_it_is_sent(
    spec: dict[str, Any], client: TestClient, keys: Keys, venue: dict[str, Any]
) -> None:
    vid = venue["id"]
    leds_url = f"/v1/venues/{vid}/leds"
    led_ids = [led["id"] for led in client.get(leds_url, headers=keys.viewer).json()["leds"]]
    grid = [led(x, y, 10 + i) for i, (x, y) in enumerate([(0.5, 0.5), (2.5, 0.5), (0.5, 2.5), (2.5, 2.5)])]
    survey = [
        {"x_m": x, "y_m": 1.0, "z_m": 0.8, "measurements": [{"led_id": led_ids[0], "power": 1e-6}]}
        for x in (0.5, 1.5, 2.5)
    ]
    responses = [
        client.get(leds_url, headers=keys.viewer),
        client.get(f"{leds_url}?format=csv", headers=keys.viewer),
        client.get(f"{leds_url}/{led_ids[0]}", headers=keys.viewer),
        client.patch(f"{leds_url}/{led_ids[0]}", json={"label": "first"}, headers=keys.admin),
        client.post(leds_url, json=led(3.0, 2.9, 99), headers=keys.admin),
        client.delete(f"{leds_url}/{led_ids[1]}", headers=keys.admin),
        client.post(f"{leds_url}/calibrate", json={"survey": survey, "apply": False}, headers=keys.admin),
        client.put(leds_url, json={"leds": grid}, headers={**keys.admin, "If-Match": "*"}),
        client.post(f"/v1/venues/{vid}/paths/generate", headers=keys.admin),
        client.get(f"/v1/venues/{vid}/paths", headers=keys.viewer),
        client.put(
            f"/v1/venues/{vid}/paths",
            json={
                "nodes": [{"key": "a", "x_m": 1, "y_m": 1}, {"key": "b", "x_m": 2, "y_m": 1}],
                "edges": [{"from_key": "a", "to_key": "b"}],
            },
            headers=keys.admin,
        ),
        client.get(f"/v1/venues/{vid}", headers=keys.viewer),
    ]
    current_led = client.get(leds_url, headers=keys.viewer).json()["leds"][0]["id"]  # the PUT made new ids
    for path in (leds_url, f"{leds_url}/{current_led}", f"/v1/venues/{vid}/paths"):
        etag = client.get(path, headers=keys.viewer).headers["etag"]
        responses.append(client.get(path, headers={**keys.viewer, "If-None-Match": etag}))
    seen = set()
    for response in responses:
        request = response.request
        assert response.status_code < 400, (request.method, request.url.path, response.text)
        operation = operation_for(spec, request.method, request.url.path)
        declared = "ETag" in operation["responses"][str(response.status_code)].get("headers", {})
        sent = "etag" in response.headers
        assert declared == sent, (operation["operationId"], response.status_code, declared, sent)
        key = operation["operationId"]
        assert declared == (response.status_code in api_openapi.ETAG_RESPONSES.get(key, ())), key
        seen.add((key, response.status_code))
    assert {(k, s) for k, statuses in api_openapi.ETAG_RESPONSES.items() for s in statuses} <= seen


def _validate(model: type[BaseModel], response: Any) -> None:
    model.model_validate(response.json())


def test_health_bodies_match_their_schemas(spec: dict[str, Any], client: TestClient, tmp_path: Any) -> None:
    health = spec["paths"]
    assert health["/healthz"]["get"]["responses"]["200"]["content"]["application/json"]["schema"] == {
        "$ref": "#/components/schemas/Liveness"
    }
    ready = health["/readyz"]["get"]["responses"]
    assert ready["200"]["content"]["application/json"]["schema"]["$ref"].endswith("/Readiness")
    assert ready["503"]["content"]["application/json"]["schema"]["$ref"].endswith("/NotReady")
    _validate(api_openapi.Liveness, client.get("/healthz"))
    _validate(api_openapi.Readiness, client.get("/readyz"))
    empty = Settings(
        database_url=f"sqlite:///{tmp_path}/empty.sqlite3", log_json=False, bootstrap_admin_key=None
    )
    with TestClient(create_app(empty)) as unmigrated:
        response = unmigrated.get("/readyz")
    assert response.status_code == 503 and response.headers["retry-after"]
    _validate(api_openapi.NotReady, response)
    assert response.json()["database"] == "not migrated"


def _one_of_cases() -> dict[str, tuple[type[BaseModel], dict[str, Any], dict[str, Any]]]:
    """Schema name -> (its model, an otherwise valid body, a valid value of each exactly-one-of field)."""
    from app.api.schemas.camera_fixes import CameraFixRequest
    from app.api.schemas.navigation import RouteRequest, RouteTargetIn
    from app.api.schemas.pd_fixes import PdFixRequest, PowerMeasurement

    camera = {k: v for k, v in PIXEL_FRONT.items() if k != "name"}
    beacon = {"scheme": "manchester", "value": 1}
    xy = {"x_m": 1.0, "y_m": 1.0}
    return {
        "CameraFixRequest": (CameraFixRequest, {}, {"camera_profile_id": 1, "camera": camera}),
        "PdFixRequest": (
            PdFixRequest,
            {},
            {
                "measurements": [{"led_id": 1, "power": 1e-6}],
                "samples": {"sample_rate_hz": 1000.0, "chip_rate_hz": 100.0, "values": [0.0, 1.0]},
            },
        ),
        "PowerMeasurement": (PowerMeasurement, {"power": 1e-6}, {"led_id": 1, "beacon": beacon}),
        "RouteRequest": (RouteRequest, {"to": {"led_id": 1}}, {"from": xy, "from_fix": {"position": xy}}),
        "RouteTargetIn": (RouteTargetIn, {}, {"led_id": 1, "beacon": beacon, "node": "a", "point": xy}),
    }


def test_exactly_one_of_rules_match_the_models(spec: dict[str, Any]) -> None:
    """Each field given, null or left out, in every combination: the documented rule agrees with the model."""
    jsonschema_rs = pytest.importorskip("jsonschema_rs")  # a dependency of schemathesis (the [dev] extras)
    cases = _one_of_cases()
    assert set(cases) == set(api_openapi.EXACTLY_ONE_OF)
    schemas = spec["components"]["schemas"]
    for name, fields in api_openapi.EXACTLY_ONE_OF.items():
        model, base, values = cases[name]
        assert set(values) == set(fields)
        rule = jsonschema_rs.validator_for(api_openapi.exactly_one_of(fields))
        for choice in itertools.product(("given", "null", "absent"), repeat=len(fields)):
            body = dict(base)
            for field, how in zip(fields, choice, strict=True):
                if how != "absent":
                    body[field] = values[field] if how == "given" else None
            try:
                model.model_validate(body)
                accepted = True
            except ValidationError:
                accepted = False
            assert accepted == rule.is_valid(body), (name, body)
        documented = schemas[name]
        assert "Give exactly one of" in documented["description"], name
        # the machine-readable rule is in every schema but the multipart upload's JSON part
        assert ("not" in documented) == (name != "CameraFixRequest"), name
