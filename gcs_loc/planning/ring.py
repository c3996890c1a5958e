"""The static-geometry ("ring") baseline in the spirit of the paper's ref. [30] (Fig. 13, Table 2).

``planner.kind: ring`` in a mission (:func:`gcs_loc.assembly.build_planner`); no trajectory
optimisation. The ring's centre is the mean of the predictor's first-step samples: with
``predictor.method: last-fix`` the current estimate, as in the paper's [30].

[30] gives "the ultimate ideal location point distribution" for one epoch and treats each epoch as
independent: no sequence information, no trajectory optimisation. Here, every tick, the swarm flies
towards the ideal static configuration around the *current* estimate:

* for RSS ranging with ``sigma² = sigma0² d^alpha`` the Fisher information of a drone at horizontal
  range ``r`` and altitude ``h`` scales as ``r² / (r² + h²)^((4 + alpha)/2)``, largest at
  ``r* = h sqrt(2 / (2 + alpha))`` (82 m at h = 100 m, alpha = 1); the A-optimal geometry of
  equally informative drones has ``sum exp(2 i theta) = 0``, i.e. bearings evenly spread in doubled
  bearing: ``theta_i = phi + pi i / M`` or its antipode (each drone takes the nearer of the two);
* the rotation ``phi`` and the drone-to-slot assignment minimise the total distance to fly
  (Hungarian assignment over a grid of ``phi``);
* each drone's step is the reachable velocity (the planner's own motion map
  :func:`gcs_loc.planning.constraints.motion_step`: speed band, |dv| and heading-change limits hold
  exactly) that ends nearest its slot; a step that breaks the geofence, an obstacle or the
  separation is shortened, else the swarm holds.

The experiments' fig13 ``static`` method pairs it with
:class:`gcs_loc.experiments.baselines.CurrentEstimatePredictor` (the current estimate without a
spread).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment

from gcs_loc.planning.base import PlanResult, SwarmPlanner, SwarmState
from gcs_loc.planning.constraints import ConstraintArrays, check_positions, motion_step
from gcs_loc.planning.mpc import check_plan_input

__all__ = ["StaticGeometryPlanner", "ideal_radius_m"]


def ideal_radius_m(altitude_m: float, alpha: float) -> float:
    """Horizontal range (m) of the most informative single RSS observation (see module doc)."""
    return float(altitude_m * np.sqrt(2.0 / (2.0 + alpha)))


class StaticGeometryPlanner(SwarmPlanner):
    """Fly to the ideal static configuration around the current estimate (see module doc).

    Parameters
    ----------
    constraints : gcs_loc.mission.Constraints
    tick_s : float
        Planning tick, s.
    horizon : int
        H of the returned trajectory (the step repeated).
    radius_m : float
        Radius of the configuration's circle.
    n_phi : int
        Rotations tried.
    n_grid : int
        Controls per axis tried for a drone's step.
    """

    def __init__(self, constraints, tick_s: float, horizon: int, radius_m: float,
                 n_phi: int = 24, n_grid: int = 21) -> None:
        self.constraints = constraints
        self.c = ConstraintArrays.from_mission(constraints)
        self.tick_s = float(tick_s)
        self.horizon = int(horizon)
        self.radius_m = float(max(radius_m, self.c.standoff_m + 1.0))
        self.n_phi = int(n_phi)
        g = np.linspace(-1.0, 1.0, int(n_grid))
        self.u_grid = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)  # (G, 2)

    def reset(self) -> None:
        """Stateless: nothing to forget."""

    def slots(self, centre_m: ArrayLike, pos_m: NDArray) -> NDArray[np.float64]:
        """(M, 2) goal of each drone at ``pos_m`` (M, 2) around ``centre_m`` (2,)."""
        centre = np.asarray(centre_m, dtype=np.float64)
        m = pos_m.shape[0]
        phis = np.arange(self.n_phi) * (np.pi / m) / self.n_phi
        best = (np.inf, None)
        for phi in phis:
            th = phi + np.pi * np.arange(m) / m
            pts = centre + self.radius_m * np.stack(
                [np.stack([np.cos(th), np.sin(th)], -1),
                 np.stack([np.cos(th + np.pi), np.sin(th + np.pi)], -1)], 1)  # (S, 2, 2)
            d = np.linalg.norm(pos_m[:, None, None] - pts[None], axis=-1)  # (M, S, 2)
            near = np.argmin(d, axis=-1)
            cost = np.min(d, axis=-1)
            rows, cols = linear_sum_assignment(cost)
            total = float(cost[rows, cols].sum())
            if total < best[0]:
                goal = pts[cols, near[rows, cols]]
                out = np.empty((m, 2))
                out[rows] = goal
                best = (total, out)
        return best[1]

    def plan(self, state: SwarmState, samples_m: ArrayLike, rng: np.random.Generator) -> PlanResult:
        """One tick: each live drone's reachable step nearest its slot (``rng`` is unused: the
        baseline is deterministic); samples (H, K, 2) as for every planner."""
        samples = check_plan_input(state, samples_m, rng, self.horizon)
        if not np.any(state.alive):
            hold = np.repeat(state.pos_m[:, None], self.horizon, axis=1)
            return PlanResult(state.pos_m.copy(), np.zeros_like(state.vel_mps), hold,
                              float("inf"), True,
                              "every drone is lost: nothing to plan, all hold position", 0)
        centre = samples[0].mean(axis=0)
        pos = np.asarray(state.pos_m, dtype=np.float64)
        vel = np.asarray(state.vel_mps, dtype=np.float64)
        alive = np.asarray(state.alive, dtype=bool)
        nxt = pos.copy()
        nvel = np.zeros_like(vel)
        idx = np.flatnonzero(alive)
        if idx.size:
            goal = self.slots(centre, pos[idx])
            w = motion_step(np.broadcast_to(vel[idx, None], (idx.size, len(self.u_grid), 2)),
                            np.broadcast_to(self.u_grid, (idx.size, len(self.u_grid), 2)), self.c)
            end = pos[idx, None] + w * self.tick_s  # (L, G, 2)
            pick = np.argmin(np.linalg.norm(end - goal[:, None], axis=-1), axis=1)
            nxt[idx] = end[np.arange(idx.size), pick]
            nvel[idx] = w[np.arange(idx.size), pick]
        fallback = None
        reasons = check_positions(pos, nxt, self.constraints, alive)
        for f in (0.5, 0.25):
            if not reasons:
                break
            trial = pos + f * (nxt - pos)
            r2 = check_positions(pos, trial, self.constraints, alive)
            if not r2:
                nxt, nvel = trial, f * nvel
                fallback = f"the step to the static configuration was shortened to {f:g}"
            reasons = r2
        if reasons:
            nxt, nvel = pos.copy(), np.zeros_like(vel)
            fallback = "the step to the static configuration is unsafe: holding"
            reasons = check_positions(pos, nxt, self.constraints, alive)
        traj = np.repeat(nxt[:, None], self.horizon, axis=1)
        return PlanResult(nxt, nvel, traj, float("nan"), not reasons, fallback, 0, list(reasons))
