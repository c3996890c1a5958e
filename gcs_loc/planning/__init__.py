"""Swarm path planning: MPC over the decayed expected CRLB, PSO family, constraints (paper §4–5).

The seam (``docs/interfaces.md`` "Planning")::

    from gcs_loc.planning import SwarmState, PlanResult, build_planner, check_positions
    planner = build_planner(mission)
    result = planner.plan(SwarmState(pos_m, vel_mps, alive, altitude_m), samples_m, rng)
    violations = check_positions(prev_pos_m, next_pos_m, mission.constraints, alive)
"""

from __future__ import annotations

from gcs_loc.planning.base import PlanResult, SwarmPlanner, SwarmState
from gcs_loc.planning.constraints import check_positions
from gcs_loc.planning.mpc import MpcSwarmPlanner, spec_from_mission

__all__ = [
    "SwarmState",
    "PlanResult",
    "SwarmPlanner",
    "MpcSwarmPlanner",
    "build_planner",
    "check_positions",
]


def build_planner(
    mission, *, fast: bool = True, warm_start: bool = True, parallel: bool | None = None
) -> MpcSwarmPlanner:
    """The planner a mission asks for.

    Parameters
    ----------
    mission : gcs_loc.mission.Mission
        Uses ``planner`` (tick, horizon, decay, optimiser and its settings), ``constraints``,
        ``emitter`` (RSS model, known or unknown p0) and ``sim.rss_rate_hz`` (RSS samples per
        tick: the information scale of the objective).
    fast : bool
        Numba kernel (default) or the float64 reference objective.
    warm_start : bool
        MPC warm start from the previous tick's plan.
    parallel : bool or None
        Run the cost kernel on numba's threads (``NUMBA_NUM_THREADS``, ``True``) or on the
        calling thread (``False``; ``None``, the default, is serial: the safe choice on a machine
        shared with other work). Same results either way; see
        :class:`~gcs_loc.planning.mpc.MpcSwarmPlanner`.

    Returns
    -------
    MpcSwarmPlanner
    """
    from gcs_loc.planning.optimizers import build_optimizer

    p = mission.planner
    opt = build_optimizer(p.optimizer, p.particles, p.iterations, p.groups, p.t_m, p.t_h, p.t_g)
    return MpcSwarmPlanner(
        spec_from_mission(mission), opt, p.horizon, fast=fast, warm_start=warm_start,
        parallel=parallel,
    )
