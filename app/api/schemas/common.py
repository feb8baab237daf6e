"""Shared schema pieces: base models, pages, problems, text, vectors and rotations."""

from __future__ import annotations

import math
from collections.abc import Mapping
from functools import cache
from typing import Annotated, Any, ClassVar, Generic, Literal, Self, TypeVar, get_args

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import InitErrorDetails, PydanticCustomError

from app.persistence.base import MAX_RECORD_ID
from app.persistence.queries import ResultPage
from app.services.text_rules import FREE_TEXT_PATTERN, LINE_PATTERN, character_problem

T = TypeVar("T")

#: the largest id (and seed) the API admits: 2**53 - 1, the I-JSON interoperable range (RFC 7493 §2.2),
#: so every JSON client — JavaScript's doubles and JSON-Schema tools included — reads ids exactly. The
#: columns hold 64 bits (``MAX_RECORD_ID``); larger numbers are refused with 422 before any query.
MAX_DB_ID = 2**53 - 1
assert MAX_DB_ID <= MAX_RECORD_ID


class FreeTextMarker:
    """Marks a text field as free (multi-line) text: it may hold tab, line feed and carriage return.

    Every other text in a request body is single-line (see :mod:`app.services.text_rules`).
    """

    def __repr__(self) -> str:
        return "FREE_TEXT"


#: put in a field's ``Annotated[str, …]`` to allow \t \n \r in it (``Description``)
FREE_TEXT = FreeTextMarker()


def require_visible(text: str) -> str:
    """Refuse text made only of spaces and invisible format characters (a zero-width space …).

    For names and keys, which must be told apart when listed; the empty string passes (lengths are
    the field's own rule).
    """
    if text and all(c.isspace() or c in _INVISIBLE for c in text):
        raise ValueError("must contain a visible character")
    return text


#: format characters that display as nothing: zero-width space/joiners, word joiner, BOM, soft hyphen
_INVISIBLE = frozenset("\u200b\u200c\u200d\u2060\ufeff\u00ad\u200e\u200f")
#: Unicode whitespace as ``str.isspace`` (and so ``str.strip``, which the input models apply) knows it
_WHITESPACE = "".join(chr(c) for c in range(0x110000) if chr(c).isspace())


def _visible_line_pattern() -> str:
    """JSON Schema ``pattern`` of :func:`require_visible` single-line text: the line rule plus at least one
    character that is neither whitespace nor invisible (no look-ahead, so every regex engine reads it)."""
    allowed = LINE_PATTERN.removeprefix("^").removesuffix("*$")  # "[^…]": a character a line may hold
    hidden = "".join(f"\\u{ord(c):04x}" for c in sorted(set(_WHITESPACE) | _INVISIBLE))
    visible = allowed[:-1] + hidden + "]"
    return f"^{allowed}*{visible}{allowed}*$"


#: what names and keys may be: one line with a visible character (published; enforced by the validators)
VISIBLE_LINE_PATTERN = _visible_line_pattern()

# --- field types shared by create and update schemas: each rule is written once ------------------------

#: a reference to a stored record by its id
RecordId = Annotated[int, Field(ge=1, le=MAX_DB_ID)]
#: the unique name of a venue, controller, camera profile or stereo rig
RecordName = Annotated[
    str,
    Field(min_length=1, max_length=200, json_schema_extra={"pattern": VISIBLE_LINE_PATTERN}),
    AfterValidator(require_visible),
]


