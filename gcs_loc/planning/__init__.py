"""Swarm path planning: MPC over the decayed expected CRLB, PSO family, constraints (paper §4–5).

The seam (``docs/interfaces.md`` "Planning")::

    from gcs_loc.planning import SwarmState, PlanResult, check_positions
    planner = gcs_loc.assembly.build_planner(mission)  # the composition root
    result = planner.plan(SwarmState(pos_m, vel_mps, alive, altitude_m), samples_m, rng)
    violations = check_positions(prev_pos_m, next_pos_m, mission.constraints, alive)
"""

from __future__ import annotations

from gcs_loc.planning.base import PlanResult, SwarmPlanner, SwarmState
from gcs_loc.planning.constraints import check_positions
from gcs_loc.planning.mpc import MpcSwarmPlanner

__all__ = [
    "SwarmState",
    "PlanResult",
    "SwarmPlanner",
    "MpcSwarmPlanner",
    "check_positions",
]
