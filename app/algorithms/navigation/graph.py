"""Path networks: the graph type, its validation, and Paper A's LED grid as a network.

A venue's safe paths are a graph of named nodes at floor positions (venue metres) joined by straight
edges; an edge may be one-way (``from_key`` → ``to_key`` only). Paper A (Liu et al., JEIT 2022, §5.1)
lets its factory cart drive only on the "田" grid of lines through its 3×3 LEDs: :func:`grid_graph`
builds that network and :func:`grid_lines_from_leds` recovers the grid lines from LED positions.

Validation (:func:`validate_graph`) reports, it does not raise: *errors* make a graph unusable for
routing (dangling edges, zero-length edges, duplicate edges, nodes or edges outside the venue);
*warnings* do not (disconnected parts, one-way edges that trap a traveller). Constructors raise
``ValueError`` only for malformed values (wrong types, non-finite coordinates).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

Point = tuple[float, float]

#: edges shorter than this (m) count as zero-length
ZERO_LENGTH_M = 1e-9


def _point(value: object, name: str) -> Point:
    """Validate a 2-D floor point of finite floats (metres)."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be an (x, y) pair of numbers, got {value!r}") from exc
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be a finite (x, y) pair in metres, got {value!r}")
    return float(arr[0]), float(arr[1])


@dataclass(frozen=True)
class Edge:
    """A straight path segment between two nodes (by key); one-way means ``from_key`` → ``to_key`` only."""

    from_key: str
    to_key: str
    one_way: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.from_key, str) or not self.from_key:
            raise ValueError(f"from_key must be a non-empty string, got {self.from_key!r}")
        if not isinstance(self.to_key, str) or not self.to_key:
            raise ValueError(f"to_key must be a non-empty string, got {self.to_key!r}")
        if not isinstance(self.one_way, (bool, np.bool_)):
            raise ValueError(f"one_way must be a bool, got {self.one_way!r}")


@dataclass(frozen=True, eq=True)
class PathGraph:
    """A network of safe paths: named nodes at floor positions and straight edges between them.

    Parameters
    ----------
    nodes : mapping str → (x, y)
        Node key → floor position, venue metres. Copied into a plain dict of float pairs.
    edges : iterable of Edge
        Stored as a tuple. Edges may name missing nodes; :func:`validate_graph` reports them.

    Raises
    ------
    ValueError
        A key is not a non-empty string, a position is not a finite pair, an edge is not an Edge.
    """

    nodes: Mapping[str, Point]
    edges: tuple[Edge, ...] = field(default_factory=tuple)

    __hash__ = None  # type: ignore[assignment]  # holds a dict

    def __post_init__(self) -> None:
        if not isinstance(self.nodes, Mapping):
            raise ValueError(f"nodes must be a mapping of key → (x, y), got {type(self.nodes).__name__}")
        clean: dict[str, Point] = {}
        for key, pos in self.nodes.items():
            if not isinstance(key, str) or not key:
                raise ValueError(f"nodes: keys must be non-empty strings, got {key!r}")
            clean[key] = _point(pos, f"nodes[{key!r}]")
        edges = tuple(self.edges)
        for i, e in enumerate(edges):
            if not isinstance(e, Edge):
                raise ValueError(f"edges[{i}] must be an Edge, got {type(e).__name__}")
        object.__setattr__(self, "nodes", clean)
        object.__setattr__(self, "edges", edges)


@dataclass(frozen=True)
class GraphReport:
    """What :func:`validate_graph` found.

    Attributes
    ----------
    errors : list of str
        Problems that make the graph unusable for routing.
    warnings : list of str
        Problems that leave it usable (e.g. disconnected parts).
    components : list of list of str
        Weakly connected components (edge direction ignored) as sorted node keys, largest first; an
        isolated node is a component of its own. Nodes named only by dangling edges are not included.
    """

    errors: list[str]
    warnings: list[str]
    components: list[list[str]]

    @property
    def ok(self) -> bool:
        """True when there are no errors."""
        return not self.errors


