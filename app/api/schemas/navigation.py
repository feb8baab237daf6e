"""Path-graph and route schemas."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, model_validator

from app.api.schemas.common import VISIBLE_LINE_PATTERN, InputModel, RecordId, require_visible
from app.api.schemas.leds import Beacon

#: the client's name of a path node, unique within the venue's graph
NodeKey = Annotated[
    str,
    Field(min_length=1, max_length=100, json_schema_extra={"pattern": VISIBLE_LINE_PATTERN}),
    AfterValidator(require_visible),
]
#: a venue-frame floor coordinate (m)
FloorX = Annotated[float, Field(description="Venue-frame x (m).")]
FloorY = Annotated[float, Field(description="Venue-frame y (m).")]


class PathNodeIn(InputModel):
    key: NodeKey
    x_m: FloorX
    y_m: FloorY


class PathEdgeIn(InputModel):
    from_key: NodeKey
    to_key: NodeKey
    one_way: bool = Field(False, description="Travel only from from_key to to_key.")


class PathGraphPut(InputModel):
    nodes: list[PathNodeIn] = Field(max_length=100_000)
    edges: list[PathEdgeIn] = Field(max_length=200_000)


class PathGraphRead(BaseModel):
    venue_id: int
    map_version: int
    source: str = Field(description="'uploaded' or 'led_grid' (Paper A's safe paths).")
    nodes: list[PathNodeIn]
    edges: list[PathEdgeIn]
    warnings: list[str] = Field(description="E.g. disconnected parts, one-way traps.")
    components: list[list[str]] = Field(description="Node keys of each connected part.")


class XY(InputModel):
    x_m: FloorX
    y_m: FloorY


class FixPosition(InputModel):
    """Start from a fix as the fix endpoints return it (its position is used)."""

    model_config = ConfigDict(extra="ignore", allow_inf_nan=False)

    position: dict[str, float] = Field(json_schema_extra={"required": ["x_m", "y_m"]})

    @model_validator(mode="after")
    def _has_xy(self) -> FixPosition:
        if "x_m" not in self.position or "y_m" not in self.position:
            raise ValueError("the fix has no position (a no-fix cannot start a route)")
        return self


class RouteTargetIn(InputModel):
    """Exactly one of: an LED (by id or beacon), a node of the path graph, or a point."""

    led_id: RecordId | None = None
    beacon: Beacon | None = None
    node: NodeKey | None = None
    point: XY | None = None

    @model_validator(mode="after")
    def _exactly_one(self) -> RouteTargetIn:
        given = [k for k in ("led_id", "beacon", "node", "point") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError("give exactly one of led_id, beacon, node, point")
        return self


class RouteRequest(InputModel):
    start: XY | None = Field(None, alias="from", description="Start point (venue metres).")
    from_fix: FixPosition | None = Field(None, description="Or: a fix object; its position is the start.")
    to: RouteTargetIn
    planner: Literal["graph", "grid"] = Field(
        "graph", description="graph (ours, default: any network, shortest path) or grid (Paper A §5)."
    )
    geojson: bool = Field(False, description="Also return the route as a GeoJSON LineString (venue metres).")

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, populate_by_name=True)

    @model_validator(mode="after")
    def _one_start(self) -> RouteRequest:
        if (self.start is None) == (self.from_fix is None):
            raise ValueError("give exactly one of 'from' (a point) and 'from_fix' (a fix)")
        return self


class RouteStep(BaseModel):
    action: str
    instruction: str
    heading_deg: float | None = Field(description="Clockwise from venue +y.")
    distance_m: float
    turn_deg: float | None
    start: list[float]
    end: list[float]


class RouteRead(BaseModel):
    success: bool
    planner: str
    reason: str | None
    target: dict[str, Any]
    waypoints: list[list[float]] = Field(description="[x_m, y_m] pairs, start first.")
    length_m: float | None
    join_distance_m: float | None
    steps: list[RouteStep]
    geojson: dict[str, Any] | None = None
