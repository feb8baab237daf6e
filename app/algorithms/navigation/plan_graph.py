"""Ours, the default planner: shortest route on an arbitrary path network (Dijkstra, one-way aware).

Where Paper A (§5.2) hard-codes routes on its 3×3 LED grid, this planner works on any
:class:`~app.algorithms.navigation.graph.PathGraph`:

1. **Join the start** to the network at its nearest point: project it onto every edge (vectorised over
   the edge arrays of a :class:`GraphIndex`), keep the nearest projection(s). The projected point splits
   its edge: from it the traveller may go to the edge's ``to`` end, and to its ``from`` end only if the
   edge is two-way. Projections tied within 1 nm are all kept, so a start equidistant from two paths
   takes whichever gives the shorter route (on Paper A's grid this makes the graph route never longer
   than Paper A's, which breaks such ties arbitrarily).
2. **Join the target** the same way — a node key is used as is; any other point (an LED position is just
   a point) is projected, and the split edge is entered from its ``from`` end (or either end if two-way).
   An off-network target gets a final straight leg from its join point, mirroring the start's.
3. **Shortest path** between the joins: ``scipy.sparse.csgraph.dijkstra`` from the (usually ≤ 2) nodes the
   start's join point can reach, over a directed CSR matrix built once per graph; each source's row is
   offset by its distance along the split edge, each target entry by its distance to the target, and
   the cheapest combination wins. A start and target on the same edge may also go straight along it
   (one-way edges: only forwards).
4. **Describe** the route: waypoints (start, join point, turn points, target join, target), its length,
   turn-by-turn steps with headings clockwise from venue +y, and :meth:`Route.to_geojson`.

Only legs 1 (start → join) and the optional last (target join → target) leave the network.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from app.algorithms.navigation.graph import PathGraph, _point, structural_errors, validate_graph
from app.algorithms.navigation.results import (
    MIN_LEG_M,
    Point,
    Route,
    check_azimuth,
    clean_waypoints,
    failure,
    success_route,
)

PLANNER = "graph"

#: join candidates within this distance (m) of the nearest one are treated as tied
TIE_M = 1e-9


@dataclass(frozen=True)
class Join:
    """Where a point meets the network: its projection onto one edge.

    Attributes
    ----------
    edge : int
        Index into :attr:`GraphIndex.edge_from` / ``edge_to``.
    t : float
        Position of the projection along the edge, 0 at its ``from`` node, 1 at its ``to`` node.
    point : (float, float)
        The projected point, venue metres.
    distance_m : float
        Distance from the point to its projection, metres.
    """

    edge: int
    t: float
    point: Point
    distance_m: float


class GraphIndex:
    """A :class:`PathGraph` prepared for fast routing; build once per graph, reuse for every route.

    Holds the node coordinates, the edge arrays used for vectorised nearest-edge projection and the
    directed CSR adjacency matrix that ``scipy.sparse.csgraph.dijkstra`` takes.

    Parameters
    ----------
    graph : PathGraph
    size_x_m, size_y_m : float, optional
        Venue extent, metres. When given, the graph must lie inside it, and starts / targets outside it
        are reported as no route.

    Raises
    ------
    ValueError
        ``graph`` has errors (dangling, zero-length or duplicate edges; outside the venue when a size is
        given) — the message lists them.
    """

    def __init__(self, graph: PathGraph, *, size_x_m: float | None = None, size_y_m: float | None = None):
        if not isinstance(graph, PathGraph):
            raise ValueError(f"graph must be a PathGraph, got {type(graph).__name__}")
        if (size_x_m is None) != (size_y_m is None):
            raise ValueError("size_x_m and size_y_m must be given together")
        if size_x_m is not None and size_y_m is not None:
            errors = validate_graph(graph, size_x_m=size_x_m, size_y_m=size_y_m).errors
        else:
            errors = structural_errors(graph)
        if errors:
            raise ValueError("graph is not usable for routing: " + "; ".join(errors))
        self.graph = graph
        self.size_xy: tuple[float, float] | None = (
            None if size_x_m is None or size_y_m is None else (float(size_x_m), float(size_y_m))
        )
        self.keys: tuple[str, ...] = tuple(graph.nodes)
        self.key_index: dict[str, int] = {k: i for i, k in enumerate(self.keys)}
        self.xy = np.array([graph.nodes[k] for k in self.keys], dtype=float).reshape(-1, 2)
        n_e = len(graph.edges)
        self.edge_from = np.array([self.key_index[e.from_key] for e in graph.edges], dtype=np.int64)
        self.edge_to = np.array([self.key_index[e.to_key] for e in graph.edges], dtype=np.int64)
        self.edge_one_way = np.array([bool(e.one_way) for e in graph.edges], dtype=bool)
        a = self.xy[self.edge_from] if n_e else np.zeros((0, 2))
        b = self.xy[self.edge_to] if n_e else np.zeros((0, 2))
        self._ax, self._ay = a[:, 0].copy(), a[:, 1].copy()
        self._dx, self._dy = (b - a)[:, 0].copy(), (b - a)[:, 1].copy()
        self._len2 = self._dx**2 + self._dy**2
        self.edge_length_m = np.sqrt(self._len2)
        # directed arcs: from → to always, to → from for two-way edges (validation rejected duplicates)
        two = ~self.edge_one_way
        rows = np.concatenate([self.edge_from, self.edge_to[two]])
        cols = np.concatenate([self.edge_to, self.edge_from[two]])
        w = np.concatenate([self.edge_length_m, self.edge_length_m[two]])
        n = len(self.keys)
        self.matrix = csr_matrix((w, (rows, cols)), shape=(n, n))

    @property
    def n_nodes(self) -> int:
        return len(self.keys)

    @property
    def n_edges(self) -> int:
        return int(self.edge_from.size)

    def joins(self, xy: Sequence[float]) -> list[Join]:
        """The nearest point(s) of the network to ``xy``: projections onto every edge, ties within 1 nm.

        Parameters
        ----------
        xy : (float, float)
            Venue metres.

        Returns
        -------
        list of Join
            Nearest first; empty when the graph has no edges.
        """
        px, py = _point(xy, "xy")
        if self.n_edges == 0:
            return []
        t = np.clip(((px - self._ax) * self._dx + (py - self._ay) * self._dy) / self._len2, 0.0, 1.0)
        qx = self._ax + t * self._dx
        qy = self._ay + t * self._dy
        d = np.hypot(px - qx, py - qy)
        dmin = float(d.min())
        idx = np.nonzero(d <= dmin + TIE_M)[0]
        idx = idx[np.argsort(d[idx], kind="stable")]
        out = []
        for e in idx:
            te = float(t[e])
            # snap projections onto an end node exactly (no sub-nanometre leg to the node)
            along = te * float(self.edge_length_m[e])
            if along < TIE_M:
                te, q = 0.0, (float(self.xy[self.edge_from[e], 0]), float(self.xy[self.edge_from[e], 1]))
            elif float(self.edge_length_m[e]) - along < TIE_M:
                te, q = 1.0, (float(self.xy[self.edge_to[e], 0]), float(self.xy[self.edge_to[e], 1]))
            else:
                q = (float(qx[e]), float(qy[e]))
            out.append(Join(edge=int(e), t=te, point=q, distance_m=float(d[e])))
        return out


def _inside(index: GraphIndex, p: Point) -> bool:
    if index.size_xy is None:
        return True
    sx, sy = index.size_xy
    return 0.0 <= p[0] <= sx and 0.0 <= p[1] <= sy


def plan_graph(
    graph: GraphIndex | PathGraph,
    start_xy: Sequence[float],
    target: str | Sequence[float],
    *,
    max_join_m: float | None = None,
    y_axis_azimuth_deg: float = 0.0,
) -> Route:
    """Shortest route along the path network from a fix to a node or any point.

    Parameters
    ----------
    graph : GraphIndex or PathGraph
        Prefer a :class:`GraphIndex` built once; a PathGraph is indexed on every call (slower).
    start_xy : (float, float)
        The fix, venue metres.
    target : str or (float, float)
        A node key, or a point in venue metres (e.g. an LED position), joined at its nearest network point.
    max_join_m : float, optional
        Largest allowed distance (m) from the start (and a point target) to the network; beyond it no
        route is given. None: no limit.
    y_axis_azimuth_deg : float
        Compass bearing of venue +y, used only for the words of the turn-by-turn steps.

    Returns
    -------
    Route
        ``planner`` "graph". ``success`` False with a ``reason`` when the graph has no edges, the start or
        target is outside the venue or further than ``max_join_m`` from the network, or the target cannot
        be reached (another component, one-way edges pointing away).

    Raises
    ------
    ValueError
        Malformed ``graph``, ``start_xy``, ``target`` (including an unknown node key) or ``max_join_m``.
    """
    index = graph if isinstance(graph, GraphIndex) else GraphIndex(graph)
    start = _point(start_xy, "start_xy")
    check_azimuth(y_axis_azimuth_deg)
    if max_join_m is not None and (
        not isinstance(max_join_m, (int, float)) or not math.isfinite(max_join_m) or max_join_m < 0
    ):
        raise ValueError(f"max_join_m must be a finite non-negative number of metres, got {max_join_m!r}")
    target_node: int | None = None
    target_pt: Point
    if isinstance(target, str):
        if target not in index.key_index:
            raise ValueError(f"target: unknown node key {target!r}")
        target_node = index.key_index[target]
        target_pt = (float(index.xy[target_node, 0]), float(index.xy[target_node, 1]))
    else:
        target_pt = _point(target, "target")

    if not _inside(index, start):
        sx, sy = index.size_xy or (0.0, 0.0)
        return failure(
            PLANNER, f"start ({start[0]:.3f}, {start[1]:.3f}) is outside the venue [0, {sx}] × [0, {sy}] m"
        )
    if target_node is None and not _inside(index, target_pt):
        sx, sy = index.size_xy or (0.0, 0.0)
        return failure(
            PLANNER,
            f"target ({target_pt[0]:.3f}, {target_pt[1]:.3f}) is outside the venue [0, {sx}] × [0, {sy}] m",
        )
    if math.hypot(target_pt[0] - start[0], target_pt[1] - start[1]) < MIN_LEG_M:  # already there
        return success_route(PLANNER, [start], y_axis_azimuth_deg=y_axis_azimuth_deg, join_distance_m=0.0)
    if index.n_edges == 0:
        return failure(PLANNER, "the path network has no edges")

    # step 1: join the start at its nearest network point; the split edge leads to its ends
    s_joins = index.joins(start)
    join_d = s_joins[0].distance_m
    if max_join_m is not None and join_d > max_join_m:
        return failure(
            PLANNER, f"start is {join_d:.3f} m from the path network (max_join_m = {max_join_m} m)"
        )
    sources: dict[int, tuple[float, Join]] = {}  # node → (cost from start, the join used)

    def offer(store: dict, node: int, cost: float, j: Join | None) -> None:
        if node not in store or cost < store[node][0]:
            store[node] = (cost, j)

    for j in s_joins:
        L = float(index.edge_length_m[j.edge])
        if j.t == 0.0:  # joined exactly at the edge's from node: Dijkstra takes it from there
            offer(sources, int(index.edge_from[j.edge]), j.distance_m, j)
        elif j.t == 1.0:
            offer(sources, int(index.edge_to[j.edge]), j.distance_m, j)
        else:  # the join point splits the edge: forwards always, backwards only if two-way
            offer(sources, int(index.edge_to[j.edge]), j.distance_m + (1.0 - j.t) * L, j)
            if not index.edge_one_way[j.edge]:
                offer(sources, int(index.edge_from[j.edge]), j.distance_m + j.t * L, j)

    # step 2: join the target (a node as is; a point at its nearest network point)
    entries: dict[int, tuple[float, Join | None]] = {}  # node → (cost to the target, the join used)
    t_joins: list[Join] = []
    if target_node is not None:
        offer(entries, target_node, 0.0, None)
    else:
        t_joins = index.joins(target_pt)
        if max_join_m is not None and t_joins[0].distance_m > max_join_m:
            return failure(
                PLANNER,
                f"target is {t_joins[0].distance_m:.3f} m from the path network "
                f"(max_join_m = {max_join_m} m)",
            )
        for j in t_joins:
            L = float(index.edge_length_m[j.edge])
            u, v = int(index.edge_from[j.edge]), int(index.edge_to[j.edge])
            if j.t == 0.0:  # the target joins at a node: enter there
                offer(entries, u, j.distance_m, j)
            elif j.t == 1.0:
                offer(entries, v, j.distance_m, j)
            else:  # the join point splits the edge: enter from its from end, or its to end if two-way
                offer(entries, u, j.t * L + j.distance_m, j)
                if not index.edge_one_way[j.edge]:
                    offer(entries, v, (1.0 - j.t) * L + j.distance_m, j)

    best_cost = math.inf
    best_path: list[Point] | None = None
    best_nodes: list[int] = []

    # same edge: straight along it (forwards only on a one-way edge)
    for sj in s_joins:
        for tj in t_joins:
            if sj.edge != tj.edge:
                continue
            if index.edge_one_way[sj.edge] and tj.t < sj.t:
                continue
            L = float(index.edge_length_m[sj.edge])
            cost = sj.distance_m + abs(tj.t - sj.t) * L + tj.distance_m
            if cost < best_cost:
                best_cost, best_path, best_nodes = cost, [start, sj.point, tj.point, target_pt], []

    # step 3: Dijkstra from every source node (offset by its cost), cheapest (source, entry) pair wins
    src_nodes = np.fromiter(sources, dtype=np.int64, count=len(sources))
    ent_nodes = np.fromiter(entries, dtype=np.int64, count=len(entries))
    dist, pred = dijkstra(index.matrix, directed=True, indices=src_nodes, return_predecessors=True)
    src_off = np.array([sources[int(s)][0] for s in src_nodes])
    ent_off = np.array([entries[int(e)][0] for e in ent_nodes])
    total = src_off[:, None] + dist[:, ent_nodes] + ent_off[None, :]
    k = int(np.argmin(total))
    r, c = divmod(k, len(ent_nodes))
    if total[r, c] < best_cost:
        best_cost = float(total[r, c])
        s_node, e_node = int(src_nodes[r]), int(ent_nodes[c])
        nodes = [e_node]
        while nodes[-1] != s_node:
            nodes.append(int(pred[r, nodes[-1]]))
        nodes.reverse()
        s_join = sources[s_node][1]
        e_join = entries[e_node][1]
        path: list[Point] = [start, s_join.point]
        path += [(float(index.xy[n, 0]), float(index.xy[n, 1])) for n in nodes]
        if e_join is not None:
            path += [e_join.point, target_pt]
        best_path, best_nodes = path, nodes

    if best_path is None or not math.isfinite(best_cost):
        return failure(
            PLANNER,
            "target unreachable: no path along the network from the start's join point to the target "
            "(another component, or one-way edges pointing away)",
        )

    # step 4: waypoints (straight runs through nodes merged), length, turn-by-turn steps
    return success_route(
        PLANNER,
        _drop_straight_through(best_path, point_target=target_node is None),
        y_axis_azimuth_deg=y_axis_azimuth_deg,
        join_distance_m=join_d,
        node_keys=[index.keys[n] for n in best_nodes],
    )


def _drop_straight_through(path: list[Point], *, point_target: bool) -> list[Point]:
    """Remove interior network points where the route goes straight on.

    The start, its join point and the target (and the target's join point for a point target) are
    always kept, so the first (and last) off-network legs stay separate from the network legs.
    """
    pts = list(clean_waypoints(path))
    if len(pts) <= 3:
        return pts
    protect = {0, 1, len(pts) - 1} | ({len(pts) - 2} if point_target else set())
    out = [pts[0]]
    for i in range(1, len(pts) - 1):
        if i not in protect:
            a, b, c = out[-1], pts[i], pts[i + 1]
            ux, uy = b[0] - a[0], b[1] - a[1]
            vx, vy = c[0] - b[0], c[1] - b[1]
            cross = abs(ux * vy - uy * vx)
            if cross <= 1e-12 * math.hypot(ux, uy) * math.hypot(vx, vy) and ux * vx + uy * vy > 0:
                continue  # b lies straight on between a and c
        out.append(pts[i])
    out.append(pts[-1])
    return out