class InputModel(BaseModel):
    """Base of request bodies: unknown fields, non-finite numbers and control characters are rejected.

    Every text anywhere in a body (strings, and the keys and strings inside free-form objects such as a
    controller's ``settings``) is checked against :mod:`app.services.text_rules` as received, before
    whitespace is stripped: single-line text refuses every control character, free text (a field
    annotated with :data:`FREE_TEXT`) allows tab, line feed and carriage return. A boolean where a
    number belongs (``"size_x_m": true``) is refused too, where pydantic would read it as 1, and so is a
    number where a flag belongs (``"apply": 0``). These checks are this one validator, inherited by every
    request schema.
    """

    model_config = ConfigDict(
        extra="forbid",
        allow_inf_nan=False,
        str_strip_whitespace=True,
        json_schema_extra=lambda schema, model: _publish_rules(schema, model),
    )

    @classmethod
    def publish_rules(cls, schema: dict[str, Any]) -> None:
        """Add to the model's JSON schema what its validators enforce beyond the field types.

        Override in a request schema with a cross-field rule that JSON Schema can state (a beacon's
        value range per scheme); the text rule is published for every model already.
        """

    @model_validator(mode="before")
    @classmethod
    def _no_control_characters_nor_booleans_for_numbers(cls, data: Any) -> Any:
        # One call per object, not per field: a map of 10 000 LEDs holds 180 000 values, mostly numbers.
        if not isinstance(data, Mapping):
            return data
        rules = field_rules(cls)
        refused = []
        for key in flag_fields(cls).intersection(data):
            # a number where a flag belongs (``"apply": 0``) is refused, where pydantic would read it as false
            if type(data[key]) in (int, float):
                error = PydanticCustomError("number_for_boolean", "must be true or false, not a number")
                refused.append(InitErrorDetails(type=error, loc=(key,), input=data[key]))
        for key, value in data.items():
            kind = type(value)
            if kind is float or kind is int or value is None:
                continue
            if kind is list and _NUMBERS.issuperset(map(type, value)):
                continue  # a vector, or a stream of samples: no text and no booleans in it
            rule = rules.get(key)
            if rule is None:
                continue  # not a field: refused as unknown (extra="forbid") or dropped unread ("ignore")
            if rule == "number" and (kind is bool or (kind is list and _holds_boolean(value))):
                error = PydanticCustomError("boolean_for_number", "must be a number, not true or false")
                refused.append(InitErrorDetails(type=error, loc=(key,), input=value))
                continue
            if kind is bool or rule == "nested":
                continue  # a nested input model checks itself, and then names the exact field
            problem = _text_problem(value, multiline=rule == "free")
            if problem is not None:
                error = PydanticCustomError("forbidden_character", "{problem}", {"problem": problem})
                refused.append(InitErrorDetails(type=error, loc=(key,), input=value))
        if refused:
            raise ValidationError.from_exception_data(cls.__name__, refused)
        return data


#: value types that hold no text (compared by exact type: the check runs on every value of a body)
_SCALARS = frozenset({int, float, bool, type(None)})
#: value types that are numbers (or nothing), without booleans
_NUMBERS = frozenset({int, float, type(None)})

#: how the raw value under a body key is checked: as single-line text, as free text, as numbers (text
#: and booleans refused), or not at all because it holds input models that check themselves
FieldRule = Literal["line", "free", "number", "nested"]


def _holds_boolean(value: list[Any]) -> bool:
    """True when a (nested) list of numbers holds a boolean: ``[true, 0, 0]``."""
    return any(type(v) is bool or (type(v) is list and _holds_boolean(v)) for v in value)


def _text_problem(value: Any, *, multiline: bool, where: str = "") -> str | None:
    """Why ``value`` (a string, or any JSON value holding strings) is refused, or None.

    ``where`` locates ``value`` inside the field (``['a'][2]``) for the message.
    """
    if type(value) in _SCALARS:
        return None
    if isinstance(value, str):
        problem = character_problem(value, multiline=multiline)
        return None if problem is None else f"{where} {problem}".lstrip()
    if isinstance(value, list | tuple):
        for index, item in enumerate(value):
            if type(item) in _SCALARS:
                continue  # a vector or a matrix row: checked without a call per number
            if (problem := _text_problem(item, multiline=multiline, where=f"{where}[{index}]")) is not None:
                return problem
    elif isinstance(value, Mapping):
        for key, item in value.items():
            if isinstance(key, str) and (problem := character_problem(key)) is not None:
                return f"{where} key {problem}".lstrip()
            if (problem := _text_problem(item, multiline=False, where=f"{where}[{key!r}]")) is not None:
                return problem
    return None