def structural_errors(graph: PathGraph) -> list[str]:
    """Errors independent of the venue: dangling, zero-length and duplicate edges."""
    errors: list[str] = []
    seen: dict[tuple[str, str], int] = {}
    for i, e in enumerate(graph.edges):
        missing = [k for k in (e.from_key, e.to_key) if k not in graph.nodes]
        if missing:
            names = ", ".join(repr(k) for k in dict.fromkeys(missing))
            errors.append(f"edge {i} ({e.from_key!r} → {e.to_key!r}) is dangling: missing node {names}")
            continue
        a, b = graph.nodes[e.from_key], graph.nodes[e.to_key]
        if e.from_key == e.to_key or math.hypot(b[0] - a[0], b[1] - a[1]) < ZERO_LENGTH_M:
            errors.append(f"edge {i} ({e.from_key!r} → {e.to_key!r}) has zero length")
            continue
        # duplicates: the same directed arc offered twice (a two-way edge offers both arcs); two
        # opposite one-way edges are a legitimate pair of lanes, not a duplicate
        arcs = [(e.from_key, e.to_key)] + ([] if e.one_way else [(e.to_key, e.from_key)])
        dup = next((seen[arc] for arc in arcs if arc in seen), None)
        if dup is not None:
            errors.append(f"edge {i} ({e.from_key!r} → {e.to_key!r}) duplicates edge {dup}")
            continue
        for arc in arcs:
            seen[arc] = i
    return errors


def validate_graph(graph: PathGraph, *, size_x_m: float, size_y_m: float) -> GraphReport:
    """Check a path network against itself and the venue rectangle [0, size_x_m] × [0, size_y_m].

    Parameters
    ----------
    graph : PathGraph
    size_x_m, size_y_m : float
        Venue extent in metres (> 0). A straight edge lies inside the (convex) rectangle iff both its
        end nodes do, so nodes are checked; 1 µm of slack absorbs float noise.

    Returns
    -------
    GraphReport
        Errors: dangling edges (naming the missing nodes), zero-length edges, duplicate edges, nodes and
        edges outside the venue. Warnings: more than one component (each listed), one-way edges that
        leave some node unable to reach another within its component, an empty graph.

    Raises
    ------
    ValueError
        ``graph`` is not a PathGraph, or a size is not a finite positive number.
    """
    if not isinstance(graph, PathGraph):
        raise ValueError(f"graph must be a PathGraph, got {type(graph).__name__}")
    for name, v in (("size_x_m", size_x_m), ("size_y_m", size_y_m)):
        if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise ValueError(f"{name} must be a finite positive number of metres, got {v!r}")

    errors = structural_errors(graph)
    warnings: list[str] = []
    slack = 1e-6

    def inside(p: Point) -> bool:
        return -slack <= p[0] <= size_x_m + slack and -slack <= p[1] <= size_y_m + slack

    outside_nodes = {k for k, p in graph.nodes.items() if not inside(p)}
    for k in sorted(outside_nodes):
        x, y = graph.nodes[k]
        errors.append(
            f"node {k!r} at ({x:.3f}, {y:.3f}) is outside the venue [0, {size_x_m}] × [0, {size_y_m}] m"
        )
    for i, e in enumerate(graph.edges):
        bad = [k for k in (e.from_key, e.to_key) if k in outside_nodes]
        if bad:
            errors.append(f"edge {i} ({e.from_key!r} → {e.to_key!r}) runs outside the venue")

    components, strongly_ok = _components(graph)
    if not graph.nodes:
        warnings.append("graph has no nodes")
    elif not graph.edges:
        warnings.append("graph has no edges: there is nowhere to drive")
    if len(components) > 1:
        listed = "; ".join("[" + ", ".join(c) + "]" for c in components)
        warnings.append(f"graph is disconnected: {len(components)} components: {listed}")
    if not strongly_ok:
        warnings.append(
            "one-way edges leave some nodes unable to reach others in their component "
            "(not strongly connected)"
        )
    return GraphReport(errors=errors, warnings=warnings, components=components)


