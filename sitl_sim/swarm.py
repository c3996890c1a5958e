"""The in-process API (``docs/interfaces.md``, "SITL swarm").

::

    with start_swarm(cfg) as swarm:
        swarm.ports          # [int] UDP port of vehicle i on 127.0.0.1 (GCS: udpout:127.0.0.1:PORT)
        swarm.sim_time_s     # current sim time (= the vehicles' time_boot_ms / 1000)
        swarm.emitter_truth(t_s) -> (x_m, y_m)
"""

from __future__ import annotations

import time
from typing import Self

from sitl_sim.config import SwarmConfig
from sitl_sim.errors import SitlRuntimeError
from sitl_sim.runner import RealtimeSwarmRunner, VehicleSnapshot

__all__ = ["Swarm", "start_swarm", "StopsOnExit"]


class StopsOnExit:
    """``with obj:`` stops ``obj`` on exit; on an error in the block, a failure to stop
    (:class:`SitlRuntimeError`) does not mask that error."""

    def stop(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.stop()
        else:
            try:
                self.stop()
            except SitlRuntimeError:
                pass


class Swarm(StopsOnExit):
    """A running swarm (see :func:`start_swarm`)."""

    def __init__(self, cfg: SwarmConfig):
        self.cfg = cfg
        self._runner = RealtimeSwarmRunner(cfg)
        self._stopped = False

    def start(self) -> Swarm:
        self._runner.start()
        return self

    @property
    def ports(self) -> list[int]:
        """UDP port of each vehicle on ``cfg.host`` (in vehicle order)."""
        return list(self._runner.ports)

    @property
    def sysids(self) -> list[int]:
        return [v.sysid for v in self.cfg.vehicles]

    @property
    def sim_time_s(self) -> float:
        """Current sim time (s); the vehicles' ``time_boot_ms`` is this × 1000."""
        return self._runner.world.t_s

    @property
    def wall_time_s(self) -> float:
        """Wall-clock seconds since the swarm started."""
        return time.monotonic() - self._runner.started_wall

    def emitter_truth(self, t_s: float) -> tuple[float, float]:
        """(x_m, y_m) of the emitter at sim time ``t_s`` — a pure function of the scenario."""
        return self._runner.world.scenario.emitter_truth(t_s)

    def vehicle(self, i: int) -> VehicleSnapshot:
        """True state of vehicle ``i`` (index, not sysid)."""
        return self._runner.world.snapshot(i)

    def counters(self, i: int) -> dict[str, int]:
        """MAVLink counters of vehicle ``i`` (rx_bad, rx_unsigned, rx_bad_signature, ...)."""
        return dict(self._runner.world.endpoints[i].counters)

    @property
    def stats(self) -> dict[str, int]:
        """Runner statistics: steps, clock_slips, tx_dropped, rx_dropped, tx_errors, rss_epochs."""
        return dict(self._runner.world.stats)

    @property
    def running(self) -> bool:
        return not self._stopped and self._runner.error is None and not self._runner._stop.is_set()

    def stop_at(self, sim_time_s: float) -> None:
        """End the loop once sim time reaches ``sim_time_s`` (then :meth:`wait` returns)."""
        self._runner.stop_at_sim_s = float(sim_time_s)

    def request_stop(self) -> None:
        """Ask the loop to end without waiting (safe from a signal handler)."""
        self._runner.request_stop()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until the swarm stops (True) or ``timeout_s`` passes (False)."""
        return self._runner.wait(timeout_s)

    def stop(self) -> None:
        """Stop the loop, close the sockets; re-raise a failure of the loop thread."""
        if self._stopped:
            return
        self._stopped = True
        self._runner.stop()
        err = self._runner.error
        if err is not None:
            raise SitlRuntimeError(f"the swarm loop failed: {err!r}") from err


def start_swarm(cfg: SwarmConfig) -> Swarm:
    """Start a swarm on its own thread; use it in ``with`` to stop it on exit.

    Parameters
    ----------
    cfg : SwarmConfig

    Returns
    -------
    Swarm
        Started; a context manager that stops it.
    """
    return Swarm(cfg).start()
