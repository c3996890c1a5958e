"""One vehicle's MAVLink 2 endpoint: decode what the GCS sends, act, acknowledge, stream telemetry.

The endpoint does no socket I/O itself: the runner hands it datagrams (:meth:`handle_datagram`)
and gives it a ``transmit(bytes)`` callable. It uses pymavlink's ``ardupilotmega`` codec only
(``parse_buffer``, ``*_encode`` and ``pack``). Malformed or unknown frames are counted, never
raised. With a signing key, unsigned / wrongly signed / replayed packets are dropped and counted,
and everything sent is signed.

The GCS address is that of the latest sender of an accepted packet (ArduPilot ``udpin``); nothing is
sent before the first one.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav2

from sitl_sim.autopilot import (
    ACCEPTED,
    AUTO,
    DENIED,
    GUIDED,
    LAND,
    LOITER,
    MODES,
    RTL,
    UNSUPPORTED,
    CopterAutopilot,
    MissionItem,
)
from sitl_sim.params import ParamStore
from sitl_sim.signing import SignatureVerifier, signing_timestamp_now

if TYPE_CHECKING:
    from sitl_sim.runner import SwarmWorld

__all__ = ["MavlinkVehicleEndpoint", "DEFAULT_INTERVALS_S", "STREAM_GROUPS", "SIM_TIME_STREAMS"]

INT32_MIN = -(2**31)
HEARTBEAT, SYS_STATUS, SYSTEM_TIME, GPS_RAW_INT = 0, 1, 2, 24
ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT = 30, 32, 33
MISSION_CURRENT, VFR_HUD, POSITION_TARGET_GLOBAL_INT = 42, 74, 87
BATTERY_STATUS, AUTOPILOT_VERSION, HOME_POSITION, EXTENDED_SYS_STATE = 147, 148, 242, 245

# Default stream intervals, sim seconds (None: off). Quantised to the physics step.
DEFAULT_INTERVALS_S: dict[int, float | None] = {
    SYS_STATUS: 1.0, SYSTEM_TIME: 5.0, GPS_RAW_INT: 1.0, ATTITUDE: 1.0,
    LOCAL_POSITION_NED: 1.0, GLOBAL_POSITION_INT: 0.5, MISSION_CURRENT: 1.0, VFR_HUD: 1.0,
    POSITION_TARGET_GLOBAL_INT: 0.5, BATTERY_STATUS: 1.0, HOME_POSITION: 5.0,
    EXTENDED_SYS_STATE: 1.0,
}
# Time-stamped data consumed per sim time: never rate-capped (see SwarmWorld.effective_interval_s)
SIM_TIME_STREAMS = frozenset({GLOBAL_POSITION_INT, LOCAL_POSITION_NED, POSITION_TARGET_GLOBAL_INT})
# REQUEST_DATA_STREAM groups (ArduPilot's grouping)
STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    1: (),
    2: (SYS_STATUS, GPS_RAW_INT, MISSION_CURRENT, POSITION_TARGET_GLOBAL_INT),
    3: (),
    6: (GLOBAL_POSITION_INT, LOCAL_POSITION_NED),
    10: (ATTITUDE,),
    11: (VFR_HUD,),
    12: (BATTERY_STATUS, EXTENDED_SYS_STATE, SYSTEM_TIME),
}
STREAM_GROUPS[0] = tuple(sorted({m for g in STREAM_GROUPS.values() for m in g}))
MIN_INTERVAL_S = 0.02

# SYS_STATUS sensor bits
_S = mav2
SENSORS_PRESENT = (_S.MAV_SYS_STATUS_SENSOR_3D_GYRO | _S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | _S.MAV_SYS_STATUS_SENSOR_3D_MAG | _S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                   | _S.MAV_SYS_STATUS_SENSOR_GPS | _S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                   | _S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                   | _S.MAV_SYS_STATUS_SENSOR_YAW_POSITION | _S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                   | _S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                   | _S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | _S.MAV_SYS_STATUS_AHRS
                   | _S.MAV_SYS_STATUS_SENSOR_BATTERY | _S.MAV_SYS_STATUS_GEOFENCE
                   | _S.MAV_SYS_STATUS_PREARM_CHECK)
CAPABILITIES = (_S.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | _S.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | _S.MAV_PROTOCOL_CAPABILITY_MISSION_INT | _S.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | _S.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                | _S.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | _S.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | _S.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
GLOBAL_INT_FRAMES = (0, 3, 5, 6, 10, 11)
AMSL_FRAMES = (0, 5)
MISSION_FRAMES = (0, 2, 3, 5, 6, 10, 11)


def _name(b) -> str:
    if isinstance(b, bytes | bytearray):
        b = b.decode("ascii", "replace")
    return b.split("\x00", 1)[0]


class MavlinkVehicleEndpoint:
    """The MAVLink face of one vehicle.

    Parameters
    ----------
    i : int
        Index of the vehicle in the swarm.
    sysid : int
    world : SwarmWorld
        Read access to sim time, physics, geodesy, faults, and the wall clock.
    autopilot : CopterAutopilot
    params : ParamStore
    signing_key : bytes or None
    transmit : callable(bytes)
        Sends one datagram to the GCS (through the fault layer).
    """

    def __init__(self, i: int, sysid: int, world: SwarmWorld, autopilot: CopterAutopilot,
                 params: ParamStore, signing_key: bytes | None, transmit: Callable[[bytes], None]):
        self.i = i
        self.sysid = sysid
        self.world = world
        self.ap = autopilot
        self.params = params
        self.transmit = transmit
        self.tx = mav2.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.rx = mav2.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.rx.robust_parsing = True
        self.verifier = SignatureVerifier(signing_key) if signing_key else None
        if signing_key:
            self.tx.signing.secret_key = signing_key
            self.tx.signing.sign_outgoing = True
            self.tx.signing.link_id = 0
            self.tx.signing.timestamp = signing_timestamp_now()
        self.gcs_addr: tuple[str, int] | None = None
        self.gcs_last_heartbeat_wall: float | None = None
        self.intervals_s: dict[int, float | None] = dict(DEFAULT_INTERVALS_S)
        self.stream_gen: dict[int, int] = dict.fromkeys(DEFAULT_INTERVALS_S, 0)
        self.counters = dict(rx_packets=0, rx_bad=0, rx_unknown=0, rx_foreign=0,
                             rx_unsigned=0, rx_bad_signature=0, rx_replayed=0, tx_packets=0,
                             commands=0)
        # mission upload state
        self.upload: dict | None = None
        self._builder_table = self._builders()
        self._home_geo: tuple | None = None
        self._target_geo: tuple = ((), (0.0, 0.0))
        self._handlers = {
            "HEARTBEAT": self._on_heartbeat,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_sp_global,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_sp_local,
            "PARAM_REQUEST_LIST": self._on_param_list,
            "PARAM_REQUEST_READ": self._on_param_read,
            "PARAM_SET": self._on_param_set,
            "MISSION_COUNT": self._on_mission_count,
            "MISSION_ITEM_INT": self._on_mission_item,
            "MISSION_ITEM": self._on_mission_item,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_REQUEST_INT": self._on_mission_request,
            "MISSION_REQUEST": self._on_mission_request,
            "MISSION_CLEAR_ALL": self._on_mission_clear,
            "MISSION_SET_CURRENT": self._on_mission_set_current,
            "MISSION_ACK": lambda m: None,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "TIMESYNC": self._on_timesync,
            "AUTOPILOT_VERSION_REQUEST": lambda m: self.emit(AUTOPILOT_VERSION),
            "FILE_TRANSFER_PROTOCOL": self._on_ftp,
        }

    # -- input ---------------------------------------------------------------------------------
    def handle_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        """Decode and act on one received datagram (never raises on bad input)."""
        try:
            msgs = self.rx.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - a broken frame must never stop the endpoint
            self.counters["rx_bad"] += 1
            self.rx.buf = bytearray()
            self.rx.buf_index = 0
            self.rx.expected_length = mav2.HEADER_LEN_V1 + 2
            return
        for m in msgs:
            self._handle_msg(m, addr)

    def _handle_msg(self, m, addr) -> None:
        t = m.get_type()
        if t == "BAD_DATA":
            self.counters["rx_bad"] += 1
            return
        if self.verifier is not None:
            v = self.verifier
            before = (v.unsigned, v.bad_signature, v.replayed)
            if not v.accept(m.get_msgbuf()):
                after = (v.unsigned, v.bad_signature, v.replayed)
                key = ("rx_unsigned", "rx_bad_signature", "rx_replayed")[
                    [a != b for a, b in zip(before, after, strict=True)].index(True)]
                self.counters[key] += 1
                return
            self.tx.signing.timestamp = max(self.tx.signing.timestamp, v.timestamp)
        if t.startswith("UNKNOWN"):
            self.counters["rx_unknown"] += 1
            return
        self.counters["rx_packets"] += 1
        tgt = getattr(m, "target_system", 0)
        if tgt not in (0, self.sysid):
            self.counters["rx_foreign"] += 1
            return
        comp = getattr(m, "target_component", 0)
        if comp not in (0, 1):
            self.counters["rx_foreign"] += 1
            return
        self.gcs_addr = addr
        h = self._handlers.get(t)
        if h is not None:
            try:
                h(m)
            except Exception:  # noqa: BLE001 - a nonsense field must not kill the vehicle
                self.counters["rx_bad"] += 1

    # -- output --------------------------------------------------------------------------------
    def send(self, msg) -> None:
        """Pack and transmit ``msg`` (only once a GCS is known)."""
        if self.gcs_addr is None:
            return
        if self.verifier is not None:
            self.tx.signing.timestamp = max(self.tx.signing.timestamp, signing_timestamp_now())
        buf = msg.pack(self.tx)
        self.tx.seq = (self.tx.seq + 1) % 256
        self.counters["tx_packets"] += 1
        self.transmit(buf)

    def ack(self, m, command: int, result: int) -> None:
        self.send(self.tx.command_ack_encode(command, result, 0, 0, m.get_srcSystem(),
                                             m.get_srcComponent()))

    def statustext(self, text: str, severity: int = 6) -> None:
        self.send(self.tx.statustext_encode(severity, text.encode()[:50]))

    def emit(self, msgid: int) -> bool:
        """Build and send message ``msgid`` from the current state; False if not produced."""
        if self.gcs_addr is None:
            return True
        b = self._builder_table.get(msgid)
        if b is None:
            return False
        msg = b()
        if msg is not None:
            self.send(msg)
        return True

    def _builders(self):
        return {
            HEARTBEAT: self._heartbeat, SYS_STATUS: self._sys_status, SYSTEM_TIME: self._system_time,
            GPS_RAW_INT: self._gps_raw, ATTITUDE: self._attitude,
            LOCAL_POSITION_NED: self._local_position, GLOBAL_POSITION_INT: self._global_position,
            MISSION_CURRENT: self._mission_current, VFR_HUD: self._vfr_hud,
            POSITION_TARGET_GLOBAL_INT: self._position_target, BATTERY_STATUS: self._battery,
            AUTOPILOT_VERSION: self._autopilot_version, HOME_POSITION: self._home,
            EXTENDED_SYS_STATE: self._ext_state,
        }

    # -- telemetry builders ------------------------------------------------------------------
    def _heartbeat(self):
        ap = self.ap
        base = mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav2.MAV_MODE_FLAG_STABILIZE_ENABLED
        if ap.mode in (GUIDED, AUTO, RTL, LAND):
            base |= mav2.MAV_MODE_FLAG_GUIDED_ENABLED
        if ap.armed:
            base |= mav2.MAV_MODE_FLAG_SAFETY_ARMED
        status = (mav2.MAV_STATE_CRITICAL if ap.failsafe and ap.armed
                  else mav2.MAV_STATE_ACTIVE if ap.armed else mav2.MAV_STATE_STANDBY)
        return self.tx.heartbeat_encode(mav2.MAV_TYPE_QUADROTOR, mav2.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                        base, ap.mode, status, 3)

    def _battery_values(self):
        m, i = self.world.model, self.i
        remaining = max(0.0, 1.0 - float(m.consumed_mah[i]) / float(m.battery_mah[i]))
        volt_mv = int(4 * (3.5 + 0.7 * remaining) * 1000)
        return remaining, volt_mv, int(m.current_a[i] * 100), int(m.consumed_mah[i])

    def _sys_status(self):
        ap = self.ap
        enabled = SENSORS_PRESENT
        if self.params["FENCE_ENABLE"] < 0.5:
            enabled &= ~mav2.MAV_SYS_STATUS_GEOFENCE
        health = SENSORS_PRESENT
        if ap.fence_breached():
            health &= ~mav2.MAV_SYS_STATUS_GEOFENCE
        remaining, volt, cur, _ = self._battery_values()
        if ap.battery_empty():
            health &= ~(mav2.MAV_SYS_STATUS_PREARM_CHECK | mav2.MAV_SYS_STATUS_SENSOR_BATTERY)
        return self.tx.sys_status_encode(SENSORS_PRESENT, enabled, health, 150, volt, cur,
                                         int(round(remaining * 100)), 0, 0, 0, 0, 0, 0)

    def _system_time(self):
        return self.tx.system_time_encode(int(time.time() * 1e6), self.world.time_boot_ms)

    def _gps_raw(self):
        lat, lon, alt = self.world.reported_geodetic(self.i)
        v = self.world.state_lists()[1][self.i]
        gs = math.hypot(v[0], v[1])
        cog = int(math.degrees(math.atan2(v[0], v[1])) % 360 * 100) if gs > 0.2 else 0
        return self.tx.gps_raw_int_encode(self.world.time_boot_ms * 1000, 3, int(round(lat * 1e7)),
                                          int(round(lon * 1e7)), int(round(alt * 1000)), 80, 120,
                                          int(gs * 100), cog, 14)

    def _global_position(self):
        lat, lon, alt = self.world.reported_geodetic(self.i)
        _, vel, yaw = self.world.state_lists()
        v = vel[self.i]
        up = alt - self.world.frame.alt0_m
        hdg = int(math.degrees(yaw[self.i]) % 360 * 100)
        return self.tx.global_position_int_encode(
            self.world.time_boot_ms, int(round(lat * 1e7)), int(round(lon * 1e7)),
            int(round(alt * 1000)), int(round(up * 1000)), int(round(v[1] * 100)),
            int(round(v[0] * 100)), int(round(-v[2] * 100)), hdg)

    def _local_position(self):
        p = (self.world.reported_local(self.i) - self.ap.home_m).tolist()
        v = self.world.state_lists()[1][self.i]
        return self.tx.local_position_ned_encode(self.world.time_boot_ms, p[1], p[0], -p[2],
                                                 v[1], v[0], -v[2])

    def _attitude(self):
        r, p, y = self.world.model.attitude(self.i)
        if y > math.pi:
            y -= 2 * math.pi
        return self.tx.attitude_encode(self.world.time_boot_ms, r, p, y, 0.0, 0.0, 0.0)

    def _vfr_hud(self):
        _, vel, yaw = self.world.state_lists()
        v = vel[self.i]
        gs = math.hypot(v[0], v[1])
        alt = self.world.frame.alt0_m + self.world.state_lists()[0][self.i][2]
        hdg = int(math.degrees(yaw[self.i]) % 360)
        thr = 50 if self.ap.in_air else 0
        return self.tx.vfr_hud_encode(gs, gs, hdg, thr, alt, v[2])

    def home_geodetic(self) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m AMSL) of home (computed once)."""
        if self._home_geo is None:
            h = self.ap.home_m
            lat, lon, alt = self.world.frame.to_geodetic(h[0], h[1], h[2])
            self._home_geo = (float(lat), float(lon), float(alt))
        return self._home_geo

    def _home(self):
        lat, lon, alt = self.home_geodetic()
        return self.tx.home_position_encode(int(round(lat * 1e7)), int(round(lon * 1e7)),
                                            int(round(alt * 1000)), 0.0, 0.0, 0.0,
                                            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                            self.world.time_boot_ms * 1000)

    def _ext_state(self):
        return self.tx.extended_sys_state_encode(0, self.ap.landed_state)

    def _battery(self):
        remaining, volt, cur, used = self._battery_values()
        cells = [volt] + [65535] * 9
        return self.tx.battery_status_encode(0, 0, 1, 32767, cells, cur, used, -1,
                                             int(round(remaining * 100)))

    def _position_target(self):
        ap = self.ap
        if not (ap.target_set and ap.mode == GUIDED):
            return None
        t = ap.setpoint_m.tolist()
        key = (t[0], t[1])
        if self._target_geo[0] != key:
            lat, lon, _ = self.world.frame.to_geodetic(t[0], t[1], 0.0)
            self._target_geo = (key, (float(lat), float(lon)))
        lat, lon = self._target_geo[1]
        ff = ap.setpoint_ff_mps.tolist()
        return self.tx.position_target_global_int_encode(
            self.world.time_boot_ms, mav2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, ap.target_type_mask,
            int(round(lat * 1e7)), int(round(lon * 1e7)), t[2],
            ff[1], ff[0], -ff[2], 0.0, 0.0, 0.0, 0.0, 0.0)

    def _mission_current(self):
        if not self.ap.mission:
            return None
        return self.tx.mission_current_encode(self.ap.mission_seq)

    def _autopilot_version(self):
        return self.tx.autopilot_version_encode(CAPABILITIES, (4 << 24) | (5 << 16) | (0 << 8) | 255,
                                                0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x1209, 0x5741,
                                                self.sysid)

    # -- handlers ------------------------------------------------------------------------------
    def _on_heartbeat(self, m) -> None:
        src = m.get_srcSystem()
        if m.type == mav2.MAV_TYPE_GCS and (src == 255 or src == int(self.params["SYSID_MYGCS"])):
            self.gcs_last_heartbeat_wall = self.world.wall_now()

    def _on_set_mode(self, m) -> None:
        self.counters["commands"] += 1
        if not m.base_mode & mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.ack(m, 11, DENIED)
            return
        self.ack(m, 11, self._set_mode(int(m.custom_mode)))

    def _set_mode(self, custom_mode: int) -> int:
        """The autopilot's mode change, unless a fault makes this vehicle refuse the mode."""
        if custom_mode in self.world.faults[self.i].refuse_modes:
            return DENIED
        return self.ap.set_mode(custom_mode)

    def _on_command_long(self, m) -> None:
        p = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        self._command(m, m.command, p, None)

    def _on_command_int(self, m) -> None:
        p = (m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z)
        self._command(m, m.command, p, m.frame)

    def _command(self, m, cmd: int, p, frame: int | None) -> None:
        self.counters["commands"] += 1
        try:
            result = self._run_command(m, cmd, p, frame)
        except (ValueError, OverflowError, TypeError):
            result = DENIED
        self.ack(m, cmd, result)
        post = getattr(self, "_post_ack", None)
        if post is not None:
            self._post_ack = None
            post()

    def _run_command(self, m, cmd: int, p, frame: int | None) -> int:
        ap = self.ap
        self._post_ack = None
        if cmd == mav2.MAV_CMD_COMPONENT_ARM_DISARM:
            force = abs(p[1] - 21196) < 0.5
            if p[0] == 1.0:
                return ap.arm(force)
            if p[0] == 0.0:
                return ap.disarm(force)
            return DENIED
        if cmd == mav2.MAV_CMD_NAV_TAKEOFF:
            return ap.takeoff(float(p[6]))
        if cmd == mav2.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or p[1] != int(p[1]):
                return DENIED
            return self._set_mode(int(p[1]))
        if cmd == mav2.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return ap.rtl()
        if cmd == mav2.MAV_CMD_NAV_LAND:
            return ap.land()
        if cmd == mav2.MAV_CMD_DO_REPOSITION:
            return self._reposition(p, frame)
        if cmd == mav2.MAV_CMD_DO_CHANGE_SPEED:
            if not (math.isfinite(p[1]) and p[1] > 0):
                return ACCEPTED if p[1] == -1 else DENIED
            ok = self.params.set("WPNAV_SPEED", float(p[1]) * 100.0)
            ap.apply_params()
            return ACCEPTED if ok else DENIED
        if cmd == mav2.MAV_CMD_MISSION_START:
            if len(ap.mission) < 2 or not ap.armed:
                return DENIED
            return ap.set_mode(AUTO)
        if cmd == mav2.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0])
            if mid not in self._builder_table:
                return UNSUPPORTED
            self._post_ack = lambda: self.emit(mid)
            return ACCEPTED
        if cmd == mav2.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(int(p[0]), float(p[1]))
        if cmd == mav2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            if int(p[0]) != 1:
                return DENIED
            self._post_ack = lambda: self.emit(AUTOPILOT_VERSION)
            return ACCEPTED
        if cmd == mav2.MAV_CMD_GET_HOME_POSITION:
            self._post_ack = lambda: self.emit(HOME_POSITION)
            return ACCEPTED
        if cmd == mav2.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0])
            if mid not in self.intervals_s:
                return UNSUPPORTED
            iv = self.intervals_s[mid]
            self._post_ack = lambda: self.send(
                self.tx.message_interval_encode(mid, -1 if iv is None else int(iv * 1e6)))
            return ACCEPTED
        return UNSUPPORTED

    def _reposition(self, p, frame: int | None) -> int:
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
        up = z - self.world.frame.alt0_m if frame in AMSL_FRAMES else z
        x, y, _ = self.world.frame.to_local(lat, lon, self.world.frame.alt0_m)
        change = bool(int(p[1]) & 1) if math.isfinite(p[1]) else False
        return self.ap.reposition(x, y, up, change)

    def _set_interval(self, mid: int, interval_us: float) -> int:
        if mid not in self.intervals_s:
            return UNSUPPORTED
        if not math.isfinite(interval_us):
            return DENIED
        if interval_us == -1:
            iv = None
        elif interval_us == 0:
            iv = DEFAULT_INTERVALS_S[mid]
        elif interval_us > 0:
            iv = max(interval_us / 1e6, MIN_INTERVAL_S)
        else:
            return DENIED
        self._set_stream(mid, iv)
        return ACCEPTED

    def _set_stream(self, mid: int, iv: float | None) -> None:
        self.intervals_s[mid] = iv
        self.stream_gen[mid] += 1
        self.world.schedule_stream(self.i, mid)

    def _on_request_data_stream(self, m) -> None:
        group = STREAM_GROUPS.get(int(m.req_stream_id))
        if group is None:
            return
        rate = float(m.req_message_rate)
        iv = None if (not m.start_stop or rate <= 0) else max(1.0 / rate, MIN_INTERVAL_S)
        for mid in group:
            self._set_stream(mid, iv)

    def _on_timesync(self, m) -> None:
        if m.tc1 == 0:
            self.send(self.tx.timesync_encode(int(time.monotonic_ns()), m.ts1))

    def _on_ftp(self, m) -> None:
        payload = bytes(m.payload)
        nak = bytearray(251)
        nak[0:2] = payload[0:2]
        nak[2] = payload[2]
        nak[3] = 129                    # NAK
        nak[4] = 1                      # size
        nak[5] = payload[3]             # req_opcode
        nak[12] = 7                     # UnknownCommand: we offer no MAVFTP
        seq = (payload[0] | payload[1] << 8) + 1
        nak[0:2] = (seq & 0xFFFF).to_bytes(2, "little")
        self.send(self.tx.file_transfer_protocol_encode(0, m.get_srcSystem(), m.get_srcComponent(),
                                                        list(nak)))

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
            x, y, _ = self.world.frame.to_local(lat, lon, self.world.frame.alt0_m)
            up = m.alt - self.world.frame.alt0_m if frame in AMSL_FRAMES else m.alt
            pos[:] = (x if not mask & 1 else np.nan, y if not mask & 2 else np.nan,
                      up if not mask & 4 else np.nan)
        # NED velocity → ENU
        vel = (float(m.vy), float(m.vx), -float(m.vz))
        self.ap.position_target(pos, vel, mask)

    def _on_sp_local(self, m) -> None:
        frame = m.coordinate_frame
        mask = int(m.type_mask)
        ap = self.ap
        cur = self.world.model.pos_m[self.i]
        yaw = float(self.world.model.yaw_rad[self.i])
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

    # -- parameters ------------------------------------------------------------------------------
    def _param_value(self, name: str) -> None:
        self.send(self.tx.param_value_encode(name.encode(), float(self.params[name]),
                                             self.params.type_of(name), len(self.params),
                                             self.params.index(name)))

    def _on_param_list(self, m) -> None:
        for name, _ in self.params.items():
            self._param_value(name)

    def _on_param_read(self, m) -> None:
        if m.param_index >= 0:
            if m.param_index >= len(self.params):
                return
            name = self.params.name_at(m.param_index)
        else:
            name = _name(m.param_id)
        if name in self.params:
            self._param_value(name)

    def _on_param_set(self, m) -> None:
        name = _name(m.param_id)
        if name not in self.params:
            self.statustext(f"Unknown parameter {name}", 4)
            return
        self.params.set(name, float(m.param_value))
        self.ap.apply_params()
        self._param_value(name)

    # -- mission protocol ------------------------------------------------------------------------
    def _mack(self, m, result: int, mission_type: int = 0) -> None:
        self.send(self.tx.mission_ack_encode(m.get_srcSystem(), m.get_srcComponent(), result,
                                             mission_type))

    def _on_mission_count(self, m) -> None:
        mt = getattr(m, "mission_type", 0)
        if mt != 0:
            self._mack(m, mav2.MAV_MISSION_UNSUPPORTED, mt)
            return
        if m.count == 0:
            self.ap.mission = []
            self._mack(m, mav2.MAV_MISSION_ACCEPTED)
            return
        if m.count > 700:
            self._mack(m, mav2.MAV_MISSION_NO_SPACE)
            return
        self.upload = dict(count=int(m.count), items=[], src=(m.get_srcSystem(), m.get_srcComponent()),
                           last_wall=self.world.wall_now(), retries=0)
        self.world.transfer_started(self.i)
        self._request_next()

    def _request_next(self) -> None:
        u = self.upload
        if u is None:
            return
        self.send(self.tx.mission_request_int_encode(u["src"][0], u["src"][1], len(u["items"]), 0))
        u["last_wall"] = self.world.wall_now()

    def transfer_tick(self, wall_s: float) -> bool:
        """Resend the pending MISSION_REQUEST_INT after 0.5 s; False when nothing is pending."""
        u = self.upload
        if u is None:
            return False
        if wall_s - u["last_wall"] >= 0.5:
            u["retries"] += 1
            if u["retries"] > 10:
                self.upload = None
                return False
            self._request_next()
        return True

    def _guided_item(self, m) -> None:
        """MISSION_ITEM(_INT) with current=2: a GUIDED go-to (MAVProxy's ``guided`` command)."""
        if m.get_type() == "MISSION_ITEM_INT":
            lat, lon = m.x / 1e7, m.y / 1e7
        else:
            lat, lon = float(m.x), float(m.y)
        ok = (m.frame in MISSION_FRAMES and math.isfinite(lat) and math.isfinite(lon)
              and math.isfinite(m.z) and -90 <= lat <= 90 and -180 <= lon <= 180)
        result = DENIED
        if ok:
            up = m.z - self.world.frame.alt0_m if m.frame in AMSL_FRAMES else float(m.z)
            x, y, _ = self.world.frame.to_local(lat, lon, self.world.frame.alt0_m)
            result = self.ap.reposition(x, y, up, change_mode=False)
        self._mack(m, mav2.MAV_MISSION_ACCEPTED if result == ACCEPTED else mav2.MAV_MISSION_ERROR)

    def _on_mission_item(self, m) -> None:
        if m.current == 2 and getattr(m, "mission_type", 0) == 0:
            self._guided_item(m)
            return
        u = self.upload
        if getattr(m, "mission_type", 0) != 0 or u is None:
            return
        if m.seq != len(u["items"]):
            self._request_next()
            return
        if m.frame not in MISSION_FRAMES:
            self.upload = None
            self._mack(m, mav2.MAV_MISSION_UNSUPPORTED_FRAME)
            return
        if m.get_type() == "MISSION_ITEM_INT":
            x, y = int(m.x), int(m.y)
        else:
            x, y = int(round(m.x * 1e7)), int(round(m.y * 1e7))
        u["items"].append(MissionItem(int(m.seq), int(m.frame), int(m.command), int(m.current),
                                      int(m.autocontinue), float(m.param1), float(m.param2),
                                      float(m.param3), float(m.param4), x, y, float(m.z)))
        u["retries"] = 0
        if len(u["items"]) == u["count"]:
            self.ap.mission = u["items"]
            self.ap.mission_seq = 1 if len(u["items"]) > 1 else 0
            self.upload = None
            self._mack(m, mav2.MAV_MISSION_ACCEPTED)
        else:
            self._request_next()

    def _on_mission_request_list(self, m) -> None:
        mt = getattr(m, "mission_type", 0)
        n = len(self.ap.mission) if mt == 0 else 0
        self.send(self.tx.mission_count_encode(m.get_srcSystem(), m.get_srcComponent(), n, mt))

    def _item_for_download(self, seq: int) -> MissionItem:
        it = self.ap.mission[seq]
        if seq == 0:                    # ArduPilot: item 0 is always home
            lat, lon, alt = self.home_geodetic()
            return MissionItem(0, 0, 16, 0, 1, 0, 0, 0, 0, int(round(lat * 1e7)),
                               int(round(lon * 1e7)), alt)
        return it

    def _on_mission_request(self, m) -> None:
        mt = getattr(m, "mission_type", 0)
        if mt != 0 or not 0 <= m.seq < len(self.ap.mission):
            self._mack(m, mav2.MAV_MISSION_INVALID_SEQUENCE, mt)
            return
        it = self._item_for_download(int(m.seq))
        cur = 1 if it.seq == self.ap.mission_seq else 0
        src, comp = m.get_srcSystem(), m.get_srcComponent()
        if m.get_type() == "MISSION_REQUEST_INT":
            msg = self.tx.mission_item_int_encode(src, comp, it.seq, it.frame, it.command, cur,
                                                  it.autocontinue, it.param1, it.param2, it.param3,
                                                  it.param4, it.x, it.y, it.z, 0)
        else:
            msg = self.tx.mission_item_encode(src, comp, it.seq, it.frame, it.command, cur,
                                              it.autocontinue, it.param1, it.param2, it.param3,
                                              it.param4, it.x / 1e7, it.y / 1e7, it.z, 0)
        self.send(msg)

    def _on_mission_clear(self, m) -> None:
        mt = getattr(m, "mission_type", 0)
        if mt == 0:
            self.ap.mission = []
            self.ap.mission_seq = 0
            if self.ap.mode == AUTO and self.ap.in_air:
                self.ap.set_mode(LOITER)
        self._mack(m, mav2.MAV_MISSION_ACCEPTED, mt)

    def _on_mission_set_current(self, m) -> None:
        if not 0 <= m.seq < len(self.ap.mission):
            return
        self.ap.mission_seq = max(1, int(m.seq))
        if self.ap.mode == AUTO and self.ap.armed:
            self.ap._start_item()
        self.emit(MISSION_CURRENT)

    # -- events from the autopilot -------------------------------------------------------------
    def on_autopilot_event(self, kind: str, data: dict) -> None:
        if kind == "mission_item_reached":
            self.send(self.tx.mission_item_reached_encode(int(data["seq"])))
        elif kind == "statustext":
            self.statustext(str(data["text"]))

    def describe_mode(self) -> str:
        """The current mode's ArduCopter name (``GUIDED``, ``RTL``, ...)."""
        return MODES.get(self.ap.mode, str(self.ap.mode))
