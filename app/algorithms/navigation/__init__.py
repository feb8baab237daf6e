"""Navigation on a venue's safe-path network: Paper A's grid algorithm and our graph planner.

Modules
-------
graph       PathGraph / Edge types, validate_graph (errors / warnings / components), Paper A's LED grid
            as a network (grid_graph) and grid lines recovered from LED positions (grid_lines_from_leds).
plan_grid   Paper A §5.2 steps 1–4 exactly (on-path test, nearest line inside, eight compass cases
            outside, axis order), reproducing the §6.4 worked example.
plan_graph  ours, the default: nearest-point join (one-way aware edge split), scipy Dijkstra over a
            GraphIndex built once per graph, turn-by-turn steps, GeoJSON.
results     Route and Step.

Coordinates are venue metres on the floor (x, y); headings are degrees clockwise from venue +y.
"""

from app.algorithms.navigation.graph import (
    Edge,
    GraphReport,
    PathGraph,
    grid_graph,
    grid_lines_from_leds,
    grid_node_key,
    validate_graph,
)
from app.algorithms.navigation.plan_graph import GraphIndex, Join, plan_graph
from app.algorithms.navigation.plan_grid import COMPASS_CASES, grid_case, plan_grid
from app.algorithms.navigation.results import Route, Step

__all__ = [
    "COMPASS_CASES",
    "Edge",
    "GraphIndex",
    "GraphReport",
    "Join",
    "PathGraph",
    "Route",
    "Step",
    "grid_case",
    "grid_graph",
    "grid_lines_from_leds",
    "grid_node_key",
    "plan_graph",
    "plan_grid",
    "validate_graph",
]
