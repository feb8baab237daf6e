"""Shared schema pieces: base models, pages, problems, vectors and rotations."""

from __future__ import annotations

import math
from typing import Annotated, Any, ClassVar, Generic, Self, TypeVar

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, model_validator

from app.persistence.queries import ResultPage

T = TypeVar("T")

#: ids are 64-bit database integers; larger numbers are refused (422) instead of overflowing the driver
MAX_DB_ID = 2**63 - 1

# --- field types shared by create and update schemas: each rule is written once ------------------------

#: a reference to a stored record by its id
RecordId = Annotated[int, Field(ge=1, le=MAX_DB_ID)]
#: the unique name of a venue, controller, camera profile or stereo rig
RecordName = Annotated[str, Field(min_length=1, max_length=200)]


class InputModel(BaseModel):
    """Base of request bodies: unknown fields and non-finite numbers are rejected."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, str_strip_whitespace=True)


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


def _check_rotation(matrix: list[list[float]]) -> list[list[float]]:
    """A proper rotation: orthonormal rows and determinant +1 (tolerance 1e-4)."""
    if len(matrix) != 3 or any(len(row) != 3 for row in matrix):
        raise ValueError("must be a 3x3 matrix given as three rows of three numbers")
    for i in range(3):
        for j in range(3):
            dot = sum(matrix[i][k] * matrix[j][k] for k in range(3))
            if abs(dot - (1.0 if i == j else 0.0)) > 1e-4:
                raise ValueError("must be a rotation matrix (rows orthonormal within 1e-4)")
    (a, b, c), (d, e, f), (g, h, i_) = matrix
    det = a * (e * i_ - f * h) - b * (d * i_ - f * g) + c * (d * h - e * g)
    if det < 0:
        raise ValueError("must be a proper rotation (determinant +1), not a reflection")
    return [[float(v) for v in row] for row in matrix]


def _check_unit_vector(vector: list[float]) -> list[float]:
    if len(vector) != 3:
        raise ValueError("must have three components")
    norm = math.sqrt(sum(v * v for v in vector))
    if norm < 1e-9:
        raise ValueError("must not be the zero vector")
    return [v / norm for v in vector]


RotationMatrix = Annotated[list[list[float]], AfterValidator(_check_rotation)]
UnitVector3 = Annotated[list[float], AfterValidator(_check_unit_vector)]
Vector3 = Annotated[list[float], Field(min_length=3, max_length=3)]
