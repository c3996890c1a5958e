"""Fixtures of the SITL tests: swarms on free loopback ports, fast clocks."""

from __future__ import annotations

import pytest

from sitl_sim import SwarmConfig, VehicleConfig, start_swarm


@pytest.fixture
def swarm1():
    """One vehicle at (10, 20) m, speedup 20."""
    cfg = SwarmConfig(vehicles=[VehicleConfig(sysid=1, start_x_m=10.0, start_y_m=20.0)],
                      speedup=20.0, seed=1, base_port=0)
    with start_swarm(cfg) as sw:
        yield sw
