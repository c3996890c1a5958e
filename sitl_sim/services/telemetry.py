"""What the vehicle says about itself: the telemetry messages, built from the current state.

:meth:`Telemetry.emit` builds one message by id (streams, REQUEST_MESSAGE, heartbeats); the RSS
sensor's samples go out as NAMED_VALUE_FLOAT (:meth:`Telemetry.send_rss`). The service also keeps
the wall time of the last GCS heartbeat (for the GCS failsafe).
"""

from __future__ import annotations

import math
import time

from pymavlink.dialects.v20 import ardupilotmega as mav2

from sitl_sim.autopilot import AUTO, GUIDED, LAND, RTL
from sitl_sim.services.base import Handlers, World

__all__ = ["Telemetry", "SENSORS_PRESENT", "CAPABILITIES", "EKF_GOOD_FLAGS"]

# MAVLink message ids the vehicle produces
HEARTBEAT, SYS_STATUS, SYSTEM_TIME, GPS_RAW_INT = 0, 1, 2, 24
ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT = 30, 32, 33
MISSION_CURRENT, VFR_HUD, POSITION_TARGET_GLOBAL_INT = 42, 74, 87
BATTERY_STATUS, AUTOPILOT_VERSION, HOME_POSITION, EXTENDED_SYS_STATE = 147, 148, 242, 245
EKF_STATUS_REPORT = 193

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
# EKF_STATUS_REPORT flags of a healthy filter with a GPS (ArduPilot reports these in flight)
EKF_GOOD_FLAGS = (_S.EKF_ATTITUDE | _S.EKF_VELOCITY_HORIZ | _S.EKF_VELOCITY_VERT
                  | _S.EKF_POS_HORIZ_REL | _S.EKF_POS_HORIZ_ABS | _S.EKF_POS_VERT_ABS
                  | _S.EKF_PRED_POS_HORIZ_REL | _S.EKF_PRED_POS_HORIZ_ABS)
CAPABILITIES = (_S.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | _S.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | _S.MAV_PROTOCOL_CAPABILITY_MISSION_INT | _S.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | _S.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                | _S.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | _S.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | _S.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)


