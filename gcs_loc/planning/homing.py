"""Shortest paths home around circular obstacles, inside a geofence (pure numeric).

The return-and-land sequence (:mod:`gcs_loc.guidance.ending`) flies each drone home along the
path this module finds, at the drone's own return altitude, instead of the vehicle's straight
RTL line. The path is the shortest on a *visibility graph*: its nodes are the drone, its home,
the vertices of a regular polygon circumscribing each inflated obstacle circle (the polygon's
edges touch the circle from outside, so a path along them never enters it) and the vertices of
the geofence pulled slightly inwards (for a fence that is not convex); its edges are the
straight segments between two nodes that clear every inflated circle and stay inside the fence;
Dijkstra (``scipy.sparse.csgraph``) picks the shortest. With ``sides`` polygon vertices the path
is at most ``1 / cos(pi / sides) - 1`` (2 % for 16) longer than the true shortest path, which
hugs the circles' arcs.

No sockets, clocks or MAVLink: positions are metres in the mission's local frame (x east,
y north).
"""

from __future__ import annotations

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from gcs_loc.errors import PlanningError

__all__ = ["HomingError", "inflated_circles_m", "segment_clearance_m", "segments_clear",
           "shortest_path_home_m", "path_length_m", "HOMING_EXTRA_MARGIN_M"]

# added to every obstacle's ``radius + obstacle_margin`` by the return: the drone switches to its
# next waypoint a few metres before reaching one, and so cuts corners by about that much
HOMING_EXTRA_MARGIN_M = 5.0
# segments examined against all circles at once (bounds the (E, K) work arrays)
_CHUNK = 200_000


class HomingError(PlanningError):
    """No path home: the home is inside an inflated obstacle or outside the geofence, the drone
    is outside the geofence or inside an obstacle itself, or the obstacles wall the home off."""


def inflated_circles_m(obstacles: ArrayLike, margin_m: float) -> NDArray[np.float64]:
    """(K, 3) ``x_m, y_m, radius_m + margin_m`` of (K, 3) obstacles ``x_m, y_m, radius_m``."""
    c = np.asarray(obstacles, dtype=np.float64).reshape(-1, 3).copy()
    c[:, 2] += float(margin_m)
    return c


def segment_clearance_m(a_m: ArrayLike, b_m: ArrayLike,
                        circles_m: ArrayLike) -> NDArray[np.float64]:
    """(E, K) distance from each circle's centre to each segment, minus the circle's radius
    (negative: the segment enters the circle).

    Parameters
    ----------
    a_m, b_m : (E, 2) array_like
        Segment ends, m.
    circles_m : (K, 3) array_like
        ``x_m, y_m, radius_m``.
    """
    a = np.asarray(a_m, dtype=np.float64).reshape(-1, 2)
    b = np.asarray(b_m, dtype=np.float64).reshape(-1, 2)
    c = np.asarray(circles_m, dtype=np.float64).reshape(-1, 3)
    ab = b - a                                                     # (E, 2)
    ac = c[None, :, :2] - a[:, None, :]                            # (E, K, 2)
    ll = np.einsum("ed,ed->e", ab, ab)                             # (E,)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.einsum("ekd,ed->ek", ac, ab) / ll[:, None]
    t = np.clip(np.nan_to_num(t, nan=0.0), 0.0, 1.0)               # (E, K)
    d = ac - t[:, :, None] * ab[:, None, :]
    return np.hypot(d[..., 0], d[..., 1]) - c[None, :, 2]


