"""Paper A's simple navigation on its LED grid (Liu et al., JEIT 2022, §5.2 steps 1–4, §6.4 example).

The cart may drive only on the grid lines x = x_i, y = y_j between the outer lines (the "田" grid of
§5.1). Coordinates are venue metres; Paper A's "north" is *smaller y* (its y axis points south), so the
compass cases below read exactly as in the paper and the digest: N means y < y_1.

Algorithm (as printed; generalised from 3×3 to any n×m grid with n, m ≥ 2)
---------------------------------------------------------------------------
1. On a path already (x within ``tol_m`` of some x_i with y inside the grid's y extent, or likewise
   for y)? → step 3. Else inside the grid area → 2-1, outside → 2-2.
2-1. Inside: move perpendicular to the nearest grid line, the smallest of |x − x_i|, |y − y_j|.
2-2. Outside, eight compass cases: N (y < y_1, x_1 ≤ x ≤ x_n) → (x, y_1); S (y > y_m) → (x, y_m);
     W (x < x_1, y_1 ≤ y ≤ y_m) → (x_1, y); E (x > x_n) → (x_n, y); NW → (x_1, y_1); NE → (x_n, y_1);
     SW → (x_1, y_m); SE → (x_n, y_m).
3/4. On an east-west line (y = y_j): along x to x', then along y to y' (4-1). On a north-south line
     (x = x_i): along y to y', then along x to x' (4-2). After 2-2's W/E cases the cart is on a north-south
     line, so it moves along y first — exactly what the §6.4 example does.

Choices where the paper is silent (documented, tested)
------------------------------------------------------
* **Tolerance.** The paper compares coordinates for equality; fixes are floats, so "equal" means within
  ``tol_m`` (1 mm default: far below Paper A's ≈ 4 cm positioning error, so it absorbs only rounding,
  e.g. the paper's coordinates printed to the millimetre). A start within tolerance but not exactly on
  a line gets a short perpendicular *snap* leg onto the nearest point of the network (dropped when
  zero), so every later leg is exactly on the grid.
* **Ties in 2-1.** The first minimum in the paper's listing order wins: |x − x_1|, |x − x_2|, …,
  then |y − y_1|, … — i.e. north-south lines before east-west lines, lower index first.
* **Intersections in step 3** (after the corner cases NW/NE/SW/SE, or a start on an intersection): the
  paper tests east-west first, so step 4-1 (x first). Either order has the same length (the paper's
  own remark: all monotone paths between opposite corners of a rectangle are equally long).
* **Target.** The paper routes only to the spot under an LED, i.e. a grid intersection. A target within
  ``tol_m`` of an intersection is snapped onto it; any other target gives ``success=False`` (step 4 would
  leave the grid for targets elsewhere). Use :func:`~app.algorithms.navigation.plan_graph.plan_graph`
  for arbitrary targets.
* **Venue.** With ``size_x_m`` / ``size_y_m`` given, a start outside [0, size_x] × [0, size_y] gives
  ``success=False``; the paper assumes a fix inside the room.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from app.algorithms.navigation.graph import _point
from app.algorithms.navigation.results import Point, Route, check_azimuth, failure, success_route

PLANNER = "paper_a_grid"

#: the nine cases :func:`grid_case` can return besides "on_path" and "inside"
COMPASS_CASES = ("N", "S", "W", "E", "NW", "NE", "SW", "SE")


def _grid_lines(values: Sequence[float], name: str) -> tuple[float, ...]:
    try:
        arr = np.asarray(values, dtype=float).ravel()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a sequence of grid-line coordinates in metres") from exc
    if arr.size < 2 or not np.all(np.isfinite(arr)):
        raise ValueError(
            f"{name} must hold at least 2 finite grid-line coordinates in metres, got {values!r}"
        )
    arr = np.sort(arr)
    if np.min(np.diff(arr)) <= 0:
        raise ValueError(f"{name} must not repeat a grid line, got {values!r}")
    return tuple(float(v) for v in arr)


def _check_tol(tol_m: float) -> float:
    if isinstance(tol_m, bool) or not isinstance(tol_m, (int, float)):
        raise ValueError(f"tol_m must be a finite non-negative number of metres, got {tol_m!r}")
    if not math.isfinite(tol_m) or tol_m < 0:
        raise ValueError(f"tol_m must be a finite non-negative number of metres, got {tol_m!r}")
    return float(tol_m)


def _on_path_snap(p: Point, gx: tuple[float, ...], gy: tuple[float, ...], tol: float) -> Point | None:
    """Step 1: the nearest network point if ``p`` is within ``tol`` of a line inside the grid, else None."""
    x, y = p
    best: tuple[float, Point] | None = None
    # north-south lines first (the paper compares x with x_1…x_3 before y with y_1…y_3)
    if gy[0] - tol <= y <= gy[-1] + tol:
        for xi in gx:
            d = abs(x - xi)
            if d <= tol and (best is None or d < best[0]):
                best = (d, (xi, min(max(y, gy[0]), gy[-1])))
    if gx[0] - tol <= x <= gx[-1] + tol:
        for yj in gy:
            d = abs(y - yj)
            if d <= tol and (best is None or d < best[0]):
                best = (d, (min(max(x, gx[0]), gx[-1]), yj))
    return None if best is None else best[1]


def grid_case(
    start_xy: Sequence[float], xs: Sequence[float], ys: Sequence[float], *, tol_m: float = 1e-3
) -> str:
    """Which branch of Paper A's step 1 / 2-2 a start falls into.

    Parameters
    ----------
    start_xy : (float, float)
        Start, venue metres.
    xs, ys : sequence of float
        Grid lines (≥ 2 each), metres.
    tol_m : float
        Step 1's equality tolerance, metres.

    Returns
    -------
    str
        "on_path" (step 1 → 3), "inside" (step 2-1), or one of the compass cases of step 2-2:
        "N", "S", "W", "E", "NW", "NE", "SW", "SE" (N = smaller y, Paper A's axes).
    """
    gx, gy = _grid_lines(xs, "xs"), _grid_lines(ys, "ys")
    p = _point(start_xy, "start_xy")
    return _case(p, gx, gy, _check_tol(tol_m))


def _case(p: Point, gx: tuple[float, ...], gy: tuple[float, ...], tol: float) -> str:
    x, y = p
    # step 1: already on a safe path?
    if _on_path_snap(p, gx, gy, tol) is not None:
        return "on_path"
    # step 1 (cont.): inside the area the paths enclose?
    if gx[0] < x < gx[-1] and gy[0] < y < gy[-1]:
        return "inside"
    # step 2-2: the eight compass cases (N = y < y_1, Paper A's y points south)
    west, east = x < gx[0], x > gx[-1]
    north, south = y < gy[0], y > gy[-1]
    ns = "N" if north else "S" if south else ""
    ew = "W" if west else "E" if east else ""
    return ns + ew


def plan_grid(
    start_xy: Sequence[float],
    target_xy: Sequence[float],
    xs: Sequence[float],
    ys: Sequence[float],
    *,
    tol_m: float = 1e-3,
    size_x_m: float | None = None,
    size_y_m: float | None = None,
    y_axis_azimuth_deg: float = 0.0,
) -> Route:
    """Route from a fix to the spot under an LED with Paper A's §5.2 algorithm, steps 1–4.

    Parameters
    ----------
    start_xy : (float, float)
        The cart's fix, venue metres.
    target_xy : (float, float)
        The target, venue metres: a grid intersection (the spot under an LED), within ``tol_m``.
    xs, ys : sequence of float
        Grid lines x = x_i and y = y_j in metres (≥ 2 each, any order). Paper A: (0.465, 1.484, 2.503)
        and (0.578, 1.578, 2.578).
    tol_m : float
        Step 1's equality tolerance, metres (default 1 mm; see the module notes).
    size_x_m, size_y_m : float, optional
        Venue extent in metres; when both are given, a start outside it is reported as no route.
    y_axis_azimuth_deg : float
        Compass bearing of venue +y, used only for the words of the turn-by-turn steps.

    Returns
    -------
    Route
        ``planner`` "paper_a_grid". Waypoints: start, the point where the cart reaches the network (steps
        1/2), the turn of step 4, the target — duplicates dropped. ``success`` False (with ``reason``) for a
        target off the grid intersections or a start outside the venue.

    Raises
    ------
    ValueError
        Malformed ``start_xy``, ``target_xy``, ``xs``, ``ys``, ``tol_m`` or venue size.

    Examples
    --------
    Paper A §6.4: target LED 5, fix (0.304, 2.478), due west of the grid.

    >>> r = plan_grid((0.304, 2.478), (1.484, 1.578), (0.465, 1.484, 2.503), (0.578, 1.578, 2.578))
    >>> r.waypoints
    ((0.304, 2.478), (0.465, 2.478), (0.465, 1.578), (1.484, 1.578))
    """
    start = _point(start_xy, "start_xy")
    target = _point(target_xy, "target_xy")
    gx, gy = _grid_lines(xs, "xs"), _grid_lines(ys, "ys")
    tol = _check_tol(tol_m)
    check_azimuth(y_axis_azimuth_deg)
    if (size_x_m is None) != (size_y_m is None):
        raise ValueError("size_x_m and size_y_m must be given together")
    if size_x_m is not None and size_y_m is not None:
        for name, v in (("size_x_m", size_x_m), ("size_y_m", size_y_m)):
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be a finite positive number of metres, got {v!r}")
        if not (0.0 <= start[0] <= size_x_m and 0.0 <= start[1] <= size_y_m):
            return failure(
                PLANNER,
                f"start ({start[0]:.3f}, {start[1]:.3f}) is outside the venue "
                f"[0, {size_x_m}] × [0, {size_y_m}] m",
            )

    # the target must be under an LED, i.e. on a grid intersection (snapped within tol_m)
    ti = int(np.argmin([abs(target[0] - v) for v in gx]))
    tj = int(np.argmin([abs(target[1] - v) for v in gy]))
    if abs(target[0] - gx[ti]) > tol or abs(target[1] - gy[tj]) > tol:
        return failure(
            PLANNER,
            f"target ({target[0]:.3f}, {target[1]:.3f}) is not a grid intersection: Paper A's algorithm "
            "routes only to the spot under an LED (use the graph planner for other targets)",
        )
    tx, ty = gx[ti], gy[tj]
    x, y = start

    case = _case(start, gx, gy, tol)
    if case == "on_path":
        # step 1: already on a safe path; snap (a zero or sub-tolerance leg) onto the nearest line point
        snapped = _on_path_snap(start, gx, gy, tol)
        assert snapped is not None
        entry = snapped
    elif case == "inside":
        # step 2-1: sort the distances |x − x_i|, |y − y_j| and move to the nearest line (first minimum
        # in the paper's order — north-south lines, then east-west lines — wins a tie)
        dists = [abs(x - v) for v in gx] + [abs(y - v) for v in gy]
        k = int(np.argmin(dists))
        entry = (gx[k], y) if k < len(gx) else (x, gy[k - len(gx)])
    else:
        # step 2-2: the eight compass cases (N: y < y_1 → (x, y_1); NW → (x_1, y_1); …)
        ex = gx[0] if "W" in case else gx[-1] if "E" in case else x
        ey = gy[0] if "N" in case else gy[-1] if "S" in case else y
        entry = (ex, ey)

    # step 3: which kind of line is the cart on now? (exact: entry's coordinates are grid values)
    on_east_west = entry[1] in gy
    if on_east_west:
        # step 4-1: along x to x' on the east-west line, then along y to y' (also at intersections)
        turn = (tx, entry[1])
    else:
        # step 4-2: along y to y' on the north-south line, then along x to x'
        turn = (entry[0], ty)
    join = math.hypot(entry[0] - x, entry[1] - y)
    return success_route(
        PLANNER,
        [start, entry, turn, (tx, ty)],
        y_axis_azimuth_deg=y_axis_azimuth_deg,
        join_distance_m=join,
    )
