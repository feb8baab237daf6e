"""One source of truth for field rules: each PATCH schema is its create schema's fields, each optional.

Compared through the JSON schema pydantic generates, so a rule (bound, length, pattern, description)
that differs between create and update — or a field added to one only — fails here.
"""

from __future__ import annotations

from typing import Any

import pytest
from pydantic import BaseModel

from app.algorithms.beacons import manchester, tone, waveform
from app.api.schemas.cameras import CameraProfileCreate, CameraProfileUpdate, StereoRigCreate, StereoRigUpdate
from app.api.schemas.common import UpdateModel
from app.api.schemas.controllers import ControllerCreate, ControllerUpdate
from app.api.schemas.leds import Beacon, LedCreate, LedUpdate
from app.api.schemas.venues import VenueCreate, VenueUpdate
from app.persistence.models import LED_FIELD_COLUMNS
from app.services import beacons
from app.services.led_csv import COLUMNS

PAIRS = [
    (VenueCreate, VenueUpdate),
    (LedCreate, LedUpdate),
    (ControllerCreate, ControllerUpdate),
    (CameraProfileCreate, CameraProfileUpdate),
    (StereoRigCreate, StereoRigUpdate),
]


_NOT_RULES = ("title", "default", "examples")


def _rules(model: type[BaseModel]) -> dict[str, tuple[dict[str, Any], bool]]:
    """Each field's JSON-schema rules (without title, default, examples) and whether null is allowed."""
    rules = {}
    for name, prop in model.model_json_schema()["properties"].items():
        nullable = "anyOf" in prop and prop["anyOf"][-1] == {"type": "null"}
        if nullable:
            (prop,) = prop["anyOf"][:-1]
        rules[name] = ({k: v for k, v in prop.items() if k not in _NOT_RULES}, nullable)
    return rules


@pytest.mark.parametrize(("create", "update"), PAIRS, ids=lambda m: m.__name__)
def test_update_schema_has_the_create_schemas_fields_and_rules(
    create: type[BaseModel], update: type[UpdateModel]
) -> None:
    assert issubclass(update, UpdateModel)
    create_rules, update_rules = _rules(create), _rules(update)
    assert set(update_rules) == set(create_rules), "a field is missing from one of the two schemas"
    for name, (rule, _) in create_rules.items():
        update_rule, optional = update_rules[name]
        assert optional, f"{update.__name__}.{name} must be optional"
        assert update_rule == rule, f"{update.__name__}.{name} has other rules than {create.__name__}.{name}"
    assert update.NULLABLE <= set(update_rules)
    # what may be cleared with null in a PATCH is exactly what is optional on create
    assert update.NULLABLE == {name for name, (_, nullable) in create_rules.items() if nullable}


@pytest.mark.parametrize(("create", "update"), PAIRS, ids=lambda m: m.__name__)
def test_update_schema_fields_may_be_omitted_but_only_nullable_ones_nulled(
    create: type[BaseModel], update: type[UpdateModel]
) -> None:
    assert update.model_validate({}).model_dump(exclude_unset=True) == {}
    for name in update.model_fields:
        if name in update.NULLABLE:
            assert update.model_validate({name: None}).model_dump(exclude_unset=True) == {name: None}
        else:
            with pytest.raises(ValueError, match="may be left out but not set to null"):
                update.model_validate({name: None})


def test_led_schema_fields_are_the_led_columns_and_the_csv_columns() -> None:
    """Adding a field to the LED model, its schema or the CSV without the other two fails here."""
    flattened = set()
    for name in LedCreate.model_fields:
        if name == "beacon":
            flattened |= {"beacon_scheme", "beacon_value"}
        elif name == "facing":
            flattened |= {"facing_x", "facing_y", "facing_z"}
        else:
            flattened.add(name)
    assert flattened == set(LED_FIELD_COLUMNS)
    assert COLUMNS == LED_FIELD_COLUMNS  # the CSV's columns, in the model's order


def test_beacon_ranges_come_from_the_beacon_code() -> None:
    assert beacons.BEACON_VALUE_RANGE == {
        "manchester": manchester.MANCHESTER_ID_RANGE,
        "manchester_ext": manchester.MANCHESTER_EXT_ID_RANGE,
        "tone": tone.TONE_FREQUENCY_RANGE_HZ,
    }
    assert manchester.MANCHESTER_ID_RANGE == (0, 255)
    assert manchester.MANCHESTER_EXT_ID_RANGE == (0, manchester.extended_max_id())
    assert tuple(beacons.BEACON_VALUE_RANGE) == waveform.SCHEMES


@pytest.mark.parametrize("scheme", waveform.SCHEMES)
def test_every_accepted_beacon_has_a_waveform_and_the_next_value_is_refused(scheme: str) -> None:
    low, high = beacons.BEACON_VALUE_RANGE[scheme]
    for value in (low, high):
        Beacon(scheme=scheme, value=value)  # type: ignore[arg-type]
        assert waveform.waveform_for_beacon(scheme, value).n_slots >= 2
    for value in (low - 1, high + 1):
        with pytest.raises(ValueError):
            Beacon(scheme=scheme, value=value)  # type: ignore[arg-type]
    if scheme != "tone":  # the Manchester encoders refuse ids their format cannot carry
        with pytest.raises(ValueError):
            waveform.waveform_for_beacon(scheme, high + 1)


def test_a_number_where_a_flag_belongs_is_refused() -> None:
    """`"apply": 0` would read as false in pydantic's lax mode; a body that sends a number meant something else."""
    from pydantic import ValidationError as _ValidationError

    from app.api.schemas.pd_fixes import CalibrationRequest

    survey = [{"x_m": 1, "y_m": 1, "z_m": 0, "measurements": [{"beacon": {"scheme": "manchester", "value": 1},
                                                               "power": 1e-6}]}] * 3  # fmt: skip
    for value in (0, 1, 0.0):
        with pytest.raises(_ValidationError, match="must be true or false, not a number"):
            CalibrationRequest.model_validate({"survey": survey, "apply": value})
    assert CalibrationRequest.model_validate({"survey": survey, "apply": False}).apply is False
