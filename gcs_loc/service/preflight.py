"""Pre-flight: every drone heard and positioned, checked (GPS fix, EKF, battery, home, geofence,
distance from its start), confirmed by the operator (``fly``), GUIDED, speed-capped at the
mission's vmax, armed, at altitude, at its start.

Each step is confirmed twice, by ``COMMAND_ACK`` (inside the hub) and by telemetry (mode in the
heartbeat, armed flag, altitude reached, start position reached). All waits are on vehicle time.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs_loc.errors import CommandRejected, PreflightRefused, VehicleTimeout
from gcs_loc.geo import LocalFrame
from gcs_loc.mission import Mission
from gcs_loc.planning.constraints import geofence_violation
from gcs_loc.service.clock import VehicleClock

__all__ = ["PreflightSettings", "run_preflight", "check_drones", "flight_plan_text",
           "COPTER_GUIDED"]

COPTER_GUIDED = 4
GPS_FIX_3D = 3
# EKF_STATUS_FLAGS a drone needs to fly position control: attitude, horizontal velocity,
# absolute horizontal position; EKF_UNINITIALIZED must be clear
EKF_NEEDED = 0x1 | 0x2 | 0x10
EKF_UNINITIALIZED = 1024
SENSOR_AHRS = 0x200000  # MAV_SYS_STATUS_AHRS
Confirm = Callable[[str], bool]


@dataclass(frozen=True)
class PreflightSettings:
    """Tolerances and time limits of the pre-flight.

    Attributes
    ----------
    ready_timeout_s : float
        Wall seconds to hear a heartbeat and a position from every drone (``--connect-timeout``).
    progress_s : float
        Wall seconds between the progress lines of that wait (which drones, which connection).
    alt_fraction : float
        Take-off is complete at this fraction of the mission altitude.
    start_tolerance_m : float
        A drone is at its start within this horizontal distance.
    climb_rate_mps : float
        Slowest climb expected; bounds the take-off wait (vehicle time) with ``margin_s``.
    transit_speed_mps : float
        Slowest transit expected to the start positions.
    margin_s : float
        Extra vehicle seconds granted to each wait.
    step_s : float
        Vehicle seconds between checks (and setpoint re-sends).
    telemetry_wait_s : float
        Vehicle seconds to wait for each drone's GPS, EKF, battery and home reports.
    """

    ready_timeout_s: float = 30.0
    progress_s: float = 5.0
    alt_fraction: float = 0.95
    start_tolerance_m: float = 5.0
    climb_rate_mps: float = 1.0
    transit_speed_mps: float = 1.0
    margin_s: float = 60.0
    step_s: float = 1.0
    telemetry_wait_s: float = 30.0


def _wait_vehicle(
    clock: VehicleClock,
    done: Callable[[], bool],
    limit_s: float,
    step_s: float,
    pump: Callable[[], None],
    on_step: Callable[[float], None],
    what: Callable[[], str],
) -> float:
    t = clock.now_s()
    deadline = t + limit_s
    while True:
        pump()
        if done():
            return t
        if t >= deadline:
            raise VehicleTimeout(f"{what()} within {limit_s:.0f} s of vehicle time")
        t = clock.wait_until(t + step_s)
        on_step(t)


def _what(st: Any) -> str:
    if not st.heard:
        return "nothing heard"
    if st.lost:
        return "heartbeat lost"
    return "no position yet" if st.position_time_boot_ms < 0 else "ready"


def wait_connected(hub: Any, mission: Mission, say: Callable[[str], None],
                   timeout_s: float, progress_s: float = 5.0) -> None:
    """Wait (wall time) for a heartbeat and a position from every drone, saying every
    ``progress_s`` which drones are still silent, on which connection, and for how long.

    Raises
    ------
    VehicleTimeout
        Naming each silent drone by sysid and connection (``sysids`` attribute: their sysids).
    """
    conn = {v.sysid: v.connection for v in mission.vehicles}
    say(f"connecting to {len(conn)} drone(s): "
        + ", ".join(f"sysid {s} on {c}" for s, c in conn.items())
        + f" (time-out {timeout_s:g} s)")
    t0 = time.monotonic()
    while True:
        left_s = timeout_s - (time.monotonic() - t0)
        try:
            hub.wait_ready(max(0.0, min(progress_s, left_s)))
            return
        except VehicleTimeout as exc:
            silent = list(getattr(exc, "sysids", conn))
            waited_s = time.monotonic() - t0
            who = ", ".join(f"sysid {s} on {conn[s]} ({_what(hub.state(s))})" for s in silent)
            if waited_s >= timeout_s or left_s <= progress_s:
                err = VehicleTimeout(f"no heartbeat and position within {timeout_s:g} s from "
                                     f"{who}")
                err.sysids = silent  # type: ignore[attr-defined]
                raise err from None
            say(f"waiting {waited_s:.0f} s of {timeout_s:g} s for {who}")


def _ekf_text(st: Any) -> str | None:
    """Why the drone's navigation filter is not good enough, None when it is."""
    if st.ekf_flags >= 0:
        if st.ekf_flags & EKF_UNINITIALIZED or st.ekf_flags & EKF_NEEDED != EKF_NEEDED:
            return f"EKF not healthy (EKF_STATUS_REPORT flags 0x{st.ekf_flags:x})"
        return None
    if st.sensors_health >= 0:
        return None if st.sensors_health & SENSOR_AHRS else "EKF not healthy (SYS_STATUS AHRS)"
    return "no EKF status (EKF_STATUS_REPORT or SYS_STATUS)"


