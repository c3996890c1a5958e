"""The static-geometry baseline: the ideal configuration, and steps within the constraints."""

from __future__ import annotations

import numpy as np

from gcs_loc.experiments.baselines import (
    CurrentEstimatePredictor,
    StaticGeometryPlanner,
    ideal_radius_m,
)
from gcs_loc.mission import Constraints
from gcs_loc.planning import SwarmState, check_positions
from gcs_loc.planning.constraints import ConstraintArrays, motion_violations
from gcs_loc.rss import LogDistanceRssModel


def _planner(**kw) -> StaticGeometryPlanner:
    c = Constraints(vmax_mps=3.3333, dvmax_mps=2.0, dheading_max_deg=90, min_separation_m=30,
                    geofence=[[-4000, -4000], [6000, -4000], [6000, 6000], [-4000, 6000]], **kw)
    return StaticGeometryPlanner(c, tick_s=60.0, horizon=5, radius_m=ideal_radius_m(100.0, 1.0))


def test_ideal_radius_maximises_single_drone_information():
    model = LogDistanceRssModel(30.0, 2.5, 1.0, 0.13)
    r = np.linspace(10.0, 400.0, 391)
    uav = np.stack([r, np.zeros_like(r), np.full_like(r, 100.0)], -1)[:, None]  # (R, 1, 3)
    info = model.fim(uav, np.zeros((r.size, 2)))[:, 0, 0]
    assert abs(r[np.argmax(info)] - ideal_radius_m(100.0, 1.0)) < 3.0


def test_slots_are_a_doubled_bearing_spread_at_the_radius():
    pl = _planner()
    rng = np.random.default_rng(3)
    centre = np.array([500.0, -200.0])
    pos = rng.uniform(-300, 300, (5, 2))
    goal = pl.slots(centre, pos)
    d = goal - centre
    assert np.allclose(np.hypot(d[:, 0], d[:, 1]), pl.radius_m)
    th = np.arctan2(d[:, 1], d[:, 0])
    assert abs(np.sum(np.exp(2j * th))) < 1e-9  # evenly spread in doubled bearing
    # which makes the FIM isotropic: the A-optimal static geometry for equal ranges
    model = LogDistanceRssModel(30.0, 2.5, 1.0, 0.13)
    uav = np.column_stack([goal, np.full(5, 100.0)])
    ev = np.linalg.eigvalsh(model.fim(uav, centre))
    assert ev[0] / ev[1] > 0.999


def test_plan_moves_towards_the_slots_within_every_constraint():
    pl = _planner(obstacles=[{"x_m": 900, "y_m": 1100, "radius_m": 150}])
    pos = np.array([[0.0, 0.0], [50.0, 0.0], [0.0, 50.0], [-50.0, 0.0], [0.0, -50.0]])
    vel = np.zeros((5, 2))
    state = SwarmState(pos_m=pos, vel_mps=vel, alive=np.ones(5, bool), altitude_m=np.full(5, 100.0))
    samples = CurrentEstimatePredictor().predict_samples(np.array([[2000.0, 1500.0]]), 60.0, 5, 8,
                                                         np.random.default_rng(0))
    assert samples.shape == (5, 8, 2) and np.all(samples == [2000.0, 1500.0])
    res = pl.plan(state, samples, np.random.default_rng(0))
    assert res.feasible and not check_positions(pos, res.next_pos_m, pl.constraints, np.ones(5, bool))
    c = ConstraintArrays.from_mission(pl.constraints)
    assert motion_violations(vel, res.next_vel_mps, c) == []
    step = np.hypot(*(res.next_pos_m - pos).T)
    assert np.all(step <= c.vmax_mps * 60.0 + 1e-6) and np.all(step > 0.5 * c.dvmax_mps * 60.0)
    goal = pl.slots(samples[0].mean(0), pos)
    assert np.all(np.hypot(*(res.next_pos_m - goal).T) < np.hypot(*(pos - goal).T))
    assert res.trajectory_m.shape == (5, 5, 2)


def test_a_lost_drone_holds():
    pl = _planner()
    pos = np.array([[0.0, 0.0], [100.0, 0.0], [0.0, 100.0]])
    alive = np.array([True, False, True])
    state = SwarmState(pos_m=pos, vel_mps=np.zeros((3, 2)), alive=alive,
                       altitude_m=np.full(3, 100.0))
    res = pl.plan(state, np.full((5, 4, 2), 500.0), np.random.default_rng(0))
    assert np.array_equal(res.next_pos_m[1], pos[1])
    assert not np.array_equal(res.next_pos_m[0], pos[0])
