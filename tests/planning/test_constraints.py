"""Motion map (constraints by construction), violation measures and the pre-send check."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from matplotlib.path import Path
from scipy.sparse.csgraph import connected_components

from gcs_loc.errors import PlanningError
from gcs_loc.mission.models import Constraints, Obstacle
from gcs_loc.planning import check_positions
from gcs_loc.planning.constraints import (
    ConstraintArrays,
    comm_violation,
    geofence_violation,
    motion_step,
    motion_violations,
    obstacle_violation,
    pair_path_min_distance,
    path_separation_violation,
    rollout,
)

finite = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    vx=st.floats(-6, 6), vy=st.floats(-6, 6), u0=finite, u1=finite,
    vmax=st.floats(1.0, 10.0), vmin_frac=st.floats(0.0, 0.9), dv=st.floats(0.05, 5.0),
    dhead=st.floats(1.0, 180.0),
)
def test_motion_step_satisfies_motion_constraints(vx, vy, u0, u1, vmax, vmin_frac, dv, dhead):
    c = ConstraintArrays.from_mission(Constraints(
        vmax_mps=vmax, vmin_mps=vmin_frac * vmax, dvmax_mps=dv, dheading_max_deg=dhead))
    v = np.array([[vx, vy]])
    speed = float(np.hypot(vx, vy))
    w = motion_step(v, np.array([[u0, u1]]), c)
    assert np.hypot(*(w - v)[0]) <= dv * (1 + 1e-9) + 1e-9, "|dv| is limited by construction"
    # from a state inside the speed band every constraint holds; outside it, |dv| still does
    if c.vmin_mps + 1e-9 <= speed <= vmax - 1e-9:
        assert motion_violations(v, w, c) == []


def test_motion_step_reaches_the_extremes():
    c = ConstraintArrays.from_mission(Constraints(vmax_mps=8.0, dvmax_mps=2.0, dheading_max_deg=30))
    v = np.array([5.0, 0.0])
    np.testing.assert_allclose(motion_step(v, [0.0, 1.0], c), [7.0, 0.0])  # full throttle
    np.testing.assert_allclose(motion_step(v, [0.0, -1.0], c), [3.0, 0.0])  # full brake
    w = motion_step(v, [1.0, 0.0], c)
    turn = np.degrees(np.arctan2(w[1], w[0]))
    assert turn == pytest.approx(np.degrees(np.arcsin(2.0 / 5.0)))  # the |dv| disc limits the turn
    w0 = motion_step(np.zeros(2), [0.5, 1.0], c)  # from rest: any heading, up to dvmax
    assert np.hypot(*w0) == pytest.approx(2.0)


def test_rollout_integrates_positions(constraint_arrays):
    u = np.zeros((1, 1, 3, 2))
    u[..., 1] = 1.0
    pos, vel = rollout(u, [[0.0, 0.0]], [[1.0, 0.0]], 10.0, constraint_arrays)
    np.testing.assert_allclose(vel[0, 0, :, 0], [4.0, 7.0, 8.0])  # +3 m/s per tick, capped at 8
    np.testing.assert_allclose(pos[0, 0, :, 0], [40.0, 110.0, 190.0])


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 10_000))
def test_geofence_matches_matplotlib_point_in_polygon(seed):
    rng = np.random.default_rng(seed)
    ang = np.sort(rng.uniform(0, 2 * np.pi, 7))
    poly = np.column_stack([np.cos(ang), np.sin(ang)]) * rng.uniform(50, 200, (7, 1))
    pts = rng.uniform(-220, 220, (200, 2))
    viol = geofence_violation(pts, poly)
    inside = Path(poly).contains_points(pts)
    np.testing.assert_array_equal(viol > 0, ~inside)
    nearest_vertex = np.min(np.linalg.norm(pts[:, None] - poly[None], axis=-1), axis=1)
    assert np.all(viol[~inside] <= nearest_vertex[~inside] + 1e-9)


def test_comm_connected_matches_graph_components():
    rng = np.random.default_rng(2)
    for _ in range(50):
        pos = rng.uniform(0, 1000, (7, 2))
        rng_m = rng.uniform(100, 600)
        d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
        n_comp, _ = connected_components(d <= rng_m, directed=False)
        assert (comm_violation(pos, rng_m, True) == 0) == (n_comp == 1)
        lonely = np.any(np.min(d + np.diag(np.full(7, np.inf)), axis=1) > rng_m)
        assert (comm_violation(pos, rng_m, False) > 0) == lonely


def test_obstacle_violation_along_segment():
    obs = np.array([[0.0, 0.0, 10.0]])
    # both ends are outside but the segment passes through the centre
    assert obstacle_violation(np.array([-50.0, 0.0]), np.array([50.0, 0.0]), obs) == pytest.approx(10.0)
    assert obstacle_violation(np.array([-50.0, 20.0]), np.array([50.0, 20.0]), obs) == 0.0


def test_separation_counts_fixed_drones():
    pos = np.array([[0.0, 0.0], [100.0, 0.0]])  # hovering: the path is a point
    assert path_separation_violation(pos, pos, 30.0) == 0.0
    fixed = np.array([[50.0, 0.0]])
    # a step towards a drone outside the plan, from 50 m to 10 m of it: 20 m inside the limit
    toward = np.array([[40.0, 0.0], [100.0, 0.0]])
    assert path_separation_violation(pos, toward, 30.0, fixed) == pytest.approx(20.0)
    # the planner's soft penalty counts a hovering drone 10 m from a fixed one in full
    near = np.array([[10.0, 0.0]])
    assert path_separation_violation(pos, pos, 30.0, near) == 0.0
    assert path_separation_violation(pos, pos, 30.0, near, allow_opening=False) == pytest.approx(20.0)


def test_a_pair_already_too_close_may_open_the_gap_not_close_it():
    """Two drones (or a drone and one outside the plan) that start 10 m apart, under the 30 m
    minimum: holding or moving apart passes, coming closer violates by how much closer."""
    prev = np.array([[0.0, 0.0], [10.0, 0.0]])
    assert path_separation_violation(prev, prev, 30.0) == 0.0
    apart = np.array([[-50.0, 0.0], [10.0, 0.0]])
    assert path_separation_violation(prev, apart, 30.0) == 0.0
    closer = np.array([[4.0, 0.0], [10.0, 0.0]])
    assert path_separation_violation(prev, closer, 30.0) == pytest.approx(4.0)
    # crossing: the pair passes through each other although the end points are 10 m apart
    crossed = np.array([[10.0, 0.0], [0.0, 0.0]])
    assert path_separation_violation(prev, crossed, 30.0) == pytest.approx(10.0)
    one = prev[:1]
    fixed = prev[1:]
    assert path_separation_violation(one, one, 30.0, fixed) == 0.0
    assert path_separation_violation(one, apart[:1], 30.0, fixed) == 0.0
    assert path_separation_violation(one, closer[:1], 30.0, fixed) == pytest.approx(4.0)
    # the pre-send check: the same rule, both for a live pair and against a held drone
    c = Constraints(min_separation_m=30)
    for alive in (np.ones(2, bool), np.array([True, False])):
        assert check_positions(prev, prev, c, alive) == []
        assert check_positions(prev, apart, c, alive) == []
        msgs = check_positions(prev, closer, c, alive)
        assert msgs == ["drones 0 and 1, 10.0 m apart (minimum 30.0 m), would close to 6.0 m"]


def test_path_separation_matches_dense_time_sampling():
    """Closed-form closest approach vs the pair's distance sampled at 5,001 instants."""
    rng = np.random.default_rng(7)
    prev = rng.uniform(-100.0, 100.0, (60, 4, 2))
    nxt = prev + rng.uniform(-150.0, 150.0, (60, 4, 2))
    nxt[:5] = prev[:5]  # no motion: the distance is constant
    d = pair_path_min_distance(prev, nxt)
    s = np.linspace(0.0, 1.0, 5001)[:, None, None, None]
    path = prev + s * (nxt - prev)  # (S, B, M, 2)
    dense = np.linalg.norm(path[..., :, None, :] - path[..., None, :, :], axis=-1).min(0)
    assert np.allclose(d, dense, atol=0.1)  # sampling resolution: ≤ 420 m / 5,000 steps
    assert np.all(d <= np.linalg.norm(nxt[:, :, None] - nxt[:, None], axis=-1) + 1e-9)
    # the violation: sum over pairs, never below the end-point measure, fixed drones included
    fixed = np.array([[0.0, 0.0]])
    v = path_separation_violation(prev, nxt, 60.0, fixed)
    iu = np.triu_indices(4, 1)
    a, ab = prev[:, :, None, :], (nxt - prev)[:, :, None, :]
    t = np.clip(np.sum((fixed - a) * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-300), 0, 1)
    dfix = np.linalg.norm(fixed - a - t[..., None] * ab, axis=-1)
    # the limit of a pair that starts closer than 60 m is its start distance (dense[s=0])
    d0 = np.linalg.norm(prev[:, :, None] - prev[:, None], axis=-1)[:, iu[0], iu[1]]
    f0 = np.linalg.norm(prev[:, :, None] - fixed, axis=-1)
    want = (np.maximum(np.minimum(60.0, d0) - dense[:, iu[0], iu[1]], 0).sum(-1)
            + np.maximum(np.minimum(60.0, f0) - dfix, 0).sum((-1, -2)))
    assert np.allclose(v, want, atol=0.6)
    # never below the same measure at the end points alone (the end is on the path)
    d_end = np.linalg.norm(nxt[:, :, None] - nxt[:, None], axis=-1)[:, iu[0], iu[1]]
    d_fix = np.linalg.norm(nxt[:, :, None] - fixed, axis=-1)
    at_end = (np.maximum(np.minimum(60.0, d0) - d_end, 0).sum(-1)
              + np.maximum(np.minimum(60.0, f0) - d_fix, 0).sum((-1, -2)))
    assert np.all(v >= at_end - 1e-9)


