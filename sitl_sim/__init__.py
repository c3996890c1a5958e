"""sitl_sim: a multi-vehicle MAVLink 2 SITL swarm that standard clients can fly.

In-process API (``docs/interfaces.md``)::

    from sitl_sim import SwarmConfig, VehicleConfig, RfConfig, Scenario, start_swarm
    with start_swarm(cfg) as swarm:
        swarm.ports; swarm.sim_time_s; swarm.emitter_truth(t_s)

    # or in a child process (own GIL; what ``gcs-loc sim`` uses)
    with start_swarm_process(cfg) as swarm:
        swarm.ports; swarm.emitter_truth(t_s)
"""

from sitl_sim.channel import ChannelConfig
from sitl_sim.config import FaultConfig, RfConfig, SwarmConfig, VehicleConfig
from sitl_sim.errors import SitlConfigError, SitlError, SitlRuntimeError
from sitl_sim.process import SwarmProcess, start_swarm_process
from sitl_sim.scenario import EmitterStart, Scenario, Segment
from sitl_sim.swarm import Swarm, start_swarm

__all__ = [
    "SwarmConfig",
    "VehicleConfig",
    "RfConfig",
    "FaultConfig",
    "Scenario",
    "ChannelConfig",
    "EmitterStart",
    "Segment",
    "Swarm",
    "start_swarm",
    "SwarmProcess",
    "start_swarm_process",
    "SitlError",
    "SitlConfigError",
    "SitlRuntimeError",
]
