"""The command microservice: COMMAND_LONG / COMMAND_INT, SET_MODE and SET_POSITION_TARGET_*.

Every command is acknowledged (COMMAND_ACK with the autopilot's ``MAV_RESULT``; a parameter that
does not convert is ``DENIED``, an unknown command ``UNSUPPORTED``); what a command asks to be
sent (REQUEST_MESSAGE, GET_MESSAGE_INTERVAL, ...) goes out right after its ACK. Setpoints are
not acknowledged (as ArduPilot); the position target echo is telemetry's.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav2

from sitl_sim.autopilot import ACCEPTED, AUTO, DENIED, FAILED, UNSUPPORTED
from sitl_sim.services.base import AMSL_FRAMES, GLOBAL_INT_FRAMES, INT32_MIN, Handlers, World
from sitl_sim.services.streams import Streams
from sitl_sim.services.telemetry import AUTOPILOT_VERSION, HOME_POSITION, Telemetry

__all__ = ["Commands"]

Params = tuple  # (param1 .. param7); COMMAND_INT's x, y are param5, param6 (degE7)
Command = Callable[[Params, int | None], int]


class Commands:
    """Commands of one vehicle, built on its telemetry (messages asked for) and streams."""

    def __init__(self, world: World, telemetry: Telemetry, streams: Streams):
        self.w = world
        self.telemetry = telemetry
        self.streams = streams
        self._post_ack: Callable[[], object] | None = None
        c = mav2
        self._table: dict[int, Command] = {
            c.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            c.MAV_CMD_NAV_TAKEOFF: lambda p, f: self.w.ap.takeoff(float(p[6])),
            c.MAV_CMD_DO_SET_MODE: self._do_set_mode,
            c.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda p, f: self.w.ap.rtl(),
            c.MAV_CMD_NAV_LAND: lambda p, f: self.w.ap.land(),
            c.MAV_CMD_DO_REPOSITION: self._reposition,
            c.MAV_CMD_DO_CHANGE_SPEED: self._change_speed,
            c.MAV_CMD_MISSION_START: self._mission_start,
            c.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            c.MAV_CMD_SET_MESSAGE_INTERVAL: lambda p, f: self.streams.set_interval(int(p[0]),
                                                                                 float(p[1])),
            c.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._capabilities,
            c.MAV_CMD_GET_HOME_POSITION: self._home_position,
            c.MAV_CMD_GET_MESSAGE_INTERVAL: self._get_interval,
        }

    def handlers(self) -> Handlers:
        return {
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_sp_global,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_sp_local,
        }

    def ack(self, m, command: int, result: int) -> None:
        self.w.send(self.w.tx.command_ack_encode(command, result, 0, 0, m.get_srcSystem(),
                                                 m.get_srcComponent()))

    # -- command transport ---------------------------------------------------------------------
    def _on_set_mode(self, m) -> None:
        self.w.counters["commands"] += 1
        if not m.base_mode & mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.ack(m, 11, DENIED)
            return
        self.ack(m, 11, self._set_mode(int(m.custom_mode)))

    def _on_command_long(self, m) -> None:
        p = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        self._command(m, m.command, p, None)

    def _on_command_int(self, m) -> None:
        p = (m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z)
        self._command(m, m.command, p, m.frame)

    def _command(self, m, cmd: int, p: Params, frame: int | None) -> None:
        self.w.counters["commands"] += 1
        try:
            result = self._run_command(cmd, p, frame)
        except (ValueError, OverflowError, TypeError):
            result = DENIED
        self.ack(m, cmd, result)
        post = self._post_ack
        if post is not None:
            self._post_ack = None
            post()

    def _run_command(self, cmd: int, p: Params, frame: int | None) -> int:
        self._post_ack = None
        run = self._table.get(cmd)
        if run is None:
            return UNSUPPORTED
        return run(p, frame)

    # -- commands: each returns its MAV_RESULT ------------------------------------------------------
    def _set_mode(self, custom_mode: int) -> int:
        """The autopilot's mode change, unless a fault makes this vehicle refuse the mode."""
        if self.w.refuses_mode(custom_mode):
            return DENIED
        return self.w.ap.set_mode(custom_mode)

    def _arm_disarm(self, p: Params, frame: int | None) -> int:
        force = abs(p[1] - 21196) < 0.5
        if p[0] == 1.0:
            return self.w.ap.arm(force)
        if p[0] == 0.0:
            return self.w.ap.disarm(force)
        return DENIED

    def _do_set_mode(self, p: Params, frame: int | None) -> int:
        if not int(p[0]) & mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or p[1] != int(p[1]):
            return DENIED
        return self._set_mode(int(p[1]))

    def _change_speed(self, p: Params, frame: int | None) -> int:
        if not (math.isfinite(p[1]) and p[1] > 0):
            return ACCEPTED if p[1] == -1 else DENIED
        ok = self.w.params.set("WPNAV_SPEED", float(p[1]) * 100.0)
        self.w.ap.apply_params()
        return ACCEPTED if ok else DENIED

    def _mission_start(self, p: Params, frame: int | None) -> int:
        ap = self.w.ap
        if len(ap.mission) < 2 or not ap.armed:
            return DENIED
        return ap.set_mode(AUTO)

    def _request_message(self, p: Params, frame: int | None) -> int:
        mid = int(p[0])
        if not self.telemetry.can_build(mid):
            return UNSUPPORTED
        self._post_ack = lambda: self.telemetry.emit(mid)
        return ACCEPTED

    def _capabilities(self, p: Params, frame: int | None) -> int:
        if int(p[0]) != 1:
            return DENIED
        self._post_ack = lambda: self.telemetry.emit(AUTOPILOT_VERSION)
        return ACCEPTED

    def _home_position(self, p: Params, frame: int | None) -> int:
        if self.w.gps_fix_type < 3:          # no home yet (ArduPilot answers FAILED)
            return FAILED
        self._post_ack = lambda: self.telemetry.emit(HOME_POSITION)
        return ACCEPTED

    def _get_interval(self, p: Params, frame: int | None) -> int:
        mid = int(p[0])
        intervals = self.streams.intervals_s
        if mid not in intervals:
            return UNSUPPORTED
        iv = intervals[mid]
        self._post_ack = lambda: self.w.send(
            self.w.tx.message_interval_encode(mid, -1 if iv is None else int(iv * 1e6)))
        return ACCEPTED

    def _reposition(self, p: Params, frame: int | None) -> int:
        if frame is None:             # COMMAND_LONG: param5/6 in degrees, AMSL (frame 0)
            lat, lon, z = float(p[4]), float(p[5]), float(p[6])
            if not (math.isfinite(lat) and math.isfinite(lon)):
                return DENIED
            frame = 0
        else:
            if frame not in GLOBAL_INT_FRAMES or p[4] == INT32_MIN or p[5] == INT32_MIN:
                return DENIED
            lat, lon, z = p[4] / 1e7, p[5] / 1e7, float(p[6])
        if not (math.isfinite(z) and -90 <= lat <= 90 and -180 <= lon <= 180):
            return DENIED
        if lat == 0 and lon == 0:
            return DENIED
        fr = self.w.frame
        up = z - fr.alt0_m if frame in AMSL_FRAMES else z
        x, y, _ = fr.to_local(lat, lon, fr.alt0_m)
        change = bool(int(p[1]) & 1) if math.isfinite(p[1]) else False
        return self.w.ap.reposition(x, y, up, change)

    # -- setpoints ---------------------------------------------------------------------------------
    def _on_sp_global(self, m) -> None:
        frame = m.coordinate_frame
        if frame not in GLOBAL_INT_FRAMES:
            return
        mask = int(m.type_mask)
        pos = np.full(3, np.nan)
        if (mask & 0x7) != 0x7:
            lat = m.lat_int / 1e7 if frame in (5, 6, 11) else m.lat_int
            lon = m.lon_int / 1e7 if frame in (5, 6, 11) else m.lon_int
            if m.lat_int == INT32_MIN or not (-90 <= lat <= 90 and -180 <= lon <= 180):
                return
            fr = self.w.frame
            x, y, _ = fr.to_local(lat, lon, fr.alt0_m)
            up = m.alt - fr.alt0_m if frame in AMSL_FRAMES else m.alt
            pos[:] = (x if not mask & 1 else np.nan, y if not mask & 2 else np.nan,
                      up if not mask & 4 else np.nan)
        # NED velocity → ENU
        vel = (float(m.vy), float(m.vx), -float(m.vz))
        self.w.ap.position_target(pos, vel, mask)

    def _on_sp_local(self, m) -> None:
        frame = m.coordinate_frame
        mask = int(m.type_mask)
        w = self.w
        ap = w.ap
        cur = w.model.pos_m[w.i]
        yaw = float(w.model.yaw_rad[w.i])
        n, e, d = float(m.x), float(m.y), float(m.z)
        vn, ve, vd = float(m.vx), float(m.vy), float(m.vz)
        if frame in (8, 9):                        # body frame: rotate by yaw
            c, s = math.cos(yaw), math.sin(yaw)
            n, e = c * n - s * e, s * n + c * e
            vn, ve = c * vn - s * ve, s * vn + c * ve
        if frame == 1:
            base = ap.home_m
        elif frame in (7, 8, 9):
            base = cur
        else:
            return
        pos = np.array([base[0] + e, base[1] + n, base[2] - d])
        pos[[bool(mask & 1), bool(mask & 2), bool(mask & 4)]] = np.nan
        ap.position_target(pos, (ve, vn, -vd), mask)
