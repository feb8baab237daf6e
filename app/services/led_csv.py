"""LED maps as CSV: one LED per line, a header naming the columns.

The columns are the LED model's fields, in its order
(:data:`app.persistence.models.LED_FIELD_COLUMNS`; header required, order free; empty cell = not
given)::

    label,x_m,y_m,z_m,diameter_m,beacon_scheme,beacon_value,facing_x,facing_y,facing_z,
    tx_power_w,lambertian_order,half_power_angle_deg,calibrated_gain,calibrated_order,
    cdma_code_index,model_error_rel,controller_id,channel

Required: the columns a new LED must give (x_m, y_m, z_m). An empty ``beacon_scheme`` next to a
``beacon_value`` is the venue's default scheme; both empty (or both columns left out) is an LED without a
camera beacon, which then needs a photodiode parameter (checked with the LED's other rules); a scheme
without a value is an error. An empty ``diameter_m`` is an unknown lampshade. ``facing_*`` default to
(0, 0, -1).
Each cell is read as its column's type (float, int or text), also taken from the model. Spaces and
tabs around a cell are padding; inside a cell (or a column name) a control character, line break or
bidirectional control is an error naming its line and column (:mod:`app.services.text_rules`). Lines
may end in LF, CR LF or a bare CR.
"""

from __future__ import annotations

import csv
import io
import math
import re
from collections.abc import Sequence
from typing import Any

from app.errors import InvalidInput
from app.persistence.models import (
    LED_FIELD_COLUMNS,
    Led,
    led_column_default,
    led_column_required,
    led_column_type,
)
from app.services.leds import check_map_size
from app.services.text_rules import character_problem

COLUMNS = LED_FIELD_COLUMNS
FLOAT_COLUMNS = tuple(c for c in COLUMNS if led_column_type(c) is float)
INT_COLUMNS = tuple(c for c in COLUMNS if led_column_type(c) is int)
TEXT_COLUMNS = tuple(c for c in COLUMNS if led_column_type(c) is str)
#: the columns every line must fill (the model's non-null columns without a default); an empty
#: ``beacon_scheme`` is filled from the venue when ``beacon_value`` is given
REQUIRED = tuple(c for c in COLUMNS if led_column_required(c))
#: the nested API fields that the CSV spreads over several columns (``beacon_*``, ``facing_*``)
NESTED_PREFIXES = ("beacon_", "facing_")
FACING_COLUMNS = tuple(c for c in COLUMNS if c.startswith("facing_"))
#: a line end as the csv reader knows them: CR LF, LF or a bare CR
_LINE_END = re.compile(r"\r\n|\r|\n")
#: what may pad a cell (or a column name) and is not part of it: spaces and tabs
_PADDING = " \t"


