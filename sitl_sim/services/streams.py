"""Telemetry stream intervals: defaults, REQUEST_DATA_STREAM groups, SET_MESSAGE_INTERVAL.

The service only keeps each stream's interval (sim seconds, ``None``: off) and a generation count
per stream; the swarm schedules the emissions (``World.stream_changed``) and drops a scheduled
emission whose generation is stale.
"""

from __future__ import annotations

import math

from sitl_sim.autopilot import ACCEPTED, DENIED, UNSUPPORTED
from sitl_sim.services.base import Handlers, World
from sitl_sim.services.telemetry import (
    ATTITUDE,
    BATTERY_STATUS,
    EKF_STATUS_REPORT,
    EXTENDED_SYS_STATE,
    GLOBAL_POSITION_INT,
    GPS_RAW_INT,
    HOME_POSITION,
    LOCAL_POSITION_NED,
    MISSION_CURRENT,
    POSITION_TARGET_GLOBAL_INT,
    SYS_STATUS,
    SYSTEM_TIME,
    VFR_HUD,
)

__all__ = ["Streams", "DEFAULT_INTERVALS_S", "STREAM_GROUPS", "SIM_TIME_STREAMS", "MIN_INTERVAL_S"]

# Default stream intervals, sim seconds (None: off). Quantised to the physics step.
DEFAULT_INTERVALS_S: dict[int, float | None] = {
    SYS_STATUS: 1.0, SYSTEM_TIME: 5.0, GPS_RAW_INT: 1.0, ATTITUDE: 1.0,
    LOCAL_POSITION_NED: 1.0, GLOBAL_POSITION_INT: 0.5, MISSION_CURRENT: 1.0, VFR_HUD: 1.0,
    POSITION_TARGET_GLOBAL_INT: 0.5, BATTERY_STATUS: 1.0, HOME_POSITION: 5.0,
    EXTENDED_SYS_STATE: 1.0, EKF_STATUS_REPORT: 1.0,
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
    12: (BATTERY_STATUS, EXTENDED_SYS_STATE, SYSTEM_TIME, EKF_STATUS_REPORT),
}
STREAM_GROUPS[0] = tuple(sorted({m for g in STREAM_GROUPS.values() for m in g}))
MIN_INTERVAL_S = 0.02


class Streams:
    """The stream intervals of one vehicle.

    Attributes
    ----------
    intervals_s : dict
        msgid -> interval (sim s) or None (off), for every stream in ``DEFAULT_INTERVALS_S``.
    stream_gen : dict
        msgid -> generation, bumped on every change.
    """

    def __init__(self, world: World):
        self.w = world
        self.intervals_s: dict[int, float | None] = dict(DEFAULT_INTERVALS_S)
        self.stream_gen: dict[int, int] = dict.fromkeys(DEFAULT_INTERVALS_S, 0)

    def handlers(self) -> Handlers:
        return {"REQUEST_DATA_STREAM": self._on_request_data_stream}

    def set_interval(self, mid: int, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 off, 0 default, > 0 µs (at least 20 ms)."""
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
        self.w.stream_changed(mid)

    def _on_request_data_stream(self, m) -> None:
        group = STREAM_GROUPS.get(int(m.req_stream_id))
        if group is None:
            return
        rate = float(m.req_message_rate)
        iv = None if (not m.start_stop or rate <= 0) else max(1.0 / rate, MIN_INTERVAL_S)
        for mid in group:
            self._set_stream(mid, iv)