def _reported(st: Any) -> bool:
    return (st.gps_fix_type >= 0 and st.battery_remaining_pct >= 0
            and (st.ekf_flags >= 0 or st.sensors_health >= 0) and np.isfinite(st.home_lat_deg))


def _drone_problems(st: Any, v: Any, mission: Mission, frame: LocalFrame,
                    home_refused: str | None) -> list[str]:
    out = []
    if st.gps_fix_type < GPS_FIX_3D:
        out.append("no GPS fix report" if st.gps_fix_type < 0
                   else f"GPS fix type {st.gps_fix_type}, a 3D fix (3) is needed")
    ekf = _ekf_text(st)
    if ekf is not None:
        out.append(ekf)
    need = mission.safety.min_battery_pct
    if st.battery_remaining_pct < 0:
        out.append("battery level unknown")
    elif st.battery_remaining_pct < need:
        out.append(f"battery {st.battery_remaining_pct} %, the mission needs {need:g} %")
    if not np.isfinite(st.home_lat_deg):
        out.append("home not set" + (f" ({home_refused})" if home_refused else ""))
    xy = frame.to_local(st.lat_deg, st.lon_deg)[:2]
    if not np.all(np.isfinite(xy)):
        out.append("position unknown")
        return out
    fence = mission.constraints.geofence
    if fence is not None:
        outside = float(geofence_violation(xy[None, :], np.asarray(fence, float))[0])
        if outside > 0:
            out.append(f"{outside:.0f} m outside the geofence")
    far = float(np.hypot(xy[0] - v.start_x_m, xy[1] - v.start_y_m))
    limit = mission.safety.max_start_distance_m
    if far > limit:
        out.append(f"{far:.0f} m from its start ({v.start_x_m:g}, {v.start_y_m:g}) m, more than "
                   f"safety.max_start_distance_m = {limit:g} m")
    return out


def check_drones(
    hub: Any,
    mission: Mission,
    clock: VehicleClock,
    pump: Callable[[], None],
    settings: PreflightSettings = PreflightSettings(),
) -> None:
    """The pre-arm checks of every drone: GPS fix >= 3D, EKF healthy, battery >=
    ``safety.min_battery_pct``, home set, inside the geofence, within
    ``safety.max_start_distance_m`` of its start (docs/contracts.md §6.2).

    Raises
    ------
    PreflightRefused
        One sentence naming each failing drone (sysid and id) and its failed checks.
    """
    frame = LocalFrame(mission.origin.lat_deg, mission.origin.lon_deg, mission.origin.alt_m)
    vehicles = list(mission.vehicles)
    refused: dict[int, str] = {}
    for v in vehicles:
        try:
            hub.request_home(v.sysid)
        except (CommandRejected, VehicleTimeout) as exc:
            refused[v.sysid] = str(exc)
        pump()
    t = clock.now_s()
    deadline = t + settings.telemetry_wait_s
    while not all(_reported(hub.state(v.sysid)) for v in vehicles) and t < deadline:
        t = clock.wait_until(t + settings.step_s)
        pump()
    bad = []
    for v in vehicles:
        problems = _drone_problems(hub.state(v.sysid), v, mission, frame, refused.get(v.sysid))
        if problems:
            bad.append(f"vehicle {v.sysid} ({v.id}): " + ", ".join(problems))
    if bad:
        raise PreflightRefused("pre-flight check failed, not arming: " + "; ".join(bad))


def flight_plan_text(hub: Any, mission: Mission) -> str:
    """What the operator confirms: how many drones, where, how far they will fly."""
    frame = LocalFrame(mission.origin.lat_deg, mission.origin.lon_deg, mission.origin.alt_m)
    vs = list(mission.vehicles)
    to_start = []
    for v in vs:
        st = hub.state(v.sysid)
        xy = frame.to_local(st.lat_deg, st.lon_deg)[:2]
        to_start.append(float(np.hypot(xy[0] - v.start_x_m, xy[1] - v.start_y_m)))
    reach = float(mission.constraints.vmax_mps) * float(mission.duration_s)
    o = mission.origin
    return (f"about to arm {len(vs)} drone(s) (sysids {', '.join(str(v.sysid) for v in vs)}) of "
            f"mission {mission.name} near {o.lat_deg:.6f}, {o.lon_deg:.6f}: each flies up to "
            f"{max(to_start):.0f} m to its start, climbs to {max(v.altitude_m for v in vs):g} m, "
            f"then flies for {mission.duration_s:g} s at up to "
            f"{float(mission.constraints.vmax_mps):g} m/s (at most {reach:.0f} m) and returns home")


