"""The vehicle registry: per-sysid state fed by decoded messages, behind one Condition.

The registry never touches sockets: the hub's reader threads call :meth:`VehicleRegistry.ingest`
with decoded messages, and any thread may read snapshots, drain queues or block on the shared
``threading.Condition`` until something it waits for arrives (a heartbeat, a position, an
acknowledgement, a vehicle clock reading). No waiting here polls.

Rules (docs/contracts.md §3.2, issue 6):

- only system ids of the mission are acted on; everything else counts as ``messages_foreign``;
- only the autopilot component (compid 1) updates state; other components of a mission sysid
  (companions, cameras, radios) count as ``messages_ignored``;
- a HEARTBEAT with ``MAV_AUTOPILOT_INVALID`` (or from a GCS) never counts as the vehicle's;
- a vehicle is *lost* ``lost_after_s`` after its last heartbeat and *regained* when heard again;
- a vehicle's identity is the (``type``, ``autopilot``) of its first heartbeat: a heartbeat of the
  same sysid claiming another is a second source (``duplicate``), refused;
- once this station has commanded a vehicle (mode, arm, take-off, RTL, land), a heartbeat in a
  mode it did not command (``mode_change``) or disarmed while it should fly (``disarmed``) is
  reported (docs/contracts.md §3.7).

Reports are :class:`~gcs_loc.link.base.LinkEvent` values, drained with :meth:`drain_events`.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from gcs_loc.errors import VehicleError, VehicleTimeout
from gcs_loc.link.base import (
    AUTOPILOT_COMPID,
    GCS_SYSID,
    MAV_AUTOPILOT_INVALID,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_TYPE_GCS,
    LinkEvent,
    PositionSample,
    RssSample,
    VehicleState,
    copter_mode_name,
)

__all__ = ["VehicleRegistry"]

# A vehicle clock that steps back by more than this is taken as a reboot (the clock restarts).
_REBOOT_STEP_MS = 5000
_NAN = float("nan")
# The clock gate (docs/contracts.md §3.3): a vehicle clock may run ahead of the highest reading
# accepted so far by this much vehicle time, plus what the wall time since then allows at
# twice the drone's measured clock rate (or MAX_CLOCK_RATE until it has been measured).
CLOCK_SLACK_S = 10.0
MAX_CLOCK_RATE = 10_000.0  # vehicle seconds per wall second (the sim's largest speedup)
_RATE_SPAN_S = 2.0  # wall seconds of readings before a drone's clock rate counts as measured
# Readings that all run ahead, each consistent with the one before at MAX_CLOCK_RATE, for this
# many readings and wall seconds with no plausible reading between them are the drone's real
# clock (it runs faster than measured): the gate takes them, so it can never lock a drone out.
_AHEAD_CONFIRM_N = 5
_AHEAD_CONFIRM_S = 0.5
# GLOBAL_POSITION_INT lat/lon limits, degE7
_LAT_MAX_E7 = 900_000_000
_LON_MAX_E7 = 1_800_000_000


@dataclass
class _Echo:
    frame: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    t_mono_s: float


@dataclass
class _Vehicle:
    sysid: int
    heard: bool = False
    lost: bool = True
    last_hb_mono_s: float = -math.inf
    armed: bool = False
    custom_mode: int = -1
    system_status: int = -1
    time_boot_ms: int = -1
    position_time_boot_ms: int = -1
    lat_deg: float = _NAN
    lon_deg: float = _NAN
    alt_amsl_m: float = _NAN
    relative_alt_m: float = _NAN
    vn_mps: float = _NAN
    ve_mps: float = _NAN
    vd_mps: float = _NAN
    battery_voltage_v: float = _NAN
    battery_remaining_pct: int = -1
    landed_state: int = -1
    gps_fix_type: int = -1
    ekf_flags: int = -1
    sensors_health: int = -1
    home_lat_deg: float = _NAN
    home_lon_deg: float = _NAN
    echo: _Echo | None = None
    heartbeats: int = 0
    # clock gate: the highest accepted clock reading (ms), when (monotonic s) the clock last
    # advanced, and the anchor of the rate estimate (monotonic s, ms) since its boot
    clock_high_ms: int = -1
    clock_mono_s: float = math.nan
    rate_anchor: tuple[float, int] | None = None
    # readings rejected as ahead since the last plausible one: (first mono s, last mono s,
    # last ms, count)
    ahead_run: tuple[float, float, int, int] | None = None
    # command id -> (number of acks seen, last result)
    acks: dict[int, tuple[int, int]] = field(default_factory=dict)
    # (MAV_TYPE, MAV_AUTOPILOT) of the first heartbeat
    identity: tuple[int, int] | None = None
    # what this station commanded: the modes the vehicle may be in (None: not commanded yet)
    # and whether it must stay armed
    allowed_modes: set[int] | None = None
    expect_armed: bool = False
    engaged: bool = False
    # keys of the reports already made (each kind of trouble reported once per source)
    reported: set[tuple[str, str]] = field(default_factory=set)


class VehicleRegistry:
    """State of the mission's vehicles, keyed by system id; thread-safe.

    Parameters
    ----------
    sysids : iterable of int
        The mission's system ids.
    rss_name : str
        NAMED_VALUE_FLOAT name carrying RSS (dBm).
    lost_after_s : float
        Heartbeat silence after which a vehicle is lost, seconds.
    queue_max : int
        Bound of the RSS and position queues; beyond it the oldest samples are dropped (and
        counted as ``samples_dropped``) so that a caller that stops draining cannot exhaust memory.
    clock : callable
        Monotonic clock, seconds (``time.monotonic``).
    clock_slack_s : float
        How far (vehicle seconds) a message's ``time_boot_ms`` may run ahead of the drone's
        clock beyond what the wall time since its last reading allows; a message further ahead
        is rejected whole (counted as ``rejected_clock_ahead``): a spoofed or corrupted future
        time must neither move the mission's clock nor reach the estimate.
    max_clock_rate : float
        Vehicle seconds per wall second assumed until a drone's clock rate is measured.
    rss_range_dbm : (float, float)
        RSS outside this range (dBm) is rejected (counted as ``rejected_rss_out_of_range``).
    """

    def __init__(
        self,
        sysids: Iterable[int],
        rss_name: str = "RSS",
        lost_after_s: float = 3.0,
        queue_max: int = 200_000,
        clock: Callable[[], float] = time.monotonic,
        clock_slack_s: float = CLOCK_SLACK_S,
        max_clock_rate: float = MAX_CLOCK_RATE,
        rss_range_dbm: tuple[float, float] = (-math.inf, math.inf),
    ):
        self.rss_range_dbm = (float(rss_range_dbm[0]), float(rss_range_dbm[1]))
        self.clock_slack_ms = 1000.0 * float(clock_slack_s)
        self.max_clock_rate = float(max_clock_rate)
        self._vehicles = {int(s): _Vehicle(int(s)) for s in sysids}
        self.rss_name = rss_name
        self.lost_after_s = float(lost_after_s)
        self._clock = clock
        self.cond = threading.Condition(threading.RLock())
        self.queue_max = int(queue_max)
        self._rss: deque[RssSample] = deque(maxlen=self.queue_max)
        self._positions: deque[PositionSample] = deque(maxlen=self.queue_max)
        self.closed = False
        self._events: list[LinkEvent] = []
        self.counters = {
            "messages_rx": 0,
            "messages_bad": 0,
            "messages_foreign": 0,
            "messages_ignored": 0,
            "messages_unsigned": 0,
            "messages_tx": 0,
            "commands_sent": 0,
            "command_resends": 0,
            "setpoints_sent": 0,
            "samples_dropped": 0,
            "rejected_clock_ahead": 0,
            "rejected_rss_not_finite": 0,
            "rejected_rss_out_of_range": 0,
            "rejected_position_invalid": 0,
            "messages_refused": 0,
        }
        # grows with every event: a waiter can wake up on one (wait_vehicle_time_or_event)
        self.event_seq = 0
        # Called (outside the lock) when a vehicle comes alive, so a timer can re-plan its wake-up.
        self.on_alive: Callable[[], None] | None = None

    @property
    def sysids(self) -> list[int]:
        """The mission's system ids, in the order given."""
        return list(self._vehicles)

    def has(self, sysid: int) -> bool:
        """Whether ``sysid`` belongs to the mission."""
        return sysid in self._vehicles

    def _vehicle(self, sysid: int) -> _Vehicle:
        try:
            return self._vehicles[sysid]
        except KeyError:
            raise VehicleError(f"vehicle {sysid} is not in the mission") from None

    # ---------------------------------------------------------------- ingest (reader threads)

    def count(self, name: str, n: int = 1) -> None:
        """Add ``n`` to counter ``name``."""
        with self.cond:
            self.counters[name] = self.counters.get(name, 0) + n

    def ingest(self, msg: Any, t_unix_s: float) -> bool:
        """Apply one decoded, non-BAD_DATA message.

        Returns
        -------
        bool
            True when it came from a mission vehicle's autopilot (state may have changed).
        """
        sysid = msg.get_srcSystem()
        compid = msg.get_srcComponent()
        mtype = msg.get_type()
        alive = False
        with self.cond:
            self.counters["messages_rx"] += 1
            v = self._vehicles.get(sysid)
            if v is None:
                self.counters["messages_foreign"] += 1
                return False
            if compid != AUTOPILOT_COMPID:
                self.counters["messages_ignored"] += 1
                return False
            if mtype == "GLOBAL_POSITION_INT" and not (
                    abs(msg.lat) <= _LAT_MAX_E7 and abs(msg.lon) <= _LON_MAX_E7):
                # a frame with a valid CRC but an impossible position (fuzzing found these
                # reaching the estimate as points thousands of km away): bad, not state
                self.counters["messages_bad"] += 1
                self.counters["rejected_position_invalid"] += 1
                return False
            if mtype == "NAMED_VALUE_FLOAT" and not math.isfinite(msg.value):
                self.counters["messages_bad"] += 1
                self.counters["rejected_rss_not_finite"] += 1
                return False
            if mtype == "NAMED_VALUE_FLOAT" and self._is_rss(msg) and not (
                    self.rss_range_dbm[0] <= msg.value <= self.rss_range_dbm[1]):
                self.counters["rejected_rss_out_of_range"] += 1
                return False
            t_ms = getattr(msg, "time_boot_ms", None)
            if t_ms is not None and self._clock_ahead(v, int(t_ms)):
                self.counters["rejected_clock_ahead"] += 1
                return False
            if mtype == "HEARTBEAT":
                if msg.autopilot == MAV_AUTOPILOT_INVALID or msg.type == MAV_TYPE_GCS:
                    self.counters["messages_ignored"] += 1
                    return False
                revived = self._heartbeat(v, msg, t_unix_s)
                if revived is None:
                    self.cond.notify_all()
                    return False
                alive = revived
            elif mtype == "GLOBAL_POSITION_INT":
                self._position(v, msg)
            elif mtype == "NAMED_VALUE_FLOAT":
                self._named_float(v, msg)
            elif mtype == "SYS_STATUS":
                v.battery_voltage_v = msg.voltage_battery * 1e-3 if msg.voltage_battery != 65535 else _NAN
                v.battery_remaining_pct = int(msg.battery_remaining)
                v.sensors_health = int(msg.onboard_control_sensors_health)
            elif mtype == "EXTENDED_SYS_STATE":
                v.landed_state = int(msg.landed_state)
            elif mtype == "GPS_RAW_INT":
                v.gps_fix_type = int(msg.fix_type)
            elif mtype == "EKF_STATUS_REPORT":
                v.ekf_flags = int(msg.flags)
            elif mtype == "HOME_POSITION":
                if abs(msg.latitude) <= _LAT_MAX_E7 and abs(msg.longitude) <= _LON_MAX_E7:
                    v.home_lat_deg = msg.latitude * 1e-7
                    v.home_lon_deg = msg.longitude * 1e-7
            elif mtype == "COMMAND_ACK":
                target = getattr(msg, "target_system", 0)
                if target not in (0, GCS_SYSID):
                    return True
                seen, _ = v.acks.get(msg.command, (0, 0))
                v.acks[msg.command] = (seen + 1, int(msg.result))
            elif mtype == "POSITION_TARGET_GLOBAL_INT":
                v.echo = _Echo(
                    int(msg.coordinate_frame),
                    msg.lat_int * 1e-7,
                    msg.lon_int * 1e-7,
                    float(msg.alt),
                    self._clock(),
                )
            if t_ms is not None:
                self._advance_clock(v, int(t_ms), self._clock())
            self.cond.notify_all()
        if alive and self.on_alive is not None:
            self.on_alive()
        return True

    def _event(self, sysid: int, kind: str, t_unix_s: float, text: str = "") -> None:
        """Queue one event (lock held)."""
        self._events.append(LinkEvent(sysid, kind, t_unix_s, text))
        self.event_seq += 1

    def report(self, sysid: int, kind: str, text: str, t_unix_s: float, key: str = "") -> None:
        """Queue a ``kind`` event for ``sysid`` once per ``key`` (default: the text)."""
        with self.cond:
            self._report(self._vehicle(sysid), kind, text, t_unix_s, key)
            self.cond.notify_all()

    def _report(self, v: _Vehicle, kind: str, text: str, t_unix_s: float, key: str = "") -> None:
        k = (kind, key or text)
        if k not in v.reported:
            v.reported.add(k)
            self._event(v.sysid, kind, t_unix_s, text)

    def refuse(self, sysid: int, text: str, t_unix_s: float, key: str) -> None:
        """A frame claiming ``sysid`` from a second source: counted (``messages_refused``),
        reported once per ``key`` as ``duplicate``."""
        with self.cond:
            self.counters["messages_rx"] += 1
            self.counters["messages_refused"] += 1
            self._report(self._vehicle(sysid), "duplicate", text, t_unix_s, key)
            self.cond.notify_all()

    def _heartbeat(self, v: _Vehicle, msg: Any, t_unix_s: float) -> bool | None:
        """Apply a heartbeat; None when refused (another identity), else whether it revived."""
        ident = (int(msg.type), int(msg.autopilot))
        if v.identity is None:
            v.identity = ident
        elif ident != v.identity:
            self.counters["messages_refused"] += 1
            self._report(v, "duplicate",
                         f"a heartbeat of vehicle {v.sysid} claims MAV_TYPE {ident[0]}, autopilot "
                         f"{ident[1]}; it is MAV_TYPE {v.identity[0]}, autopilot {v.identity[1]}",
                         t_unix_s, key=f"identity {ident}")
            return None
        was_alive = not v.lost
        prev_mode, prev_armed = v.custom_mode, v.armed
        v.last_hb_mono_s = self._clock()
        v.heartbeats += 1
        v.armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        v.custom_mode = int(msg.custom_mode)
        v.system_status = int(msg.system_status)
        if v.heard and v.lost:
            self._event(v.sysid, "regained", t_unix_s)
        v.heard = True
        v.lost = False
        allowed = v.allowed_modes
        if allowed is not None and v.custom_mode not in allowed and v.custom_mode != prev_mode:
            self._event(v.sysid, "mode_change", t_unix_s,
                        f"vehicle {v.sysid} changed to mode {copter_mode_name(v.custom_mode)} "
                        "without a command "
                        "from this station")
        if v.expect_armed and prev_armed and not v.armed:
            self._event(v.sysid, "disarmed", t_unix_s,
                        f"vehicle {v.sysid} disarmed without a command from this station")
        return not was_alive

    # ---------------------------------------------------------------- what we commanded

    def expect_mode(self, sysid: int, custom_mode: int, done: bool,
                    also: Iterable[int] = ()) -> None:
        """This station commands ``custom_mode``: while the command runs (``done`` False) the
        old and the new mode are both expected, once accepted only the new one (and ``also``)."""
        v = self._vehicle(sysid)
        with self.cond:
            new = {int(custom_mode), *(int(m) for m in also)}
            if done:
                v.allowed_modes = new
                v.engaged = True
            else:
                old = v.allowed_modes if v.allowed_modes is not None else {v.custom_mode}
                v.allowed_modes = old | new

    def expect_armed(self, sysid: int, armed: bool) -> None:
        """Whether the vehicle must stay armed from now on (an accepted arm: True; a commanded
        RTL, land or disarm: False, it may disarm on the ground)."""
        v = self._vehicle(sysid)
        with self.cond:
            v.expect_armed = bool(armed)
            if armed:
                v.engaged = True

    def engaged_sysids(self) -> list[int]:
        """The vehicles this station has commanded (a mode, arming or take-off accepted)."""
        with self.cond:
            return [s for s, v in self._vehicles.items() if v.engaged]

    def _position(self, v: _Vehicle, msg: Any) -> None:
        v.position_time_boot_ms = int(msg.time_boot_ms)
        v.lat_deg = msg.lat * 1e-7
        v.lon_deg = msg.lon * 1e-7
        v.alt_amsl_m = msg.alt * 1e-3
        v.relative_alt_m = msg.relative_alt * 1e-3
        v.vn_mps = msg.vx * 1e-2
        v.ve_mps = msg.vy * 1e-2
        v.vd_mps = msg.vz * 1e-2
        if len(self._positions) == self.queue_max:
            self.counters["samples_dropped"] += 1
        self._positions.append(
            PositionSample(
                v.sysid,
                int(msg.time_boot_ms),
                v.lat_deg,
                v.lon_deg,
                v.relative_alt_m,
                v.vn_mps,
                v.ve_mps,
            )
        )

    def _is_rss(self, msg: Any) -> bool:
        name = msg.name
        if isinstance(name, bytes):
            name = name.decode("ascii", errors="replace")
        return bool(name.rstrip("\x00") == self.rss_name)

    def _named_float(self, v: _Vehicle, msg: Any) -> None:
        if self._is_rss(msg):
            if len(self._rss) == self.queue_max:
                self.counters["samples_dropped"] += 1
            self._rss.append(RssSample(v.sysid, int(msg.time_boot_ms), float(msg.value)))

    def _clock_ahead(self, v: _Vehicle, t_ms: int) -> bool:
        """Whether ``t_ms`` runs implausibly far ahead of the drone's clock (see __init__)."""
        high = max(v.time_boot_ms, v.clock_high_ms)
        if high < 0 or t_ms <= high + self.clock_slack_ms:
            v.ahead_run = None
            return False
        now = self._clock()
        rate = self.max_clock_rate
        if v.rate_anchor is not None and v.clock_mono_s - v.rate_anchor[0] >= _RATE_SPAN_S:
            # the rate between the anchor and the last accepted reading (not now: a silence
            # since must not lower it)
            rate = min(rate, max(1.0, 2.0 * (v.time_boot_ms - v.rate_anchor[1]) / 1000.0
                                 / (v.clock_mono_s - v.rate_anchor[0])))
        allowed_ms = self.clock_slack_ms + 1000.0 * rate * max(0.0, now - v.clock_mono_s)
        if t_ms <= high + allowed_ms:
            v.ahead_run = None
            return False
        run = v.ahead_run
        if run is not None and run[2] <= t_ms <= run[2] + self.clock_slack_ms + (
                1000.0 * self.max_clock_rate * (now - run[1])):
            run = (run[0], now, t_ms, run[3] + 1)
        else:
            run = (now, now, t_ms, 1)
        v.ahead_run = run
        if run[3] >= _AHEAD_CONFIRM_N and now - run[0] >= _AHEAD_CONFIRM_S:
            v.ahead_run = None
            v.rate_anchor = None  # measured afresh from here
            return False
        return True

    @staticmethod
    def _advance_clock(v: _Vehicle, t_ms: int, now_s: float) -> None:
        if t_ms > v.time_boot_ms or t_ms < v.time_boot_ms - _REBOOT_STEP_MS:
            if v.rate_anchor is None or t_ms < v.time_boot_ms:  # first reading, reboot, jump
                v.rate_anchor = (now_s, t_ms)
            v.time_boot_ms = t_ms
            v.clock_high_ms = max(v.clock_high_ms, t_ms)
            v.clock_mono_s = now_s

    # ---------------------------------------------------------------- timers (timer thread)

    def check_lost(self) -> float:
        """Mark vehicles silent for ``lost_after_s`` as lost.

        Returns
        -------
        float
            Monotonic time of the next possible loss (``inf`` when none is alive).
        """
        now = self._clock()
        t_unix = time.time()
        nxt = math.inf
        with self.cond:
            changed = False
            for v in self._vehicles.values():
                if v.lost:
                    continue
                deadline = v.last_hb_mono_s + self.lost_after_s
                if now >= deadline:
                    v.lost = True
                    changed = True
                    self._event(v.sysid, "lost", t_unix,
                                f"vehicle {v.sysid} silent for {self.lost_after_s:g} s")
                else:
                    nxt = min(nxt, deadline)
            if changed:
                self.cond.notify_all()
        return nxt

    # ---------------------------------------------------------------- readers (any thread)

    def state(self, sysid: int) -> VehicleState:
        """Snapshot of one vehicle."""
        v = self._vehicle(sysid)
        with self.cond:
            return self._snapshot(v)

    def _snapshot(self, v: _Vehicle) -> VehicleState:
        return VehicleState(
            sysid=v.sysid,
            heard=v.heard,
            lost=v.lost,
            armed=v.armed,
            custom_mode=v.custom_mode,
            system_status=v.system_status,
            time_boot_ms=v.time_boot_ms,
            position_time_boot_ms=v.position_time_boot_ms,
            lat_deg=v.lat_deg,
            lon_deg=v.lon_deg,
            alt_amsl_m=v.alt_amsl_m,
            relative_alt_m=v.relative_alt_m,
            vn_mps=v.vn_mps,
            ve_mps=v.ve_mps,
            vd_mps=v.vd_mps,
            battery_voltage_v=v.battery_voltage_v,
            battery_remaining_pct=v.battery_remaining_pct,
            last_heartbeat_age_s=self._clock() - v.last_hb_mono_s,
            landed_state=v.landed_state,
            gps_fix_type=v.gps_fix_type,
            ekf_flags=v.ekf_flags,
            sensors_health=v.sensors_health,
            home_lat_deg=v.home_lat_deg,
            home_lon_deg=v.home_lon_deg,
        )

    def drain_rss(self) -> list[RssSample]:
        with self.cond:
            out = list(self._rss)
            self._rss.clear()
        return out

    def drain_positions(self) -> list[PositionSample]:
        with self.cond:
            out = list(self._positions)
            self._positions.clear()
        return out

    def drain_events(self) -> list[LinkEvent]:
        with self.cond:
            out, self._events = self._events, []
        return out

    def snapshot_counters(self) -> dict[str, int]:
        with self.cond:
            return dict(self.counters)

    def echo(self, sysid: int, locked: bool = False) -> tuple[_Echo | None, float]:
        """The last setpoint echo and the vehicle's home altitude AMSL (nan when unknown).

        ``locked``: the caller already holds ``cond`` (inside a ``wait_for`` predicate).
        """
        v = self._vehicle(sysid)
        if locked:
            return v.echo, v.alt_amsl_m - v.relative_alt_m
        with self.cond:
            return v.echo, v.alt_amsl_m - v.relative_alt_m

    # ---------------------------------------------------------------- blocking waits

    def close(self) -> None:
        """Wake every waiter: blocked calls raise :class:`VehicleError` from now on."""
        with self.cond:
            self.closed = True
            self.cond.notify_all()

    def _wait(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Wait on the condition (lock held by the caller) until ``predicate`` or timeout.

        Raises
        ------
        VehicleError
            The hub was closed while (or before) waiting.
        """
        ok = self.cond.wait_for(lambda: self.closed or predicate(), timeout=max(0.0, timeout_s))
        if self.closed:
            raise VehicleError("the link hub was closed while waiting for the vehicles")
        return ok

    def wait_ready(self, timeout_s: float) -> None:
        """Block until every vehicle is alive (recent heartbeat) and has sent a position.

        Raises
        ------
        VehicleTimeout
            Naming the silent sysids (also in the exception's ``sysids`` attribute).
        """
        vs = list(self._vehicles.values())

        def ready(v: _Vehicle) -> bool:
            return not v.lost and v.position_time_boot_ms >= 0

        with self.cond:
            if self._wait(lambda: all(ready(v) for v in vs), timeout_s):
                return
            missing = [v for v in vs if not ready(v)]
            parts = []
            for v in missing:
                if not v.heard:
                    what = "no heartbeat" if v.position_time_boot_ms >= 0 else "no heartbeat or position"
                elif v.lost:
                    what = "heartbeat lost"
                else:
                    what = "no position"
                parts.append(f"{v.sysid} ({what})")
        err = VehicleTimeout(
            f"vehicle{'s' if len(missing) > 1 else ''} {', '.join(parts)} silent after "
            f"{timeout_s:g} s"
        )
        err.sysids = [v.sysid for v in missing]  # type: ignore[attr-defined]
        raise err

    def wait_vehicle_time_or_event(self, t_boot_s: float, timeout_s: float,
                                   seen_seq: int) -> tuple[float, int]:
        """Block until a live vehicle's clock reaches ``t_boot_s``, an event newer than
        ``seen_seq`` is queued, or the timeout; (the newest live clock in s, -inf when none is
        alive; :attr:`event_seq`)."""
        target_ms = t_boot_s * 1000.0
        vs = list(self._vehicles.values())

        def newest() -> int:
            return max((v.time_boot_ms for v in vs if not v.lost), default=-1)

        with self.cond:
            self._wait(lambda: newest() >= target_ms or self.event_seq != seen_seq, timeout_s)
            ms = newest()
            return (ms / 1000.0 if ms >= 0 else -math.inf), self.event_seq

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Block until ``predicate()`` (evaluated under the lock on every update) or timeout."""
        with self.cond:
            return self._wait(predicate, timeout_s)

    def ack_mark(self, sysid: int, command: int) -> int:
        """The number of acks seen so far for (sysid, command): pass it to :meth:`wait_ack`."""
        with self.cond:
            return self._vehicle(sysid).acks.get(command, (0, 0))[0]

    def wait_ack(self, sysid: int, command: int, mark: int, timeout_s: float) -> int | None:
        """Block until an ack newer than ``mark`` arrives; its MAV_RESULT, or None on timeout."""
        v = self._vehicle(sysid)
        with self.cond:
            if self._wait(lambda: v.acks.get(command, (0, 0))[0] > mark, timeout_s):
                return v.acks[command][1]
            return None

    def wait_mode(self, sysid: int, custom_mode: int, timeout_s: float) -> bool:
        """Block until the vehicle's heartbeat reports ``custom_mode``."""
        v = self._vehicle(sysid)
        with self.cond:
            return self._wait(lambda: v.custom_mode == custom_mode, timeout_s)

    def wait_state(
        self, predicate: Callable[[VehicleState], bool], sysid: int, timeout_s: float
    ) -> bool:
        """Block until ``predicate(state(sysid))`` holds (re-evaluated on every update)."""
        v = self._vehicle(sysid)
        with self.cond:
            return self._wait(lambda: predicate(self._snapshot(v)), timeout_s)

    def wait_vehicle_time(self, t_boot_s: float, timeout_s: float) -> float:
        """Block until a live vehicle's clock reaches ``t_boot_s``; the newest clock, seconds.

        Raises
        ------
        VehicleTimeout
            No live vehicle reached ``t_boot_s`` in ``timeout_s`` (wall seconds).
        """
        target_ms = t_boot_s * 1000.0
        vs = list(self._vehicles.values())

        def newest() -> int:
            return max((v.time_boot_ms for v in vs if not v.lost), default=-1)

        with self.cond:
            if self._wait(lambda: newest() >= target_ms, timeout_s):
                return newest() / 1000.0
            now_ms = newest()
        have = f"the newest live clock reads {now_ms / 1000:.3f} s" if now_ms >= 0 else "none is alive"
        raise VehicleTimeout(
            f"no vehicle reached boot time {t_boot_s:.3f} s within {timeout_s:g} s ({have})"
        )
