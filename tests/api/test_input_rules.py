"""The shared input rules of every request schema: text without control characters (enforced and
published in the OpenAPI), no booleans for numbers, unit vectors computed without overflow, rotations
checked without overflow or NaN slipping through."""

from __future__ import annotations

import importlib
import math
import pkgutil
import re
from fractions import Fraction
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import TypeAdapter, ValidationError

import app.api.schemas
from app.api.schemas.cameras import CameraProfileCreate, StereoRigCreate
from app.api.schemas.common import InputModel, RotationMatrix, UnitVector3, field_rules, unit_vector
from app.api.schemas.controllers import ControllerCreate
from app.api.schemas.leds import Beacon, LedCreate, LedUpdate
from app.api.schemas.navigation import PathNodeIn
from app.api.schemas.venues import VenueCreate
from app.services.text_rules import FREE_TEXT_PATTERN, LINE_PATTERN, character_problem
from app.simulation.photodiode import paper_c_leds, paper_c_receiver, simulate_powers
from tests.helpers.api import assert_problem
from tests.helpers.database import Keys

for _module in pkgutil.iter_modules(app.api.schemas.__path__):
    importlib.import_module(f"app.api.schemas.{_module.name}")


def _input_models() -> list[type[InputModel]]:
    found, todo = set(), [InputModel]
    while todo:
        for sub in todo.pop().__subclasses__():
            if sub not in found:
                found.add(sub)
                todo.append(sub)
    return sorted(found, key=lambda m: m.__name__)


INPUT_MODELS = _input_models()
#: every (model, body key, rule) of a field that holds text
TEXT_FIELDS = [
    (model, key, rule)
    for model in INPUT_MODELS
    for key, rule in field_rules(model).items()
    if rule in ("line", "free") and key in model.model_json_schema().get("properties", {})
]


def test_the_request_schemas_are_all_found() -> None:
    names = {m.__name__ for m in INPUT_MODELS}
    assert {"VenueCreate", "LedCreate", "ControllerUpdate", "PathNodeIn", "StereoRigCreate"} <= names
    assert len(TEXT_FIELDS) > 20


@pytest.mark.parametrize("character", ["\x00", "\x1b", "\x7f", "\x9b"])
def test_every_text_field_of_every_request_schema_refuses_control_characters(character: str) -> None:
    wrong = []
    for model, key, _ in TEXT_FIELDS:
        try:
            model.model_validate({key: f"a{character}b"})
        except ValidationError as error:
            refused = [e for e in error.errors() if e["type"] == "forbidden_character"]
            if [e["loc"] for e in refused] != [(key,)]:
                wrong.append(f"{model.__name__}.{key}: {error.errors()}")
        else:
            wrong.append(f"{model.__name__}.{key}: accepted")
    assert wrong == []


def test_only_free_text_takes_tab_and_line_breaks() -> None:
    free = {(m.__name__, k) for m, k, rule in TEXT_FIELDS if rule == "free"}
    assert free == {("VenueCreate", "description"), ("VenueUpdate", "description")}
    for model, key, rule in TEXT_FIELDS:
        for character in "\t\n\r":
            try:
                model.model_validate({key: f"a{character}b"})
            except ValidationError as error:
                refused = any(e["type"] == "forbidden_character" for e in error.errors())
            else:
                refused = False
            assert refused == (rule == "line"), (model.__name__, key, repr(character))


def test_text_nested_in_lists_and_objects_is_checked_with_its_place() -> None:
    body = {"name": "c", "address": "loop://", "settings": {"parity": "N", "mode": "x\x00"}}
    with pytest.raises(ValidationError) as caught:
        ControllerCreate.model_validate(body)
    [error] = caught.value.errors()
    assert error["loc"] == ("settings",) and error["msg"].startswith("['mode'] must not contain")
    with pytest.raises(ValidationError, match="key must not contain"):
        ControllerCreate.model_validate({**body, "settings": {"a\x1fb": 1}})


def _string_nodes(node: Any) -> list[dict[str, Any]]:
    """Every ``"type": "string"`` schema inside ``node`` (not through ``$ref``)."""
    if isinstance(node, list):
        return [s for item in node for s in _string_nodes(item)]
    if not isinstance(node, dict):
        return []
    found = [node] if node.get("type") == "string" else []
    for value in node.values():
        found += _string_nodes(value)
    return found


