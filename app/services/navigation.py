"""Path graphs (stored per venue, versioned with its LED map) and route planning on them."""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from threading import Lock
from typing import Any, Literal

from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from app.algorithms.navigation import (
    Edge,
    GraphIndex,
    PathGraph,
    Route,
    grid_graph,
    grid_lines_from_leds,
    plan_graph,
    plan_grid,
    validate_graph,
)
from app.algorithms.venue import VenueSnapshot
from app.errors import InvalidInput, NotFound
from app.persistence import models
from app.persistence.queries import not_found
from app.services.snapshots import VenueSnapshotCache
from app.services.venues import (
    BOX_TOLERANCE_M,
    IfMatch,
    bump_map_version,
    locked_map,
    read_one_version,
)

Planner = Literal["graph", "grid"]


@dataclass(frozen=True)
class StoredGraph:
    venue_id: int
    map_version: int
    source: str
    graph: PathGraph
    warnings: list[str]
    components: list[list[str]]
    #: identity of the stored row (id + creation time): ids can be reused after a delete, this pair is not
    revision: tuple[int, str] = (0, "")


def get_path_graph(session: Session, venue_id: int) -> StoredGraph:
    """The venue's path graph, read at one map version (404 if the venue has none)."""
    _, stored = read_one_version(session, venue_id, lambda venue: _stored_graph(session, venue))
    if stored is None:
        raise NotFound(
            f"venue {venue_id} has no path graph yet: PUT one, or POST …/paths/generate to build it from the LED grid"
        )
    return stored


def _stored_graph(session: Session, venue: models.Venue) -> StoredGraph | None:
    """The path graph stored now (rows read fresh, in three statements), or None."""
    fresh = {"populate_existing": True}
    row = session.scalar(
        select(models.PathGraph).where(models.PathGraph.venue_id == venue.id).execution_options(**fresh)
    )
    if row is None:
        return None
    nodes = session.scalars(
        select(models.PathNode).where(models.PathNode.graph_id == row.id).order_by(models.PathNode.id)
        .execution_options(**fresh)
    )  # fmt: skip
    edges = session.scalars(
        select(models.PathEdge).where(models.PathEdge.graph_id == row.id).order_by(models.PathEdge.id)
        .execution_options(**fresh)
    )  # fmt: skip
    graph = PathGraph(
        nodes={node.key: (node.x_m, node.y_m) for node in nodes},
        edges=tuple(Edge(edge.from_key, edge.to_key, edge.one_way) for edge in edges),
    )
    report = validate_graph(graph, size_x_m=venue.size_x_m, size_y_m=venue.size_y_m)
    return StoredGraph(venue.id, venue.map_version, row.source, graph, report.warnings, report.components,
                       (row.id, row.created_at.isoformat()))  # fmt: skip


def put_path_graph(
    session: Session,
    venue_id: int,
    nodes: Sequence[Mapping[str, Any]],
    edges: Sequence[Mapping[str, Any]],
    conditions: IfMatch = None,
    *,
    source: str = "uploaded",
) -> StoredGraph:
    """Validate and store a venue's path graph, replacing any previous one (bumps the map version)."""
    graph = _parse_graph(nodes, edges)
    with locked_map(session, venue_id, conditions) as venue:
        return _store_graph(session, venue, graph, source)


def generate_from_led_grid(session: Session, venue_id: int, conditions: IfMatch = None) -> StoredGraph:
    """Paper A's safe paths: the grid lines through the venue's LEDs, between the outer ones."""
    with locked_map(session, venue_id, conditions) as venue:
        xs, ys = _led_grid_lines(venue.id, _stored_led_positions(session, venue_id))
        return _store_graph(session, venue, grid_graph(xs, ys), "led_grid")


