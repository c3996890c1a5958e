"""How every flight ends: one return-and-land sequence (docs/contracts.md §3.4, §5.4).

The runner calls :func:`return_and_land` at every ending — the mission's end, Ctrl-C, SIGTERM /
SIGHUP, any error, a full disk. It

1. optionally staggers the drones' altitudes (each climbs or descends to its own return altitude
   in GUIDED, so that straight-line returns home at different heights cannot collide);
2. sends RTL to every drone that needs it (ACK-confirmed, and re-sent to a drone found flying in
   another mode), and disarms one armed on the ground;
3. waits, on vehicle time, until each drone reports landed (``EXTENDED_SYS_STATE`` on ground, or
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

__all__ = ["EndingSettings", "DroneEnd", "return_and_land", "stagger_altitudes_m",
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
    """

    step_s: float = 1.0
    descent_mps: float = 0.5
    speed_floor_mps: float = 1.0
    margin_s: float = 120.0
    unknown_home_m: float = 3000.0
    resend_s: float = 5.0
    stagger_m: float = 0.0
    stagger_timeout_s: float = 120.0


@dataclass
class DroneEnd:
    """How one drone ended.

    Attributes
    ----------
    sysid : int
    state : str
        One of :data:`END_STATES`.
    rtl : str
        ``confirmed``, ``not_needed`` (on the ground, disarmed) or the refusal / time-out.
    t_landed_s : float or None
        Vehicle time at which it was seen landed and disarmed.
    """

    sysid: int
    state: str
    rtl: str
    t_landed_s: float | None = None

    def as_dict(self) -> dict[str, Any]:
        t = self.t_landed_s
        return {"sysid": self.sysid, "state": self.state, "rtl": self.rtl,
                "t_landed_s": round(t, 3) if t is not None and math.isfinite(t) else None}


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

    def now(self) -> float:
        t = self.clock.now_s()
        return t if math.isfinite(t) else 0.0

    def send_rtl(self, sysid: int, t_s: float) -> None:
        self.last_try[sysid] = t_s
        for _ in range(2):  # once more if a stop signal cut the first try
            try:
                self.hub.rtl(sysid)
            except KeyboardInterrupt as exc:
                self.interrupted = exc
                continue
            except (GcsLocError, OSError) as exc:
                self.ends[sysid].rtl = f"not confirmed ({exc})"
                self.say(f"vehicle sysid {sysid}: RTL not confirmed ({exc})")
                return
            self.ends[sysid].rtl = "confirmed"
            self.say(f"vehicle sysid {sysid}: RTL confirmed")
            return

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
            elif _needs_rtl(st) or s in engaged:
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


def return_and_land(
    hub: Any,
    clock: Any,
    sysids: Sequence[int],
    frame: LocalFrame,
    speed_mps: float,
    say: Callable[[str], None],
    settings: EndingSettings = EndingSettings(),
    altitude_m: Sequence[float] | None = None,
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
