"""Path-graph type, validation report, Paper A's grid as a graph, grid lines from LED positions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.algorithms.navigation import Edge, PathGraph, grid_graph, grid_lines_from_leds, validate_graph
from app.simulation.scenes import paper_a_room
from tests.helpers.navigation import LED, XS, YS

SQUARE = {"a": (0.0, 0.0), "b": (1.0, 0.0), "c": (1.0, 1.0), "d": (0.0, 1.0)}


def report(nodes, edges, size=(5.0, 5.0)):
    return validate_graph(PathGraph(nodes, edges), size_x_m=size[0], size_y_m=size[1])


def test_clean_graph_has_no_findings():
    r = report(SQUARE, [Edge("a", "b"), Edge("b", "c"), Edge("c", "d"), Edge("d", "a")])
    assert r.ok and r.errors == [] and r.warnings == []
    assert r.components == [["a", "b", "c", "d"]]


def test_dangling_edge_names_the_missing_node():
    r = report(SQUARE, [Edge("a", "b"), Edge("b", "ghost"), Edge("c", "d")])
    assert not r.ok
    assert any("dangling" in e and "'ghost'" in e and "edge 1" in e for e in r.errors)


def test_zero_length_edges():
    nodes = SQUARE | {"a2": (0.0, 0.0)}
    r = report(nodes, [Edge("a", "a2"), Edge("b", "b")])
    assert sum("zero length" in e for e in r.errors) == 2


def test_duplicate_edges_but_opposite_one_ways_are_lanes():
    r = report(SQUARE, [Edge("a", "b"), Edge("b", "a")])
    assert any("duplicates edge 0" in e for e in r.errors)
    r = report(SQUARE, [Edge("a", "b", True), Edge("a", "b")])
    assert any("duplicates" in e for e in r.errors)
    r = report(SQUARE, [Edge("a", "b", True), Edge("b", "a", True)])
    assert not any("duplicates" in e for e in r.errors)


def test_edges_outside_the_venue():
    nodes = SQUARE | {"far": (6.0, 1.0)}
    r = report(nodes, [Edge("a", "b"), Edge("b", "far")])
    assert any("node 'far'" in e and "outside the venue" in e for e in r.errors)
    assert any("edge 1" in e and "outside the venue" in e for e in r.errors)
    # on the boundary is inside
    assert report({"o": (0.0, 0.0), "p": (5.0, 5.0)}, [Edge("o", "p")]).ok


def test_disconnected_parts_are_a_warning_with_components():
    nodes = SQUARE | {"e": (3.0, 3.0), "f": (4.0, 3.0), "lonely": (2.0, 4.0)}
    r = report(nodes, [Edge("a", "b"), Edge("b", "c"), Edge("c", "d"), Edge("e", "f")])
    assert r.ok  # usable: disconnection is not an error
    assert any("disconnected" in w and "3 components" in w for w in r.warnings)
    assert r.components == [["a", "b", "c", "d"], ["e", "f"], ["lonely"]]


def test_one_way_trap_is_a_warning():
    r = report(SQUARE, [Edge("a", "b", True), Edge("b", "c")])
    assert r.ok and any("strongly connected" in w for w in r.warnings)
    assert len(r.components) == 2  # 'd' is isolated


def test_validate_rejects_malformed_arguments():
    g = PathGraph(SQUARE, [])
    with pytest.raises(ValueError, match="size_x_m"):
        validate_graph(g, size_x_m=-1.0, size_y_m=1.0)
    with pytest.raises(ValueError, match="graph"):
        validate_graph({"a": (0, 0)}, size_x_m=1.0, size_y_m=1.0)


@pytest.mark.parametrize(
    ("nodes", "edges", "name"),
    [
        ({"a": (math.nan, 0.0)}, [], "nodes"),
        ({"a": (0.0,)}, [], "nodes"),
        ({"": (0.0, 0.0)}, [], "nodes"),
        ([("a", (0.0, 0.0))], [], "nodes"),
        ({"a": (0.0, 0.0)}, [("a", "a")], "edges"),
    ],
)
def test_malformed_graph_raises(nodes, edges, name):
    with pytest.raises(ValueError, match=name):
        PathGraph(nodes, edges)


def test_malformed_edge_raises():
    with pytest.raises(ValueError, match="from_key"):
        Edge(3, "b")
    with pytest.raises(ValueError, match="one_way"):
        Edge("a", "b", "yes")


def test_path_graph_is_frozen_and_copies_its_input():
    nodes = {"a": [0, 0], "b": [1, 0]}
    g = PathGraph(nodes, [Edge("a", "b")])
    nodes["a"][0] = 9
    assert g.nodes["a"] == (0.0, 0.0) and isinstance(g.edges, tuple)
    with pytest.raises(AttributeError):
        g.edges = ()  # type: ignore[misc]


def test_grid_graph_is_paper_a_safe_paths():
    g = grid_graph(XS, YS)
    assert len(g.nodes) == 9 and len(g.edges) == 12  # (3 east-west + 3 north-south lines) × 2 segments
    # LED n sits at node r{row}c{col}, rows from the paper's north (small y)
    for n, xy in LED.items():
        assert g.nodes[f"r{(n - 1) // 3 + 1}c{(n - 1) % 3 + 1}"] == xy
    r = validate_graph(g, size_x_m=3.2, size_y_m=3.0)
    assert r.ok and r.warnings == [] and len(r.components) == 1
    # every edge joins neighbours along one line
    for e in g.edges:
        (x0, y0), (x1, y1) = g.nodes[e.from_key], g.nodes[e.to_key]
        assert (x0 == x1) != (y0 == y1) and not e.one_way


def test_grid_graph_rejects_bad_lines():
    with pytest.raises(ValueError, match="xs"):
        grid_graph([], YS)
    with pytest.raises(ValueError, match="ys"):
        grid_graph(XS, [1.0, 1.0])


def test_grid_lines_from_paper_a_leds():
    room = paper_a_room()
    xs, ys = grid_lines_from_leds([(led.x_m, led.y_m, led.z_m) for led in room.leds])
    # means of identical values: exact up to one rounding
    assert xs == pytest.approx(XS, abs=1e-12) and ys == pytest.approx(YS, abs=1e-12)


def test_grid_lines_tolerate_survey_jitter():
    rng = np.random.default_rng(20220601)
    pts = np.array(list(LED.values())) + rng.uniform(-0.01, 0.01, size=(9, 2))
    xs, ys = grid_lines_from_leds(pts)
    # each line is the mean of 3 values jittered by ≤ 1 cm, so it is within 1 cm of the true line
    assert np.max(np.abs(np.subtract(xs, XS))) <= 0.01 and np.max(np.abs(np.subtract(ys, YS))) <= 0.01


def test_grid_lines_missing_or_extra_led():
    pts = list(LED.values())
    with pytest.raises(ValueError, match="no LED near"):
        grid_lines_from_leds(pts[:-1])
    with pytest.raises(ValueError, match="several LEDs near"):
        grid_lines_from_leds(pts + [(XS[0] + 0.01, YS[0])])


def test_grid_lines_reject_scattered_leds():
    # a chain of x values 3 cm apart links into one "line" 12 cm wide: not a grid line
    pts = [(1.0 + 0.03 * i, 1.0 + i) for i in range(5)]
    with pytest.raises(ValueError, match="drift"):
        grid_lines_from_leds(pts)


@pytest.mark.parametrize(
    ("args", "name"),
    [(([(0, 0)], 0.0), "tol_m"), (([1, 2, 3],), "positions_xy"), (([],), "positions_xy")],
)
def test_grid_lines_malformed(args, name):
    with pytest.raises(ValueError, match=name):
        grid_lines_from_leds(*args)
