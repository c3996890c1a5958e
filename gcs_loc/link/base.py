"""Value types and MAVLink constants of the link layer.

Everything here is a plain immutable value: the hub hands these out as snapshots, never its
internal state. Times carry their clock in the name: ``time_boot_ms`` is the vehicle's clock
(milliseconds since its boot), ``t_unix_s`` wall-clock seconds since the Unix epoch.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

__all__ = [
    "COPTER_MODES",
    "copter_mode_name",
    "GCS_SYSID",
    "GCS_COMPID",
    "AUTOPILOT_COMPID",
    "VehicleSpec",
    "VehicleState",
    "RssSample",
    "PositionSample",
    "LinkEvent",
    "MAV_RESULT_ACCEPTED",
    "MAV_RESULT_IN_PROGRESS",
    "MAV_CMD_DO_SET_MODE",
    "MAV_CMD_COMPONENT_ARM_DISARM",
    "MAV_CMD_NAV_TAKEOFF",
    "MAV_CMD_NAV_RETURN_TO_LAUNCH",
    "MAV_CMD_NAV_LAND",
    "MAV_CMD_GET_HOME_POSITION",
    "MAV_CMD_SET_MESSAGE_INTERVAL",
    "MAV_CMD_DO_CHANGE_SPEED",
    "SETPOINT_TYPE_MASK",
]

# Identity of this ground station on the wire (docs/contracts.md §3.1, contract).
GCS_SYSID = 255
GCS_COMPID = 190
AUTOPILOT_COMPID = 1

# MAV_RESULT
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_IN_PROGRESS = 5

# MAV_CMD ids used by the hub.
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_GET_HOME_POSITION = 410
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511

# HEARTBEAT enums.
MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1

# SET_POSITION_TARGET_GLOBAL_INT: frame and a type mask that uses position and velocity and
# ignores acceleration (AX|AY|AZ = 64|128|256), yaw (1024) and yaw rate (2048).
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
SETPOINT_TYPE_MASK = 64 | 128 | 256 | 1024 | 2048

# Human names of the commands, for error messages.
COMMAND_NAMES = {
    MAV_CMD_NAV_RETURN_TO_LAUNCH: "RTL (MAV_CMD_NAV_RETURN_TO_LAUNCH)",
    MAV_CMD_NAV_LAND: "land (MAV_CMD_NAV_LAND)",
    MAV_CMD_GET_HOME_POSITION: "home position request (MAV_CMD_GET_HOME_POSITION)",
    MAV_CMD_NAV_TAKEOFF: "takeoff (MAV_CMD_NAV_TAKEOFF)",
    MAV_CMD_DO_SET_MODE: "mode change (MAV_CMD_DO_SET_MODE)",
    MAV_CMD_COMPONENT_ARM_DISARM: "arm/disarm (MAV_CMD_COMPONENT_ARM_DISARM)",
    MAV_CMD_SET_MESSAGE_INTERVAL: "message interval (MAV_CMD_SET_MESSAGE_INTERVAL)",
    MAV_CMD_DO_CHANGE_SPEED: "speed limit (MAV_CMD_DO_CHANGE_SPEED)",
}


@dataclass(frozen=True)
class VehicleSpec:
    """One drone of the mission as the link layer needs it.

    Parameters
    ----------
    sysid : int
        MAVLink system id of the drone's autopilot (1..254).
    connection : str
        pymavlink-style connection string: ``udpin:HOST:PORT`` (also ``udp:``), ``udpout:HOST:PORT``,
        ``tcp:HOST:PORT``, or a serial device ``/dev/ttyUSB0[,BAUD]``. Several drones may name the
        same string; they then share one connection, demultiplexed by system id.
    """

    sysid: int
    connection: str

    def __post_init__(self) -> None:
        if not 1 <= int(self.sysid) <= 254:
            raise ValueError(f"sysid must be in 1..254, got {self.sysid}")
        if not self.connection:
            raise ValueError("connection string is empty")


@dataclass(frozen=True)
class VehicleState:
    """A snapshot of what the hub knows about one drone.

    Position fields are ``nan`` until the first GLOBAL_POSITION_INT; ``time_boot_ms`` is ``-1``
    until the first message carrying the vehicle clock.

    Attributes
    ----------
    sysid : int
    heard : bool
        A heartbeat from the autopilot has been received at least once.
    lost : bool
        True when never heard, or when no heartbeat came for ``lost_after_s``.
    armed : bool
        ``MAV_MODE_FLAG_SAFETY_ARMED`` of the last heartbeat.
    custom_mode : int
        ``custom_mode`` of the last heartbeat (ArduCopter: 4 = GUIDED, 6 = RTL, 9 = LAND); -1 unknown.
    system_status : int
        ``MAV_STATE`` of the last heartbeat; -1 unknown.
    time_boot_ms : int
        The newest vehicle clock reading (any autopilot message with ``time_boot_ms``).
    position_time_boot_ms : int
        ``time_boot_ms`` of the last GLOBAL_POSITION_INT; -1 before the first.
    lat_deg, lon_deg : float
        WGS-84 position, degrees.
    alt_amsl_m, relative_alt_m : float
        Altitude above mean sea level and above home, metres.
    vn_mps, ve_mps, vd_mps : float
        Ground velocity north, east, down, m/s.
    battery_voltage_v : float
        SYS_STATUS ``voltage_battery`` (nan when unknown).
    battery_remaining_pct : int
        SYS_STATUS ``battery_remaining`` (-1 when unknown).
    last_heartbeat_age_s : float
        Seconds since the last heartbeat (inf when never heard).
    landed_state : int
        EXTENDED_SYS_STATE ``landed_state`` (``MAV_LANDED_STATE``: 1 on ground, 2 in air,
        3 taking off, 4 landing); -1 unknown.
    gps_fix_type : int
        GPS_RAW_INT ``fix_type`` (``GPS_FIX_TYPE``: 3 = 3D); -1 unknown.
    ekf_flags : int
        EKF_STATUS_REPORT ``flags`` (``EKF_STATUS_FLAGS``); -1 unknown.
    sensors_health : int
        SYS_STATUS ``onboard_control_sensors_health`` (``MAV_SYS_STATUS_SENSOR`` bits); -1
        unknown.
    home_lat_deg, home_lon_deg : float
        HOME_POSITION, degrees (nan until the vehicle reports a home).
    """

    sysid: int
    heard: bool
    lost: bool
    armed: bool
    custom_mode: int
    system_status: int
    time_boot_ms: int
    position_time_boot_ms: int
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    relative_alt_m: float
    vn_mps: float
    ve_mps: float
    vd_mps: float
    battery_voltage_v: float
    battery_remaining_pct: int
    last_heartbeat_age_s: float
    landed_state: int = -1
    gps_fix_type: int = -1
    ekf_flags: int = -1
    sensors_health: int = -1
    home_lat_deg: float = float("nan")
    home_lon_deg: float = float("nan")


class RssSample(NamedTuple):
    """One RSS measurement of the emitter (NAMED_VALUE_FLOAT ``name == rss_name``).

    Attributes
    ----------
    sysid : int
    time_boot_ms : int
        Vehicle clock of the measurement, ms.
    rss_dbm : float
        Received signal strength, dBm.
    """

    sysid: int
    time_boot_ms: int
    rss_dbm: float


class PositionSample(NamedTuple):
    """One GLOBAL_POSITION_INT of a drone, for time alignment of RSS samples.

    Attributes
    ----------
    sysid : int
    time_boot_ms : int
        Vehicle clock, ms.
    lat_deg, lon_deg : float
        Degrees.
    relative_alt_m : float
        Metres above home.
    vn_mps, ve_mps : float
        Velocity north and east, m/s.
    """

    sysid: int
    time_boot_ms: int
    lat_deg: float
    lon_deg: float
    relative_alt_m: float
    vn_mps: float
    ve_mps: float


class LinkEvent(NamedTuple):
    """Something the link noticed about a drone (docs/contracts.md §3.7).

    ``kind`` is ``"lost"`` or ``"regained"`` (its heartbeat), ``"duplicate"`` (a second source
    claims its sysid: another connection, another address, another identity), ``"foreign_command"``
    (another station commands it), ``"mode_change"`` or ``"disarmed"`` (it did what this station
    did not command).

    Attributes
    ----------
    sysid : int
    kind : str
    t_unix_s : float
        Wall-clock time the change was detected.
    text : str
        One sentence saying what happened ("" for ``regained``).
    """

    sysid: int
    kind: str
    t_unix_s: float
    text: str = ""


# ArduCopter flight modes (custom_mode of its HEARTBEAT), for messages.
COPTER_MODES = {
    0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
    7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE",
    16: "POSHOLD", 17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB", 20: "GUIDED_NOGPS",
    21: "SMART_RTL", 22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG", 25: "SYSTEMID",
    26: "AUTOROTATE", 27: "AUTO_RTL",
}


def copter_mode_name(custom_mode: int) -> str:
    """``GUIDED (4)`` for 4; ``unknown`` before any heartbeat (-1); ``mode 99`` if unnamed."""
    if custom_mode < 0:
        return "unknown (no heartbeat yet)"
    name = COPTER_MODES.get(int(custom_mode))
    return f"{name} ({custom_mode})" if name else f"mode {custom_mode}"
