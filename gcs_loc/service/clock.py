"""The service's clock: vehicle time, as the drones report it (``time_boot_ms``).

Every wait of the service is a wait for vehicle time to reach a value, so an accelerated SITL
runs the mission accelerated and a stalled link is noticed in wall seconds.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, Protocol

from gcs_loc.errors import VehicleTimeout

__all__ = ["VehicleClock", "HubVehicleClock"]


class VehicleClock(Protocol):
    """What the runner needs from a clock."""

    def now_s(self) -> float: ...

    def wait_until(self, t_s: float) -> float: ...


class HubVehicleClock:
    """Vehicle time from a :class:`gcs_loc.link.LinkHub`.

    Parameters
    ----------
    hub : LinkHub
    sysids : list of int
        The mission's drones.
    stall_timeout_s : float
        Wall seconds vehicle time may stand still (every drone silent) before the wait fails.
    on_event : callable, optional
        Called (on the waiting thread) when the link queues an event while the wait blocks —
        a drone lost, a second source... — so that it is noticed then, not when vehicle time
        moves again (the mission runner's safety monitor sets it).
    """

    def __init__(self, hub: Any, sysids: list[int], stall_timeout_s: float = 10.0,
                 on_event: Callable[[], None] | None = None) -> None:
        self.hub = hub
        self.sysids = list(sysids)
        self.stall_timeout_s = float(stall_timeout_s)
        self.on_event = on_event
        self._seen_seq = 0

    def now_s(self) -> float:
        """The newest vehicle time any drone reported, seconds (-inf before any)."""
        best = -float("inf")
        for s in self.sysids:
            ms = self.hub.state(s).time_boot_ms
            if ms >= 0:
                best = max(best, ms / 1000.0)
        return best

    def wait_until(self, t_s: float) -> float:
        """Block until a live drone reports vehicle time ``>= t_s``; returns that time (s).

        Raises
        ------
        VehicleTimeout
            When no drone advances vehicle time to ``t_s`` within ``stall_timeout_s`` wall s.
        """
        deadline = time.monotonic() + self.stall_timeout_s
        while True:
            left = deadline - time.monotonic()
            got, seq = self.hub.wait_vehicle_time_or_event(t_s, max(0.0, left), self._seen_seq)
            got = float(got)
            woke = seq != self._seen_seq
            self._seen_seq = seq
            if got >= t_s or left <= 0.0:
                break
            if woke and self.on_event is not None:
                self.on_event()
        if got < t_s:
            at = f"at {got:.1f} s " if got > -float("inf") else ""
            raise VehicleTimeout(
                f"vehicle time stood still {at}for {self.stall_timeout_s:.0f} s "
                "of wall time: every drone is silent"
            )
        return got
