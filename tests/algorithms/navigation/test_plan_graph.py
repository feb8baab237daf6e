"""Our graph planner: joins, one-way edges, failures, steps, GeoJSON, and properties against Paper A.

Tolerances: lengths are sums of a handful of float distances, compared with 1e-9 m (rounding is
~1e-15 m; 1e-9 m is also the planner's tie window, within which two joins count as equally near).
"""

from __future__ import annotations

import heapq
import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.algorithms.navigation import Edge, GraphIndex, PathGraph, grid_graph, plan_graph, plan_grid
from app.algorithms.navigation.results import MIN_LEG_M
from tests.helpers.navigation import (
    LED,
    XS,
    YS,
    distance_to_network,
    leg_sum,
    legs,
    segment_on_network,
)

GRID = grid_graph(XS, YS)
INDEX = GraphIndex(GRID, size_x_m=3.2, size_y_m=3.0)


def line(*keys_xy, one_way=False):
    """A chain of nodes joined in order."""
    nodes = dict(keys_xy)
    keys = list(nodes)
    return PathGraph(nodes, [Edge(a, b, one_way) for a, b in itertools.pairwise(keys)])


def test_worked_example_matches_paper_a():
    r = plan_graph(INDEX, (0.304, 2.478), LED[5])
    assert r.success and r.planner == "graph"
    assert r.waypoints == ((0.304, 2.478), (0.465, 2.478), (0.465, 1.578), (1.484, 1.578))
    assert r.length_m == pytest.approx(2.08, abs=1e-9)
    # a node key and the LED's point give the same route
    r2 = plan_graph(INDEX, (0.304, 2.478), "r2c2")
    assert r2.waypoints == r.waypoints and r2.node_keys == ("r2c1", "r2c2")


def test_turn_by_turn_steps_and_headings():
    r = plan_graph(INDEX, (0.304, 2.478), "r2c2")
    depart, turn1, turn2, arrive = r.steps
    assert (depart.action, depart.heading_deg) == ("depart", 90.0)  # +x is 90° clockwise from +y
    assert depart.distance_m == pytest.approx(0.161, abs=1e-9)
    assert (turn1.action, turn1.heading_deg, turn1.turn_deg) == ("right", 180.0, 90.0)
    assert (turn2.action, turn2.heading_deg, turn2.turn_deg) == ("left", 90.0, -90.0)
    assert arrive.action == "arrive" and arrive.end_xy == LED[5]
    assert depart.instruction == "head east 0.16 m"
    assert turn1.instruction == "turn right, head south 0.90 m"
    # compass words follow the venue's azimuth: with +y pointing south, +x points west
    r180 = plan_graph(INDEX, (0.304, 2.478), "r2c2", y_axis_azimuth_deg=180.0)
    assert r180.steps[0].instruction == "head west 0.16 m"
    assert r180.steps[0].heading_deg == 90.0  # headings stay venue headings


def test_straight_runs_through_nodes_are_one_leg():
    g = line(*[(f"n{i}", (1.0 + i, 1.0)) for i in range(6)])
    r = plan_graph(g, (1.0, 1.5), "n5")
    assert r.waypoints == ((1.0, 1.5), (1.0, 1.0), (6.0, 1.0))
    assert r.node_keys == tuple(f"n{i}" for i in range(6))
    assert [s.action for s in r.steps] == ["depart", "left", "arrive"]


def test_geojson():
    r = plan_graph(INDEX, (0.304, 2.478), "r2c2")
    assert r.to_geojson() == {"type": "LineString", "coordinates": [list(p) for p in r.waypoints]}
    f = r.to_geojson(feature=True)
    assert f["type"] == "Feature" and f["properties"]["length_m"] == r.length_m


def test_tied_joins_take_the_shorter_route():
    # (0.5, 0.5) is 0.5 m from four grid lines; to (2, 2) joining x = 1 or y = 1 costs 3.0 m, x = 0 or
    # y = 0 costs 4.0 m. Paper A's tie rule takes x = 0; ours keeps all tied joins and takes the best.
    xs = ys = (0.0, 1.0, 2.0)
    r = plan_graph(grid_graph(xs, ys), (0.5, 0.5), (2.0, 2.0))
    assert r.length_m == pytest.approx(3.0, abs=1e-9)
    assert plan_grid((0.5, 0.5), (2.0, 2.0), xs, ys).length_m == pytest.approx(4.0, abs=1e-9)


def test_target_point_off_the_network_gets_a_last_leg():
    r = plan_graph(INDEX, LED[1], (1.0, 1.0))
    assert r.waypoints[-1] == (1.0, 1.0)
    # joined at its nearest network point, (1.0, y1), 0.422 m away
    assert r.waypoints[-2] == pytest.approx((1.0, 0.578), abs=1e-12)
    assert r.length_m == pytest.approx((1.0 - 0.465) + 0.422, abs=1e-9)


def test_start_and_target_on_the_same_edge():
    g = line(("a", (0.0, 0.0)), ("b", (4.0, 0.0)))
    r = plan_graph(g, (1.0, 0.5), (3.0, 0.2))
    assert r.waypoints == ((1.0, 0.5), (1.0, 0.0), (3.0, 0.0), (3.0, 0.2))
    assert r.node_keys == ()


