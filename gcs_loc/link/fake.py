"""A fake vehicle link over an in-process simulated world, for fast, deterministic service tests.

:class:`FakeLink` implements :class:`gcs_loc.link.protocol.VehicleLink` without sockets,
threads or MAVLink frames: vehicle time advances only when the service waits for it
(:meth:`FakeLink.wait_vehicle_time` steps the world), every physics step yields a position
report of every drone and every ``rss_period_s`` an RSS sample, and setpoints become the world's
guided targets at once. A run against it is a pure function of the world's seed and the
service's, and takes as long as its arithmetic. It is the seam a unit test of the service uses;
the UDP + ``sitl_sim`` integration tests stay the judge of the real link.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from gcs_loc.errors import CommandRejected, VehicleTimeout
from gcs_loc.geo import LocalFrame
from gcs_loc.link.base import (
    COMMAND_NAMES,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_TAKEOFF,
    LinkEvent,
    PositionSample,
    RssSample,
    VehicleState,
)

__all__ = ["FakeLink", "SimWorld"]

COPTER_GUIDED = 4
COPTER_RTL = 6
COPTER_LAND = 9
MAV_RESULT_DENIED = 2
EKF_GOOD = 0x1 | 0x2 | 0x4 | 0x8 | 0x10 | 0x20  # attitude, velocities, positions (EKF_STATUS_FLAGS)
_COMMAND_IDS = {"mode": MAV_CMD_DO_SET_MODE, "arm": MAV_CMD_COMPONENT_ARM_DISARM,
                "takeoff": MAV_CMD_NAV_TAKEOFF, "rtl": MAV_CMD_NAV_RETURN_TO_LAUNCH,
                "speed": MAV_CMD_DO_CHANGE_SPEED, "disarm": MAV_CMD_COMPONENT_ARM_DISARM,
                "land": MAV_CMD_NAV_LAND}


class SimWorld(Protocol):
    """What :class:`FakeLink` needs of a simulated swarm (e.g.
    :class:`gcs_loc.experiments.lockstep.LockstepWorld`)."""

    dt_s: float

    @property
    def t_s(self) -> float: ...

    def step(self) -> None: ...

    def positions_m(self) -> NDArray[np.float64]:
        """(M, 3) east, north, up of every drone, m."""
        ...

    def velocities_mps(self) -> NDArray[np.float64]:
        """(M, 3) east, north, up velocity of every drone, m/s."""
        ...

    def set_targets(self, pos_m: NDArray, vel_mps: NDArray) -> None:
        """Guided setpoints of every drone: (M, 2) positions and feed-forward velocities."""
        ...

    def rss(self) -> tuple[NDArray, NDArray]:
        """One RSS epoch: (M,) dBm and the (M, 3) positions it was received at."""
        ...


class FakeLink:
    """The drones of ``world`` as a vehicle link.

    Parameters
    ----------
    world : SimWorld
        Starts armed, in GUIDED, at altitude.
    frame : LocalFrame
        The mission's local frame (positions are reported in WGS-84 degrees).
    sysids : list of int
        System id of each of the world's drones, in its order.
    rss_period_s : float
        Between two RSS epochs (the mission's ``1 / sim.rss_rate_hz``).
    refuse : dict, optional
        ``sysid -> set of command names`` ("mode", "arm", "takeoff", "rtl", "speed") that drone
        rejects with :class:`CommandRejected`.
    max_time_s : float
        :meth:`wait_vehicle_time` beyond this raises :class:`VehicleTimeout` (a runaway test).
    """

    def __init__(self, world: SimWorld, frame: LocalFrame, sysids: list[int],
                 rss_period_s: float = 1.0, refuse: dict[int, set[str]] | None = None,
                 max_time_s: float = 1e6) -> None:
        self.world = world
        self.frame = frame
        self.sysids = [int(s) for s in sysids]
        self._index = {s: i for i, s in enumerate(self.sysids)}
        m = len(self.sysids)
        self.rss_every = max(1, int(round(rss_period_s / world.dt_s)))
        self.refuse = {int(k): set(v) for k, v in (refuse or {}).items()}
        self.max_time_s = float(max_time_s)
        self.mode = np.full(m, COPTER_GUIDED)
        self.armed = np.ones(m, dtype=bool)
        pos = world.positions_m()
        self._target_m = pos[:, :2].copy()
        home_lat, home_lon, _ = frame.to_geodetic(pos[:, 0], pos[:, 1], 0.0)
        self._home = (np.atleast_1d(home_lat), np.atleast_1d(home_lon))  # where they start
        self._ff_mps = np.zeros((m, 2))
        self._steps = 0
        self._rss: list[RssSample] = []
        self._pos: list[PositionSample] = []
        self.commands: list[tuple[str, int]] = []
        self.setpoints_sent = 0
        # LinkEvents a test queues (what a LinkHub would have noticed), handed out by
        # drain_events; the drones a mode, arming or take-off was accepted for
        self.events: list[LinkEvent] = []
        self._engaged: set[int] = set()
        self._report()

    # ------------------------------------------------------------------ the world's clock
    def _ms(self) -> int:
        return int(round(self.world.t_s * 1000.0))

    def _report(self) -> None:
        """Position reports of every drone at the world's time."""
        pos, vel = self.world.positions_m(), self.world.velocities_mps()
        lat, lon, _ = self.frame.to_geodetic(pos[:, 0], pos[:, 1], 0.0)
        lat, lon = np.atleast_1d(lat), np.atleast_1d(lon)
        ms = self._ms()
        for i, s in enumerate(self.sysids):
            self._pos.append(PositionSample(s, ms, float(lat[i]), float(lon[i]),
                                            float(pos[i, 2]), float(vel[i, 1]),
                                            float(vel[i, 0])))

    def _step(self) -> None:
        self.world.step()
        self._steps += 1
        if self._steps % self.rss_every == 0:
            rss, _ = self.world.rss()
            ms = self._ms()
            for i, s in enumerate(self.sysids):
                if math.isfinite(float(rss[i])):
                    self._rss.append(RssSample(s, ms, float(rss[i])))
        self._report()

    def wait_vehicle_time_or_event(self, t_boot_s: float, timeout_s: float,
                                   seen_seq: int) -> tuple[float, int]:
        """As :meth:`wait_vehicle_time` (a fake world never stalls); the events queued so far
        count as the sequence number."""
        return self.wait_vehicle_time(t_boot_s, timeout_s), len(self.events)

    def drain_events(self) -> list[LinkEvent]:
        """The events a test queued in :attr:`events` since the last call."""
        out, self.events = self.events, []
        return out

    @property
    def engaged_sysids(self) -> list[int]:
        """The drones a mode change, arming or take-off was accepted for."""
        return [s for s in self.sysids if s in self._engaged]

    def wait_vehicle_time(self, t_boot_s: float, timeout_s: float) -> float:
        """Step the world until its time reaches ``t_boot_s``; the world's time, s."""
        if t_boot_s > self.max_time_s:
            raise VehicleTimeout(f"the fake world stops at {self.max_time_s:.0f} s")
        while self.world.t_s < t_boot_s - 1e-9:
            self._step()
        return self.world.t_s

    # ------------------------------------------------------------------ telemetry
    @property
    def counters(self) -> dict[str, int]:
        """Reports handed out as if they were messages (none bad, none foreign)."""
        return {"messages_rx": self._steps * len(self.sysids), "messages_bad": 0,
                "messages_foreign": 0, "setpoints_sent": self.setpoints_sent}

    def wait_ready(self, timeout_s: float) -> None:
        """Every fake drone is heard from the start."""

    def state(self, sysid: int) -> VehicleState:
        i = self._index[int(sysid)]
        pos, vel = self.world.positions_m()[i], self.world.velocities_mps()[i]
        # lat/lon of the local point at zero up, as the service reads positions back
        lat, lon, _ = self.frame.to_geodetic(float(pos[0]), float(pos[1]), 0.0)
        alt = self.frame.alt0_m + float(pos[2])
        ms = self._ms()
        return VehicleState(
            sysid=int(sysid), heard=True, lost=False, armed=bool(self.armed[i]),
            custom_mode=int(self.mode[i]), system_status=4, time_boot_ms=ms,
            position_time_boot_ms=ms, lat_deg=float(lat), lon_deg=float(lon),
            alt_amsl_m=float(alt), relative_alt_m=float(pos[2]), vn_mps=float(vel[1]),
            ve_mps=float(vel[0]), vd_mps=float(-vel[2]), battery_voltage_v=16.0,
            battery_remaining_pct=100, last_heartbeat_age_s=0.0,
            landed_state=2 if self.armed[i] else 1, gps_fix_type=3, ekf_flags=EKF_GOOD,
            home_lat_deg=float(self._home[0][i]), home_lon_deg=float(self._home[1][i]))

    def drain_rss(self) -> list[RssSample]:
        out, self._rss = self._rss, []
        return out

    def drain_positions(self) -> list[PositionSample]:
        out, self._pos = self._pos, []
        return out

    def flush_tlog(self) -> None:
        """No log to flush."""

    # ------------------------------------------------------------------ commands
    def _command(self, name: str, sysid: int) -> int:
        self.commands.append((name, int(sysid)))
        if name in self.refuse.get(int(sysid), set()):
            cmd = _COMMAND_IDS[name]
            raise CommandRejected(MAV_RESULT_DENIED, cmd, int(sysid), COMMAND_NAMES[cmd])
        return self._index[int(sysid)]

    def set_mode(self, sysid: int, custom_mode: int) -> None:
        self.mode[self._command("mode", sysid)] = int(custom_mode)
        self._engaged.add(int(sysid))

    def arm(self, sysid: int) -> None:
        self.armed[self._command("arm", sysid)] = True
        self._engaged.add(int(sysid))

    def takeoff(self, sysid: int, alt_m: float) -> None:
        self._command("takeoff", sysid)
        self._engaged.add(int(sysid))

    def rtl(self, sysid: int) -> None:
        """RTL; the fake drone is home at once, landed and disarmed (it does not fly back)."""
        i = self._command("rtl", sysid)
        self.mode[i] = COPTER_RTL
        self.armed[i] = False

    def land(self, sysid: int) -> None:
        """LAND; the fake drone is down at once where it is, disarmed."""
        i = self._command("land", sysid)
        self.mode[i] = COPTER_LAND
        self.armed[i] = False

    def set_speed_limit(self, sysid: int, speed_mps: float) -> None:
        self._command("speed", sysid)

    def disarm(self, sysid: int, force: bool = False) -> None:
        self.armed[self._command("disarm", sysid)] = False

    def request_home(self, sysid: int) -> None:
        """Every fake drone has its home where it started."""

    def send_position_target(self, sysid: int, lat_deg: float, lon_deg: float, rel_alt_m: float,
                             vn_mps: float = 0.0, ve_mps: float = 0.0,
                             vd_mps: float = 0.0) -> None:
        i = self._index[int(sysid)]
        # on a 1 µm grid: far below anything physical, and the WGS-84 round trip's 1e-9 m
        # cannot nudge a drone told to hold exactly where it is (it stays exactly at rest)
        self._target_m[i] = np.round(self.frame.to_local(lat_deg, lon_deg)[:2], 6)
        self._ff_mps[i] = (ve_mps, vn_mps)
        self.world.set_targets(self._target_m, self._ff_mps)
        self.setpoints_sent += 1

    def echo_matches(self, sysid: int, lat_deg: float, lon_deg: float, rel_alt_m: float,
                     tol_m: float = 1.0) -> bool:
        """Every setpoint is taken at once: the echo is the last one sent."""
        i = self._index[int(sysid)]
        here = self.frame.to_local(lat_deg, lon_deg)[:2]
        return bool(np.hypot(*(here - self._target_m[i])) <= tol_m)