def _parse_graph(nodes: Sequence[Mapping[str, Any]], edges: Sequence[Mapping[str, Any]]) -> PathGraph:
    keys = [str(n["key"]) for n in nodes]
    if len(set(keys)) != len(keys):
        duplicates = sorted({k for k in keys if keys.count(k) > 1})
        raise InvalidInput(f"node keys must be unique; repeated: {', '.join(duplicates[:10])}")
    try:
        return PathGraph(
            nodes={str(n["key"]): (float(n["x_m"]), float(n["y_m"])) for n in nodes},
            edges=tuple(
                Edge(str(e["from_key"]), str(e["to_key"]), bool(e.get("one_way", False))) for e in edges
            ),
        )
    except ValueError as error:
        raise InvalidInput(f"bad path graph: {error}") from error


def _store_graph(session: Session, venue: models.Venue, graph: PathGraph, source: str) -> StoredGraph:
    """Check ``graph`` against the (locked) venue, replace its stored graph, bump the version, commit."""
    report = validate_graph(graph, size_x_m=venue.size_x_m, size_y_m=venue.size_y_m)
    if report.errors:
        raise InvalidInput(
            f"{len(report.errors)} problem(s) in the path graph: " + "; ".join(report.errors[:5]),
            errors=[{"message": m} for m in report.errors],
        )
    version = bump_map_version(session, venue)
    # nodes and edges go with their graph (ON DELETE CASCADE)
    session.execute(delete(models.PathGraph).where(models.PathGraph.venue_id == venue.id))
    row = models.PathGraph(venue_id=venue.id, source=source)
    row.nodes = [models.PathNode(key=k, x_m=x, y_m=y) for k, (x, y) in graph.nodes.items()]
    row.edges = [
        models.PathEdge(from_key=e.from_key, to_key=e.to_key, one_way=e.one_way) for e in graph.edges
    ]
    session.add(row)
    session.commit()
    return StoredGraph(venue.id, version, source, graph, report.warnings, report.components,
                       (row.id, row.created_at.isoformat()))  # fmt: skip


def _stored_led_positions(session: Session, venue_id: int) -> list[tuple[float, float]]:
    rows = session.execute(select(models.Led.x_m, models.Led.y_m).where(models.Led.venue_id == venue_id))
    return [(x, y) for x, y in rows]


def _led_grid_lines(
    venue_id: int, positions: Sequence[tuple[float, float]]
) -> tuple[list[float], list[float]]:
    if len(positions) < 4:
        raise InvalidInput(f"venue {venue_id} has {len(positions)} LED(s); a grid needs at least 2 × 2")
    try:
        xs, ys = grid_lines_from_leds(list(positions))
    except ValueError as error:
        raise InvalidInput(f"the LEDs of venue {venue_id} do not form a grid: {error}") from error
    return list(xs), list(ys)


# --- routes ----------------------------------------------------------------------------------------

#: (venue id, venue map_version, venue updated_at) -> the venue's validated graph and its index.
#: map_version changes with every graph write, updated_at with the venue's size; an entry whose venue was
#: deleted and whose id was reused (SQLite) is told apart by the stored graph's revision, checked on a miss.
_GRAPH_CACHE: OrderedDict[tuple[Any, ...], tuple[StoredGraph, GraphIndex]] = OrderedDict()
_GRAPH_CACHE_SIZE = 64
_GRAPH_LOCK = Lock()


def _indexed_graph(
    session: Session, venue: VenueSnapshot, stamp: tuple[Any, ...]
) -> tuple[StoredGraph, GraphIndex]:
    """The venue's stored graph and its GraphIndex: read, validated and indexed once per venue version."""
    key = (venue.id, *stamp)
    with _GRAPH_LOCK:
        cached = _GRAPH_CACHE.get(key)
        if cached is not None:
            _GRAPH_CACHE.move_to_end(key)
            return cached
    stored = get_path_graph(session, venue.id)
    try:
        index = GraphIndex(stored.graph, size_x_m=venue.size_x_m, size_y_m=venue.size_y_m)
    except ValueError as error:  # e.g. a graph stored before the venue changed
        raise InvalidInput(
            f"the stored path graph of venue {venue.id} is not usable: {error}; PUT a new one"
        ) from error
    if stored.map_version == venue.map_version:  # else a write came between the two reads: do not keep it
        with _GRAPH_LOCK:
            _GRAPH_CACHE[key] = (stored, index)
            while len(_GRAPH_CACHE) > _GRAPH_CACHE_SIZE:
                _GRAPH_CACHE.popitem(last=False)
    return stored, index


