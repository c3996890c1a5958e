"""What a MAVLink service of one vehicle may use (:class:`World`), and what the services share.

A service is a small class built on a :class:`World`; its ``handlers()`` map MAVLink message
types (``"PARAM_SET"``) to its methods, and the endpoint dispatches through the union of those
tables. Services never see the swarm, the runner or the socket: only this protocol (and, where one
service builds on another, that service's object, passed to its constructor).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    from numpy.typing import NDArray
    from pymavlink.dialects.v20.ardupilotmega import MAVLink

    from sitl_sim.autopilot import CopterAutopilot
    from sitl_sim.geo import EnuFrame
    from sitl_sim.params import ParamStore
    from sitl_sim.physics import PointMassSwarmModel

__all__ = ["World", "Handlers", "param_name", "statustext"]

INT32_MIN = -(2**31)

# MAV_FRAME groups
GLOBAL_INT_FRAMES = (0, 3, 5, 6, 10, 11)
AMSL_FRAMES = (0, 5)
MISSION_FRAMES = (0, 2, 3, 5, 6, 10, 11)

Handlers = dict[str, Callable[[Any], object]]
"""Message type (``m.get_type()``) -> handler of one decoded, accepted message."""


class World(Protocol):
    """The vehicle and its simulation, as one service sees them.

    Attributes
    ----------
    i : int
        The vehicle's row in ``model`` (and in the swarm's fault list).
    sysid : int
    ap : CopterAutopilot
        Autopilot state (mode, armed, mission, setpoint, ...) and its commands.
    params : ParamStore
    tx : MAVLink
        The outgoing codec: messages are built with ``tx.<name>_encode`` and given to :meth:`send`.
    counters : dict
        The vehicle's MAVLink counters (``Swarm.counters``); services count ``"commands"``.
    frame : EnuFrame
        The swarm's local frame (lat/lon <-> metres; ``alt0_m`` is the ground's altitude AMSL).
    model : PointMassSwarmModel
        The swarm's physics, read-only for services (battery, attitude, true position row ``i``).
    """

    i: int
    sysid: int
    ap: CopterAutopilot
    params: ParamStore
    tx: MAVLink
    counters: dict[str, int]
    frame: EnuFrame
    model: PointMassSwarmModel

    @property
    def time_boot_ms(self) -> int:
        """Sim time since boot, ms."""

    @property
    def gcs_known(self) -> bool:
        """True once a GCS address is known (nothing is sent before)."""

    def wall_now(self) -> float:
        """The wall clock, s (``time.monotonic``)."""

    def reported_local(self) -> NDArray:
        """The position the vehicle reports (true plus any GPS glitch), (3,) ENU m."""

    def reported_geodetic(self) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m AMSL) the vehicle reports."""

    def kinematics(self) -> tuple[list[float], list[float], float]:
        """True (pos ENU m, vel ENU m/s, yaw rad) this physics step, as Python floats."""

    def refuses_mode(self, custom_mode: int) -> bool:
        """True when a fault makes the vehicle refuse to enter ``custom_mode``."""

    @property
    def gps_fix_type(self) -> int:
        """The GPS fix type the vehicle reports (``GPS_FIX_TYPE``; a fault may lower it)."""

    @property
    def ekf_healthy(self) -> bool:
        """Whether the navigation filter is healthy (a fault may make it bad)."""

    def stream_changed(self, msgid: int) -> None:
        """The interval of stream ``msgid`` changed: reschedule it."""

    def transfer_started(self) -> None:
        """A mission upload began: call ``transfer_tick`` until it ends."""

    def send(self, msg) -> None:
        """Pack, sign (with a key) and transmit ``msg`` to the GCS (dropped while none is known)."""


def param_name(b) -> str:
    """A MAVLink char[16] field as ``str``, up to its first NUL."""
    if isinstance(b, bytes | bytearray):
        b = b.decode("ascii", "replace")
    return b.split("\x00", 1)[0]


def statustext(w: World, text: str, severity: int = 6) -> None:
    """Send STATUSTEXT ``text`` (truncated to 50 bytes) at MAV_SEVERITY ``severity``."""
    w.send(w.tx.statustext_encode(severity, text.encode()[:50]))