def test_the_published_schema_of_every_text_field_carries_the_rule() -> None:
    missing = []
    for model in INPUT_MODELS:
        properties = model.model_json_schema(ref_template="#/$defs/{model}").get("properties", {})
        for name, prop in properties.items():
            for node in _string_nodes(prop):
                if not {"enum", "const", "format"} & node.keys() and "pattern" not in node:
                    missing.append(f"{model.__name__}.{name}")
    assert missing == []


def _sample_code_points() -> list[str]:
    """Every code point up to U+3000, the surrogates' edges, and some astral ones."""
    points = list(range(0x3001)) + [0xD800, 0xDBFF, 0xDC00, 0xDFFF, 0xFEFF, 0xFFFD, 0x1F600, 0x10FFFF]
    return [chr(p) for p in points]


def test_the_published_patterns_say_exactly_what_the_validator_refuses() -> None:
    """Lone surrogates aside: they are no Unicode characters, so no JSON Schema pattern speaks of them."""
    for character in _sample_code_points():
        for pattern, multiline in ((LINE_PATTERN, False), (FREE_TEXT_PATTERN, True)):
            published = re.fullmatch(pattern, f"a{character}b") is not None
            enforced = character_problem(f"a{character}b", multiline=multiline) is None
            if 0xD800 <= ord(character) <= 0xDFFF:
                assert published and not enforced
            else:
                assert published == enforced, (hex(ord(character)), multiline)


def test_the_published_patterns_are_usable_by_a_json_schema_validator() -> None:
    """Schemathesis drops a pattern its Rust validator cannot compile (a surrogate range, for one)."""
    from schemathesis.core.jsonschema.patterns import enforced_pattern

    assert enforced_pattern(LINE_PATTERN) == LINE_PATTERN
    assert enforced_pattern(FREE_TEXT_PATTERN) == FREE_TEXT_PATTERN


def test_the_refused_characters_are_the_controls_surrogates_and_in_lines_separators_and_bidi() -> None:
    refused_in_lines = {c for c in _sample_code_points() if character_problem(c) is not None}
    refused_in_free_text = {
        c for c in _sample_code_points() if character_problem(c, multiline=True) is not None
    }
    controls = {chr(p) for p in [*range(0x20), *range(0x7F, 0xA0)]}
    surrogates = {chr(p) for p in (0xD800, 0xDBFF, 0xDC00, 0xDFFF)}
    line_extras = {chr(p) for p in [0x2028, 0x2029, *range(0x202A, 0x202F), *range(0x2066, 0x206A)]}
    assert refused_in_free_text == controls - set("\t\n\r") | surrogates
    assert refused_in_lines == controls | surrogates | line_extras


@pytest.mark.parametrize("model", [LedCreate, VenueCreate, CameraProfileCreate, StereoRigCreate, PathNodeIn])
def test_a_boolean_is_not_a_number_in_any_numeric_field(model: type[InputModel]) -> None:
    """Pydantic reads ``true`` as 1 for a number; the request schemas refuse it (JSON Schema agrees)."""
    numeric = sorted(k for k, rule in field_rules(model).items() if rule == "number")
    assert numeric
    with pytest.raises(ValidationError) as caught:
        model.model_validate({k: True for k in numeric})
    refused = sorted(e["loc"][0] for e in caught.value.errors() if e["type"] == "boolean_for_number")
    assert refused == numeric
    with pytest.raises(ValidationError, match="not true or false"):
        Beacon.model_validate({"scheme": "manchester", "value": True})
    with pytest.raises(ValidationError, match="not true or false"):
        LedCreate.model_validate({"x_m": 1, "y_m": 1, "z_m": 1, "diameter_m": 0.1, "facing": [True, 0, 0],
                                  "beacon": {"scheme": "manchester", "value": 1}})  # fmt: skip


def test_booleans_stay_welcome_where_they_belong() -> None:
    settings_body = {"name": "c", "address": "loop://", "settings": {"rtscts": True, "baudrate": 9600}}
    assert ControllerCreate.model_validate(settings_body).settings == {"rtscts": True, "baudrate": 9600}


# --- unit vectors -------------------------------------------------------------------------------------------

finite = st.floats(allow_nan=False, allow_infinity=False)


def _exact_direction(vector: list[float]) -> list[float]:
    """The unit vector along ``vector`` from exact rational arithmetic (one rounding per component)."""
    largest = max(abs(Fraction(v)) for v in vector)
    scaled = [Fraction(v) / largest for v in vector]
    norm = math.sqrt(float(sum(s * s for s in scaled)))
    return [float(s) / norm for s in scaled]