@dataclass(frozen=True)
class RouteTarget:
    led_id: int | None = None
    beacon: tuple[str, int] | None = None
    node: str | None = None
    point: tuple[float, float] | None = None


def plan_route(
    session: Session,
    venue_id: int,
    start_xy: tuple[float, float],
    target: RouteTarget,
    planner: Planner = "graph",
    *,
    snapshots: VenueSnapshotCache | None = None,
) -> tuple[Route, dict[str, Any]]:
    """Plan a route; returns the route and a description of the resolved target.

    The venue and its LEDs come from the worker's ``snapshots`` (no query while they are current), the
    graph from its cache per venue version.
    """
    cache = snapshots if snapshots is not None else VenueSnapshotCache()
    venue, stamp = cache.load_with_stamp(session, venue_id)
    if not _inside(venue, *start_xy):
        raise InvalidInput(
            f"the start ({start_xy[0]}, {start_xy[1]}) m lies outside venue {venue_id} "
            f"({venue.size_x_m} × {venue.size_y_m} m)"
        )
    target_xy, resolved = _resolve_target(venue, target)
    if planner == "grid":
        if target_xy is None:
            raise InvalidInput("the grid planner routes to LEDs or points, not to node keys")
        xs, ys = _led_grid_lines(venue.id, [(led.x_m, led.y_m) for led in venue.leds])
        route = plan_grid(
            start_xy, target_xy, xs, ys, size_x_m=venue.size_x_m, size_y_m=venue.size_y_m,
            y_axis_azimuth_deg=venue.y_axis_azimuth_deg,
        )  # fmt: skip
        return route, resolved
    stored, index = _indexed_graph(session, venue, stamp)
    goal: str | tuple[float, float] = target.node if target.node is not None else target_xy  # type: ignore[assignment]
    if target.node is not None and target.node not in stored.graph.nodes:
        raise NotFound(f"node {target.node!r} is not in the path graph of venue {venue_id}")
    route = plan_graph(index, start_xy, goal, y_axis_azimuth_deg=venue.y_axis_azimuth_deg)
    return route, resolved


def _inside(venue: VenueSnapshot, x_m: float, y_m: float) -> bool:
    """Whether (x, y) lies on the venue's floor (edges included): the rule of :func:`led_inside_venue`."""
    tol = BOX_TOLERANCE_M
    return -tol <= x_m <= venue.size_x_m + tol and -tol <= y_m <= venue.size_y_m + tol


def _resolve_target(
    venue: VenueSnapshot, target: RouteTarget
) -> tuple[tuple[float, float] | None, dict[str, Any]]:
    if target.led_id is not None:
        led = next((l for l in venue.leds if l.id == target.led_id), None)
        if led is None:
            raise not_found(models.Led, target.led_id, what="LED", venue_id=venue.id)
        return (led.x_m, led.y_m), {"kind": "led", "led_id": led.id, "x_m": led.x_m, "y_m": led.y_m}
    if target.beacon is not None:
        scheme, value = target.beacon
        found = next((l for l in venue.leds if (l.beacon_scheme, l.beacon_value) == (scheme, value)), None)
        if found is None:
            raise NotFound(f"no LED with beacon {scheme} {value} in venue {venue.id}")
        return (found.x_m, found.y_m), {"kind": "led", "led_id": found.id, "x_m": found.x_m, "y_m": found.y_m}
    if target.node is not None:
        return None, {"kind": "node", "node": target.node}
    assert target.point is not None
    x, y = target.point
    if not _inside(venue, x, y):
        raise InvalidInput(f"the target ({x}, {y}) m lies outside venue {venue.id}")
    return (x, y), {"kind": "point", "x_m": x, "y_m": y}