def segments_clear(a_m: ArrayLike, b_m: ArrayLike, circles_m: ArrayLike,
                   fence: shapely.Polygon | None) -> NDArray[np.bool_]:
    """(E,) True where segment ``a -> b`` clears every circle and lies inside ``fence``."""
    a = np.asarray(a_m, dtype=np.float64).reshape(-1, 2)
    b = np.asarray(b_m, dtype=np.float64).reshape(-1, 2)
    c = np.asarray(circles_m, dtype=np.float64).reshape(-1, 3)
    ok = np.ones(len(a), dtype=bool)
    if len(c):
        for i in range(0, len(a), max(1, _CHUNK // len(c))):
            j = slice(i, i + max(1, _CHUNK // len(c)))
            ok[j] = np.all(segment_clearance_m(a[j], b[j], c) > 0.0, axis=1)
    if fence is not None and ok.any():
        idx = np.flatnonzero(ok)
        lines = shapely.linestrings(np.stack([a[idx], b[idx]], axis=1))
        ok[idx] = shapely.covers(fence, lines)
    return ok


def path_length_m(path_m: ArrayLike) -> float:
    """Length of a (P, 2) polyline, m."""
    p = np.asarray(path_m, dtype=np.float64).reshape(-1, 2)
    return float(np.sum(np.hypot(*np.diff(p, axis=0).T)))


def _polygon_nodes_m(circles_m: NDArray, sides: int) -> NDArray[np.float64]:
    """(K * sides, 2) vertices of a regular polygon circumscribing each circle (a hair outside:
    its edges then clear the circle)."""
    ang = 2 * np.pi * np.arange(sides) / sides
    rad = circles_m[:, 2] / np.cos(np.pi / sides) * (1 + 1e-6) + 1e-3        # (K,)
    x = circles_m[:, None, 0] + rad[:, None] * np.cos(ang)[None, :]
    y = circles_m[:, None, 1] + rad[:, None] * np.sin(ang)[None, :]
    return np.stack([x.ravel(), y.ravel()], axis=1)


def _inside_circle(p_m: NDArray, circles_m: NDArray) -> NDArray[np.bool_]:
    """(N, K) True where point n is strictly inside circle k."""
    d = np.hypot(p_m[:, None, 0] - circles_m[None, :, 0], p_m[:, None, 1] - circles_m[None, :, 1])
    return d < circles_m[None, :, 2]


def _escape_m(start: NDArray, circles_m: NDArray) -> NDArray[np.float64] | None:
    """The point just outside the inflated circle(s) the start is in, radially from the deepest
    one's centre; None when the start is in none."""
    inside = _inside_circle(start[None], circles_m)[0]
    if not inside.any():
        return None
    k = int(np.flatnonzero(inside)[np.argmax(circles_m[inside, 2] - np.hypot(
        *(start - circles_m[inside, :2]).T))])
    away = start - circles_m[k, :2]
    n = float(np.hypot(*away))
    unit = away / n if n > 1e-9 else np.array([1.0, 0.0])
    return circles_m[k, :2] + unit * (circles_m[k, 2] + 1.0)


def shortest_path_home_m(
    start_m: ArrayLike,
    home_m: ArrayLike,
    circles_m: ArrayLike,
    geofence_m: ArrayLike | None = None,
    sides: int = 16,
    obstacles_m: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """The shortest path from ``start_m`` to ``home_m`` that keeps out of every circle and
    inside the geofence.

    Parameters
    ----------
    start_m, home_m : (2,) array_like
        Where the drone is and its home, m (local x east, y north).
    circles_m : (K, 3) array_like
        Keep-out circles ``x_m, y_m, radius_m`` (the obstacles already inflated by the margin:
        :func:`inflated_circles_m`); K may be 0.
    geofence_m : (V, 2) array_like, optional
        The geofence polygon, m; None: no fence.
    sides : int
        Vertices of the polygon circumscribing each circle (>= 6).
    obstacles_m : (K, 3) array_like, optional
        The obstacles themselves (``radius_m`` not inflated). A start inside the inflated circle
        but outside every obstacle first leaves the circle radially (the drone is already within
        the margin: the quickest way out); a start inside an obstacle is refused. None: the
        start must be outside every circle.

    Returns
    -------
    (P, 2) ndarray
        Waypoints, m, from ``start_m`` (first row) to ``home_m`` (last row); P = 2 when the
        straight line is clear.

    Raises
    ------
    HomingError
        The home inside a circle or outside the fence, the start outside the fence or inside an
        obstacle, or no path.
    """
    if sides < 6:
        raise ValueError(f"sides must be >= 6, got {sides}")
    start = np.asarray(start_m, dtype=np.float64).reshape(2)
    home = np.asarray(home_m, dtype=np.float64).reshape(2)
    circles = np.asarray(circles_m, dtype=np.float64).reshape(-1, 3)
    if not (np.all(np.isfinite(start)) and np.all(np.isfinite(home))):
        raise HomingError(f"position or home not finite (drone {start}, home {home})")
    fence = None
    if geofence_m is not None:
        fence = shapely.Polygon(np.asarray(geofence_m, dtype=np.float64).reshape(-1, 2))
        if not fence.is_valid:
            fence = fence.buffer(0)
        shapely.prepare(fence)
    inside_home = np.flatnonzero(_inside_circle(home[None], circles)[0])
    if inside_home.size:
        k = int(inside_home[0])
        raise HomingError(f"home ({home[0]:.0f}, {home[1]:.0f}) m is inside obstacle {k} "
                          f"(centre ({circles[k, 0]:.0f}, {circles[k, 1]:.0f}) m, "
                          f"{circles[k, 2]:.0f} m with the margin)")
    if fence is not None and not shapely.covers(fence, shapely.points(home)):
        raise HomingError(f"home ({home[0]:.0f}, {home[1]:.0f}) m is outside the geofence")
    if fence is not None and not shapely.covers(fence, shapely.points(start)):
        raise HomingError(f"drone at ({start[0]:.0f}, {start[1]:.0f}) m is outside the geofence")
    head = [start]
    escape = _escape_m(start, circles)
    if escape is not None:
        if obstacles_m is None or _inside_circle(start[None], np.asarray(
                obstacles_m, dtype=np.float64).reshape(-1, 3))[0].any():
            raise HomingError(f"drone at ({start[0]:.0f}, {start[1]:.0f}) m is inside an "
                              "obstacle")
        if _inside_circle(escape[None], circles)[0].any() or (
                fence is not None and not shapely.covers(fence, shapely.points(escape))):
            raise HomingError(f"drone at ({start[0]:.0f}, {start[1]:.0f}) m cannot leave the "
                              "obstacle margin it is in")
        head.append(escape)
        start = escape
    if segments_clear(start[None], home[None], circles, fence)[0]:
        return np.array([*head, home])
    nodes = [start[None], home[None], _polygon_nodes_m(circles, sides)]
    if fence is not None:
        inner = fence.buffer(-1.0, join_style="mitre")
        if not inner.is_empty:
            for poly in getattr(inner, "geoms", [inner]):
                nodes.append(np.asarray(poly.exterior.coords)[:-1])
    p = np.concatenate(nodes)                                       # (N, 2)
    keep = ~_inside_circle(p, circles).any(axis=1)
    if fence is not None:
        keep &= shapely.covers(fence, shapely.points(p))
    keep[:2] = True
    p = p[keep]
    i, j = np.triu_indices(len(p), k=1)
    ok = segments_clear(p[i], p[j], circles, fence)
    i, j = i[ok], j[ok]
    w = np.hypot(*(p[i] - p[j]).T)
    graph = coo_matrix((w, (i, j)), shape=(len(p), len(p))).tocsr()
    dist, pred = dijkstra(graph, directed=False, indices=0, return_predecessors=True)
    if not np.isfinite(dist[1]):
        raise HomingError(f"no path from ({start[0]:.0f}, {start[1]:.0f}) m home to "
                          f"({home[0]:.0f}, {home[1]:.0f}) m around the obstacles inside the "
                          "geofence")
    route = [1]
    while route[-1] != 0:
        route.append(int(pred[route[-1]]))
    return np.array([*head[:-1], *p[route[::-1]]])