def parse_led_csv(
    text: str, *, default_scheme: str, max_rows: int | None = None, venue_id: int | None = None
) -> list[tuple[int, dict[str, Any]]]:
    """Parse CSV text into ``(line number, LED fields)`` pairs, fields in the API's shape.

    The fields use the JSON layout (nested ``beacon``, ``facing`` list) so one validator serves both.
    ``max_rows``: the venue's LED limit; parsing stops with a 422 as soon as the CSV holds more.

    Raises
    ------
    InvalidInput
        With ``errors`` listing each bad line and column, so a user can fix them all at once.
    """
    text = text.removeprefix("\ufeff")
    if not text.strip():
        raise InvalidInput("the CSV body is empty; expected a header line and one line per LED")
    # Only the delimiter is guessed (from the header line); quoting stays standard RFC 4180, since
    # csv.Sniffer's quoting guesses mangle cells such as a lone '"'. newline="" hands the reader the
    # line ends as they are, so LF, CR LF and a bare CR all end a line (and may sit in a quoted cell).
    header_line = _LINE_END.split(text, maxsplit=1)[0]
    delimiter = max(",;\t", key=header_line.count)
    reader = csv.DictReader(io.StringIO(text, newline=""), dialect=csv.excel, delimiter=delimiter)
    try:
        raw_header = list(reader.fieldnames or [])
    except csv.Error as error:
        raise InvalidInput(f"unreadable CSV header (line 1): {error}",
                           errors=[{"line": 1, "message": str(error)}]) from error  # fmt: skip
    bad_names = [(h, p) for h in raw_header if (p := character_problem(h.strip(_PADDING))) is not None]
    if bad_names:
        raise InvalidInput(
            f"bad CSV header: column name {bad_names[0][0]!r} {bad_names[0][1]}",
            errors=[{"line": 1, "message": f"column name {h!r} {problem}"} for h, problem in bad_names],
        )
    header = [h.strip() for h in raw_header]
    repeated = sorted({h for h in header if header.count(h) > 1})
    if repeated:
        raise InvalidInput(f"bad CSV header: column(s) {', '.join(map(repr, repeated))} appear more than once",
                           errors=[{"line": 1, "message": f"repeated column {h!r}"} for h in repeated])  # fmt: skip
    unknown = [h for h in header if h not in COLUMNS]
    missing = [c for c in REQUIRED if c not in header]
    if unknown or missing:
        parts = []
        if unknown:
            parts.append(f"unknown column(s) {', '.join(map(repr, unknown))}")
        if missing:
            parts.append(f"missing required column(s) {', '.join(missing)}")
        raise InvalidInput(
            f"bad CSV header: {'; '.join(parts)}. Known columns: {', '.join(COLUMNS)}",
            errors=[{"line": 1, "message": p} for p in parts],
        )
    reader.fieldnames = header
    leds: list[tuple[int, dict[str, Any]]] = []
    errors: list[dict[str, Any]] = []
    try:
        for record in reader:
            line = reader.line_num
            if None in record:  # more cells than header columns
                errors.append({"line": line, "message": "more cells than header columns"})
                continue
            if all((v or "").strip() == "" for v in record.values()):
                continue  # blank line
            led, line_errors = _parse_record(record, line, default_scheme)
            errors.extend(line_errors)
            if led is not None:
                if max_rows is not None and len(leds) >= max_rows:  # stop reading at the venue's limit
                    check_map_size(len(leds) + 1, max_rows, venue_id=venue_id, exact=False)
                leds.append((line, led))
    except csv.Error as error:
        raise InvalidInput(f"unreadable CSV near line {reader.line_num}: {error}") from error
    if errors:
        summary = "; ".join(f"line {e['line']}, {e.get('column', 'row')}: {e['message']}" for e in errors[:5])
        raise InvalidInput(f"{len(errors)} error(s) in the CSV: {summary}", errors=errors)
    return leds


def _parse_record(
    record: dict[str, str | None], line: int, default_scheme: str
) -> tuple[dict[str, Any] | None, list[dict[str, Any]]]:
    """One CSV line as LED fields in the API's shape, or None and the line's errors."""
    errors: list[dict[str, Any]] = []
    values: dict[str, Any] = {}
    for column, raw in record.items():
        if raw and (problem := character_problem(raw.strip(_PADDING))) is not None:
            errors.append({"line": line, "column": column, "message": problem})
            continue
        cell = (raw or "").strip()
        if cell == "":
            if column in REQUIRED:
                errors.append({"line": line, "column": column, "message": "required, but empty"})
            continue
        try:
            if "_" in cell and column not in TEXT_COLUMNS:  # Python accepts 1_000; a CSV reader should not
                raise ValueError
            if column in FLOAT_COLUMNS:
                number = float(cell)
                if not math.isfinite(number):
                    raise ValueError
                values[column] = number
            elif column in INT_COLUMNS:
                values[column] = int(cell)
            else:
                values[column] = cell
        except ValueError:
            kind = "a finite number" if column in FLOAT_COLUMNS else "an integer"
            errors.append({"line": line, "column": column, "message": f"{cell!r} is not {kind}"})
    if (
        "beacon_scheme" in values and (record.get("beacon_value") or "").strip() == ""
    ):  # empty, not unreadable
        message = "required with a beacon_scheme (leave both empty for an LED without a camera beacon)"
        errors.append({"line": line, "column": "beacon_value", "message": message})
    if errors:
        return None, errors
    led: dict[str, Any] = {k: v for k, v in values.items() if not k.startswith(NESTED_PREFIXES)}
    led["beacon"] = (
        None  # no camera beacon: a photodiode-only LED
        if "beacon_value" not in values
        else {"scheme": values.get("beacon_scheme", default_scheme), "value": values["beacon_value"]}
    )
    if any(c in values for c in FACING_COLUMNS):  # a partly given facing keeps the model's defaults
        led["facing"] = [values.get(c, led_column_default(c)) for c in FACING_COLUMNS]
    return led, []


def leds_to_csv(leds: Sequence[Led]) -> str:
    """Write LEDs as CSV with every column, in the order of :data:`COLUMNS`; round-trips with parse."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(COLUMNS)
    for led in leds:
        writer.writerow(["" if getattr(led, c) is None else _cell(getattr(led, c)) for c in COLUMNS])
    return out.getvalue()


def _cell(value: Any) -> str:
    return repr(value) if isinstance(value, float) else str(value)