def _components(graph: PathGraph) -> tuple[list[list[str]], bool]:
    """Weak components (sorted keys, largest first) and whether each is also strongly connected."""
    keys = list(graph.nodes)
    if not keys:
        return [], True
    index = {k: i for i, k in enumerate(keys)}
    rows: list[int] = []
    cols: list[int] = []
    for e in graph.edges:
        if e.from_key in index and e.to_key in index and e.from_key != e.to_key:
            rows.append(index[e.from_key])
            cols.append(index[e.to_key])
            if not e.one_way:
                rows.append(index[e.to_key])
                cols.append(index[e.from_key])
    n = len(keys)
    m = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n)).tocsr()
    n_weak, weak = connected_components(m, directed=True, connection="weak")
    n_strong, _ = connected_components(m, directed=True, connection="strong")
    groups: dict[int, list[str]] = {}
    for k, label in zip(keys, weak, strict=True):
        groups.setdefault(int(label), []).append(k)
    comps = sorted((sorted(g) for g in groups.values()), key=lambda g: (-len(g), g))
    return comps, n_strong == n_weak


def grid_node_key(i: int, j: int) -> str:
    """Key of the grid node at x line ``i`` and y line ``j`` (0-based): ``"r{j+1}c{i+1}"``.

    With Paper A's rows numbered from its north (smallest y) and columns from its west (smallest x),
    LED n (1–9, row by row) sits at node ``r{(n-1)//3+1}c{(n-1)%3+1}``.
    """
    return f"r{j + 1}c{i + 1}"


def _lines(values: ArrayLike, name: str) -> tuple[float, ...]:
    try:
        arr = None if isinstance(values, (str, bytes)) else np.asarray(values, dtype=float).ravel()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a sequence of grid-line coordinates in metres") from exc
    if arr is None or arr.size < 1 or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be a non-empty sequence of finite coordinates in metres")
    arr = np.sort(arr)
    if arr.size > 1 and np.min(np.diff(arr)) <= ZERO_LENGTH_M:
        raise ValueError(f"{name} must not repeat a grid line, got {values!r}")
    return tuple(float(v) for v in arr)


def grid_graph(xs: Sequence[float], ys: Sequence[float]) -> PathGraph:
    """Paper A's safe paths (§5.1): the grid lines x = xs[i], y = ys[j] between the outer lines.

    Parameters
    ----------
    xs, ys : sequence of float
        Grid line coordinates in metres (any order; sorted here), at least one each, distinct.

    Returns
    -------
    PathGraph
        A node at every intersection (keys :func:`grid_node_key`) and a two-way edge along each line
        between neighbouring intersections: ``len(xs)·(len(ys)−1) + len(ys)·(len(xs)−1)`` edges (12 for
        Paper A's 3×3 grid).

    Raises
    ------
    ValueError
        ``xs`` / ``ys`` empty, non-finite or repeating a line.
    """
    gx, gy = _lines(xs, "xs"), _lines(ys, "ys")
    nodes = {grid_node_key(i, j): (x, y) for j, y in enumerate(gy) for i, x in enumerate(gx)}
    edges: list[Edge] = []
    for j in range(len(gy)):  # east-west lines y = ys[j]
        for i in range(len(gx) - 1):
            edges.append(Edge(grid_node_key(i, j), grid_node_key(i + 1, j)))
    for i in range(len(gx)):  # north-south lines x = xs[i]
        for j in range(len(gy) - 1):
            edges.append(Edge(grid_node_key(i, j), grid_node_key(i, j + 1)))
    return PathGraph(nodes=nodes, edges=tuple(edges))


