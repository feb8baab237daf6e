"""Paper A §5.2 navigation on its 3×3 LED grid: the §6.4 worked example, every branch, properties.

Coordinates are the paper's (our venue frame, Paper A's north = smaller y). Waypoints are compared
exactly where they are copied from inputs or grid values (no arithmetic touches them) and with 1e-12 m
where a length is summed (float rounding of a few additions).
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.algorithms.navigation import COMPASS_CASES, grid_case, grid_graph, plan_grid
from tests.helpers.navigation import LED, XS, YS, leg_sum, legs, segment_on_network

X1, X2, X3 = XS
Y1, Y2, Y3 = YS


def test_worked_example_section_6_4():
    # §6.4: target LED 5 (1.484, 1.578), fix (0.304, 2.478), "due west" of the grid
    assert LED[5] == (1.484, 1.578)
    assert grid_case((0.304, 2.478), XS, YS) == "W"
    r = plan_grid((0.304, 2.478), LED[5], XS, YS)
    assert r.success and r.planner == "paper_a_grid"
    assert r.waypoints == ((0.304, 2.478), (0.465, 2.478), (0.465, 1.578), (1.484, 1.578))
    assert r.length_m == pytest.approx(0.161 + 0.900 + 1.019, abs=1e-12)
    assert r.join_distance_m == pytest.approx(0.161, abs=1e-12)
    # along x first (onto the north-south line), then y, then x — three legs and an arrival
    assert [s.action for s in r.steps] == ["depart", "right", "left", "arrive"]
    assert [s.heading_deg for s in r.steps[:3]] == [90.0, 180.0, 90.0]


def test_figure_9_example_south_of_grid_to_led_2():
    # §5.1: from south of the grid to LED 2: (x, y) → (x, y3) → LED 8 → LED 5 → LED 2
    start = (1.2, 2.8)
    assert grid_case(start, XS, YS) == "S"
    r = plan_grid(start, LED[2], XS, YS)
    # LED 5 lies straight on between LED 8 and LED 2, so it is not a turn point
    assert r.waypoints == (start, (1.2, Y3), LED[8], LED[2])


# step 2-2: one start per compass case, all to LED 5; expected entry point and then step 4's turn
OUTSIDE = {
    "N": ((1.0, 0.3), (1.0, Y1), (X2, Y1)),  # onto the east-west line y1 → along x first
    "S": ((2.0, 2.9), (2.0, Y3), (X2, Y3)),
    "W": ((0.2, 1.0), (X1, 1.0), (X1, Y2)),  # onto the north-south line x1 → along y first
    "E": ((2.9, 2.0), (X3, 2.0), (X3, Y2)),
    "NW": ((0.2, 0.3), (X1, Y1), (X2, Y1)),  # corners land on intersections → step 4-1 (x first)
    "NE": ((3.0, 0.2), (X3, Y1), (X2, Y1)),
    "SW": ((0.1, 2.9), (X1, Y3), (X2, Y3)),
    "SE": ((3.1, 2.95), (X3, Y3), (X2, Y3)),
}


@pytest.mark.parametrize("case", COMPASS_CASES)
def test_each_outside_compass_case(case):
    start, entry, turn = OUTSIDE[case]
    assert grid_case(start, XS, YS) == case
    r = plan_grid(start, LED[5], XS, YS, size_x_m=3.2, size_y_m=3.0)
    assert r.success
    assert r.waypoints == (start, entry, turn, LED[5])


@pytest.mark.parametrize(
    ("start", "case", "entry"),
    [
        ((X1, 0.3), "N", (X1, Y1)),  # on the extension of line x1, outside the grid: not a safe path
        ((0.2, Y1), "W", (X1, Y1)),  # likewise for y1 (y1 ≤ y ≤ y3 is inclusive)
        ((X3, 2.9), "S", (X3, Y3)),
        ((3.1, Y3), "E", (X3, Y3)),
    ],
)
def test_boundary_starts_on_line_extensions_are_outside(start, case, entry):
    assert grid_case(start, XS, YS) == case
    r = plan_grid(start, LED[5], XS, YS)
    assert r.waypoints[1] == entry


def test_inside_moves_to_nearest_line_east_west():
    # step 2-1: (1.0, 1.0): |y − y1| = 0.422 is the smallest of the six distances → onto y1
    r = plan_grid((1.0, 1.0), LED[5], XS, YS)
    assert grid_case((1.0, 1.0), XS, YS) == "inside"
    assert r.waypoints == ((1.0, 1.0), (1.0, Y1), (X2, Y1), LED[5])


def test_inside_moves_to_nearest_line_north_south():
    # |x − x2| = 0.084 smallest → onto x2 (a north-south line) → along y straight to LED 5
    r = plan_grid((1.4, 2.0), LED[5], XS, YS)
    assert r.waypoints == ((1.4, 2.0), (X2, 2.0), LED[5])


def test_inside_tie_prefers_north_south_line():
    # exactly representable grid and start: |x − 0| = |y − 0| = 0.25; the paper's listing order puts
    # |x − x_i| first, so the north-south line x = 0 wins
    r = plan_grid((0.25, 0.25), (2.0, 2.0), (0.0, 1.0, 2.0), (0.0, 1.0, 2.0))
    assert r.waypoints == ((0.25, 0.25), (0.0, 0.25), (0.0, 2.0), (2.0, 2.0))


def test_on_path_east_west_goes_x_then_y():
    r = plan_grid((1.0, Y2), LED[9], XS, YS)
    assert grid_case((1.0, Y2), XS, YS) == "on_path"
    assert r.waypoints == ((1.0, Y2), (X3, Y2), LED[9])
    assert r.join_distance_m == 0.0


def test_on_path_north_south_goes_y_then_x():
    r = plan_grid((X1, 2.0), LED[3], XS, YS)
    assert r.waypoints == ((X1, 2.0), (X1, Y1), LED[3])


def test_on_intersection_goes_x_first():
    r = plan_grid(LED[1], LED[9], XS, YS)
    assert r.waypoints == (LED[1], LED[3], LED[9])


def test_within_tolerance_snaps_with_a_short_leg():
    # 0.5 mm off line x1 counts as on it (tol 1 mm); a perpendicular snap leg puts the cart exactly on it
    start = (X1 + 0.0005, 2.0)
    assert grid_case(start, XS, YS) == "on_path"
    r = plan_grid(start, LED[5], XS, YS)
    assert r.waypoints == (start, (X1, 2.0), (X1, Y2), LED[5])
    assert r.join_distance_m == pytest.approx(0.0005, abs=1e-12)
    # with a zero tolerance the same start is inside the grid (step 2-1), nearest line still x1
    assert grid_case(start, XS, YS, tol_m=0.0) == "inside"


def test_start_at_target_is_a_zero_length_route():
    r = plan_grid(LED[5], LED[5], XS, YS)
    assert r.success and r.waypoints == (LED[5],) and r.length_m == 0.0
    assert [s.action for s in r.steps] == ["arrive"]
    assert r.to_geojson() == {"type": "LineString", "coordinates": [list(LED[5]), list(LED[5])]}


def test_target_within_tolerance_is_snapped_onto_the_intersection():
    r = plan_grid((0.304, 2.478), (1.4843, 1.5778), XS, YS)
    assert r.waypoints[-1] == LED[5]


def test_target_off_the_intersections_is_no_route():
    r = plan_grid((0.304, 2.478), (1.0, Y2), XS, YS)
    assert not r.success and "not a grid intersection" in r.reason
    assert r.waypoints == () and r.length_m is None and r.to_geojson() is None


def test_start_outside_the_venue_is_no_route():
    r = plan_grid((-0.1, 1.0), LED[5], XS, YS, size_x_m=3.2, size_y_m=3.0)
    assert not r.success and "outside the venue" in r.reason


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"start_xy": (math.nan, 1.0)}, "start_xy"),
        ({"start_xy": (1.0,)}, "start_xy"),
        ({"target_xy": "LED 5"}, "target_xy"),
        ({"xs": (0.5,)}, "xs"),
        ({"ys": (1.0, 1.0, 2.0)}, "ys"),
        ({"tol_m": -1.0}, "tol_m"),
        ({"xs": ("a", "b")}, "xs"),
        ({"y_axis_azimuth_deg": math.nan}, "y_axis_azimuth_deg"),
        ({"size_x_m": 3.2}, "size_"),
        ({"size_x_m": 0.0, "size_y_m": 3.0}, "size_x_m"),
    ],
)
def test_malformed_input_raises_naming_the_parameter(kwargs, name):
    args = {"start_xy": (0.304, 2.478), "target_xy": LED[5], "xs": XS, "ys": YS} | kwargs
    with pytest.raises(ValueError, match=name):
        plan_grid(**args)


def test_unsorted_grid_lines_are_accepted():
    r = plan_grid((0.304, 2.478), LED[5], XS[::-1], YS[::-1])
    assert r.waypoints == ((0.304, 2.478), (0.465, 2.478), (0.465, 1.578), (1.484, 1.578))


GRID = grid_graph(XS, YS)
starts = st.tuples(st.floats(0.0, 3.2), st.floats(0.0, 3.0))
leds = st.sampled_from(sorted(LED))


# derandomize: the examples are a fixed function of the test, so CI runs are reproducible
@settings(max_examples=300, derandomize=True, deadline=None)
@given(start=starts, n=leds)
def test_property_route_shape(start, n):
    r = plan_grid(start, LED[n], XS, YS, size_x_m=3.2, size_y_m=3.0)
    assert r.success
    # ends at the target, starts at the fix
    assert r.waypoints[0] == start and r.waypoints[-1] == LED[n]
    # its length is the sum of its legs (1e-12 m: rounding of ≤ 4 additions)
    assert r.length_m == pytest.approx(leg_sum(r.waypoints), abs=1e-12)
    # every leg after the first lies on the grid and is axis-aligned
    for a, b in legs(r.waypoints)[1:]:
        assert a[0] == b[0] or a[1] == b[1]
        assert segment_on_network(GRID, a, b)
    # at most: join, one leg along x or y, one along the other — Paper A's steps never do more
    assert len(r.waypoints) <= 4
