"""A venue's safe paths and routes along them."""

from __future__ import annotations

import anyio.to_thread
from fastapi import APIRouter, Request, Response, status
from sqlalchemy.orm import Session

from app.api.auth_gate import keeps_map
from app.api.deps import AdminKey, DbId, SessionDep, ViewerKey
from app.api.http_semantics import ConditionsDep, add_head_routes, map_etag
from app.api.schemas.leds import beacon_key
from app.api.schemas.navigation import (
    PathEdgeIn,
    PathGraphPut,
    PathGraphRead,
    PathNodeIn,
    RouteRead,
    RouteRequest,
    RouteStep,
)
from app.services import navigation

router = APIRouter(prefix="/venues/{venue_id:id}", tags=["navigation"])


def _graph_read(stored: navigation.StoredGraph) -> PathGraphRead:
    return PathGraphRead(
        venue_id=stored.venue_id,
        map_version=stored.map_version,
        source=stored.source,
        nodes=[PathNodeIn(key=k, x_m=x, y_m=y) for k, (x, y) in stored.graph.nodes.items()],
        edges=[
            PathEdgeIn(from_key=e.from_key, to_key=e.to_key, one_way=e.one_way) for e in stored.graph.edges
        ],
        warnings=stored.warnings,
        components=stored.components,
    )


@router.get(
    "/paths",
    response_model=PathGraphRead,
    summary="Read the venue's path graph",
    description='ETag `"m<map_version>-json"` (the graph is versioned with the LED map).',
    responses={
        304: {"description": "Not modified (If-None-Match names the current ETag)"},
        412: {"description": "If-Match names no current ETag"},
    },
)
def get_paths(venue_id: DbId, session: SessionDep, _key: ViewerKey, conditions: ConditionsDep) -> Response:
    stored = navigation.get_path_graph(session, venue_id)
    etag = map_etag(stored.map_version)
    what = f"the path graph of venue {venue_id}"
    if conditions.not_modified(what=what, map_version=stored.map_version, representation="json"):
        return Response(status_code=status.HTTP_304_NOT_MODIFIED, headers={"ETag": etag})
    body = _graph_read(stored)
    return Response(body.model_dump_json(), media_type="application/json", headers={"ETag": etag})


@router.put(
    "/paths", response_model=PathGraphRead, summary="Upload the path graph (nodes + edges; If-Match optional)"
)
def put_paths(
    venue_id: DbId,
    body: PathGraphPut,
    session: SessionDep,
    _key: AdminKey,
    conditions: ConditionsDep,
    response: Response,
) -> PathGraphRead:
    stored = navigation.put_path_graph(
        session,
        venue_id,
        [n.model_dump() for n in body.nodes],
        [e.model_dump() for e in body.edges],
        conditions.for_write(),
    )
    response.headers["ETag"] = map_etag(stored.map_version)
    return _graph_read(stored)


@router.post(
    "/paths/generate",
    response_model=PathGraphRead,
    summary="Build the path graph from the LED grid (Paper A's safe paths)",
)
def generate_paths(
    venue_id: DbId, session: SessionDep, _key: AdminKey, conditions: ConditionsDep, response: Response
) -> PathGraphRead:
    stored = navigation.generate_from_led_grid(session, venue_id, conditions.for_write())
    response.headers["ETag"] = map_etag(stored.map_version)
    return _graph_read(stored)


@router.post(
    "/routes",
    response_model=RouteRead,
    summary="Route from a point or fix to an LED, node or point",
    description="An unreachable target is a 200 with success=false and the reason; a start outside the venue is 422.",
)
@keeps_map
async def plan_route(
    request: Request, venue_id: DbId, body: RouteRequest, session: SessionDep, _key: ViewerKey
) -> RouteRead:
    # async, with the planning handed to one worker thread: a sync endpoint costs a second thread hop
    return await anyio.to_thread.run_sync(_plan_route, request, venue_id, body, session)


def _plan_route(request: Request, venue_id: int, body: RouteRequest, session: Session) -> RouteRead:
    if body.start is not None:
        start = (body.start.x_m, body.start.y_m)
    else:
        assert body.from_fix is not None
        start = (body.from_fix.position["x_m"], body.from_fix.position["y_m"])
    target = navigation.RouteTarget(
        led_id=body.to.led_id,
        beacon=beacon_key(body.to.beacon),
        node=body.to.node,
        point=None if body.to.point is None else (body.to.point.x_m, body.to.point.y_m),
    )
    route, resolved = navigation.plan_route(
        session,
        venue_id,
        start,
        target,
        body.planner,
        snapshots=getattr(request.app.state, "snapshots", None),
    )
    return RouteRead(
        success=route.success,
        planner=route.planner,
        reason=route.reason,
        target=resolved,
        waypoints=[[x, y] for x, y in route.waypoints],
        length_m=route.length_m,
        join_distance_m=route.join_distance_m,
        steps=[
            RouteStep(
                action=s.action,
                instruction=s.instruction,
                heading_deg=s.heading_deg,
                distance_m=s.distance_m,
                turn_deg=s.turn_deg,
                start=list(s.start_xy),
                end=list(s.end_xy),
            )
            for s in route.steps
        ],
        geojson=route.to_geojson() if body.geojson else None,
    )


add_head_routes(router)