def test_one_way_edge_forwards_ok_backwards_unreachable():
    g = line(("a", (0.0, 0.0)), ("b", (1.0, 0.0)), ("c", (2.0, 0.0)), one_way=True)
    fwd = plan_graph(g, (0.2, 0.1), "c")
    assert fwd.success and fwd.length_m == pytest.approx(0.1 + 1.8, abs=1e-9)
    back = plan_graph(g, (1.8, 0.1), "a")
    assert not back.success and "unreachable" in back.reason and "one-way" in back.reason
    assert back.waypoints == () and back.length_m is None and back.to_geojson() is None
    # on the same one-way edge: forwards along it, never backwards
    assert plan_graph(g, (1.2, 0.0), (1.7, 0.0)).length_m == pytest.approx(0.5, abs=1e-9)
    assert not plan_graph(g, (1.7, 0.0), (1.2, 0.0)).success


def test_one_way_split_point_cannot_go_back_to_the_from_node():
    # start projects into the middle of one-way a → b; a is behind it, so only the long way round works
    nodes = {"a": (0.0, 0.0), "b": (2.0, 0.0), "c": (2.0, 2.0), "d": (0.0, 2.0)}
    edges = [Edge("a", "b", True), Edge("b", "c"), Edge("c", "d"), Edge("d", "a")]
    r = plan_graph(PathGraph(nodes, edges), (0.5, 0.1), "a")
    assert r.success and r.length_m == pytest.approx(0.1 + 1.5 + 2 + 2 + 2, abs=1e-9)
    assert r.node_keys == ("b", "c", "d", "a")


def test_disconnected_component_is_unreachable():
    nodes = {"a": (0.0, 0.0), "b": (1.0, 0.0), "c": (3.0, 3.0), "d": (4.0, 3.0)}
    g = PathGraph(nodes, [Edge("a", "b"), Edge("c", "d")])
    r = plan_graph(g, (0.5, 0.2), "d")
    assert not r.success and "unreachable" in r.reason
    # an isolated node cannot be reached either
    iso = PathGraph(nodes | {"z": (2.0, 2.0)}, [Edge("a", "b")])
    assert not plan_graph(iso, (0.5, 0.2), "z").success


def test_start_or_target_outside_the_venue_is_no_route():
    r = plan_graph(INDEX, (3.5, 1.0), "r2c2")
    assert not r.success and "start" in r.reason and "outside the venue" in r.reason
    r = plan_graph(INDEX, (1.0, 1.0), (1.0, -0.2))
    assert not r.success and "target" in r.reason


def test_max_join_distance():
    assert not plan_graph(INDEX, (0.0, 0.0), "r2c2", max_join_m=0.5).success  # 0.73 m from r1c1
    assert plan_graph(INDEX, (0.0, 0.0), "r2c2", max_join_m=1.0).success


def test_graph_without_edges_is_no_route():
    r = plan_graph(PathGraph({"a": (0.0, 0.0)}, []), (1.0, 1.0), "a")
    assert not r.success and "no edges" in r.reason


def test_start_equal_to_target():
    r = plan_graph(INDEX, LED[5], "r2c2")
    assert r.success and r.length_m == 0.0 and r.waypoints == (LED[5],)


@pytest.mark.parametrize(
    ("args", "name"),
    [
        ((INDEX, (math.inf, 0.0), "r1c1"), "start_xy"),
        ((INDEX, (0.0, 0.0), "nope"), "target"),
        ((INDEX, (0.0, 0.0), (1.0, 2.0, 3.0)), "target"),
        (("not a graph", (0.0, 0.0), "r1c1"), "graph"),
    ],
)
def test_malformed_input_raises(args, name):
    with pytest.raises(ValueError, match=name):
        plan_graph(*args)


def test_max_join_malformed():
    with pytest.raises(ValueError, match="max_join_m"):
        plan_graph(INDEX, (0.0, 0.0), "r1c1", max_join_m=-1.0)


def test_index_rejects_unusable_graphs():
    with pytest.raises(ValueError, match="dangling"):
        GraphIndex(PathGraph({"a": (0.0, 0.0)}, [Edge("a", "ghost")]))
    with pytest.raises(ValueError, match="outside the venue"):
        GraphIndex(GRID, size_x_m=2.0, size_y_m=3.0)


# --- properties -------------------------------------------------------------------------------------

starts = st.tuples(st.floats(0.0, 3.2), st.floats(0.0, 3.0))
leds = st.sampled_from(sorted(LED))


# derandomize: examples are a fixed function of the test (seeded, reproducible in CI)
@settings(max_examples=300, derandomize=True, deadline=None)
@given(start=starts, n=leds)
def test_property_on_paper_a_grid(start, n):
    r = plan_graph(INDEX, start, LED[n])
    g = plan_grid(start, LED[n], XS, YS)
    assert r.success and g.success
    assert r.waypoints[0] == start and r.waypoints[-1] == pytest.approx(LED[n], abs=1e-12)
    assert r.length_m == pytest.approx(leg_sum(r.waypoints), abs=1e-9)
    for a, b in legs(r.waypoints)[1:]:
        assert segment_on_network(GRID, a, b)
    # ours is never longer than Paper A's (1e-9 m: rounding, and the tie window)
    assert r.length_m <= g.length_m + 1e-9
    # the first leg is the shortest way onto the network
    assert r.join_distance_m == pytest.approx(distance_to_network(GRID, start), abs=1e-9)