@settings(max_examples=300, deadline=None)
@given(st.lists(finite, min_size=3, max_size=3).filter(lambda v: any(x != 0 for x in v)))
def test_unit_vector_is_a_true_unit_vector_along_any_finite_non_zero_input(vector: list[float]) -> None:
    unit = unit_vector(vector)
    assert math.fsum(u * u for u in unit) == pytest.approx(1.0, abs=1e-15)  # a few ulp
    assert unit == pytest.approx(_exact_direction(vector), abs=1e-15)


@pytest.mark.parametrize(
    ("vector", "expected"),
    [
        ([1e308, 1e308, 1e308], [3**-0.5] * 3),  # the squared norm overflows
        ([0.0, 0.0, -1.7e308], [0.0, 0.0, -1.0]),
        ([-1.7e308, 1.7e308, 0.0], [-(2**-0.5), 2**-0.5, 0.0]),
        ([5e-324, 0.0, 0.0], [1.0, 0.0, 0.0]),  # the squares underflow to zero
        ([1e-200, -1e-200, 0.0], [2**-0.5, -(2**-0.5), 0.0]),
    ],
)
def test_unit_vector_of_extreme_components(vector: list[float], expected: list[float]) -> None:
    assert unit_vector(vector) == pytest.approx(expected, abs=1e-15)


@pytest.mark.parametrize(
    "vector",
    [
        [0.0, 0.0, 0.0],
        [-0.0, 0.0, -0.0],
        [math.inf, 0, 0],
        [1, math.nan, 0],
        [math.nan, 1, 1],
        [1, 2],
        [1, 2, 3, 4],
    ],
)
def test_unit_vector_refuses_what_has_no_direction(vector: list[float]) -> None:
    with pytest.raises(ValueError):
        unit_vector(vector)
    with pytest.raises(ValidationError):  # without the models' allow_inf_nan=False too
        TypeAdapter(UnitVector3).validate_python(vector)


@pytest.mark.parametrize(
    "matrix",
    [
        [[math.nan, 0, 0], [0, 1, 0], [0, 0, 1]],
        [[1e200, 1e200, 0], [1e200, -1e200, 0], [0, 0, 1]],  # products overflow to inf - inf = NaN
        [[math.inf, 0, 0], [0, 1, 0], [0, 0, 1]],
        [[1, 0, 0], [0, 1, 0], [0, 0, math.nan]],
        [[1, 0, 0], [0, 1, 0], [0, 0, -1]],
    ],
)
def test_a_rotation_check_cannot_be_fooled_by_overflow_or_nan(matrix: list[list[float]]) -> None:
    with pytest.raises(ValidationError):
        TypeAdapter(RotationMatrix).validate_python(matrix)


# --- end to end ---------------------------------------------------------------------------------------------


def test_huge_facings_are_stored_as_unit_vectors_and_fixes_keep_working(
    client: TestClient, keys: Keys, room_c: dict[str, Any]
) -> None:
    """Paper C's LEDs face straight down; re-sending that facing as (0, 0, -1.7e308) changes nothing.

    Before the norm was scaled, such a facing was stored as (0, 0, -0) and every photodiode fix in the
    venue failed with a 500.
    """
    venue_id = room_c["venue"]["id"]
    truth = (1.0, 2.0, 0.75)
    samples = simulate_powers(
        np.array([truth]), paper_c_leds(), paper_c_receiver(), np.random.default_rng(3), snr_db=40.0
    )
    body = {
        "measurements": [
            {"led_id": led["id"], "power": float(p), "sigma": float(s)}
            for led, p, s in zip(room_c["leds"], samples.measured[0], samples.sigmas[0], strict=True)
        ]
    }
    url = f"/v1/venues/{venue_id}/fixes/pd"
    before = client.post(url, json=body, headers=keys.device)
    assert before.status_code == 200, before.text
    for led in room_c["leds"]:
        patched = client.patch(
            f"/v1/venues/{venue_id}/leds/{led['id']}", json={"facing": [0, 0, -1.7e308]}, headers=keys.admin
        )
        assert patched.status_code == 200, patched.text
        assert patched.json()["facing"] == [0.0, 0.0, -1.0]
    after = client.post(url, json=body, headers=keys.device)
    assert after.status_code == 200, after.text
    assert after.json()["position"] == before.json()["position"]

    tilted = client.patch(
        f"/v1/venues/{venue_id}/leds/{room_c['leds'][0]['id']}", json={"facing": [1e308, 1e308, -1e308]},
        headers=keys.admin,
    )  # fmt: skip
    assert tilted.json()["facing"] == pytest.approx([3**-0.5, 3**-0.5, -(3**-0.5)], abs=1e-15)
    assert client.post(url, json=body, headers=keys.device).status_code == 200


