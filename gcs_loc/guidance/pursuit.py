"""How a planned step is flown: pure pursuit along the commanded segment (service and lockstep).

One implementation for :class:`gcs_loc.service.runner.MissionRunner` (over MAVLink) and the
in-process lockstep of :mod:`gcs_loc.experiments.lockstep`, so that experiments fly exactly as
the service does.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gcs_loc.guidance.safety import closing_pairs

__all__ = ["PursuitCommander"]


class PursuitCommander:
    """Each drone flies its commanded segment ``from → to`` at the pace of one tick.

    The setpoint leads the drone along its segment by ``(1 − feedforward_fraction) / kp``
    seconds of travel and that share of the segment's speed goes as feed-forward; speeds are
    capped at ``speed_fraction · vmax``. The setpoint never moves back and never runs ahead of
    the segment's pace (×1.25), so a reported position that jumps (a GPS glitch) cannot drag it
    away and make the drone sprint. Drones about to come within the separation (+5 m) of another
    stop where they are (:func:`gcs_loc.guidance.safety.closing_pairs`).

    Parameters
    ----------
    m : int
        Number of drones.
    tick_s, vmax_mps, min_separation_m : float
    settings : gcs_loc.service.runner.RunnerSettings
        ``speed_fraction``, ``feedforward_fraction``, ``vehicle_kp_per_s``, ``stream_period_s``.
    """

    def __init__(self, m: int, tick_s: float, vmax_mps: float, min_separation_m: float,
                 settings) -> None:  # type: ignore[no-untyped-def]
        self.tick_s = float(tick_s)
        self.vmax_mps = float(vmax_mps)
        self.min_separation_m = float(min_separation_m)
        self.st = settings
        self.has_cmd = np.zeros(m, dtype=bool)
        self.from_m = np.zeros((m, 2))
        self.to_m = np.zeros((m, 2))
        self.speed_mps = np.zeros(m)
        self.along_m = np.zeros(m)
        self.along_t_s = np.zeros(m)  # time of along_m
        self.stopped = np.zeros(m, dtype=bool)
        self.separation_stops = 0

    def command(self, i: int, t_s: float, from_m: NDArray, to_m: NDArray) -> None:
        """Fly drone ``i`` from ``from_m`` to ``to_m`` (2,) m, starting at time ``t_s``."""
        d = np.asarray(to_m, float) - np.asarray(from_m, float)
        dist = float(np.hypot(*d))
        cap = self.st.speed_fraction * self.vmax_mps
        self.from_m[i] = from_m
        self.to_m[i] = to_m
        self.speed_mps[i] = min(dist / self.tick_s, cap) if dist > 0 else 0.0
        self.along_m[i] = 0.0
        self.along_t_s[i] = t_s
        self.has_cmd[i] = True

    def carrot(self, here_m: NDArray, t_s: float) -> tuple[NDArray, NDArray]:
        """(M, 2) setpoints and (M, 2) feed-forward velocities for drones at ``here_m`` (M, 2)
        at time ``t_s``."""
        d = self.to_m - self.from_m
        length = np.hypot(d[:, 0], d[:, 1])
        unit = d / np.where(length > 0, length, 1.0)[:, None]
        along = np.sum((here_m - self.from_m) * unit, axis=1)
        along = np.where(np.isfinite(along), along, self.along_m)
        dt_s = np.maximum(t_s - self.along_t_s, 0.0)
        along = np.clip(along, self.along_m, self.along_m + 1.25 * self.speed_mps * dt_s + 0.5)
        along = np.clip(along, 0.0, length)
        self.along_m = along
        self.along_t_s = np.full(len(along), float(t_s))
        st = self.st
        lead_s = (1.0 - st.feedforward_fraction) / st.vehicle_kp_per_s
        tgt = np.minimum(along + self.speed_mps * lead_s, length)
        pos = self.from_m + unit * tgt[:, None]
        moving = (length - along) > 0.5
        vel = np.where(moving[:, None], unit * (st.feedforward_fraction * self.speed_mps)[:, None],
                       0.0)
        horizon = 2.0 * st.stream_period_s + lead_s + 1.0
        stop = closing_pairs(here_m, unit * self.speed_mps[:, None], self.min_separation_m + 5.0,
                             horizon) & np.all(np.isfinite(here_m), axis=1)
        if np.any(stop):
            self.separation_stops += int(np.count_nonzero(stop & ~self.stopped))
            pos = np.where(stop[:, None], here_m, pos)
            vel = np.where(stop[:, None], 0.0, vel)
        self.stopped = stop
        return pos, vel