def _reference_length(graph: PathGraph, start, target) -> float:
    """Independent check: split the nearest edges into explicit nodes, then a textbook Dijkstra."""
    if math.dist(start, target) < MIN_LEG_M:
        return 0.0  # the planner's convention: already there, no legs

    def split(p):
        best, out = math.inf, []
        for e in graph.edges:
            a, b = np.asarray(graph.nodes[e.from_key]), np.asarray(graph.nodes[e.to_key])
            d = b - a
            t = min(1.0, max(0.0, float(np.dot(np.asarray(p) - a, d) / np.dot(d, d))))
            q = a + t * d
            dist = float(np.hypot(*(np.asarray(p) - q)))
            if dist < best - 1e-9:
                best, out = dist, [(e, t, q)]
            elif dist <= best + 1e-9:
                out.append((e, t, q))
        return best, out

    adj: dict[str, list[tuple[str, float]]] = {k: [] for k in graph.nodes}
    pos = dict(graph.nodes)

    def arc(u, v):
        adj.setdefault(u, []).append((v, math.dist(pos[u], pos[v])))

    for e in graph.edges:
        arc(e.from_key, e.to_key)
        if not e.one_way:
            arc(e.to_key, e.from_key)
    ds, s_joins = split(start)
    dt, t_joins = split(target)
    for tag, joins in (("S", s_joins), ("T", t_joins)):
        for i, (e, _t, q) in enumerate(joins):
            k = f"{tag}{i}"
            pos[k] = tuple(q)
            arc(e.from_key, k)
            arc(k, e.to_key)
            if not e.one_way:
                arc(k, e.from_key)
                arc(e.to_key, k)
    # start and target on one edge: also straight along it (forwards on a one-way edge)
    for i, (es, ts, _) in enumerate(s_joins):
        for j, (et, tt, _) in enumerate(t_joins):
            if es == et and (not es.one_way or tt >= ts):
                arc(f"S{i}", f"T{j}")
    dist = {f"S{i}": ds for i in range(len(s_joins))}
    heap = [(d, k) for k, d in dist.items()]
    heapq.heapify(heap)
    while heap:
        d, u = heapq.heappop(heap)
        if d > dist.get(u, math.inf):
            continue
        for v, w in adj.get(u, []):
            if d + w < dist.get(v, math.inf):
                dist[v] = d + w
                heapq.heappush(heap, (d + w, v))
    return min((dist.get(f"T{j}", math.inf) + dt for j in range(len(t_joins))), default=math.inf)


@st.composite
def random_graphs(draw):
    """Random planar-ish graphs on a 6×6 lattice of candidate nodes (0.5 m apart, jittered)."""
    n = draw(st.integers(4, 12))
    cell = st.tuples(st.integers(0, 5), st.integers(0, 5))
    cells = draw(st.lists(cell, min_size=n, max_size=n, unique=True))
    jit = draw(st.lists(st.tuples(st.floats(-0.1, 0.1), st.floats(-0.1, 0.1)), min_size=n, max_size=n))
    nodes = {
        f"v{i}": (0.3 + 0.5 * cx + jx, 0.3 + 0.5 * cy + jy)
        for i, ((cx, cy), (jx, jy)) in enumerate(zip(cells, jit, strict=True))
    }
    pair = st.tuples(st.integers(0, n - 1), st.integers(0, n - 1))
    pairs = draw(st.lists(pair, min_size=1, max_size=2 * n))
    edges, seen = [], set()
    for a, b in pairs:
        if a == b or (a, b) in seen or (b, a) in seen:
            continue
        seen.add((a, b))
        edges.append(Edge(f"v{a}", f"v{b}", draw(st.booleans())))
    if not edges:
        edges.append(Edge("v0", "v1"))
    return PathGraph(nodes, edges)


@settings(max_examples=200, derandomize=True, deadline=None)
@given(graph=random_graphs(), start=starts, target=starts)
def test_property_random_graphs_match_reference(graph, start, target):
    r = plan_graph(graph, start, target)
    ref = _reference_length(graph, start, target)
    if not math.isfinite(ref):
        assert not r.success and r.reason
        return
    assert r.success
    assert r.length_m == pytest.approx(ref, abs=1e-9)
    # ends at the target (within MIN_LEG_M: a start that close to the target counts as arrived)
    assert r.waypoints[0] == start and math.dist(r.waypoints[-1], target) < MIN_LEG_M
    assert r.length_m == pytest.approx(leg_sum(r.waypoints), abs=1e-9)
    # every leg but the first (onto the network) and the last (off it, to a point target) is on it
    inner = legs(r.waypoints)[1:-1]
    for a, b in inner:
        assert segment_on_network(graph, a, b)