def test_check_positions_reports_each_violation():
    c = Constraints(min_separation_m=30, obstacles=[Obstacle(x_m=0, y_m=100, radius_m=20)],
                    obstacle_margin_m=5, geofence=[(-200, -200), (200, -200), (200, 200), (-200, 200)])
    prev = np.array([[0.0, 0.0], [50.0, 0.0], [-100.0, 0.0]])
    ok = np.array([[0.0, 50.0], [60.0, 0.0], [-100.0, 0.0]])
    assert check_positions(prev, ok, c, np.ones(3, bool)) == []
    bad = np.array([[0.0, 200.0], [250.0, 0.0], [-100.0, 10.0]])  # through obstacle, out, too close
    msgs = check_positions(prev, np.vstack([bad[:2], [[-100.0, 10.0]]]), c, np.ones(3, bool))
    assert any("obstacle" in s for s in msgs)
    assert any("geofence" in s for s in msgs)
    close = np.array([[0.0, 0.0], [10.0, 0.0], [-100.0, 0.0]])
    assert any("apart" in s for s in check_positions(prev, close, c, np.ones(3, bool)))
    with pytest.raises(PlanningError):
        check_positions(prev, ok[:2], c, np.ones(3, bool))
    assert check_positions(prev, np.full((3, 2), np.nan), c, np.ones(3, bool)) == [
        "positions are not finite"
    ]
