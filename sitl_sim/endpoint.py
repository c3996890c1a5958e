"""One vehicle's MAVLink 2 endpoint: decode what the GCS sends, act, acknowledge, stream telemetry.

The endpoint does no socket I/O itself: the runner hands it datagrams (:meth:`handle_datagram`)
and gives it a ``transmit(bytes)`` callable. It composes the vehicle's MAVLink microservices
(:mod:`sitl_sim.services`) on one :class:`~sitl_sim.services.link.MavlinkLink` and dispatches
each accepted message through one table, message type -> service handler. The services see the
vehicle only through :class:`VehicleWorld` (a :class:`~sitl_sim.services.base.World`); the
endpoint sees the swarm only through :class:`SwarmSim`, so it imports nothing of the runner.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

from sitl_sim.autopilot import MODES, CopterAutopilot
from sitl_sim.params import ParamStore
from sitl_sim.services.base import Handlers
from sitl_sim.services.commands import Commands
from sitl_sim.services.link import MavlinkLink
from sitl_sim.services.mission import Mission
from sitl_sim.services.parameters import Parameters
from sitl_sim.services.streams import DEFAULT_INTERVALS_S, SIM_TIME_STREAMS, STREAM_GROUPS, Streams
from sitl_sim.services.system import System
from sitl_sim.services.telemetry import HEARTBEAT, Telemetry

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from sitl_sim.config import FaultConfig
    from sitl_sim.geo import EnuFrame
    from sitl_sim.physics import PointMassSwarmModel

__all__ = ["MavlinkVehicleEndpoint", "VehicleWorld", "SwarmSim", "DEFAULT_INTERVALS_S",
           "STREAM_GROUPS", "SIM_TIME_STREAMS", "HEARTBEAT"]


class SwarmSim(Protocol):
    """What the endpoint needs of the swarm (:class:`sitl_sim.runner.SwarmWorld` provides it)."""

    frame: EnuFrame
    model: PointMassSwarmModel
    faults: list[FaultConfig]

    @property
    def time_boot_ms(self) -> int: ...
    def wall_now(self) -> float: ...
    def reported_local(self, i: int) -> NDArray: ...
    def reported_geodetic(self, i: int) -> tuple[float, float, float]: ...
    def state_lists(self) -> tuple[list, list, list]: ...
    def schedule_stream(self, i: int, mid: int) -> None: ...
    def transfer_started(self, i: int) -> None: ...


class VehicleWorld:
    """The :class:`~sitl_sim.services.base.World` of vehicle ``i``: the swarm seen from row ``i``."""

    def __init__(self, i: int, sysid: int, sim: SwarmSim, autopilot: CopterAutopilot,
                 params: ParamStore, link: MavlinkLink):
        self.i = i
        self.sysid = sysid
        self.ap = autopilot
        self.params = params
        self.tx = link.tx
        self.counters = link.counters
        self.send = link.send
        self.frame = sim.frame
        self.model = sim.model
        self._sim = sim
        self._link = link

    @property
    def time_boot_ms(self) -> int:
        return self._sim.time_boot_ms

    @property
    def gcs_known(self) -> bool:
        return self._link.gcs_addr is not None

    def wall_now(self) -> float:
        return self._sim.wall_now()

    def reported_local(self) -> NDArray:
        return self._sim.reported_local(self.i)

    def reported_geodetic(self) -> tuple[float, float, float]:
        return self._sim.reported_geodetic(self.i)

    def kinematics(self) -> tuple[list[float], list[float], float]:
        pos, vel, yaw = self._sim.state_lists()
        i = self.i
        return pos[i], vel[i], yaw[i]

    def refuses_mode(self, custom_mode: int) -> bool:
        return custom_mode in self._sim.faults[self.i].refuse_modes

    @property
    def gps_fix_type(self) -> int:
        return self._sim.faults[self.i].gps_fix_type

    @property
    def ekf_healthy(self) -> bool:
        return not self._sim.faults[self.i].ekf_unhealthy

    def stream_changed(self, msgid: int) -> None:
        self._sim.schedule_stream(self.i, msgid)

    def transfer_started(self) -> None:
        self._sim.transfer_started(self.i)


class MavlinkVehicleEndpoint:
    """The MAVLink face of one vehicle.

    Parameters
    ----------
    i : int
        Index of the vehicle in the swarm.
    sysid : int
    world : SwarmSim
        Read access to sim time, physics, geodesy, faults, and the wall clock.
    autopilot : CopterAutopilot
    params : ParamStore
    signing_key : bytes or None
    transmit : callable(bytes)
        Sends one datagram to the GCS (through the fault layer).

    The endpoint is also the autopilot's event sink (:meth:`on_autopilot_event`); the runner
    attaches it (``autopilot.events = endpoint``).
    """

    def __init__(self, i: int, sysid: int, world: SwarmSim, autopilot: CopterAutopilot,
                 params: ParamStore, signing_key: bytes | None, transmit: Callable[[bytes], None]):
        self.i = i
        self.sysid = sysid
        self.ap = autopilot
        self.link = MavlinkLink(sysid, signing_key, transmit)
        self.counters = self.link.counters
        self.tx = self.link.tx
        self.send = self.link.send
        v = VehicleWorld(i, sysid, world, autopilot, params, self.link)
        self.telemetry = Telemetry(v)
        self.streams = Streams(v)
        self.commands = Commands(v, self.telemetry, self.streams)
        self.parameters = Parameters(v)
        self.mission = Mission(v, self.telemetry)
        self.system = System(v)
        self.emit = self.telemetry.emit
        self.transfer_tick = self.mission.transfer_tick
        self._handlers: Handlers = {}
        for service in (self.telemetry, self.streams, self.commands, self.parameters,
                        self.mission, self.system):
            table = service.handlers()
            twice = self._handlers.keys() & table.keys()
            if twice:
                raise ValueError(f"messages handled twice: {sorted(twice)}")
            self._handlers.update(table)
        self._events: dict[str, Callable[[dict], None]] = {
            "mission_item_reached": self.mission.on_item_reached,
            "statustext": self.system.on_statustext,
        }

    @property
    def gcs_addr(self) -> tuple[str, int] | None:
        """Where the vehicle sends (the latest sender of an accepted packet, or as configured)."""
        return self.link.gcs_addr

    @gcs_addr.setter
    def gcs_addr(self, addr: tuple[str, int] | None) -> None:
        self.link.gcs_addr = addr

    def handle_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        """Decode and act on one received datagram (never raises on bad input)."""
        link = self.link
        for m in link.decode(data):
            if not link.accept(m, addr):
                continue
            h = self._handlers.get(m.get_type())
            if h is not None:
                try:
                    h(m)
                except Exception:  # noqa: BLE001 - a nonsense field must not kill the vehicle
                    link.counters["rx_bad"] += 1

    def on_autopilot_event(self, kind: str, data: dict) -> None:
        """The autopilot's ``mission_item_reached`` (seq=) and ``statustext`` (text=)."""
        h = self._events.get(kind)
        if h is not None:
            h(data)

    def describe_mode(self) -> str:
        """The current mode's ArduCopter name (``GUIDED``, ``RTL``, ...)."""
        return MODES.get(self.ap.mode, str(self.ap.mode))