def _cluster_1d(values: np.ndarray, tol_m: float, name: str) -> tuple[float, ...]:
    """Single-linkage clusters of sorted values with gaps > tol_m; each cluster's spread must be ≤ tol_m."""
    v = np.sort(values)
    breaks = np.nonzero(np.diff(v) > tol_m)[0] + 1
    out: list[float] = []
    for chunk in np.split(v, breaks):
        if chunk[-1] - chunk[0] > tol_m:
            raise ValueError(
                f"positions_xy: LED {name} coordinates {chunk[0]:.3f}…{chunk[-1]:.3f} m drift over more "
                f"than tol_m = {tol_m} m; they do not form straight grid lines"
            )
        out.append(float(np.mean(chunk)))
    return tuple(out)


def grid_lines_from_leds(
    positions_xy: ArrayLike, tol_m: float = 0.05
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Cluster LED floor positions into grid lines (x = xs[i], y = ys[j]) and check they form a grid.

    Parameters
    ----------
    positions_xy : array_like, shape (n, 2) (extra columns, e.g. z, are ignored)
        LED positions, venue metres.
    tol_m : float
        Largest spread (m) of one line's coordinates; values further apart than this start a new line.
        The 5 cm default is a quarter of Paper A's 20 cm lampshade — a survey error, not a new line.

    Returns
    -------
    (xs, ys) : tuple of float, tuple of float
        Sorted line coordinates, each the mean of its cluster.

    Raises
    ------
    ValueError
        ``positions_xy`` malformed or empty, ``tol_m`` not positive, a line's coordinates drift more than
        ``tol_m``, or the LEDs are not exactly one per intersection (missing or extra LEDs).
    """
    if not isinstance(tol_m, (int, float)) or not math.isfinite(tol_m) or tol_m <= 0:
        raise ValueError(f"tol_m must be a finite positive number of metres, got {tol_m!r}")
    try:
        pts = np.asarray(positions_xy, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError("positions_xy must be an (n, 2) array of metres") from exc
    if pts.ndim != 2 or pts.shape[0] < 1 or pts.shape[1] < 2 or not np.all(np.isfinite(pts[:, :2])):
        raise ValueError(
            f"positions_xy must be a non-empty (n, 2) array of finite metres, got shape {pts.shape}"
        )
    pts = pts[:, :2]
    xs = _cluster_1d(pts[:, 0], tol_m, "x")
    ys = _cluster_1d(pts[:, 1], tol_m, "y")
    # a grid has exactly one LED at every intersection
    counts = np.zeros((len(xs), len(ys)), dtype=int)
    ix = np.argmin(np.abs(pts[:, 0:1] - np.asarray(xs)[None, :]), axis=1)
    iy = np.argmin(np.abs(pts[:, 1:2] - np.asarray(ys)[None, :]), axis=1)
    np.add.at(counts, (ix, iy), 1)
    missing = [(xs[i], ys[j]) for i, j in zip(*np.nonzero(counts == 0), strict=True)]
    extra = [(xs[i], ys[j]) for i, j in zip(*np.nonzero(counts > 1), strict=True)]
    if missing or extra:
        parts = []
        if missing:
            parts.append("no LED near " + ", ".join(f"({x:.3f}, {y:.3f})" for x, y in missing[:5]))
        if extra:
            parts.append("several LEDs near " + ", ".join(f"({x:.3f}, {y:.3f})" for x, y in extra[:5]))
        raise ValueError(f"positions_xy do not form a {len(xs)}×{len(ys)} grid: " + "; ".join(parts))
    return xs, ys


def edges_from_pairs(pairs: Iterable[tuple[str, str]], *, one_way: bool = False) -> tuple[Edge, ...]:
    """Convenience: Edge objects from (from_key, to_key) pairs."""
    return tuple(Edge(a, b, one_way) for a, b in pairs)
