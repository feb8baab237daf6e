"""The LED CSV codec: round trips and precise error reports."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.errors import InvalidInput
from app.persistence.models import Led
from app.services.led_csv import leds_to_csv, parse_led_csv

#: bidirectional embedding, override and isolate controls: refused in single-line text
BIDI_CONTROLS = "\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069"
HEADER = "label,x_m,y_m,z_m,diameter_m,beacon_value"
finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


@settings(max_examples=60, deadline=None)
@given(
    x=finite, y=finite, z=finite, beacon=st.integers(0, 255),
    label=st.text(alphabet=st.characters(blacklist_categories=("Cs", "Cc", "Zl", "Zp"),
                                         blacklist_characters=BIDI_CONTROLS), max_size=20),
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
    text = "x_m,y_m,z_m,diameter_m,beacon_value\n1,1,1,0.1,1\nx,1,1,0.1,2\n1,1,,0.1,3\n"
    with pytest.raises(InvalidInput) as caught:
        parse_led_csv(text, default_scheme="manchester")
    lines = [(e["line"], e["column"]) for e in caught.value.extra["errors"]]
    assert lines == [(3, "x_m"), (4, "z_m")]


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
    assert led_csv.REQUIRED == ("x_m", "y_m", "z_m")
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


@pytest.mark.parametrize("line_end", ["\n", "\r\n", "\r"], ids=["LF", "CRLF", "CR"])
def test_every_line_end_ends_a_line(line_end: str) -> None:
    text = line_end.join([HEADER, "A,1,1,2,0.1,4", "", "B,1,1,2,0.1,5", ""])
    parsed = parse_led_csv(text, default_scheme="manchester")
    assert [(line, fields["label"]) for line, fields in parsed] == [(2, "A"), (4, "B")]


def test_mixed_line_ends_and_a_bare_cr_after_the_header() -> None:
    text = HEADER + "\rA,1,1,2,0.1,4\r\nB,1,1,2,0.1,5\nC,1,1,2,0.1,6"
    parsed = parse_led_csv(text, default_scheme="manchester")
    assert [(line, fields["label"]) for line, fields in parsed] == [(2, "A"), (3, "B"), (4, "C")]


def test_a_bare_cr_inside_the_header_line_ends_it_and_is_reported_on_line_1() -> None:
    """The header is cut at the CR: its tail is a data line, and the header lacks required columns."""
    with pytest.raises(InvalidInput) as caught:
        parse_led_csv("label,x_m,y_m\r,z_m,diameter_m,beacon_value\n1,1,2,0.1,4\n", default_scheme="tone")
    assert caught.value.extra["errors"] == [{"line": 1, "message": "missing required column(s) z_m"}]


@pytest.mark.parametrize("character", ["\x00", "\x01", "\x1b", "\x1f", "\x7f", "\x85", "\u2028", "\u202e"])
@pytest.mark.parametrize("column", ["label", "x_m", "beacon_value"])
def test_a_control_character_in_any_cell_is_an_error_naming_line_and_column(
    character: str, column: str
) -> None:
    cells = {"label": "A", "x_m": "1", "y_m": "1", "z_m": "2", "diameter_m": "0.1", "beacon_value": "4"}
    cells[column] = cells[column][:1] + character + cells[column][1:]
    text = HEADER + "\n" + "B,1,1,2,0.1,5\n" + ",".join(cells.values()) + "\n"
    with pytest.raises(InvalidInput) as caught:
        parse_led_csv(text, default_scheme="manchester")
    [error] = caught.value.extra["errors"]
    assert (error["line"], error["column"]) == (3, column)
    assert f"U+{ord(character):04X}" in error["message"]


@pytest.mark.parametrize("character", ["\x00", "\x1f", "\x7f"])
def test_a_control_character_at_either_end_of_a_cell_is_not_stripped_away(character: str) -> None:
    with pytest.raises(InvalidInput, match=f"U\\+{ord(character):04X}"):
        parse_led_csv(f"{HEADER}\n{character}A,1,1,2,0.1,4\n", default_scheme="manchester")
    with pytest.raises(InvalidInput, match=f"U\\+{ord(character):04X}"):
        parse_led_csv(f"{HEADER}\nA,1,1,2,0.1,4{character}\n", default_scheme="manchester")


def test_spaces_and_tabs_around_a_cell_are_padding() -> None:
    [(_, fields)] = parse_led_csv(f"{HEADER}\n\tA , 1\t,1,2,0.1, 4\n", default_scheme="manchester")
    assert (fields["label"], fields["x_m"], fields["beacon"]["value"]) == ("A", 1.0, 4)


def test_a_quoted_cell_spanning_lines_is_refused_not_stored() -> None:
    with pytest.raises(InvalidInput) as caught:
        parse_led_csv(f'{HEADER}\r\n"two\r\nlines",1,1,2,0.1,4\r\n', default_scheme="manchester")
    [error] = caught.value.extra["errors"]
    assert error["column"] == "label" and "U+000D" in error["message"]


def test_a_control_character_in_a_column_name_is_refused_on_line_1() -> None:
    with pytest.raises(InvalidInput) as caught:
        parse_led_csv(HEADER.replace("x_m", "x_\x00m") + "\nA,1,1,2,0.1,4\n", default_scheme="manchester")
    [error] = caught.value.extra["errors"]
    assert error["line"] == 1 and "U+0000" in error["message"]


def test_an_unreadable_header_is_invalid_input_not_a_crash() -> None:
    """csv.Error while reading the header line (here a cell past the csv module's size limit)."""
    with pytest.raises(InvalidInput, match="line 1"):
        parse_led_csv('"' + "a" * 200_000 + '"\n1\n', default_scheme="manchester")


def test_a_photodiode_only_led_round_trips_with_empty_beacon_cells() -> None:
    led = Led(
        label="PD", x_m=1.5, y_m=0.5, z_m=4.0, diameter_m=None, facing_x=0.0, facing_y=0.0, facing_z=-1.0,
        beacon_scheme=None, beacon_value=None, tx_power_w=5.0, cdma_code_index=3, model_error_rel=0.025,
    )  # fmt: skip
    text = leds_to_csv([led])
    row = dict(zip(*(line.split(",") for line in text.strip().splitlines()), strict=True))
    assert (row["diameter_m"], row["beacon_scheme"], row["beacon_value"]) == ("", "", "")
    [(_, fields)] = parse_led_csv(text, default_scheme="tone")
    # both beacon cells empty: no beacon (the venue's default scheme is not applied to nothing)
    assert fields["beacon"] is None and "diameter_m" not in fields
    assert (fields["tx_power_w"], fields["cdma_code_index"], fields["model_error_rel"]) == (5.0, 3, 0.025)


def test_a_beacon_scheme_without_a_value_is_an_error() -> None:
    text = "x_m,y_m,z_m,beacon_scheme,beacon_value,tx_power_w\n1,1,2,tone,,5\n1,1,2,,,5\n"
    with pytest.raises(InvalidInput) as caught:
        parse_led_csv(text, default_scheme="manchester")
    [error] = caught.value.extra["errors"]
    assert (error["line"], error["column"]) == (2, "beacon_value") and "beacon_scheme" in error["message"]
