"""The vehicle-link seam: what the service needs from the drones' links.

:class:`gcs_loc.link.LinkHub` (MAVLink over UDP, TCP or serial) and
:class:`gcs_loc.link.fake.FakeLink` (an in-process simulated swarm for fast, deterministic
service tests) implement it; the runner, the pre-flight, the vehicle clock and the closing RTL
use nothing else. Commands raise :class:`gcs_loc.errors.CommandRejected` or
:class:`gcs_loc.errors.VehicleTimeout`; they never return a failure flag.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from gcs_loc.link.base import LinkEvent, PositionSample, RssSample, VehicleState

__all__ = ["VehicleLink"]


@runtime_checkable
class VehicleLink(Protocol):
    """The drones of a mission, addressed by MAVLink system id."""

    @property
    def counters(self) -> dict[str, int]:
        """At least ``messages_rx``, ``messages_bad``, ``messages_foreign``."""
        ...

    def wait_ready(self, timeout_s: float) -> None:
        """Block until every drone was heard (raises ``VehicleTimeout``)."""
        ...

    def state(self, sysid: int) -> VehicleState:
        """A snapshot of what is known about drone ``sysid``."""
        ...

    def drain_rss(self) -> list[RssSample]:
        """RSS samples received since the last call, in arrival order."""
        ...

    def drain_positions(self) -> list[PositionSample]:
        """Position reports received since the last call, in arrival order."""
        ...

    def wait_vehicle_time(self, t_boot_s: float, timeout_s: float) -> float:
        """Block until some drone reports vehicle time ``>= t_boot_s`` (or ``timeout_s`` wall
        seconds pass without vehicle time advancing); the newest vehicle time, seconds."""
        ...

    def wait_vehicle_time_or_event(self, t_boot_s: float, timeout_s: float,
                                   seen_seq: int) -> tuple[float, int]:
        """As :meth:`wait_vehicle_time`, but also returns when an event newer than
        ``seen_seq`` is queued; (the newest live vehicle time in s, the event sequence)."""
        ...

    def drain_events(self) -> list[LinkEvent]:
        """What the link noticed since the last call (docs/contracts.md §3.7)."""
        ...

    @property
    def engaged_sysids(self) -> list[int]:
        """The drones this station took charge of (mode, arming or take-off accepted)."""
        ...

    def flush_tlog(self) -> None:
        """Make the telemetry log durable up to now."""
        ...

    def set_mode(self, sysid: int, custom_mode: int) -> None: ...

    def arm(self, sysid: int) -> None: ...

    def takeoff(self, sysid: int, alt_m: float) -> None: ...

    def rtl(self, sysid: int) -> None: ...

    def land(self, sysid: int) -> None: ...

    def disarm(self, sysid: int, force: bool = False) -> None: ...

    def set_speed_limit(self, sysid: int, speed_mps: float) -> None: ...

    def request_home(self, sysid: int) -> None:
        """Ask the drone for its home (HOME_POSITION); raises if it has none."""
        ...

    def send_position_target(self, sysid: int, lat_deg: float, lon_deg: float, rel_alt_m: float,
                             vn_mps: float = 0.0, ve_mps: float = 0.0,
                             vd_mps: float = 0.0) -> None:
        """A guided setpoint (WGS-84 degrees, metres above home, NED m/s feed-forward)."""
        ...

    def echo_matches(self, sysid: int, lat_deg: float, lon_deg: float, rel_alt_m: float,
                     tol_m: float = 1.0) -> bool:
        """Whether the drone's last echoed target is within ``tol_m`` of the given one."""
        ...