@cache
def field_rules(model: type[BaseModel]) -> dict[str, FieldRule]:
    """How the raw value under each body key of ``model`` is checked (see :data:`FieldRule`).

    Keyed by the name a body uses (the field's alias when it has one, e.g. a route's ``from``, and its
    name). A field holding input models (``beacon``, ``leds``, ``nodes``) is left to them, so an error
    names the exact nested field (``leds.3.label``) rather than the whole list. A field is numeric when
    the only types in its annotation are ``int``, ``float``, lists of them and ``None``.
    """
    rules: dict[str, FieldRule] = {}
    for name, field in model.model_fields.items():
        parts = _annotation_parts((field.annotation, *field.metadata))
        leaf_types = {p for p in parts if isinstance(p, type) and not get_args(p)}
        rule: FieldRule = "line"
        if any(issubclass(t, InputModel) for t in leaf_types):
            rule = "nested"
        elif any(isinstance(p, FreeTextMarker) for p in parts):
            rule = "free"
        elif leaf_types & {int, float} and leaf_types <= {int, float, list, type(None)}:
            rule = "number"
        for key in {name, field.alias or name, field.validation_alias or name}:
            if isinstance(key, str):
                rules[key] = rule
    return rules


@cache
def flag_fields(model: type[BaseModel]) -> frozenset[str]:
    """The body keys of ``model`` whose fields hold only a boolean (or None): numbers are refused there."""
    keys: set[str] = set()
    for name, field in model.model_fields.items():
        parts = _annotation_parts((field.annotation, *field.metadata))
        leaf_types = {p for p in parts if isinstance(p, type) and not get_args(p)}
        if bool in leaf_types and leaf_types <= {bool, type(None)}:
            keys.update(k for k in {name, field.alias or name} if isinstance(k, str))
    return frozenset(keys)


def _publish_rules(schema: dict[str, Any], model: type[BaseModel]) -> None:
    _publish_text_rules(schema, model)
    if issubclass(model, InputModel):
        model.publish_rules(schema)


def _publish_text_rules(schema: dict[str, Any], model: type[BaseModel]) -> None:
    """Put the text rule into the model's JSON schema: a ``pattern`` on each of its text fields.

    So the OpenAPI document states what the validator above enforces (a client, or a contract test,
    that sends a control character in a name is told so by the schema). Strings with an ``enum``,
    ``const`` or ``format`` are left alone (they cannot hold such characters), as are nested models
    (``$ref``: they publish their own); an object's keys get ``propertyNames``.
    """
    rules = field_rules(model)
    for name, prop in schema.get("properties", {}).items():
        rule = rules.get(name, "line")
        if rule in ("line", "free"):
            _add_pattern(prop, FREE_TEXT_PATTERN if rule == "free" else LINE_PATTERN)


def _add_pattern(node: Any, pattern: str) -> None:
    if not isinstance(node, dict):
        return
    if node.get("type") == "string" and not {"enum", "const", "format", "pattern"} & node.keys():
        node["pattern"] = pattern
    if node.get("type") == "object" and node.get("additionalProperties") is not False:
        node.setdefault("propertyNames", {"pattern": LINE_PATTERN})
    for key in ("anyOf", "oneOf", "allOf", "prefixItems"):
        for child in node.get(key, []):
            _add_pattern(child, pattern)
    for key in ("items", "additionalProperties"):
        _add_pattern(node.get(key), LINE_PATTERN)


def _annotation_parts(items: tuple[Any, ...]) -> list[Any]:
    """Every type and ``Annotated`` metadata object inside the given annotations, recursively."""
    parts: list[Any] = []
    stack = list(items)
    while stack:
        item = stack.pop()
        parts.append(item)
        stack.extend(get_args(item))
    return parts


class UpdateModel(InputModel):
    """Base of PATCH bodies: a field left out keeps its value; only ``NULLABLE`` fields may be set to null.

    Each field is ``<the create schema's field type> | None = None``, the type shared with the create
    schema (e.g. ``Diameter``), so a field rule is written once; ``tests/api/test_schemas.py`` checks
    that every update schema has the fields and rules of its create schema.
    """

    NULLABLE: ClassVar[frozenset[str]] = frozenset()

    @model_validator(mode="before")
    @classmethod
    def _no_null_for_required(cls, data: Any) -> Any:
        if isinstance(data, dict):
            nulled = sorted(
                k for k, v in data.items() if v is None and k in cls.model_fields and k not in cls.NULLABLE
            )
            if nulled:
                raise ValueError(f"{', '.join(nulled)} may be left out but not set to null")
        return data


