"""Paths home around obstacles (``gcs_loc.planning.homing``): never inside an inflated circle
(checked densely along the path), inside the geofence, no longer than needed against an exact
tangent-arc length (one circle) and a fine any-angle grid search (several), straight when
nothing is in the way, and a clear error when there is no way home."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from gcs_loc.planning.homing import (
    HomingError,
    inflated_circles_m,
    path_length_m,
    segment_clearance_m,
    shortest_path_home_m,
)

FENCE = [[-3000, -3000], [4000, -3000], [4000, 4000], [-3000, 4000]]


def _dense(path: np.ndarray, step_m: float = 0.25) -> np.ndarray:
    """(S, 2) points every ``step_m`` along a polyline."""
    pts = [path[:1]]
    for a, b in zip(path[:-1], path[1:], strict=True):
        n = max(2, int(np.ceil(np.hypot(*(b - a)) / step_m)) + 1)
        pts.append(a + np.linspace(0, 1, n)[1:, None] * (b - a))
    return np.concatenate(pts)


def _min_clearance_m(path: np.ndarray, circles: np.ndarray) -> float:
    p = _dense(path)
    d = np.hypot(p[:, None, 0] - circles[None, :, 0], p[:, None, 1] - circles[None, :, 1])
    return float(np.min(d - circles[None, :, 2]))


def _tangent_arc_m(a: np.ndarray, b: np.ndarray, c: np.ndarray, r: float) -> float:
    """The exact shortest length from a to b around one circle that blocks the straight line."""
    da, db = np.hypot(*(a - c)), np.hypot(*(b - c))
    cos_t = np.dot(a - c, b - c) / (da * db)
    theta = np.arccos(np.clip(cos_t, -1, 1)) - np.arccos(r / da) - np.arccos(r / db)
    return float(np.sqrt(da**2 - r**2) + np.sqrt(db**2 - r**2) + r * theta)


def _grid_reference_m(a, b, circles, lo, hi, cell_m=5.0) -> float:
    """Brute force: Dijkstra on a fine grid whose moves go to every cell within 4 cells (32
    headings, at most ~1 % longer than any-angle), each move clearing every circle."""
    xs = np.arange(lo[0], hi[0] + cell_m / 2, cell_m)
    ys = np.arange(lo[1], hi[1] + cell_m / 2, cell_m)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    nx, ny = len(xs), len(ys)
    moves = [(dx, dy) for dx in range(-4, 5) for dy in range(-4, 5)
             if (dx, dy) != (0, 0) and np.gcd(dx, dy) == 1]
    src, dst = [], []
    ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    ix, iy = ix.ravel(), iy.ravel()
    for dx, dy in moves:
        jx, jy = ix + dx, iy + dy
        ok = (jx >= 0) & (jx < nx) & (jy >= 0) & (jy < ny)
        src.append((ix * ny + iy)[ok])
        dst.append((jx * ny + jy)[ok])
    src, dst = np.concatenate(src), np.concatenate(dst)
    clear = np.ones(len(src), dtype=bool)
    for i in range(0, len(src), 100_000):
        s = slice(i, i + 100_000)
        clear[s] = np.all(segment_clearance_m(pts[src[s]], pts[dst[s]], circles) > 0, axis=1)
    src, dst = src[clear], dst[clear]
    w = np.hypot(*(pts[src] - pts[dst]).T)
    g = coo_matrix((w, (src, dst)), shape=(len(pts), len(pts))).tocsr()
    ia = int(np.argmin(np.hypot(*(pts - a).T)))
    ib = int(np.argmin(np.hypot(*(pts - b).T)))
    assert np.allclose(pts[ia], a) and np.allclose(pts[ib], b)
    return float(dijkstra(g, indices=ia)[ib])


def test_the_path_is_straight_when_nothing_is_in_the_way() -> None:
    c = inflated_circles_m([[600, 500, 80]], 25)
    p = shortest_path_home_m([100, 900], [0, 0], c, FENCE)
    assert p.shape == (2, 2)
    assert np.allclose(p, [[100, 900], [0, 0]])
    assert shortest_path_home_m([5, 5], [0, 0], np.zeros((0, 3)), None).shape == (2, 2)


def test_around_one_obstacle_the_path_is_the_tangent_arc_within_the_polygon_factor() -> None:
    a, b = np.array([1200.0, 1000.0]), np.array([0.0, 0.0])
    c = inflated_circles_m([[600, 500, 80]], 25)
    p = shortest_path_home_m(a, b, c, FENCE, sides=16)
    exact = _tangent_arc_m(a, b, c[0, :2], c[0, 2])
    assert exact > np.hypot(*(a - b)) + 1.0            # the obstacle is in the way
    assert exact - 1e-6 <= path_length_m(p) <= exact / np.cos(np.pi / 16)
    assert _min_clearance_m(p, c) > 0.0
    assert np.allclose(p[0], a) and np.allclose(p[-1], b)


@pytest.mark.parametrize("seed", range(6))
def test_random_obstacle_fields_never_entered_and_no_longer_than_a_fine_grid(seed: int) -> None:
    rng = np.random.default_rng(seed)
    obstacles = np.column_stack([rng.uniform(-250, 250, (6, 2)), rng.uniform(20, 60, 6)])
    c = inflated_circles_m(obstacles, 15)
    a, b = np.array([-300.0, -300.0]), np.array([300.0, 300.0])
    # the drone and its home outside every circle
    assert not np.any(np.hypot(*(c[:, :2] - a).T) < c[:, 2])
    assert not np.any(np.hypot(*(c[:, :2] - b).T) < c[:, 2])
    p = shortest_path_home_m(a, b, c, FENCE, sides=16)
    assert _min_clearance_m(p, c) > 0.0
    ref = _grid_reference_m(a, b, c, (-400, -400), (400, 400))
    length = path_length_m(p)
    # the polygons cost at most 2 %, the grid's headings at most ~1.5 % the other way
    assert 0.97 * ref <= length <= 1.03 * ref, (length, ref)


def test_a_path_stays_inside_a_fence_that_is_not_convex() -> None:
    # a U: home in the left arm, the drone in the right one; the straight line leaves the fence
    fence = [[0, 0], [300, 0], [300, 300], [200, 300], [200, 100], [100, 100], [100, 300],
             [0, 300]]
    p = shortest_path_home_m([250, 250], [50, 250], np.zeros((0, 3)), fence)
    assert len(p) > 2
    poly = shapely.Polygon(fence)
    assert poly.covers(shapely.LineString(p))
    # around the notch's two corners: no longer than down, across and up again
    assert path_length_m(p) < 2 * 150 + 200 + 1.0


def test_a_home_inside_an_obstacle_margin_is_refused_by_name() -> None:
    c = inflated_circles_m([[600, 500, 80]], 25)
    with pytest.raises(HomingError, match=r"home \(600, 400\) m is inside obstacle 0"):
        shortest_path_home_m([0, 0], [600, 400], c, FENCE)


def test_a_home_walled_off_by_obstacles_has_no_path() -> None:
    ang = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    ring = np.column_stack([300 * np.cos(ang), 300 * np.sin(ang), np.full(12, 90.0)])
    with pytest.raises(HomingError, match="no path"):
        shortest_path_home_m([1000, 0], [0, 0], inflated_circles_m(ring, 10), FENCE)


def test_a_home_or_drone_outside_the_fence_is_refused() -> None:
    with pytest.raises(HomingError, match="home .* outside the geofence"):
        shortest_path_home_m([0, 0], [5000, 0], np.zeros((0, 3)), FENCE)
    with pytest.raises(HomingError, match="drone .* outside the geofence"):
        shortest_path_home_m([5000, 0], [0, 0], np.zeros((0, 3)), FENCE)


def test_a_drone_within_the_margin_leaves_it_radially_first_and_one_inside_is_refused() -> None:
    obstacles = np.array([[0.0, 0.0, 80.0]])
    c = inflated_circles_m(obstacles, 25)
    p = shortest_path_home_m([90, 0], [-300, 0], c, FENCE, obstacles_m=obstacles)
    assert np.allclose(p[1], [106, 0])               # straight out to the margin (+1 m)
    assert _min_clearance_m(p[1:], c) > 0.0
    with pytest.raises(HomingError, match="inside an obstacle"):
        shortest_path_home_m([50, 0], [-300, 0], c, FENCE, obstacles_m=obstacles)