def test_free_text_keeps_its_tabs_and_line_breaks(client: TestClient, keys: Keys) -> None:
    description = "Ground floor.\n\tNorth wall:\r\n  four LEDs."
    body = {"name": "described", "description": description, "size_x_m": 3, "size_y_m": 3, "size_z_m": 3}
    created = client.post("/v1/venues", json=body, headers=keys.admin)
    assert created.status_code == 201, created.text
    assert (
        client.get(f"/v1/venues/{created.json()['id']}", headers=keys.viewer).json()["description"]
        == description
    )


@pytest.mark.parametrize("character", ["\x00", "\x1b", "\x7f"])
def test_a_refused_name_says_which_character_and_where(
    client: TestClient, keys: Keys, character: str
) -> None:
    body = {"name": f"lab{character}", "size_x_m": 3, "size_y_m": 3, "size_z_m": 3}
    problem = assert_problem(client.post("/v1/venues", json=body, headers=keys.admin), 422)
    [error] = problem["errors"]
    assert error["location"] == ["body", "name"]
    assert f"U+{ord(character):04X}" in error["message"] and "character 4" in error["message"]


def test_fields_a_schema_does_not_read_are_not_checked_for_text() -> None:
    """A fix pasted as a route's start keeps its other fields (dropped unread); an unknown field of a
    strict schema is refused as unknown, once, not also for its characters."""
    from app.api.schemas.navigation import RouteRequest

    fix = {"position": {"x_m": 1.0, "y_m": 2.0}, "device_id": "cart\x00", "leds": [{"beacon": "\x1b"}]}
    route = RouteRequest.model_validate({"from_fix": fix, "to": {"node": "a"}})
    assert route.from_fix is not None and route.from_fix.position == {"x_m": 1.0, "y_m": 2.0}
    with pytest.raises(ValidationError) as caught:
        VenueCreate.model_validate(
            {"name": "v", "size_x_m": 1, "size_y_m": 1, "size_z_m": 1, "x\x00": "\x00"}
        )
    assert [(e["type"], e["loc"]) for e in caught.value.errors()] == [("extra_forbidden", ("x\x00",))]


def _accepted(model: type[InputModel], body: dict[str, Any]) -> bool:
    try:
        model.model_validate(body)
    except ValidationError:
        return False
    return True


@pytest.mark.parametrize("model", [LedCreate, LedUpdate])
def test_the_published_led_schema_states_the_cross_field_rules(model: type[InputModel]) -> None:
    """For every mix of the fields the LED's cross-field rules speak of, the published JSON schema and
    the validator agree (Lambertian order xor half-power angle; a channel needs a controller)."""
    import itertools

    import jsonschema_rs

    schema = model.model_json_schema()
    base = {"x_m": 1, "y_m": 1, "z_m": 1, "diameter_m": 0.1, "beacon": {"scheme": "manchester", "value": 1}}
    if model is LedUpdate:
        base = {}
    choices = {"lambertian_order": 2.0, "half_power_angle_deg": 60.0, "channel": 1, "controller_id": 3}
    absent = object()
    for values in itertools.product([absent, None, "value"], repeat=len(choices)):
        body = dict(base)
        for (name, example), value in zip(choices.items(), values, strict=True):
            if value is not absent:
                body[name] = example if value == "value" else None
        if model is LedUpdate:
            body = {k: v for k, v in body.items() if v is not None or k in LedUpdate.NULLABLE}
        assert jsonschema_rs.is_valid(schema, body) == _accepted(model, body), body


@pytest.mark.parametrize("scheme", ["manchester", "manchester_ext", "tone"])
def test_the_published_beacon_schema_states_each_schemes_range(scheme: str) -> None:
    import jsonschema_rs

    from app.services.beacons import BEACON_VALUE_RANGE

    schema = Beacon.model_json_schema()
    low, high = BEACON_VALUE_RANGE[scheme]
    for value in (low - 1, low, high, high + 1, 0, 255, 256, 65535, 65536):
        body = {"scheme": scheme, "value": value}
        assert jsonschema_rs.is_valid(schema, body) == _accepted(Beacon, body), body


def test_the_published_facing_schema_refuses_the_zero_vector() -> None:
    import jsonschema_rs

    schema = LedCreate.model_json_schema()["properties"]["facing"]
    for facing in ([0, 0, 0], [0.0, -0.0, 0], [0, 0, -1], [1e-300, 0, 0], [0, 0], [1, 2, 3, 4]):
        assert jsonschema_rs.is_valid(schema, facing) == (len(facing) == 3 and any(facing)), facing
