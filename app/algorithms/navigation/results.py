"""Route and turn-by-turn step types shared by the navigation planners.

Coordinates are venue-frame metres on the floor plane (x, y); the venue frame is right-handed with z up
(:mod:`app.algorithms.geometry`). Headings are degrees **clockwise from the venue's +y axis seen from
above**, in [0, 360) — the service convention (``heading_deg`` everywhere else). Compass words
("head east") turn a venue heading into a compass bearing with the venue's ``y_axis_azimuth_deg`` (the
compass bearing of venue +y): bearing = (y_axis_azimuth_deg + heading_deg) mod 360.

A route that cannot be planned is a result, not an exception: ``success`` False, a human-readable
``reason``, no waypoints, ``length_m`` None.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from app.algorithms import geometry

Point = tuple[float, float]

#: legs shorter than this (m) are dropped when a route is assembled (float noise, not movement)
MIN_LEG_M = 1e-9

_COMPASS_8 = ("north", "north-east", "east", "south-east", "south", "south-west", "west", "north-west")


@dataclass(frozen=True)
class Step:
    """One instruction of a route: a straight leg, or the final arrival.

    Attributes
    ----------
    action : str
        "depart" (first leg), "straight", "slight_left", "left", "sharp_left", "slight_right", "right",
        "sharp_right", "u_turn" (the turn made *before* this leg), or "arrive" (last step, no leg).
    instruction : str
        Human-readable text, e.g. ``"turn left, head north 0.90 m"``.
    heading_deg : float or None
        Direction of the leg, degrees clockwise from venue +y, [0, 360); None for "arrive".
    distance_m : float
        Length of the leg in metres (0 for "arrive").
    turn_deg : float or None
        Signed heading change from the previous leg, degrees in (−180, 180], positive = clockwise seen
        from above = to the right; None for "depart" and "arrive".
    start_xy, end_xy : (float, float)
        Leg end points, venue metres (equal for "arrive").
    """

    action: str
    instruction: str
    heading_deg: float | None
    distance_m: float
    turn_deg: float | None
    start_xy: Point
    end_xy: Point


@dataclass(frozen=True)
class Route:
    """A planned route, or a reported failure.

    Attributes
    ----------
    success : bool
        False when no route exists (unreachable target, start outside the venue, …); see ``reason``.
    planner : str
        "paper_a_grid" (Paper A §5, :func:`plan_grid`) or "graph" (ours, :func:`plan_graph`).
    reason : str or None
        Why planning failed, or a caveat on a success; None otherwise.
    waypoints : tuple of (float, float)
        Start, every turn point, target — venue metres. Consecutive legs are straight segments. Empty on
        failure.
    length_m : float or None
        Sum of the leg lengths in metres (exactly ``sum(hypot(leg))`` of ``waypoints``); None on failure.
    steps : tuple of Step
        Turn-by-turn instructions, one per straight run plus a final "arrive"; empty on failure.
    join_distance_m : float or None
        Length of the first leg that brings the start onto the path network (0 when already on it).
    node_keys : tuple of str
        Graph nodes passed through, in order ("graph" planner only).
    """

    success: bool
    planner: str
    reason: str | None = None
    waypoints: tuple[Point, ...] = ()
    length_m: float | None = None
    steps: tuple[Step, ...] = ()
    join_distance_m: float | None = None
    node_keys: tuple[str, ...] = field(default_factory=tuple)

    def to_geojson(self, *, feature: bool = False) -> dict[str, Any] | None:
        """The route as a GeoJSON ``LineString`` in venue metres (not WGS 84), or None on failure.

        Parameters
        ----------
        feature : bool
            False (default): the bare geometry ``{"type": "LineString", "coordinates": [[x, y], …]}``.
            True: a ``Feature`` with that geometry and properties ``planner``, ``length_m``,
            ``crs`` = "venue-metres".

        Returns
        -------
        dict or None
            None when ``success`` is False. A zero-length route (start = target) repeats its only point
            so the LineString keeps the two positions RFC 7946 requires.
        """
        if not self.success or not self.waypoints:
            return None
        coords = [[float(x), float(y)] for x, y in self.waypoints]
        if len(coords) == 1:
            coords.append(list(coords[0]))
        geometry: dict[str, Any] = {"type": "LineString", "coordinates": coords}
        if not feature:
            return geometry
        return {
            "type": "Feature",
            "geometry": geometry,
            "properties": {"planner": self.planner, "length_m": self.length_m, "crs": "venue-metres"},
        }


def check_azimuth(y_axis_azimuth_deg: float) -> float:
    """Validate the compass bearing of venue +y (degrees); raises ValueError naming it."""
    v = y_axis_azimuth_deg
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"y_axis_azimuth_deg must be a finite number of degrees, got {y_axis_azimuth_deg!r}")
    return float(y_axis_azimuth_deg)


def failure(planner: str, reason: str) -> Route:
    """A failed route (no waypoints, no length)."""
    return Route(success=False, planner=planner, reason=reason)


def heading_deg(a: Point, b: Point) -> float:
    """Heading of the leg a → b, degrees clockwise from venue +y seen from above, [0, 360)."""
    return geometry.heading_of_direction_deg(b[0] - a[0], b[1] - a[1])


def compass_word(heading: float, y_axis_azimuth_deg: float = 0.0) -> str:
    """8-point compass word for a venue heading given the compass bearing of venue +y."""
    bearing = geometry.compass_from_venue_heading(heading, y_axis_azimuth_deg)
    return _COMPASS_8[int(((bearing + 22.5) % 360.0) // 45.0) % 8]


def _turn_action(turn: float) -> tuple[str, str]:
    """(action, words) for a signed heading change in degrees (positive = right)."""
    a = abs(turn)
    if a < 10.0:
        return "straight", "continue straight"
    if a >= 170.0:
        return "u_turn", "make a U-turn"
    side = "right" if turn > 0 else "left"
    if a < 45.0:
        return f"slight_{side}", f"bear {side}"
    if a < 135.0:
        return side, f"turn {side}"
    return f"sharp_{side}", f"turn sharp {side}"


def clean_waypoints(points: Sequence[Point]) -> tuple[Point, ...]:
    """Drop consecutive duplicates (legs shorter than :data:`MIN_LEG_M`)."""
    out: list[Point] = []
    for p in points:
        q = (float(p[0]), float(p[1]))
        if out and math.hypot(q[0] - out[-1][0], q[1] - out[-1][1]) < MIN_LEG_M:
            continue
        out.append(q)
    return tuple(out)


def route_length_m(waypoints: Sequence[Point]) -> float:
    """Sum of the straight legs between consecutive waypoints, metres."""
    return float(sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(waypoints)))


def build_steps(waypoints: Sequence[Point], y_axis_azimuth_deg: float = 0.0) -> tuple[Step, ...]:
    """Turn-by-turn steps for a polyline: one per straight run (collinear legs merged) plus "arrive".

    Parameters
    ----------
    waypoints : sequence of (float, float)
        Venue metres, consecutive points distinct.
    y_axis_azimuth_deg : float
        Compass bearing of venue +y (degrees clockwise from north), used only for the words.

    Returns
    -------
    tuple of Step
    """
    steps: list[Step] = []
    prev_heading: float | None = None
    i = 0
    n = len(waypoints)
    while i < n - 1:
        a = waypoints[i]
        h = heading_deg(a, waypoints[i + 1])
        j = i + 1
        # merge legs that continue in the same direction (within 1e-6°) into one instruction
        while j < n - 1 and abs(_wrap180(heading_deg(waypoints[j], waypoints[j + 1]) - h)) < 1e-6:
            j += 1
        b = waypoints[j]
        dist = route_length_m(waypoints[i : j + 1])
        head = f"head {compass_word(h, y_axis_azimuth_deg)} {dist:.2f} m"
        if prev_heading is None:
            steps.append(Step("depart", head, h, dist, None, a, b))
        else:
            turn = _wrap180(h - prev_heading)
            action, words = _turn_action(turn)
            steps.append(Step(action, f"{words}, {head}", h, dist, turn, a, b))
        prev_heading = h
        i = j
    if waypoints:
        end = waypoints[-1]
        steps.append(Step("arrive", "arrive at the target", None, 0.0, None, end, end))
    return tuple(steps)


def _wrap180(deg: float) -> float:
    """Wrap an angle to (−180, 180] degrees."""
    return geometry.angle_diff_deg(deg, 0.0)


def success_route(
    planner: str,
    waypoints: Sequence[Point],
    *,
    y_axis_azimuth_deg: float = 0.0,
    join_distance_m: float | None = None,
    node_keys: Sequence[str] = (),
    reason: str | None = None,
) -> Route:
    """Assemble a successful :class:`Route` from raw waypoints (duplicates dropped, length summed)."""
    wps = clean_waypoints(waypoints)
    return Route(
        success=True,
        planner=planner,
        reason=reason,
        waypoints=wps,
        length_m=route_length_m(wps),
        steps=build_steps(wps, y_axis_azimuth_deg),
        join_distance_m=join_distance_m,
        node_keys=tuple(node_keys),
    )
