"""Shared fixtures of the planner tests."""

from __future__ import annotations

import pytest

from gcs_loc.mission.models import Constraints, Obstacle
from gcs_loc.planning.constraints import ConstraintArrays


@pytest.fixture
def constraint_arrays() -> ConstraintArrays:
    c = Constraints(
        vmax_mps=8.0, vmin_mps=0.0, dvmax_mps=3.0, dheading_max_deg=60.0, min_separation_m=30.0,
        comm_range_m=2000.0, obstacles=[Obstacle(x_m=600, y_m=500, radius_m=80)],
        obstacle_margin_m=20.0, geofence=[(-3000, -3000), (4000, -3000), (4000, 4000), (-3000, 4000)],
        standoff_m=50.0,
    )
    return ConstraintArrays.from_mission(c)
