"""Point-mass multicopter kinematics for the whole swarm at once (batch-first over vehicles).

State per vehicle: position (east, north, up) metres in the swarm's local frame (up = height above
the flat ground at the origin's altitude) and velocity (m/s). Each vehicle is driven by one of
three commands, set by its autopilot:

* ``IDLE``   — on the ground, motors off: nothing moves;
* ``POS``    — track ``target_m``, which itself moves at the feed-forward velocity ``ff_mps``;
  the horizontal speed command is ``min(kp·e, sqrt(2·a·e), vmax)`` towards the target plus the
  feed-forward, so it brakes without overshoot; vertically the same within
  ``[-descent, climb]``;
* ``VEL``    — hold velocity ``ff_mps``.

The velocity follows the command within the acceleration limits (horizontal norm and vertical),
then the position integrates it (semi-implicit Euler). The ground (up = 0) is a hard floor.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["PointMassSwarmModel", "IDLE", "POS", "VEL"]

IDLE, POS, VEL = 0, 1, 2
KP_XY = 1.0       # 1/s: position gain
KP_Z = 1.0
VERT_ACCEL_MPS2 = 2.5
G_MPS2 = 9.80665


class PointMassSwarmModel:
    """Kinematics of M point-mass multicopters, advanced in fixed steps.

    Parameters
    ----------
    start_m : ndarray, shape (M, 2)
        Spawn points (east, north) m, on the ground.
    vmax_mps, amax_mps2, climb_mps, descent_mps : ndarray, shape (M,)
        Limits; the autopilot may change the entries (WPNAV_SPEED, LAND_SPEED, ...).
    battery_mah, hover_current_a : ndarray, shape (M,)
        Battery capacity and the current drawn in flight (plus 0.5 A per m/s of speed); an
        armed vehicle on the ground draws 1 A, a disarmed one 0.2 A.
    """

    def __init__(self, start_m: NDArray, vmax_mps, amax_mps2, climb_mps, descent_mps,
                 battery_mah, hover_current_a):
        start = np.asarray(start_m, dtype=np.float64)
        m = start.shape[0]
        self.pos_m = np.zeros((m, 3))
        self.pos_m[:, :2] = start
        self.vel_mps = np.zeros((m, 3))
        self.acc_mps2 = np.zeros((m, 3))
        self.mode = np.full(m, IDLE, dtype=np.int8)
        self.target_m = self.pos_m.copy()
        self.ff_mps = np.zeros((m, 3))
        self.vmax_mps = np.asarray(vmax_mps, dtype=np.float64).copy()
        self.amax_mps2 = np.asarray(amax_mps2, dtype=np.float64).copy()
        self.climb_mps = np.asarray(climb_mps, dtype=np.float64).copy()
        self.descent_mps = np.asarray(descent_mps, dtype=np.float64).copy()
        self.yaw_rad = np.zeros(m)
        self.armed = np.zeros(m, dtype=bool)
        self.battery_mah = np.asarray(battery_mah, dtype=np.float64).copy()
        self.hover_current_a = np.asarray(hover_current_a, dtype=np.float64).copy()
        self.consumed_mah = np.zeros(m)
        self.current_a = np.zeros(m)

    @property
    def count(self) -> int:
        return self.pos_m.shape[0]

    def step(self, dt_s: float) -> None:
        """Advance every vehicle by ``dt_s`` seconds."""
        pos, vel, ff = self.pos_m, self.vel_mps, self.ff_mps
        self.target_m += ff * dt_s                                # the target moves at ff
        e = self.target_m - pos                                   # (M, 3)
        a = self.amax_mps2
        dist = np.sqrt(e[:, 0] ** 2 + e[:, 1] ** 2)               # (M,)
        speed = np.minimum(np.minimum(KP_XY * dist, np.sqrt(2.0 * a * dist)), self.vmax_mps)
        vdes = e * (speed / np.maximum(dist, 1e-9))[:, None]      # horizontal part used below
        ez = e[:, 2]
        aez = np.abs(ez)
        vdes[:, 2] = np.copysign(np.minimum(KP_Z * aez, np.sqrt(2 * VERT_ACCEL_MPS2 * aez)), ez)
        vdes += ff
        is_vel = self.mode == VEL
        if is_vel.any():
            vdes[is_vel] = ff[is_vel]
        # speed limits
        hn = np.sqrt(vdes[:, 0] ** 2 + vdes[:, 1] ** 2)
        vdes[:, :2] *= np.minimum(1.0, self.vmax_mps / np.maximum(hn, 1e-12))[:, None]
        np.clip(vdes[:, 2], -self.descent_mps, self.climb_mps, out=vdes[:, 2])
        # acceleration limits
        dv = vdes - vel
        dn = np.sqrt(dv[:, 0] ** 2 + dv[:, 1] ** 2)
        dv[:, :2] *= np.minimum(1.0, a * dt_s / np.maximum(dn, 1e-12))[:, None]
        lim = VERT_ACCEL_MPS2 * dt_s
        np.clip(dv[:, 2], -lim, lim, out=dv[:, 2])
        idle = self.mode == IDLE
        if idle.any():
            dv[idle] = -vel[idle]
        new_vel = vel + dv
        self.acc_mps2 = dv / dt_s
        pos += new_vel * dt_s
        below = pos[:, 2] < 0.0
        if below.any():
            pos[below, 2] = 0.0
            new_vel[below, 2] = np.maximum(new_vel[below, 2], 0.0)
        self.vel_mps = new_vel
        hs2 = new_vel[:, 0] ** 2 + new_vel[:, 1] ** 2
        moving = hs2 > 0.25
        if moving.any():
            self.yaw_rad[moving] = np.arctan2(new_vel[moving, 0], new_vel[moving, 1])
        flying = self.armed & (pos[:, 2] > 0.05)
        speed3 = np.sqrt(hs2 + new_vel[:, 2] ** 2)
        self.current_a = np.where(flying, self.hover_current_a + 0.5 * speed3,
                                  np.where(self.armed, 1.0, 0.2))
        self.consumed_mah += self.current_a * (dt_s / 3.6)

    def attitude(self, i: int) -> tuple[float, float, float]:
        """(roll, pitch, yaw) rad of vehicle ``i`` from its horizontal acceleration."""
        yaw = float(self.yaw_rad[i])
        ae, an = self.acc_mps2[i, 0], self.acc_mps2[i, 1]
        fwd = an * np.cos(yaw) + ae * np.sin(yaw)
        right = ae * np.cos(yaw) - an * np.sin(yaw)
        return float(np.arctan2(right, G_MPS2)), float(-np.arctan2(fwd, G_MPS2)), yaw
