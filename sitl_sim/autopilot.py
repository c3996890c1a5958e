"""ArduCopter-like flight logic of one vehicle: modes, arming, takeoff, GUIDED, RTL, LAND, AUTO.

The autopilot drives its row of :class:`~sitl_sim.physics.PointMassSwarmModel` (``model``, row
``i``) by setting the row's command (``IDLE``/``POS``/``VEL``), target and limits. Every command
method returns a ``MAV_RESULT`` so the endpoint can acknowledge it; repeating an identical command
gives the same answer (clients resend on a lost ACK).

Semantics kept from ArduCopter (documented differences in ``docs/sitl.md``):

* arming is allowed in STABILIZE, GUIDED and LOITER, not in AUTO, RTL or LAND, not with an
  empty battery and not without navigation (``nav_ok``: a 3D GPS fix and a healthy EKF);
  disarming in the air is denied unless forced;
* NAV_TAKEOFF needs GUIDED and armed; a repeat while taking off (or hovering at the altitude
  it just reached) is accepted, another takeoff in the air is denied;
* position targets (SET_POSITION_TARGET_*, DO_REPOSITION) are honoured in GUIDED only, and only
  in the air; with ``FENCE_ENABLE`` a target outside the circular fence is refused;
* a velocity feed-forward moves the position target along (as ArduCopter's pos-vel control
  does) until ``GUID_TIMEOUT`` s of sim time pass without a new setpoint; then the target stops
  (position + velocity) or the vehicle brakes to a hold (velocity only). A position target
  without velocity holds until replaced;
* LAND descends at ``WPNAV_SPEED_DN`` down to ``LAND_ALT_LOW`` then at ``LAND_SPEED`` and disarms
  on touchdown; RTL climbs to ``RTL_ALT`` (if lower), flies home, then lands;
* AUTO flies the uploaded mission from item 1 (item 0 is home) and holds after the last item;
* battery failsafes (in the air): below ``BATT_LOW_MAH`` remaining (when > 0) the low failsafe
  runs ``BATT_FS_LOW_ACT`` once (0 none, 1 LAND, 2 RTL); an empty battery LANDs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from sitl_sim.geo import EnuFrame
from sitl_sim.params import ParamStore
from sitl_sim.physics import IDLE, POS, VEL, PointMassSwarmModel

__all__ = ["CopterAutopilot", "AutopilotEvents", "MissionItem", "MODES", "STABILIZE", "AUTO",
           "GUIDED", "LOITER", "RTL", "LAND"]

STABILIZE, AUTO, GUIDED, LOITER, RTL, LAND = 0, 3, 4, 5, 6, 9
MODES = {STABILIZE: "STABILIZE", AUTO: "AUTO", GUIDED: "GUIDED", LOITER: "LOITER", RTL: "RTL",
         LAND: "LAND"}
ARMABLE_MODES = (STABILIZE, GUIDED, LOITER)

ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4

# landed_state of EXTENDED_SYS_STATE
ON_GROUND, IN_AIR, TAKEOFF, LANDING = 1, 2, 3, 4

# MAV_CMD ids used as mission items
NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_RTL, NAV_LAND, NAV_TAKEOFF = 16, 17, 19, 20, 21, 22
DO_CHANGE_SPEED = 178
RELATIVE_FRAMES = (3, 6, 10, 11)     # relative / terrain altitude (flat ground: the same)
AMSL_FRAMES = (0, 5)
GROUND_M = 0.05


class AutopilotEvents(Protocol):
    """Where an autopilot reports what it does on its own (the vehicle's MAVLink endpoint)."""

    def on_autopilot_event(self, kind: str, data: dict) -> None:
        """``"mission_item_reached"`` (``seq=``) or ``"statustext"`` (``text=``)."""


class _NoEvents:
    def on_autopilot_event(self, kind: str, data: dict) -> None:
        pass


@dataclass
class MissionItem:
    """One stored mission item (``MISSION_ITEM_INT`` fields; x, y in degE7, z metres)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = 0


class CopterAutopilot:
    """Mode logic of vehicle ``i``.

    Parameters
    ----------
    i : int
        Row in ``model``.
    model : PointMassSwarmModel
    frame : EnuFrame
        The swarm's local frame (to turn lat/lon targets into metres).
    params : ParamStore
    vmax_cap_mps, amax_cap_mps2 : float
        Airframe limits; WPNAV_SPEED / WPNAV_ACCEL cannot exceed them.

    Attributes
    ----------
    events : AutopilotEvents
        Told of ``"mission_item_reached"`` (seq=) and ``"statustext"`` (text=); none until the
        vehicle's endpoint, built on this autopilot, is attached (``autopilot.events = ep``).
    """

    def __init__(self, i: int, model: PointMassSwarmModel, frame: EnuFrame, params: ParamStore,
                 vmax_cap_mps: float, amax_cap_mps2: float):
        self.i = i
        self.model = model
        self.frame = frame
        self.params = params
        self.vmax_cap_mps = vmax_cap_mps
        self.amax_cap_mps2 = amax_cap_mps2
        self.events: AutopilotEvents = _NoEvents()
        self.mode = STABILIZE
        self.armed = False
        self.home_m = model.pos_m[i].copy()
        self.phase: str | None = None        # takeoff | rtl_climb | rtl_return | land | None
        self.takeoff_alt_m = 0.0
        self.target_set = False               # a guided target exists (echo it)
        self.target_type_mask = 0
        self.vel_target = False               # a velocity feed-forward is running (times out)
        self.vel_target_t_s = 0.0
        self.setpoint_m = np.zeros(3)         # the last accepted guided setpoint (echoed)
        self.setpoint_ff_mps = np.zeros(3)
        self.mission: list[MissionItem] = []
        self.mission_seq = 0
        self.wait_until_s: float | None = None
        self.failsafe = False
        self.battery_low = False              # the low-battery failsafe has run (it runs once)
        self.nav_ok = True                    # 3D GPS fix and healthy EKF (pre-arm)
        self.t_s = 0.0
        self.apply_params()

    # -- state ----------------------------------------------------------------------------------
    @property
    def up_m(self) -> float:
        return float(self.model.pos_m[self.i, 2])

    @property
    def in_air(self) -> bool:
        return self.armed and (self.up_m > GROUND_M or self.phase == "takeoff")

    @property
    def landed_state(self) -> int:
        if not self.in_air:
            return ON_GROUND
        if self.phase == "takeoff":
            return TAKEOFF
        if self.phase == "land":
            return LANDING
        return IN_AIR

    @property
    def busy(self) -> bool:
        """True when :meth:`supervise` has work to do every physics step."""
        return self.phase is not None or self.mode == AUTO or self.vel_target

    def apply_params(self) -> None:
        """Push speed / acceleration parameters into the physics row."""
        i, p, m = self.i, self.params, self.model
        m.vmax_mps[i] = min(p["WPNAV_SPEED"] / 100.0, self.vmax_cap_mps)
        m.amax_mps2[i] = min(p["WPNAV_ACCEL"] / 100.0, self.amax_cap_mps2)
        m.climb_mps[i] = p["WPNAV_SPEED_UP"] / 100.0
        m.descent_mps[i] = p["WPNAV_SPEED_DN"] / 100.0

    def battery_empty(self) -> bool:
        return float(self.model.consumed_mah[self.i]) >= float(self.model.battery_mah[self.i])

    def battery_remaining_mah(self) -> float:
        return max(0.0, float(self.model.battery_mah[self.i] - self.model.consumed_mah[self.i]))

    # -- physics commands ---------------------------------------------------------------------------
    def _hold(self, up_m: float | None = None) -> None:
        self.vel_target = False
        i, m = self.i, self.model
        m.mode[i] = POS
        m.target_m[i] = m.pos_m[i]
        if up_m is not None:
            m.target_m[i, 2] = up_m
        m.ff_mps[i] = 0.0

    def _goto(self, x_m: float, y_m: float, up_m: float, ff=(0.0, 0.0, 0.0)) -> None:
        self.vel_target = False
        i, m = self.i, self.model
        m.mode[i] = POS
        m.target_m[i] = (x_m, y_m, up_m)
        m.ff_mps[i] = ff

    def _idle(self) -> None:
        self.vel_target = False
        i, m = self.i, self.model
        m.mode[i] = IDLE
        m.target_m[i] = m.pos_m[i]
        m.ff_mps[i] = 0.0

    def _fence_ok(self, x_m: float, y_m: float, up_m: float) -> bool:
        if self.params["FENCE_ENABLE"] < 0.5:
            return True
        r = math.hypot(x_m - self.home_m[0], y_m - self.home_m[1])
        return r <= self.params["FENCE_RADIUS"] and up_m <= self.params["FENCE_ALT_MAX"]

    def fence_breached(self) -> bool:
        p = self.model.pos_m[self.i]
        return not self._fence_ok(float(p[0]), float(p[1]), float(p[2]))

    # -- commands -------------------------------------------------------------------------------
    def arm(self, force: bool = False) -> int:
        if self.armed:
            return ACCEPTED
        if not force and (self.mode not in ARMABLE_MODES or self.battery_empty()
                          or not self.nav_ok):
            return DENIED
        self.armed = True
        self.model.armed[self.i] = True
        self.failsafe = False
        if self.mode == GUIDED:
            self._hold()
        return ACCEPTED

    def disarm(self, force: bool = False) -> int:
        if not self.armed:
            return ACCEPTED
        if self.in_air and not force:
            return DENIED
        self._disarm()
        return ACCEPTED

    def _disarm(self) -> None:
        self.armed = False
        self.model.armed[self.i] = False
        self.phase = None
        self.target_set = False
        self._idle()

    def set_mode(self, mode: int) -> int:
        if mode not in MODES:
            return DENIED
        if mode == self.mode:
            return ACCEPTED
        if mode == AUTO and len(self.mission) < 2:
            return DENIED
        self.mode = mode
        self.phase = None
        self.target_set = False
        self.wait_until_s = None
        if mode in (GUIDED, LOITER, STABILIZE):
            if self.in_air:
                self._hold()
        elif mode == RTL:
            if self.in_air:
                self._start_rtl()
        elif mode == LAND:
            if self.in_air:
                self._start_land()
        elif mode == AUTO:
            self.mission_seq = 1
            if self.armed:
                self._start_item()
        return ACCEPTED

    def takeoff(self, alt_m: float) -> int:
        if not (math.isfinite(alt_m) and 0.5 <= alt_m <= 10000.0):
            return DENIED
        if self.mode != GUIDED or not self.armed:
            return DENIED
        if self.phase == "takeoff":
            if abs(alt_m - self.takeoff_alt_m) > 1e-6:
                self.takeoff_alt_m = alt_m
                self.model.target_m[self.i, 2] = alt_m
            return ACCEPTED
        if self.up_m > GROUND_M:
            # ArduCopter refuses a takeoff when already flying; a resend of the takeoff that
            # just completed (the vehicle hovers at that altitude) is acknowledged again.
            same = abs(alt_m - self.takeoff_alt_m) < 1e-6 and abs(self.up_m - alt_m) < 1.0
            return ACCEPTED if same else DENIED
        self.phase = "takeoff"
        self.takeoff_alt_m = alt_m
        self._goto(float(self.model.pos_m[self.i, 0]), float(self.model.pos_m[self.i, 1]), alt_m)
        return ACCEPTED

    def rtl(self) -> int:
        if self.mode == RTL:
            return ACCEPTED
        return self.set_mode(RTL)

    def land(self) -> int:
        if self.mode == LAND:
            return ACCEPTED
        return self.set_mode(LAND)

    def reposition(self, x_m: float, y_m: float, up_m: float, change_mode: bool) -> int:
        """DO_REPOSITION to a local point (already validated as finite)."""
        if self.mode != GUIDED:
            if not change_mode or not self.armed:
                return DENIED
            self.set_mode(GUIDED)
        if not self.in_air or not self._fence_ok(x_m, y_m, up_m) or up_m < 0:
            return DENIED
        self.phase = None
        self._goto(x_m, y_m, up_m)
        self.target_set = True
        self.target_type_mask = 0x0FF8
        self.setpoint_m = np.array([x_m, y_m, up_m])
        self.setpoint_ff_mps = np.zeros(3)
        return ACCEPTED

    def position_target(self, pos_m, vel_mps, type_mask: int) -> bool:
        """SET_POSITION_TARGET_*: ``pos_m`` (3,) local with NaN for ignored axes; True if taken."""
        if self.mode != GUIDED or not self.in_air:
            return False
        i, m = self.i, self.model
        use_pos = not (type_mask & 0x7) == 0x7
        use_vel = not (type_mask & 0x38) == 0x38
        if not use_pos and not use_vel:
            return False
        vel = np.array([0.0 if type_mask & 0x8 else vel_mps[0],
                        0.0 if type_mask & 0x10 else vel_mps[1],
                        0.0 if type_mask & 0x20 else vel_mps[2]])
        if not np.all(np.isfinite(vel)):
            return False
        if use_pos:
            tgt = np.where(np.isnan(pos_m), m.pos_m[i], pos_m)
            if not np.all(np.isfinite(tgt)) or tgt[2] < 0 or not self._fence_ok(*tgt):
                return False
            self.phase = None
            self._goto(float(tgt[0]), float(tgt[1]), float(tgt[2]), vel)
            self.setpoint_m = tgt
        else:
            self.phase = None
            m.mode[i] = VEL
            m.ff_mps[i] = vel
            m.target_m[i] = m.pos_m[i]
            self.setpoint_m = m.pos_m[i].copy()
        if np.any(vel != 0.0):
            self.vel_target_t_s = self.t_s
            self.vel_target = True
        self.setpoint_ff_mps = vel
        self.target_set = True
        self.target_type_mask = int(type_mask)
        return True

    # -- phases -----------------------------------------------------------------------------------
    def _start_rtl(self) -> None:
        rtl_alt = self.params["RTL_ALT"] / 100.0
        self.phase = "rtl_climb"
        self._hold(max(self.up_m, rtl_alt))

    def _start_land(self, x_m: float | None = None, y_m: float | None = None) -> None:
        self.phase = "land"
        p = self.model.pos_m[self.i]
        self._goto(float(p[0]) if x_m is None else x_m, float(p[1]) if y_m is None else y_m, -1.0)

    def _item_local(self, it: MissionItem) -> tuple[float, float, float]:
        lat, lon = it.x / 1e7, it.y / 1e7
        up = it.z if it.frame not in AMSL_FRAMES else it.z - self.frame.alt0_m
        if it.x == 0 and it.y == 0:
            p = self.model.pos_m[self.i]
            return float(p[0]), float(p[1]), up
        x, y, _ = self.frame.to_local(lat, lon, self.frame.alt0_m)
        return x, y, up

    def _start_item(self) -> None:
        """Begin executing mission item ``mission_seq`` (skipping DO items)."""
        self.wait_until_s = None
        while 0 < self.mission_seq < len(self.mission):
            it = self.mission[self.mission_seq]
            if it.command == DO_CHANGE_SPEED:
                if it.param2 > 0:
                    self.params.set("WPNAV_SPEED", it.param2 * 100.0)
                    self.apply_params()
                self.mission_seq += 1
                continue
            x, y, up = self._item_local(it)
            if it.command == NAV_TAKEOFF:
                p = self.model.pos_m[self.i]
                self.phase = "takeoff" if self.up_m < up - 0.5 else None
                self.takeoff_alt_m = up
                self._goto(float(p[0]), float(p[1]), max(up, self.up_m))
            elif it.command in (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LOITER_UNLIM):
                self.phase = None
                self._goto(x, y, up)
            elif it.command == NAV_LAND:
                if it.x == 0 and it.y == 0:
                    self._start_land()
                else:
                    self.phase = "land_approach"
                    self._goto(x, y, self.up_m)
            elif it.command == NAV_RTL:
                self._start_rtl()
            else:
                self.mission_seq += 1
                continue
            return
        # mission complete: hold
        self.phase = None
        if self.in_air:
            self._hold()

    def _item_done(self) -> None:
        self.events.on_autopilot_event("mission_item_reached", {"seq": self.mission_seq})
        self.mission_seq += 1
        self._start_item()

    def supervise(self, t_s: float) -> None:
        """Per-step checks: phase transitions, AUTO progress, guided velocity timeout."""
        self.t_s = t_s
        i, m = self.i, self.model
        pos = m.pos_m[i]
        if self.vel_target and t_s - self.vel_target_t_s > self.params["GUID_TIMEOUT"]:
            if m.mode[i] == VEL:
                self._hold()
            else:                       # position + velocity: the target stops moving
                m.ff_mps[i] = 0.0
                self.vel_target = False
        ph = self.phase
        if ph == "takeoff":
            if pos[2] >= self.takeoff_alt_m - 0.3:
                self.phase = None
                if self.mode == AUTO:
                    self._item_done()
            return
        if ph == "rtl_climb":
            if pos[2] >= m.target_m[i, 2] - 0.5:
                self.phase = "rtl_return"
                self._goto(float(self.home_m[0]), float(self.home_m[1]), float(m.target_m[i, 2]))
            return
        if ph == "rtl_return":
            if math.hypot(pos[0] - self.home_m[0], pos[1] - self.home_m[1]) < 1.0 and \
                    np.hypot(m.vel_mps[i, 0], m.vel_mps[i, 1]) < 0.5:
                self._start_land(float(self.home_m[0]), float(self.home_m[1]))
            return
        if ph == "land_approach":
            tgt = m.target_m[i]
            if math.hypot(pos[0] - tgt[0], pos[1] - tgt[1]) < 1.0:
                self._start_land(float(tgt[0]), float(tgt[1]))
            return
        if ph == "land":
            low = self.params["LAND_ALT_LOW"] / 100.0
            m.descent_mps[i] = (self.params["LAND_SPEED"] / 100.0 if pos[2] < low
                                else self.params["WPNAV_SPEED_DN"] / 100.0)
            if pos[2] <= GROUND_M and m.vel_mps[i, 2] > -0.05:
                m.descent_mps[i] = self.params["WPNAV_SPEED_DN"] / 100.0
                was_auto = self.mode == AUTO
                self._disarm()
                if was_auto:
                    self.events.on_autopilot_event("mission_item_reached",
                                                   {"seq": self.mission_seq})
                self.events.on_autopilot_event("statustext", {"text": "Landed, disarmed"})
            return
        if self.mode == AUTO and self.armed and 0 < self.mission_seq < len(self.mission):
            it = self.mission[self.mission_seq]
            if it.command == NAV_LOITER_UNLIM:
                return
            tgt = m.target_m[i]
            radius = self.params["WPNAV_RADIUS"] / 100.0
            if math.hypot(pos[0] - tgt[0], pos[1] - tgt[1]) <= radius and abs(pos[2] - tgt[2]) < 1.0:
                hold_s = it.param1 if it.command in (NAV_WAYPOINT, NAV_LOITER_TIME) else 0.0
                if self.wait_until_s is None:
                    self.wait_until_s = t_s + max(0.0, hold_s)
                if t_s >= self.wait_until_s:
                    self._item_done()

    def check_failsafes(self, gcs_silent_s: float | None) -> None:
        """1 Hz checks: GCS failsafe (``gcs_silent_s``: wall s since the last GCS heartbeat, None
        if never heard) and an empty battery (LAND)."""
        if not self.in_air:
            return
        if self.battery_empty() and self.mode != LAND:
            self.failsafe = True
            self.set_mode(LAND)
            self.events.on_autopilot_event("statustext", {"text": "Battery failsafe: LAND"})
            return
        low_mah = self.params["BATT_LOW_MAH"]
        if not self.battery_low and 0 < low_mah and self.battery_remaining_mah() < low_mah:
            self.battery_low = True
            act = int(self.params["BATT_FS_LOW_ACT"])
            if act and self.mode not in (RTL, LAND):
                self.failsafe = True
                self.set_mode(LAND if act == 1 else RTL)
            self.events.on_autopilot_event(
                "statustext", {"text": f"Battery failsafe: low, {('none', 'LAND', 'RTL')[act]}"})
            return
        fs = int(self.params["FS_GCS_ENABLE"])
        if fs and gcs_silent_s is not None and gcs_silent_s > self.params["FS_GCS_TIMEOUT"]:
            if self.mode in (RTL, LAND) or self.failsafe:
                return
            self.failsafe = True
            self.set_mode(LAND if fs == 5 else RTL)
            self.events.on_autopilot_event("statustext", {"text": "GCS Failsafe"})
        elif gcs_silent_s is not None and gcs_silent_s <= self.params["FS_GCS_TIMEOUT"]:
            self.failsafe = False