class ReadModel(BaseModel):
    """Base of responses: built from ORM objects."""

    model_config = ConfigDict(from_attributes=True)


class Page(ReadModel, Generic[T]):
    items: list[T]
    total: int = Field(description="Number of items matching, over all pages.")
    limit: int
    offset: int

    @classmethod
    def of(cls, result: ResultPage[Any]) -> Self:
        """The page a list service returned, its rows read into the item schema (``Page[VenueRead].of``)."""
        return cls(items=result.items, total=result.total, limit=result.limit, offset=result.offset)


class Problem(BaseModel):
    """RFC 9457 problem details (``application/problem+json``)."""

    model_config = ConfigDict(extra="allow")

    type: str = Field(description="URI naming the problem type.")
    title: str
    status: int
    detail: str
    instance: str | None = None
    request_id: str | None = None
    errors: list[dict[str, object]] | None = Field(
        None, description="For validation problems: each field that failed and why."
    )


#: how far a rotation's rows may be from orthonormal (dot products off by at most this)
ROTATION_TOLERANCE = 1e-4


def _check_rotation(matrix: list[list[float]]) -> list[list[float]]:
    """A proper rotation: orthonormal rows and determinant +1 (tolerance :data:`ROTATION_TOLERANCE`).

    Entries are checked to be at most 1 + tolerance in size first (every entry of a rotation is), so the
    products below cannot overflow; each comparison is written to fail on NaN.
    """
    if len(matrix) != 3 or any(len(row) != 3 for row in matrix):
        raise ValueError("must be a 3x3 matrix given as three rows of three numbers")
    if not all(abs(v) <= 1.0 + ROTATION_TOLERANCE for row in matrix for v in row):
        raise ValueError("must be a rotation matrix (every entry within [-1, 1])")
    for i in range(3):
        for j in range(3):
            dot = sum(matrix[i][k] * matrix[j][k] for k in range(3))
            if not abs(dot - (1.0 if i == j else 0.0)) <= ROTATION_TOLERANCE:
                raise ValueError(
                    f"must be a rotation matrix (rows orthonormal within {ROTATION_TOLERANCE:g})"
                )
    (a, b, c), (d, e, f), (g, h, i_) = matrix
    det = a * (e * i_ - f * h) - b * (d * i_ - f * g) + c * (d * h - e * g)
    if not det > 0:
        raise ValueError("must be a proper rotation (determinant +1), not a reflection")
    return [[float(v) for v in row] for row in matrix]


def unit_vector(vector: list[float]) -> list[float]:
    """The unit vector along ``vector``, computed without overflow or underflow.

    Parameters
    ----------
    vector
        Three finite components in any unit; only the direction is kept.

    Returns
    -------
    list of float
        ``vector / |vector|``, of norm 1 to within rounding, for any finite non-zero input: the
        components are first divided by the largest magnitude among them, so ``[1e308, 1e308, 1e308]``
        (whose squared norm overflows) and ``[1e-320, 0, 0]`` (whose squares underflow to 0) both work.

    Raises
    ------
    ValueError
        For a vector that is not three components, has a non-finite component, or is zero.
    """
    if len(vector) != 3:
        raise ValueError("must have three components")
    x, y, z = vector
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise ValueError("components must be finite numbers")
    largest = max(abs(x), abs(y), abs(z))
    if largest == 0.0:
        raise ValueError("must not be the zero vector")
    x, y, z = x / largest, y / largest, z / largest  # the largest is now ±1: the norm is within [1, √3]
    norm = math.hypot(x, y, z)
    return [x / norm, y / norm, z / norm]


RotationMatrix = Annotated[list[list[float]], AfterValidator(_check_rotation)]
#: a direction; any finite non-zero vector is accepted and stored as its unit vector
UnitVector3 = Annotated[
    list[float],
    Field(min_length=3, max_length=3, json_schema_extra={"not": {"items": {"const": 0}}}),
    AfterValidator(unit_vector),
]
Vector3 = Annotated[list[float], Field(min_length=3, max_length=3)]
