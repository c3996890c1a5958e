"""How every flight ends: one return-and-land sequence (docs/contracts.md §3.4, §5.4).

The runner calls :func:`return_and_land` at every ending — the mission's end, Ctrl-C, SIGTERM /
SIGHUP, any error, a full disk. It

1. optionally staggers the drones' altitudes (each climbs or descends to its own return altitude
   in GUIDED, in place, so that no two drones share an altitude band while flying home);
2. with a :class:`ReturnArea` (the mission's obstacles and geofence), flies each airborne GUIDED
   drone home along the shortest path that keeps out of every obstacle inflated by the margin
   and inside the geofence (:func:`gcs_loc.planning.homing.shortest_path_home_m`), by guided
   waypoints at its own altitude; once every drone is over its home (or gave up), sends LAND to
   all of them at once when their homes are at least the separation limit apart, else one at a
   time from the lowest;
3. sends RTL to every drone still needing it (no path home, not following its waypoints within
   its time-out, a refused mode change, a lost link, any drone when there is no area: the
   vehicles' RTL is the last resort; ACK-confirmed, and re-sent to a drone found flying in a
   mode other than RTL or LAND), and disarms one armed on the ground;
4. waits, on vehicle time, until each drone reports landed (``EXTENDED_SYS_STATE`` on ground, or
   below 1 m without one) and disarmed (heartbeat), each drone with its own time-out from its
   distance home and its altitude;

and returns each drone's end (:class:`DroneEnd`). Nothing here writes a file: an output or tlog
failure during the return cannot stop it, and is reported by the caller afterwards.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs_loc.errors import GcsLocError
from gcs_loc.geo import LocalFrame
from gcs_loc.planning.homing import (
    HOMING_EXTRA_MARGIN_M,
    HomingError,
    inflated_circles_m,
    path_length_m,
    shortest_path_home_m,
)

__all__ = ["EndingSettings", "DroneEnd", "ReturnArea", "return_and_land", "stagger_altitudes_m",
           "COPTER_RTL", "COPTER_LAND", "END_STATES"]

COPTER_GUIDED, COPTER_RTL, COPTER_LAND = 4, 6, 9
LANDED_ON_GROUND = 1  # MAV_LANDED_STATE_ON_GROUND
# a drone's end: landed and disarmed | still armed or above ground at its time-out | silent at
# the end (its state unknown) | never heard in this run
END_STATES = ("landed", "airborne", "lost", "not_heard")


@dataclass(frozen=True)
class EndingSettings:
    """Time limits of the return (vehicle seconds unless said otherwise).

    Attributes
    ----------
    step_s : float
        Between two checks of the drones.
    descent_mps : float
        Slowest descent expected (ArduCopter's LAND_SPEED is 0.5 m/s below 10 m).
    speed_floor_mps : float
        Slowest return speed assumed, whatever the mission's ``vmax_mps``.
    margin_s : float
        Extra time granted to every drone.
    unknown_home_m : float
        Distance home assumed for a drone that never reported a home.
    resend_s : float
        A drone found armed in neither RTL nor LAND is sent RTL again this often.
    stagger_m : float
        Spacing of the drones' return altitudes (0: everyone returns at its own altitude).
    stagger_timeout_s : float
        Longest wait for the staggered altitudes before the RTL goes out anyway.
    waypoint_tol_m : float
        A guided waypoint on the way home counts as reached within this (horizontally); the
        next is then sent (the obstacles are inflated by
        :data:`~gcs_loc.planning.homing.HOMING_EXTRA_MARGIN_M` more than this cuts corners).
    home_tol_m : float
        A drone is over its home within this, horizontally, and slower than 1 m/s.
    guided_margin_s : float
        A drone that has not reached its home within 1.5 x its path / its speed + this falls
        back to its RTL.
    guided_paths : bool
        Fly the paths home around the obstacles (the runner passes its :class:`ReturnArea`);
        False: every drone gets its RTL (the straight line home, the benchmark's control).
    """

    step_s: float = 1.0
    descent_mps: float = 0.5
    speed_floor_mps: float = 1.0
    margin_s: float = 120.0
    unknown_home_m: float = 3000.0
    resend_s: float = 5.0
    stagger_m: float = 0.0
    stagger_timeout_s: float = 120.0
    waypoint_tol_m: float = 4.0
    home_tol_m: float = 2.0
    guided_margin_s: float = 60.0
    guided_paths: bool = True


@dataclass(frozen=True)
class ReturnArea:
    """What the paths home must keep: the mission's obstacles, margin, geofence and separation.

    Attributes
    ----------
    obstacles_m : (K, 3) ndarray
        ``x_m, y_m, radius_m`` in the mission's local frame.
    margin_m : float
        ``constraints.obstacle_margin_m``; the paths keep this plus
        :data:`~gcs_loc.planning.homing.HOMING_EXTRA_MARGIN_M` from every obstacle.
    geofence_m : (V, 2) ndarray or None
    min_separation_m : float
        Homes closer than this horizontally land one at a time.
    """

    obstacles_m: np.ndarray
    margin_m: float
    geofence_m: np.ndarray | None
    min_separation_m: float

    @property
    def circles_m(self) -> np.ndarray:
        """(K, 3) the keep-out circles of the return."""
        return inflated_circles_m(self.obstacles_m, self.margin_m + HOMING_EXTRA_MARGIN_M)


@dataclass
class DroneEnd:
    """How one drone ended.

    Attributes
    ----------
    sysid : int
    state : str
        One of :data:`END_STATES`.
    rtl : str
        The command that brings it down (LAND over its home after the guided path, else RTL):
        ``confirmed``, ``not_needed`` (on the ground, disarmed) or the refusal / time-out.
    t_landed_s : float or None
        Vehicle time at which it was seen landed and disarmed.
    route : str
        How it went home: ``guided`` (the path around the obstacles, then LAND over home),
        ``rtl`` (the vehicle's RTL: no return area), ``rtl (WHY)`` (the fallback, and why), or
        ``none`` (it was not flying).
    """

    sysid: int
    state: str
    rtl: str
    t_landed_s: float | None = None
    route: str = "none"

    def as_dict(self) -> dict[str, Any]:
        t = self.t_landed_s
        return {"sysid": self.sysid, "state": self.state, "rtl": self.rtl,
                "t_landed_s": round(t, 3) if t is not None and math.isfinite(t) else None,
                "route": self.route}


def _landed(st: Any) -> bool:
    if st.lost or st.armed:
        return False
    if st.landed_state >= 0:
        return st.landed_state == LANDED_ON_GROUND
    return bool(st.relative_alt_m < 1.0)


def _needs_rtl(st: Any) -> bool:
    return st.heard and (st.armed or st.lost)


def _armed_on_ground(st: Any) -> bool:
    """Armed but on the ground (a pre-flight stopped between arming and take-off): it needs a
    disarm, not an RTL."""
    if st.lost or not st.armed:
        return False
    if st.landed_state >= 0:
        return st.landed_state == LANDED_ON_GROUND
    return bool(st.relative_alt_m < 0.5)


# a drone is at its return altitude within this; the altitudes are spaced 2x this further apart
# than asked, so two drones that each stop within it are still ``stagger_m`` apart
STAGGER_TOL_M = 0.5


def stagger_altitudes_m(altitude_m: Sequence[float], stagger_m: float) -> np.ndarray:
    """(M,) return altitudes, m above home: the i-th drone (mission order) ``i * (stagger_m +
    2 STAGGER_TOL_M)`` above the highest mission altitude, so no two drones return closer than
    ``stagger_m`` in height."""
    alt = np.asarray(altitude_m, dtype=np.float64)
    return float(np.max(alt)) + (stagger_m + 2 * STAGGER_TOL_M) * np.arange(alt.size)


def _time_limit_s(st: Any, frame: LocalFrame, speed_mps: float, s: EndingSettings) -> float:
    here = frame.to_local(st.lat_deg, st.lon_deg)[:2]
    home = frame.to_local(st.home_lat_deg, st.home_lon_deg)[:2]
    dist = float(np.hypot(*(here - home)))
    if not math.isfinite(dist):
        dist = s.unknown_home_m
    alt = st.relative_alt_m if math.isfinite(st.relative_alt_m) else 0.0
    return 1.5 * dist / max(speed_mps, s.speed_floor_mps) + max(alt, 0.0) / s.descent_mps \
        + s.margin_s


class _Return:
    """The state of one return-and-land sequence (one per ending)."""

    def __init__(self, hub: Any, clock: Any, sysids: Sequence[int], say: Callable[[str], None],
                 settings: EndingSettings) -> None:
        self.hub, self.clock, self.say, self.s = hub, clock, say, settings
        self.sysids = list(sysids)
        self.ends = {s: DroneEnd(s, "not_heard", "not_needed") for s in self.sysids}
        self.last_try: dict[int, float] = {}
        self.interrupted: BaseException | None = None
        self.t0 = 0.0
        self.deadline: dict[int, float] = {}
        self.pending: set[int] = set()
        self.landing: set[int] = set()       # sent LAND over home after the guided path
        self.return_alt_m: dict[int, float] = {}
        self.min_sep_m = 0.0

    def now(self) -> float:
        t = self.clock.now_s()
        return t if math.isfinite(t) else 0.0

    def _command(self, send: Callable[[int], None], sysid: int) -> BaseException | None:
        """``send(sysid)``, once more if a stop signal cut the first try: None when confirmed,
        else the refusal (or the stop signal that cut both tries)."""
        err: BaseException | None = None
        for _ in range(2):
            try:
                send(sysid)
            except KeyboardInterrupt as exc:
                self.interrupted = err = exc
                continue
            except (GcsLocError, OSError) as exc:
                return exc
            return None
        return err

    def send_rtl(self, sysid: int, t_s: float) -> None:
        self.last_try[sysid] = t_s
        exc = self._command(self.hub.rtl, sysid)
        if isinstance(exc, KeyboardInterrupt):
            return
        if exc is not None:
            self.ends[sysid].rtl = f"not confirmed ({exc})"
            self.say(f"vehicle sysid {sysid}: RTL not confirmed ({exc})")
            return
        self.ends[sysid].rtl = "confirmed"
        self.say(f"vehicle sysid {sysid}: RTL confirmed")

    def start(self, frame: LocalFrame, speed_mps: float) -> None:
        """RTL to every drone that needs it (armed, lost, or engaged by this station); each
        drone's time limit."""
        self.t0 = self.now()
        # a drone this station armed or put in a mode gets the RTL whatever its heartbeats say
        # (they can be replayed or spoofed; docs/contracts.md §3.7)
        engaged = set(getattr(self.hub, "engaged_sysids", ()))
        for s in self.sysids:
            st = self.hub.state(s)
            if not st.heard and s not in engaged:
                continue
            if _armed_on_ground(st):
                self.send_disarm(s, self.t0)
            elif s in self.landing or self.ends[s].rtl == "confirmed":
                pass
            elif _needs_rtl(st) or s in engaged:
                if self.ends[s].route == "none":
                    self.ends[s].route = "rtl"
                self.send_rtl(s, self.t0)
            self.deadline[s] = self.t0 + _time_limit_s(self.hub.state(s), frame, speed_mps,
                                                       self.s)
        self.pending = set(self.deadline)

    def check(self, t: float) -> None:
        """One look at every drone still pending: landed, timed out, or flying the wrong mode."""
        for s in sorted(self.pending):
            st = self.hub.state(s)
            end = self.ends[s]
            if _landed(st):
                end.state, end.t_landed_s = "landed", t
                self.pending.discard(s)
                if end.rtl == "confirmed":
                    self.say(f"vehicle sysid {s}: landed and disarmed")
            elif t >= self.deadline[s]:
                end.state = "lost" if st.lost else "airborne"
                self.pending.discard(s)
                self.say(f"vehicle sysid {s}: not landed within {self.deadline[s] - self.t0:.0f} s "
                         f"({end.state})")
            elif t - self.last_try.get(s, -math.inf) < self.s.resend_s:
                continue
            elif _armed_on_ground(st):
                self.send_disarm(s, t)
            elif st.armed and st.custom_mode not in (COPTER_RTL, COPTER_LAND):
                self.send_rtl(s, t)

    def send_disarm(self, sysid: int, t_s: float) -> None:
        self.last_try[sysid] = t_s
        try:
            self.hub.disarm(sysid)
        except KeyboardInterrupt as exc:
            self.interrupted = exc
        except (GcsLocError, OSError) as exc:
            self.say(f"vehicle sysid {sysid}: disarm on the ground not confirmed ({exc})")
        else:
            # a drone its confirmed RTL or LAND brought down keeps that record: "not_needed"
            # is for one found on the ground
            if self.ends[sysid].rtl != "confirmed":
                self.ends[sysid].rtl = "not_needed"
            self.say(f"vehicle sysid {sysid}: on the ground, disarmed")

    def wait(self, t_s: float) -> float | None:
        """Vehicle time one step on; None when every drone fell silent (the clock stalled)."""
        while True:
            try:
                return float(self.clock.wait_until(t_s + self.s.step_s))
            except GcsLocError as exc:
                self.say(f"the return stops waiting: {exc}")
                return None
            except KeyboardInterrupt as exc:  # a stop signal must not cut the return short
                self.interrupted = exc
                self.say("still waiting for the drones to land")

    def stagger(self, altitude_m: Sequence[float], frame: LocalFrame) -> None:
        """Every airborne drone climbs (or descends) to its own return altitude, in place."""
        alts = stagger_altitudes_m(altitude_m, self.s.stagger_m)
        moving = {}
        for i, s in enumerate(self.sysids):
            st = self.hub.state(s)
            if st.lost or not st.armed or st.custom_mode != COPTER_GUIDED:
                continue
            moving[s] = (st.lat_deg, st.lon_deg, float(alts[i]))
            self.return_alt_m[s] = float(alts[i])
        if not moving:
            return
        self.say("return altitudes: " + ", ".join(f"{s} at {a:.0f} m"
                                                  for s, (_, _, a) in moving.items()))
        t = self.now()
        deadline = t + self.s.stagger_timeout_s
        while moving:
            for s, (lat, lon, alt) in list(moving.items()):
                st = self.hub.state(s)
                if st.lost or abs(st.relative_alt_m - alt) < STAGGER_TOL_M or not st.armed:
                    del moving[s]
                    continue
                try:
                    self.hub.send_position_target(s, lat, lon, alt, 0.0, 0.0, 0.0)
                except (GcsLocError, OSError):
                    del moving[s]
            if not moving or t >= deadline:
                return
            nxt = self.wait(t)
            if nxt is None:
                return
            t = nxt

    def _fallback(self, sysid: int, why: str) -> None:
        """This drone goes home by its RTL, sent now (and again by :meth:`start` if not
        confirmed)."""
        self.ends[sysid].route = f"rtl ({why})"
        self.say(f"vehicle sysid {sysid}: {why}: RTL instead")
        self.send_rtl(sysid, self.now())

    def _guided_paths(self, area: ReturnArea, frame: LocalFrame) -> dict[int, dict[str, Any]]:
        """Each airborne GUIDED drone's path home (local m) and altitude; the others, and a
        drone without a path, are left to the RTL."""
        circles = area.circles_m
        routes: dict[int, dict[str, Any]] = {}
        for s in self.sysids:
            st = self.hub.state(s)
            if st.lost or not st.armed or st.custom_mode != COPTER_GUIDED or _armed_on_ground(st):
                continue
            here = np.asarray(frame.to_local(st.lat_deg, st.lon_deg)[:2], dtype=np.float64)
            home = np.asarray(frame.to_local(st.home_lat_deg, st.home_lon_deg)[:2],
                              dtype=np.float64)
            if not (np.all(np.isfinite(here)) and np.all(np.isfinite(home))):
                self._fallback(s, "no position or home known for a guided path")
                continue
            try:
                path = shortest_path_home_m(here, home, circles, area.geofence_m,
                                            obstacles_m=area.obstacles_m)
            except HomingError as exc:
                self._fallback(s, f"no guided path home ({exc})")
                continue
            alt = self.return_alt_m.get(s, float(st.relative_alt_m))
            routes[s] = {"path": path, "i": 1, "alt": alt, "home": home,
                         "length": path_length_m(path)}
        return routes

    def guided_home(self, area: ReturnArea, frame: LocalFrame, speed_mps: float) -> None:
        """Fly every airborne GUIDED drone home by guided waypoints at its own altitude, then
        LAND them over their homes (all at once, or one at a time from the lowest when two
        homes are closer than the separation limit)."""
        routes = self._guided_paths(area, frame)
        if not routes:
            return
        self.say("guided paths home: " + ", ".join(
            f"{s} ({len(r['path']) - 2} turns, {r['length']:.0f} m at {r['alt']:.0f} m)"
            for s, r in routes.items()))
        t = self.now()
        speed = max(speed_mps, self.s.speed_floor_mps)
        for r in routes.values():
            r["limit"] = 1.5 * r["length"] / speed + self.s.guided_margin_s
            r["deadline"] = t + r["limit"]
        flying = dict(routes)
        arrived: list[int] = []
        while flying:
            for s, r in list(flying.items()):
                st = self.hub.state(s)
                if st.lost or not st.armed or st.custom_mode != COPTER_GUIDED:
                    why = ("link lost" if st.lost else "disarmed" if not st.armed
                           else "left GUIDED")
                    del flying[s]
                    self._fallback(s, f"{why} on its guided path")
                    continue
                here = np.asarray(frame.to_local(st.lat_deg, st.lon_deg)[:2])
                path = r["path"]
                while r["i"] < len(path) - 1 and \
                        np.hypot(*(here - path[r["i"]])) < self.s.waypoint_tol_m:
                    r["i"] += 1
                if r["i"] == len(path) - 1 and np.hypot(*(here - r["home"])) < \
                        self.s.home_tol_m and math.hypot(st.vn_mps, st.ve_mps) < 1.0:
                    del flying[s]
                    arrived.append(s)
                    continue
                if t >= r["deadline"]:
                    del flying[s]
                    self._fallback(s, f"not home by its guided path within {r['limit']:.0f} s")
                    continue
                lat, lon, _ = frame.to_geodetic(*path[r["i"]], 0.0)
                try:
                    self.hub.send_position_target(s, float(lat), float(lon), r["alt"])
                except (GcsLocError, OSError) as exc:
                    del flying[s]
                    self._fallback(s, f"guided setpoint not sent ({exc})")
            if not flying:
                break
            nxt = self.wait(t)
            if nxt is None:
                for s in flying:
                    self._fallback(s, "the vehicle clock stopped on its guided path")
                break
            t = nxt
        self.descend(arrived, routes, t)

    def send_land(self, sysid: int) -> bool:
        """LAND over home; False (RTL fallback) when not confirmed."""
        self.last_try[sysid] = self.now()  # its heartbeat may say GUIDED a little longer
        exc = self._command(self.hub.land, sysid)
        if exc is not None:
            self._fallback(sysid, f"LAND over home not confirmed ({exc or 'interrupted'})")
            return False
        self.landing.add(sysid)
        self.ends[sysid].rtl = "confirmed"
        self.ends[sysid].route = "guided"
        self.say(f"vehicle sysid {sysid}: over home, LAND confirmed")
        return True

    def descend(self, arrived: list[int], routes: dict[int, dict[str, Any]], t: float) -> None:
        """LAND the drones over their homes: at once when every two homes are at least the
        separation limit apart, else one at a time from the lowest, each waited for until
        landed (or its descent time-out; the next then goes anyway)."""
        if not arrived:
            return
        homes = np.array([routes[s]["home"] for s in arrived])            # (A, 2)
        gap = np.hypot(*(homes[:, None] - homes[None]).transpose(2, 0, 1))
        np.fill_diagonal(gap, np.inf)
        if float(gap.min()) >= self.min_sep_m:
            for s in arrived:
                self.send_land(s)
            return
        order = sorted(arrived, key=lambda s: routes[s]["alt"])
        self.say("homes closer than the separation limit: landing one at a time ("
                 + ", ".join(str(s) for s in order) + ")")
        for k, s in enumerate(order):
            if not self.send_land(s):
                continue
            deadline = t + max(routes[s]["alt"], 0.0) / self.s.descent_mps + self.s.margin_s
            while t < deadline and not _landed(self.hub.state(s)) and k < len(order) - 1:
                nxt = self.wait(t)
                if nxt is None:
                    return
                t = nxt


def return_and_land(
    hub: Any,
    clock: Any,
    sysids: Sequence[int],
    frame: LocalFrame,
    speed_mps: float,
    say: Callable[[str], None],
    settings: EndingSettings = EndingSettings(),
    altitude_m: Sequence[float] | None = None,
    area: ReturnArea | None = None,
) -> tuple[list[DroneEnd], BaseException | None]:
    """Send every drone home and wait until each has landed and disarmed (or timed out).

    Parameters
    ----------
    hub : VehicleLink
        ``state``, ``rtl``, ``send_position_target`` of the drones.
    clock : VehicleClock
        Vehicle time (``now_s``, ``wait_until``).
    sysids : sequence of int
        The mission's drones, in mission order.
    frame : LocalFrame
        The mission's local frame (distances home).
    speed_mps : float
        The drones' return speed (the mission's ``vmax_mps``: the autopilots are capped at it).
    say : callable
        Progress sentences for the operator.
    settings : EndingSettings
    altitude_m : sequence of float, optional
        The drones' mission altitudes, needed with ``settings.stagger_m`` > 0.
    area : ReturnArea, optional
        The obstacles, geofence and separation limit the paths home keep (guided waypoints,
        then LAND over home); None: every drone is sent its RTL.

    Returns
    -------
    (ends, interrupted)
        Each drone's :class:`DroneEnd` in mission order, and the stop signal / Ctrl-C that came
        while waiting (the wait went on), or None.
    """
    r = _Return(hub, clock, sysids, _never_raising(say), settings)
    if settings.stagger_m > 0 and altitude_m is not None:
        try:
            r.stagger(altitude_m, frame)
        except KeyboardInterrupt as exc:
            r.interrupted = exc
    if area is not None and settings.guided_paths:
        r.min_sep_m = float(area.min_separation_m)
        while True:
            try:
                r.guided_home(area, frame, speed_mps)
                break
            except KeyboardInterrupt as exc:  # a stop signal must not cut the return short
                r.interrupted = exc
    r.start(frame, speed_mps)
    t = r.t0
    while r.pending:
        try:
            r.check(t)
        except KeyboardInterrupt as exc:  # a stop signal must not cut the return short
            r.interrupted = exc
            continue
        if not r.pending:
            break
        nxt = r.wait(t)
        if nxt is None:
            for s in r.pending:
                r.ends[s].state = "lost" if hub.state(s).lost else "airborne"
            break
        t = nxt
    return [r.ends[s] for s in r.sysids], r.interrupted


def _never_raising(say: Callable[[str], None]) -> Callable[[str], None]:
    """``say`` whose failures (a closed terminal, a full disk under a redirected stderr) are
    dropped: the return must not depend on being able to tell anyone."""

    def quiet(text: str) -> None:
        try:
            say(text)
        except Exception:  # noqa: BLE001, S110 - nothing may stop the return
            pass

    return quiet