class Telemetry:
    """The telemetry of one vehicle.

    Attributes
    ----------
    gcs_last_heartbeat_wall : float or None
        Wall time of the last heartbeat from the GCS (type GCS, sysid 255 or ``SYSID_MYGCS``).
    """

    def __init__(self, world: World):
        self.w = world
        self.gcs_last_heartbeat_wall: float | None = None
        self._home_geo: tuple | None = None
        self._target_geo: tuple = ((), (0.0, 0.0))
        self._builders = {
            HEARTBEAT: self._heartbeat, SYS_STATUS: self._sys_status, SYSTEM_TIME: self._system_time,
            GPS_RAW_INT: self._gps_raw, ATTITUDE: self._attitude,
            LOCAL_POSITION_NED: self._local_position, GLOBAL_POSITION_INT: self._global_position,
            MISSION_CURRENT: self._mission_current, VFR_HUD: self._vfr_hud,
            POSITION_TARGET_GLOBAL_INT: self._position_target, BATTERY_STATUS: self._battery,
            AUTOPILOT_VERSION: self._autopilot_version, HOME_POSITION: self._home,
            EXTENDED_SYS_STATE: self._ext_state, EKF_STATUS_REPORT: self._ekf_status,
        }

    def handlers(self) -> Handlers:
        return {"HEARTBEAT": self._on_heartbeat,
                "AUTOPILOT_VERSION_REQUEST": lambda m: self.emit(AUTOPILOT_VERSION)}

    def can_build(self, msgid: int) -> bool:
        return msgid in self._builders

    def emit(self, msgid: int) -> bool:
        """Build and send message ``msgid`` from the current state; False if not produced."""
        if not self.w.gcs_known:
            return True
        b = self._builders.get(msgid)
        if b is None:
            return False
        msg = b()
        if msg is not None:
            self.w.send(msg)
        return True

    def send_rss(self, time_boot_ms: int, name: bytes, rss_dbm: float) -> None:
        """One RSS sample as NAMED_VALUE_FLOAT ``name`` (sent only once a GCS is known)."""
        w = self.w
        if w.gcs_known:
            w.send(w.tx.named_value_float_encode(time_boot_ms, name, rss_dbm))

    def home_geodetic(self) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m AMSL) of home (computed once)."""
        if self._home_geo is None:
            h = self.w.ap.home_m
            lat, lon, alt = self.w.frame.to_geodetic(h[0], h[1], h[2])
            self._home_geo = (float(lat), float(lon), float(alt))
        return self._home_geo

    def _on_heartbeat(self, m) -> None:
        src = m.get_srcSystem()
        if m.type == mav2.MAV_TYPE_GCS and (src == 255 or src == int(self.w.params["SYSID_MYGCS"])):
            self.gcs_last_heartbeat_wall = self.w.wall_now()

    # -- builders: each returns the message, or None when there is nothing to say ---------------
    def _heartbeat(self):
        ap = self.w.ap
        base = mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav2.MAV_MODE_FLAG_STABILIZE_ENABLED
        if ap.mode in (GUIDED, AUTO, RTL, LAND):
            base |= mav2.MAV_MODE_FLAG_GUIDED_ENABLED
        if ap.armed:
            base |= mav2.MAV_MODE_FLAG_SAFETY_ARMED
        status = (mav2.MAV_STATE_CRITICAL if ap.failsafe and ap.armed
                  else mav2.MAV_STATE_ACTIVE if ap.armed else mav2.MAV_STATE_STANDBY)
        return self.w.tx.heartbeat_encode(mav2.MAV_TYPE_QUADROTOR, mav2.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                          base, ap.mode, status, 3)

    def _battery_values(self):
        m, i = self.w.model, self.w.i
        remaining = max(0.0, 1.0 - float(m.consumed_mah[i]) / float(m.battery_mah[i]))
        volt_mv = int(4 * (3.5 + 0.7 * remaining) * 1000)
        return remaining, volt_mv, int(m.current_a[i] * 100), int(m.consumed_mah[i])

    def _sys_status(self):
        ap = self.w.ap
        enabled = SENSORS_PRESENT
        if self.w.params["FENCE_ENABLE"] < 0.5:
            enabled &= ~mav2.MAV_SYS_STATUS_GEOFENCE
        health = SENSORS_PRESENT
        if ap.fence_breached():
            health &= ~mav2.MAV_SYS_STATUS_GEOFENCE
        remaining, volt, cur, _ = self._battery_values()
        if ap.battery_empty():
            health &= ~(mav2.MAV_SYS_STATUS_PREARM_CHECK | mav2.MAV_SYS_STATUS_SENSOR_BATTERY)
        if self.w.gps_fix_type < 3:
            health &= ~(mav2.MAV_SYS_STATUS_PREARM_CHECK | mav2.MAV_SYS_STATUS_SENSOR_GPS)
        if not self.w.ekf_healthy:
            health &= ~(mav2.MAV_SYS_STATUS_PREARM_CHECK | mav2.MAV_SYS_STATUS_AHRS)
        return self.w.tx.sys_status_encode(SENSORS_PRESENT, enabled, health, 150, volt, cur,
                                           int(round(remaining * 100)), 0, 0, 0, 0, 0, 0)

    def _system_time(self):
        return self.w.tx.system_time_encode(int(time.time() * 1e6), self.w.time_boot_ms)

    def _gps_raw(self):
        w = self.w
        lat, lon, alt = w.reported_geodetic()
        v = w.kinematics()[1]
        gs = math.hypot(v[0], v[1])
        cog = int(math.degrees(math.atan2(v[0], v[1])) % 360 * 100) if gs > 0.2 else 0
        fix = w.gps_fix_type
        return w.tx.gps_raw_int_encode(w.time_boot_ms * 1000, fix, int(round(lat * 1e7)),
                                       int(round(lon * 1e7)), int(round(alt * 1000)), 80, 120,
                                       int(gs * 100), cog, 14 if fix >= 3 else 3)

    def _global_position(self):
        w = self.w
        lat, lon, alt = w.reported_geodetic()
        _, v, yaw = w.kinematics()
        up = alt - w.frame.alt0_m
        hdg = int(math.degrees(yaw) % 360 * 100)
        return w.tx.global_position_int_encode(
            w.time_boot_ms, int(round(lat * 1e7)), int(round(lon * 1e7)),
            int(round(alt * 1000)), int(round(up * 1000)), int(round(v[1] * 100)),
            int(round(v[0] * 100)), int(round(-v[2] * 100)), hdg)

    def _local_position(self):
        w = self.w
        p = (w.reported_local() - w.ap.home_m).tolist()
        v = w.kinematics()[1]
        return w.tx.local_position_ned_encode(w.time_boot_ms, p[1], p[0], -p[2], v[1], v[0], -v[2])

    def _attitude(self):
        r, p, y = self.w.model.attitude(self.w.i)
        if y > math.pi:
            y -= 2 * math.pi
        return self.w.tx.attitude_encode(self.w.time_boot_ms, r, p, y, 0.0, 0.0, 0.0)

    def _vfr_hud(self):
        w = self.w
        pos, v, yaw = w.kinematics()
        gs = math.hypot(v[0], v[1])
        alt = w.frame.alt0_m + pos[2]
        hdg = int(math.degrees(yaw) % 360)
        thr = 50 if w.ap.in_air else 0
        return w.tx.vfr_hud_encode(gs, gs, hdg, thr, alt, v[2])

    def _home(self):
        if self.w.gps_fix_type < 3:     # ArduCopter sets home on the first 3D fix
            return None
        lat, lon, alt = self.home_geodetic()
        return self.w.tx.home_position_encode(int(round(lat * 1e7)), int(round(lon * 1e7)),
                                              int(round(alt * 1000)), 0.0, 0.0, 0.0,
                                              [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                              self.w.time_boot_ms * 1000)

    def _ext_state(self):
        return self.w.tx.extended_sys_state_encode(0, self.w.ap.landed_state)

    def _ekf_status(self):
        if self.w.ekf_healthy:
            flags, var = EKF_GOOD_FLAGS, 0.05
        else:
            flags, var = mav2.EKF_ATTITUDE, 1.2
        return self.w.tx.ekf_status_report_encode(flags, var, var, var, var, 0.0)

    def _battery(self):
        remaining, volt, cur, used = self._battery_values()
        cells = [volt] + [65535] * 9
        return self.w.tx.battery_status_encode(0, 0, 1, 32767, cells, cur, used, -1,
                                               int(round(remaining * 100)))

    def _position_target(self):
        w = self.w
        ap = w.ap
        if not (ap.target_set and ap.mode == GUIDED):
            return None
        t = ap.setpoint_m.tolist()
        key = (t[0], t[1])
        if self._target_geo[0] != key:
            lat, lon, _ = w.frame.to_geodetic(t[0], t[1], 0.0)
            self._target_geo = (key, (float(lat), float(lon)))
        lat, lon = self._target_geo[1]
        ff = ap.setpoint_ff_mps.tolist()
        return w.tx.position_target_global_int_encode(
            w.time_boot_ms, mav2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, ap.target_type_mask,
            int(round(lat * 1e7)), int(round(lon * 1e7)), t[2],
            ff[1], ff[0], -ff[2], 0.0, 0.0, 0.0, 0.0, 0.0)

    def _mission_current(self):
        if not self.w.ap.mission:
            return None
        return self.w.tx.mission_current_encode(self.w.ap.mission_seq)

    def _autopilot_version(self):
        return self.w.tx.autopilot_version_encode(
            CAPABILITIES, (4 << 24) | (5 << 16) | (0 << 8) | 255, 0, 0, 0, [0] * 8, [0] * 8,
            [0] * 8, 0x1209, 0x5741, self.w.sysid)
