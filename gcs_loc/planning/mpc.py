"""Model-predictive planner: optimise H steps, execute the first, warm-start the next tick.

Each tick: the live drones' controls ``u`` (M_live, H, 2) are optimised against the cost of
:mod:`gcs_loc.planning.cost`; the best plan's first step is checked against every hard
constraint; if it fails, the other particles' personal bests (best first), then "brake" (keep the
heading, slow down as much as allowed) and "hold" (stop where you are, when the motion limits
allow it) are tried in that order, and the first feasible one is returned with a sentence in
``PlanResult.fallback``. When none is feasible (the state already violates a constraint that one
step cannot cure) the least-violating one is returned with ``feasible=False``. The chosen plan,
shifted by one step, is the next tick's warm start.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_loc.errors import PlanningError
from gcs_loc.planning.base import PlanResult, SwarmPlanner, SwarmState
from gcs_loc.planning.constraints import (
    TOL_M,
    ConstraintArrays,
    check_positions,
    comm_violation,
    geofence_violation,
    motion_violations,
    obstacle_violation,
    path_separation_violation,
    rollout,
    standoff_violation,
)
from gcs_loc.planning.cost import CostSpec, CrlbNumbaCost, CrlbReferenceCost, check_samples
from gcs_loc.planning.optimizers.base import SwarmOptimizer

__all__ = ["MpcSwarmPlanner", "shift_warm_start"]


def check_plan_input(state: SwarmState, samples_m: ArrayLike, rng: np.random.Generator,
                     horizon: int) -> NDArray[np.float64]:
    """The checks every planner makes of ``plan``'s arguments; returns the samples (H, K, 2).

    Raises
    ------
    PlanningError
        ``state`` not a :class:`SwarmState`, ``rng`` not a Generator, samples not finite or not
        of shape (``horizon``, K >= 1, 2).
    """
    if not isinstance(state, SwarmState):
        raise PlanningError(f"state must be a SwarmState, got {type(state).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise PlanningError("rng must be a numpy.random.Generator")
    s = check_samples(samples_m)
    if s.shape[0] != horizon:
        raise PlanningError(
            f"samples_m has {s.shape[0]} horizon steps, the planner's horizon is {horizon}")
    return s


def shift_warm_start(
    u: NDArray,
    pos0_m: NDArray | None = None,
    vel0_mps: NDArray | None = None,
    dt_s: float = 1.0,
    c: ConstraintArrays | None = None,
) -> NDArray:
    """The previous plan shifted by one step: (M, H, 2) -> (M, H, 2).

    The new last step repeats the old last control, or, when the current state and constraints
    are given, keeps the heading and the speed reached at the step before (``u_turn = 0`` and the
    ``u_speed`` that maps to the same speed): a steady continuation rather than one more turn.
    """
    out = np.empty_like(u)
    out[:, :-1] = u[:, 1:]
    out[:, -1] = u[:, -1]
    if pos0_m is None or vel0_mps is None or c is None:
        return out
    h = u.shape[1]
    if h >= 2:
        _, vel = rollout(out[None, :, : h - 1], pos0_m, vel0_mps, dt_s, c)
        v_last = vel[0, :, -1]
    else:
        v_last = np.asarray(vel0_mps, dtype=np.float64)
    speed = np.hypot(v_last[:, 0], v_last[:, 1])
    lo = np.maximum(np.maximum(speed - c.dvmax_mps, 0.0), c.vmin_mps)
    hi = np.minimum(speed + c.dvmax_mps, c.vmax_mps)
    frac = np.where(hi > lo, (np.clip(speed, lo, hi) - lo) / np.where(hi > lo, hi - lo, 1.0), 0.5)
    out[:, -1, 0] = 0.0
    out[:, -1, 1] = 2.0 * frac - 1.0
    return out


class MpcSwarmPlanner(SwarmPlanner):
    """Receding-horizon swarm planner (paper §5) behind the planning seam.

    Parameters
    ----------
    spec : CostSpec
        Objective and constraints.
    optimizer : SwarmOptimizer
        One of :mod:`gcs_loc.planning.optimizers`.
    horizon : int
        H; ``samples_m`` must have this many steps.
    fast : bool
        Use the numba kernel (default) or the float64 reference (tests, debugging).
    dtype : numpy dtype
        Precision of the kernel's information sums with known p0 (unknown p0: always float64).
    parallel : bool or None
        Spread the particles over numba's threads (``NUMBA_NUM_THREADS``, ``True``), or stay on
        the calling thread (``False``; ``None``, the default, means the same: serial). The result is the same either way. The default is serial
        because a parallel region waits for its slowest thread: on a machine whose cores are busy
        with other work a preempted thread stalls every kernel call (measured 5–50× slower per
        call, ``docs/planner.md``). A caller that owns idle cores (a dedicated ground station, a
        benchmark) passes ``True``.
    warm_start : bool
        Seed each tick with the previous plan shifted by one step.
    """

    def __init__(
        self,
        spec: CostSpec,
        optimizer: SwarmOptimizer,
        horizon: int,
        fast: bool = True,
        warm_start: bool = True,
        dtype=np.float32,
        parallel: bool | None = None,
    ):
        if horizon < 1:
            raise PlanningError(f"horizon must be >= 1, got {horizon}")
        self.spec = spec
        self.optimizer = optimizer
        self.horizon = int(horizon)
        self.fast = fast
        self.warm_start = warm_start
        self.dtype = dtype
        self.parallel = bool(parallel)
        self._prev_u: NDArray | None = None
        self._prev_alive: NDArray | None = None
        # posterior objective: where the live drones were at each tick (east, north, altitude),
        # and the tick; they stand for the samples taken on the way there
        self._places: list[tuple[int, NDArray]] = []
        self._ticks = 0

    def reset(self) -> None:
        """Start afresh: forget the warm start and the places samples were taken at."""
        self._drop_warm_start()
        self._places = []
        self._ticks = 0

    def _drop_warm_start(self) -> None:
        # within a flight (a hold, every drone lost): the places stay, what was learnt there
        # stays learnt
        self._prev_u = None
        self._prev_alive = None

    def gathered(self) -> tuple[NDArray, NDArray]:
        """The places samples were taken at (G, 3) and their weights in ticks' worth (G,), as
        the posterior objective counts them (``prior_decay^age``); empty for the A-criterion."""
        if not self.spec.accumulate or not self._places:
            return np.zeros((0, 3)), np.zeros(0)
        uav = np.concatenate([p for _, p in self._places])
        age = np.concatenate([np.full(p.shape[0], self._ticks - t, dtype=np.float64)
                              for t, p in self._places])
        return uav, float(self.spec.prior_decay) ** age

    def _remember(self, state: SwarmState) -> None:
        self._ticks += 1
        if self.spec.accumulate:
            alive = state.alive
            self._places.append((self._ticks, np.column_stack(
                [state.pos_m[alive], state.altitude_m[alive]])))
            if self.spec.prior_decay < 1.0:  # drop what weighs < 1e-6
                keep = math.log(1e-6) / math.log(float(self.spec.prior_decay))
                self._places = [(t, p) for t, p in self._places if self._ticks - t <= keep]

    # -- helpers ---------------------------------------------------------------------------------
    def make_cost(self, state: SwarmState):
        """The objective bound to ``state``'s live drones: cost(u (P, M_live, H, 2), samples)."""
        alive = state.alive
        cls = CrlbNumbaCost if self.fast else CrlbReferenceCost
        # float32 sums lose digits in the unknown-p0 Schur complement: float64 there
        dtype = np.float64 if self.spec.unknown_p0 else self.dtype
        kwargs = {"dtype": dtype, "parallel": self.parallel} if self.fast else {}
        prior_uav, prior_w = self.gathered()
        return cls(
            self.spec,
            state.pos_m[alive],
            state.vel_mps[alive],
            state.altitude_m[alive],
            state.pos_m[~alive],
            prior_uav_m=prior_uav,
            prior_ticks=prior_w,
            **kwargs,
        )

    def warm_start_for(self, state: SwarmState) -> NDArray | None:
        """The warm start this tick would use for ``state`` (None: cold start)."""
        alive = state.alive
        if not self.warm_start or self._prev_u is None or self._prev_alive is None:
            return None
        if self._prev_u.shape[1] != self.horizon or self._prev_alive.shape != alive.shape:
            return None
        if np.any(alive & ~self._prev_alive):  # a drone came back: no row for it
            return None
        rows = np.flatnonzero(alive[self._prev_alive])
        return shift_warm_start(
            self._prev_u[rows], state.pos_m[alive], state.vel_mps[alive], self.spec.dt_s,
            self.spec.constraints,
        )

    def step_violations(
        self, state: SwarmState, pos1: NDArray, target0: NDArray
    ) -> NDArray[np.float64]:
        """Hard-constraint violation (m) of the first step of N candidate plans.

        ``pos1`` (N, M_live, 2) positions after one step; ``target0`` (2,) mean predicted target.
        """
        c = self.spec.constraints
        alive = state.alive
        pos0 = state.pos_m[alive]
        return (
            path_separation_violation(np.broadcast_to(pos0, pos1.shape), pos1,
                                      c.min_separation_m, state.pos_m[~alive])
            + comm_violation(pos1, c.comm_range_m, c.comm_connected)
            + np.sum(geofence_violation(pos1, c.fence_m), axis=-1)
            + np.sum(obstacle_violation(pos0[None], pos1, c.obstacles_m), axis=-1)
            + standoff_violation(pos1, target0[None], c.standoff_m)
        )

    def describe_violations(
        self, state: SwarmState, next_pos: NDArray, next_vel: NDArray, target0: NDArray
    ) -> list[str]:
        """Every hard constraint the full-swarm step (M, 2) violates, as sentences."""
        c = self.spec.constraints
        alive = state.alive
        out = check_positions(state.pos_m, next_pos, c, alive)
        live_idx = np.flatnonzero(alive)
        for s in motion_violations(state.vel_mps[alive], next_vel[alive], c):
            i = int(s.split()[1].rstrip(":"))
            out.append(s.replace(f"drone {i}", f"drone {live_idx[i]}", 1))
        if comm_violation(next_pos[alive], c.comm_range_m, c.comm_connected) > TOL_M:
            mode = "connected" if c.comm_connected else "within range of another"
            out.append(f"communication: not every live drone is {mode} ({c.comm_range_m:.0f} m)")
        if standoff_violation(next_pos[alive], target0, c.standoff_m) > TOL_M:
            out.append(f"standoff: a drone comes closer than {c.standoff_m:.0f} m to the target")
        return out

    # -- the tick --------------------------------------------------------------------------------
    def plan(self, state: SwarmState, samples_m: ArrayLike, rng: np.random.Generator) -> PlanResult:
        s = check_plan_input(state, samples_m, rng, self.horizon)
        m, h = state.m, self.horizon
        alive = state.alive
        hold_traj = np.repeat(state.pos_m[:, None, :], h, axis=1)
        if not np.any(alive):
            self._drop_warm_start()
            return PlanResult(
                next_pos_m=state.pos_m.copy(),
                next_vel_mps=np.zeros((m, 2)),
                trajectory_m=hold_traj,
                cost=float("inf"),
                feasible=True,
                fallback="every drone is lost: nothing to plan, all hold position",
                evaluations=0,
            )
        c = self.spec.constraints
        m_live = int(alive.sum())
        self._remember(state)
        cost = self.make_cost(state)
        res = self.optimizer.minimize(cost.bind(s), (m_live, h, 2), rng, x0=self.warm_start_for(state))
        pos0 = state.pos_m[alive]
        vel0 = state.vel_mps[alive]
        target0 = s[0].mean(axis=0)

        # candidates: the best plan, the other personal bests, brake, hold
        cand_u = res.archive_x
        # the first step of every candidate (the full plan is rolled out for the chosen one)
        pos1, _ = rollout(cand_u[:, :, :1], pos0, vel0, self.spec.dt_s, c)
        viol = self.step_violations(state, pos1[:, :, 0], target0)
        brake_u = np.zeros((1, m_live, h, 2))
        brake_u[..., 1] = -1.0
        bpos, bvel = rollout(brake_u, pos0, vel0, self.spec.dt_s, c)
        bviol = self.step_violations(state, bpos[:, :, 0], target0)[0]
        hold_ok = bool(np.all(np.hypot(*vel0.T) <= c.dvmax_mps) and c.vmin_mps == 0.0)
        hviol = self.step_violations(state, pos0[None], target0)[0]
        evaluations = res.evaluations

        feasible_idx = np.flatnonzero(viol <= TOL_M)
        fallback = None
        if viol[0] <= TOL_M:
            choice = ("plan", 0)
        elif len(feasible_idx):
            choice = ("plan", int(feasible_idx[0]))
            fallback = (
                f"the best plan's first step violates a hard constraint ({viol[0]:.2f} m); "
                f"returned the best feasible alternative plan (particle rank {choice[1]})"
            )
        elif bviol <= TOL_M:
            choice = ("brake", 0)
            fallback = "no candidate plan had a feasible first step; braking along the current heading"
        elif hold_ok and hviol <= TOL_M:
            choice = ("hold", 0)
            fallback = "no candidate plan had a feasible first step; holding position"
        else:
            options = [("plan", 0, viol[0]), ("brake", 0, bviol)]
            if hold_ok:
                options.append(("hold", 0, hviol))
            kind, idx, least = min(options, key=lambda o: o[2])
            choice = (kind, idx)
            fallback = (
                f"no feasible step exists from this state (least violation {least:.2f} m); "
                f"returned the least-violating action ({kind})"
            )

        kind, idx = choice
        if kind == "plan":
            pos, vel = rollout(cand_u[idx : idx + 1], pos0, vel0, self.spec.dt_s, c)
            u_live, p_live, v_live = cand_u[idx], pos[0], vel[0]
            plan_cost = float(res.archive_f[idx])
        elif kind == "brake":
            u_live, p_live, v_live = brake_u[0], bpos[0], bvel[0]
            plan_cost = float(cost(brake_u, s)[0])
            evaluations += 1
        else:
            u_live = None
            p_live = np.repeat(pos0[:, None, :], h, axis=1)
            v_live = np.zeros_like(p_live)
            plan_cost = float("nan")

        traj = hold_traj.copy()
        traj[alive] = p_live
        next_vel = np.zeros((m, 2))
        next_vel[alive] = v_live[:, 0]
        next_pos = traj[:, 0].copy()
        violations = self.describe_violations(state, next_pos, next_vel, target0)
        if u_live is None:
            self._drop_warm_start()
        else:
            self._prev_u = u_live.copy()
            self._prev_alive = alive.copy()
        return PlanResult(
            next_pos_m=next_pos,
            next_vel_mps=next_vel,
            trajectory_m=traj,
            cost=plan_cost,
            feasible=not violations,
            fallback=fallback,
            evaluations=int(evaluations),
            violations=violations,
        )
