"""``vlp bench navigation``: route planning time, Paper A's grid planner vs our graph planner.

* Paper A's room: its 3 × 3 LED grid as safe paths; random starts in the room, random target LEDs;
  both planners on the same queries, lengths compared (ours must never be longer).
* A 1,000-node corridor network: a 20 × 50 grid of corridors 1 m apart; random point-to-point routes.
Times are per route after the graph index is built (built once per graph and map version in the service).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from app.algorithms.navigation import Edge, GraphIndex, PathGraph, grid_graph, plan_graph, plan_grid
from app.bench.report import fmt, machine_facts, summarize, table, write_json
from app.simulation.scenes import PAPER_A_GRID_X_M, PAPER_A_GRID_Y_M, paper_a_room


def corridor_graph(rows: int = 20, cols: int = 50, spacing_m: float = 1.0) -> PathGraph:
    nodes = {
        f"n{r}_{c}": (c * spacing_m + 0.5, r * spacing_m + 0.5) for r in range(rows) for c in range(cols)
    }
    edges = [Edge(f"n{r}_{c}", f"n{r}_{c + 1}") for r in range(rows) for c in range(cols - 1)]
    edges += [Edge(f"n{r}_{c}", f"n{r + 1}_{c}") for r in range(rows - 1) for c in range(cols)]
    return PathGraph(nodes=nodes, edges=tuple(edges))


def run(routes: int, out: Path, seed: int = 5) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    room = paper_a_room()
    xs, ys = PAPER_A_GRID_X_M, PAPER_A_GRID_Y_M
    grid_index = GraphIndex(grid_graph(xs, ys), size_x_m=room.size_x_m, size_y_m=room.size_y_m)
    grid_ms: list[float] = []
    graph_ms: list[float] = []
    ratios: list[float] = []
    longer = 0
    for _ in range(routes):
        start = (float(rng.uniform(0, room.size_x_m)), float(rng.uniform(0, room.size_y_m)))
        target = (float(rng.choice(xs)), float(rng.choice(ys)))
        t0 = time.perf_counter()
        paper = plan_grid(start, target, xs, ys)
        t1 = time.perf_counter()
        ours = plan_graph(grid_index, start, target)
        t2 = time.perf_counter()
        grid_ms.append((t1 - t0) * 1000)
        graph_ms.append((t2 - t1) * 1000)
        if paper.success and ours.success and paper.length_m is not None and ours.length_m is not None:
            longer += int(ours.length_m > paper.length_m + 1e-9)
            if paper.length_m > 0:
                ratios.append(ours.length_m / paper.length_m)
    corridor = corridor_graph()
    t0 = time.perf_counter()
    corridor_index = GraphIndex(corridor)
    build_ms = (time.perf_counter() - t0) * 1000
    corridor_ms: list[float] = []
    for _ in range(routes):
        start = (float(rng.uniform(0.5, 49.5)), float(rng.uniform(0.5, 19.5)))
        goal = (float(rng.uniform(0.5, 49.5)), float(rng.uniform(0.5, 19.5)))
        t0 = time.perf_counter()
        plan_graph(corridor_index, start, goal)
        corridor_ms.append((time.perf_counter() - t0) * 1000)
    result: dict[str, Any] = {
        "benchmark": "navigation",
        "machine": machine_facts(),
        "routes": routes,
        "paper_a_grid": {"grid_ms": summarize(grid_ms), "graph_ms": summarize(graph_ms),
                         "graph_longer_than_grid": longer, "length_ratio_graph_over_grid": summarize(ratios)},
        "corridor_1000": {"nodes": len(corridor.nodes), "edges": len(corridor.edges), "index_build_ms": build_ms,
                          "graph_ms": summarize(corridor_ms)},
    }  # fmt: skip
    print(render(result))
    write_json(out, result)
    print(f"wrote {out}")
    return result


def render(result: dict[str, Any]) -> str:
    """The table of a ``vlp bench navigation`` run, from its JSON (as printed during the run)."""
    grid, corridor, routes = result["paper_a_grid"], result["corridor_1000"], result["routes"]
    ratio = fmt(grid["length_ratio_graph_over_grid"]["mean"], 1, 3)
    rows = [
        ["Paper A grid (9 nodes)", "grid (Paper A)", fmt(grid["grid_ms"]["median"], 1, 3),
         fmt(grid["grid_ms"]["p95"], 1, 3), "—"],
        ["Paper A grid (9 nodes)", "graph (ours)", fmt(grid["graph_ms"]["median"], 1, 3),
         fmt(grid["graph_ms"]["p95"], 1, 3), f"mean {ratio}; longer: {grid['graph_longer_than_grid']}"],
        [f"corridors ({corridor['nodes']} nodes)", "graph (ours)", fmt(corridor["graph_ms"]["median"], 1, 3),
         fmt(corridor["graph_ms"]["p95"], 1, 3), "—"],
    ]  # fmt: skip
    return table(
        f"Route planning time per route, ms ({routes} routes each; the corridor network's index was built once, "
        f"in {fmt(corridor['index_build_ms'], 1, 1)} ms)",
        ["network", "planner", "median", "p95", "length graph / grid"],
        rows,
    )
