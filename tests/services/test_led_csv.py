"""The LED CSV codec: round trips and precise error reports."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.errors import InvalidInput
from app.persistence.models import Led
from app.services.led_csv import leds_to_csv, parse_led_csv

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


@settings(max_examples=60, deadline=None)
@given(
    x=finite, y=finite, z=finite, beacon=st.integers(0, 255),
    label=st.text(alphabet=st.characters(blacklist_categories=("Cs", "Cc")), max_size=20),
    power=st.one_of(st.none(), st.floats(min_value=1e-3, max_value=100, allow_nan=False)),
)  # fmt: skip
def test_export_then_parse_gives_the_same_fields(x, y, z, beacon, label, power) -> None:
    led = Led(
        label=label, x_m=x, y_m=y, z_m=z, diameter_m=0.2, facing_x=0.0, facing_y=0.0, facing_z=-1.0,
        beacon_scheme="manchester", beacon_value=beacon, tx_power_w=power,
    )  # fmt: skip
    [(line, fields)] = parse_led_csv(leds_to_csv([led]), default_scheme="tone")
    assert line == 2
    assert (fields["x_m"], fields["y_m"], fields["z_m"]) == (x, y, z)  # repr() of a float round-trips exactly
    assert fields["beacon"] == {"scheme": "manchester", "value": beacon}
    assert fields.get("tx_power_w") == power
    assert fields.get("label", "") == label.strip()


def test_errors_name_every_bad_line() -> None:
    text = "x_m,y_m,z_m,diameter_m,beacon_value\n1,1,1,0.1,1\nx,1,1,0.1,2\n1,1,1,0.1,\n"
    with pytest.raises(InvalidInput) as caught:
        parse_led_csv(text, default_scheme="manchester")
    lines = [(e["line"], e["column"]) for e in caught.value.extra["errors"]]
    assert lines == [(3, "x_m"), (4, "beacon_value")]


def test_blank_lines_and_bom_are_tolerated() -> None:
    text = "\ufeffx_m,y_m,z_m,diameter_m,beacon_value\n\n1,1,1,0.1,1\n"
    assert len(parse_led_csv(text, default_scheme="manchester")) == 1


def test_columns_types_and_required_come_from_the_led_model() -> None:
    from app.persistence.models import LED_FIELD_COLUMNS
    from app.services import led_csv

    assert led_csv.COLUMNS == LED_FIELD_COLUMNS
    assert set(led_csv.FLOAT_COLUMNS) | set(led_csv.INT_COLUMNS) | set(led_csv.TEXT_COLUMNS) == set(
        LED_FIELD_COLUMNS
    )
    assert led_csv.INT_COLUMNS == ("beacon_value", "cdma_code_index", "controller_id", "channel")
    assert led_csv.REQUIRED == ("x_m", "y_m", "z_m", "diameter_m", "beacon_value")
    header = leds_to_csv([]).strip()
    assert header == ",".join(LED_FIELD_COLUMNS)


def test_a_partly_given_facing_keeps_the_model_defaults() -> None:
    text = "x_m,y_m,z_m,diameter_m,beacon_value,facing_x\n1,1,1,0.1,1,0.5\n"
    [(_, fields)] = parse_led_csv(text, default_scheme="manchester")
    assert fields["facing"] == [0.5, 0.0, -1.0]


def test_reading_stops_at_the_row_limit() -> None:
    rows = "".join(f"1,1,1,0.1,{i}\n" for i in range(4))
    text = "x_m,y_m,z_m,diameter_m,beacon_value\n" + rows
    assert len(parse_led_csv(text, default_scheme="manchester", max_rows=4)) == 4
    with pytest.raises(InvalidInput, match="more than 3 LEDs, the most venue 7 may hold") as caught:
        parse_led_csv(text, default_scheme="manchester", max_rows=3, venue_id=7)
    assert caught.value.extra["max_leds_per_venue"] == 3
