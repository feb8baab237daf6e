"""Shared checks for the navigation tests: Paper A's grid and 'does this segment lie on the network'."""

from __future__ import annotations

import itertools
import math

import numpy as np

from app.algorithms.navigation import PathGraph
from app.simulation.scenes import PAPER_A_GRID_X_M, PAPER_A_GRID_Y_M

XS = PAPER_A_GRID_X_M
YS = PAPER_A_GRID_Y_M
#: Paper A's LEDs 1–9, numbered row by row from its north-west corner (smallest x, smallest y)
LED = {n: (XS[(n - 1) % 3], YS[(n - 1) // 3]) for n in range(1, 10)}

#: a point counts as on an edge within 1 nm: the planners' outputs are projections and grid values,
#: exact up to float rounding (~1e-16 m), so 1 nm is rounding with a wide margin, not a real gap
ON_NETWORK_M = 1e-9


def _edge_arrays(graph: PathGraph):
    a = np.array([graph.nodes[e.from_key] for e in graph.edges], dtype=float)
    b = np.array([graph.nodes[e.to_key] for e in graph.edges], dtype=float)
    return a, b - a


def distances_to_network(graph: PathGraph, points) -> np.ndarray:
    """Smallest distance (m) from each point (shape (n, 2)) to any edge of the graph (brute force)."""
    a, d = _edge_arrays(graph)
    p = np.asarray(points, dtype=float).reshape(-1, 1, 2)
    t = np.clip(np.sum((p - a) * d, axis=2) / np.sum(d * d, axis=1), 0.0, 1.0)
    q = a + t[..., None] * d
    return np.min(np.hypot(*(p - q).transpose(2, 0, 1)), axis=1)


def distance_to_network(graph: PathGraph, p: tuple[float, float]) -> float:
    """Smallest distance (m) from p to any edge of the graph."""
    return float(distances_to_network(graph, [p])[0])


def segment_on_network(graph: PathGraph, a, b, samples: int = 21) -> bool:
    """True when points sampled along a → b (ends included) all lie on some edge.

    A straight leg through several collinear edges passes too. With 21 samples a leg could slip off the
    network unnoticed only between two samples, i.e. over less than 1/20 of its length; the graphs in
    these tests have no gaps or corners that small.
    """
    s = np.linspace(0.0, 1.0, samples)[:, None]
    pts = np.asarray(a, dtype=float) + s * (np.asarray(b, dtype=float) - np.asarray(a, dtype=float))
    return bool(np.all(distances_to_network(graph, pts) <= ON_NETWORK_M))


def legs(waypoints):
    return list(itertools.pairwise(waypoints))


def leg_sum(waypoints) -> float:
    return sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in legs(waypoints))