def run_preflight(
    hub: Any,
    mission: Mission,
    clock: VehicleClock,
    pump: Callable[[], None],
    say: Callable[[str], None],
    settings: PreflightSettings = PreflightSettings(),
    confirm: Confirm | None = None,
) -> float:
    """Check every drone, ask the operator (``confirm``), then bring every drone of the mission
    to its start position at its altitude, in GUIDED.

    Parameters
    ----------
    hub : LinkHub (entered)
    mission : Mission
    clock : VehicleClock
    pump : callable
        Called between waits (drains the hub's samples into the estimation ingest).
    say : callable
        Progress sentences for the operator.
    settings : PreflightSettings
    confirm : callable, optional
        ``confirm(plan_text) -> bool``: the operator's answer (``fly`` without ``--yes``); None
        does not ask (``sim``, ``fly --yes``).

    Returns
    -------
    float
        Vehicle time at the end of the pre-flight, seconds.

    Raises
    ------
    VehicleTimeout
        A drone stayed silent (naming them) or did not reach altitude / its start.
    CommandRejected
        A drone refused a mode change, arming or take-off.
    PreflightRefused
        A drone failed a pre-arm check, or the operator declined: nothing was armed.
    """
    frame = LocalFrame(mission.origin.lat_deg, mission.origin.lon_deg, mission.origin.alt_m)
    vehicles = list(mission.vehicles)
    wait_connected(hub, mission, say, settings.ready_timeout_s, settings.progress_s)
    say(f"{len(vehicles)} drones heard, each with a position")
    pump()
    check_drones(hub, mission, clock, pump, settings)
    say("pre-flight checks passed: GPS 3D fix, EKF, battery, home, position")
    if confirm is not None and not confirm(flight_plan_text(hub, mission)):
        raise PreflightRefused("the operator did not confirm the flight: nothing was armed")
    # pump() after every command: each waits for its ack (at 300x ten drones' commands span
    # many ticks of vehicle time), and the runner estimates the ticks as they close
    for v in vehicles:
        hub.set_mode(v.sysid, COPTER_GUIDED)
        pump()
    say("all drones in GUIDED")
    vmax = float(mission.constraints.vmax_mps)
    refused = []
    for v in vehicles:
        try:
            hub.set_speed_limit(v.sysid, vmax)
        except CommandRejected:
            refused.append(v.id)
        pump()
    if refused:  # the setpoints are paced at vmax anyway; the autopilot's cap is a second guard
        say(f"{', '.join(refused)} refused the speed limit of {vmax:g} m/s "
            "(MAV_CMD_DO_CHANGE_SPEED): relying on the setpoints' pacing alone")
    climbing = []
    for v in vehicles:
        st = hub.state(v.sysid)
        airborne = st.armed and st.relative_alt_m >= settings.alt_fraction * v.altitude_m
        if airborne:
            continue
        hub.arm(v.sysid)
        hub.takeoff(v.sysid, float(v.altitude_m))
        climbing.append(v)
        pump()
    if climbing:
        say(f"taking off: {', '.join(v.id for v in climbing)}")

    def low() -> list[str]:
        return [
            v.id for v in vehicles
            if not hub.state(v.sysid).relative_alt_m >= settings.alt_fraction * v.altitude_m
        ]

    top = max(v.altitude_m for v in vehicles)
    _wait_vehicle(
        clock, lambda: not low(), top / settings.climb_rate_mps + settings.margin_s,
        settings.step_s, pump, lambda _t: None,
        lambda: f"{', '.join(low())} did not reach the mission altitude",
    )
    say("all drones at mission altitude")

    start = np.array([[v.start_x_m, v.start_y_m] for v in vehicles])
    lat, lon, _ = frame.to_geodetic(start[:, 0], start[:, 1], 0.0)

    def off_start() -> list[int]:
        out = []
        for i, v in enumerate(vehicles):
            st = hub.state(v.sysid)
            xy = frame.to_local(st.lat_deg, st.lon_deg)[:2]
            if not np.hypot(*(xy - start[i])) <= settings.start_tolerance_m:
                out.append(i)
        return out

    away = off_start()
    if away:
        far = max(
            float(np.hypot(*(frame.to_local(hub.state(vehicles[i].sysid).lat_deg,
                                            hub.state(vehicles[i].sysid).lon_deg)[:2]
                             - start[i])))
            for i in away
        )

        def resend(_t: float) -> None:
            for i in off_start():
                v = vehicles[i]
                hub.send_position_target(v.sysid, float(lat[i]), float(lon[i]),
                                         float(v.altitude_m), 0.0, 0.0, 0.0)

        say(f"flying {len(away)} drone(s) to their start positions")
        resend(0.0)
        _wait_vehicle(
            clock, lambda: not off_start(), far / settings.transit_speed_mps + settings.margin_s,
            settings.step_s, pump, resend,
            lambda: f"{', '.join(vehicles[i].id for i in off_start())} did not reach the start",
        )
    say("all drones at their start positions")
    return clock.now_s()
