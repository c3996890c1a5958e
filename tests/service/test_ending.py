"""Unit tests of the return-and-land sequence's rules (``gcs_loc.guidance.ending``) over one seam:
a scripted hub and clock (the SITL integration tests in ``tests/reliability/test_return_and_land
.py`` judge the real thing by the vehicles' truth)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from gcs_loc.errors import VehicleTimeout
from gcs_loc.geo import LocalFrame
from gcs_loc.guidance.ending import (
    EndingSettings,
    ReturnArea,
    return_and_land,
    stagger_altitudes_m,
)
from gcs_loc.link.base import VehicleState

FRAME = LocalFrame(47.397742, 8.545594, 488.0)


def _state(sysid: int, x_m: float = 0.0, alt_m: float = 100.0, armed: bool = True,
           mode: int = 4, landed: int = 2) -> VehicleState:
    lat, lon, _ = FRAME.to_geodetic(x_m, 0.0, 0.0)
    hlat, hlon, _ = FRAME.to_geodetic(0.0, 0.0, 0.0)
    return VehicleState(sysid=sysid, heard=True, lost=False, armed=armed, custom_mode=mode,
                        system_status=4, time_boot_ms=0, position_time_boot_ms=0,
                        lat_deg=float(lat), lon_deg=float(lon), alt_amsl_m=488.0 + alt_m,
                        relative_alt_m=alt_m, vn_mps=0.0, ve_mps=0.0, vd_mps=0.0,
                        battery_voltage_v=16.0, battery_remaining_pct=90,
                        last_heartbeat_age_s=0.0, landed_state=landed, gps_fix_type=3,
                        home_lat_deg=float(hlat), home_lon_deg=float(hlon))


class _Hub:
    """Drones that land ``land_after_s`` vehicle seconds after an RTL (None: never)."""

    def __init__(self, states: dict[int, VehicleState], land_after_s: dict[int, float | None]):
        self.states = states
        self.land_after_s = land_after_s
        self.commands: list[tuple[str, int, float]] = []
        self.t_s = 0.0
        self.rtl_at: dict[int, float] = {}
        self.fail_rtl: set[int] = set()

    def state(self, sysid: int) -> VehicleState:
        st = self.states[sysid]
        t0, after = self.rtl_at.get(sysid), self.land_after_s.get(sysid)
        if t0 is not None and after is not None and self.t_s >= t0 + after:
            st = dataclasses.replace(st, armed=False, landed_state=1, relative_alt_m=0.0)
            self.states[sysid] = st
        return st

    def rtl(self, sysid: int) -> None:
        self.commands.append(("rtl", sysid, self.t_s))
        if sysid in self.fail_rtl:
            raise OSError("network is unreachable")
        self.states[sysid] = dataclasses.replace(self.states[sysid], custom_mode=6)
        self.rtl_at.setdefault(sysid, self.t_s)

    def disarm(self, sysid: int, force: bool = False) -> None:
        self.commands.append(("disarm", sysid, self.t_s))
        self.states[sysid] = dataclasses.replace(self.states[sysid], armed=False)

    def send_position_target(self, sysid, lat, lon, alt, vn=0.0, ve=0.0, vd=0.0) -> None:
        self.commands.append(("setpoint", sysid, self.t_s))
        self.states[sysid] = dataclasses.replace(self.states[sysid], relative_alt_m=alt)


class _Clock:
    def __init__(self, hub: _Hub, interrupt_at_s: float | None = None) -> None:
        self.hub = hub
        self.interrupt_at_s = interrupt_at_s

    def now_s(self) -> float:
        return self.hub.t_s

    def wait_until(self, t_s: float) -> float:
        if self.interrupt_at_s is not None and t_s >= self.interrupt_at_s:
            self.interrupt_at_s = None
            raise KeyboardInterrupt("stopped by SIGTERM")
        self.hub.t_s = t_s
        return t_s


def _run(hub: _Hub, clock: _Clock | None = None, **kw):
    said: list[str] = []
    ends, late = return_and_land(hub, clock or _Clock(hub), sorted(hub.states), FRAME, 5.0,
                                 said.append, **kw)
    return {e.sysid: e for e in ends}, late, said


def test_every_drone_sent_home_and_waited_for_until_landed() -> None:
    hub = _Hub({1: _state(1, 200.0), 2: _state(2, 400.0)}, {1: 30.0, 2: 60.0})
    ends, late, said = _run(hub)
    assert late is None
    assert [c[:2] for c in hub.commands] == [("rtl", 1), ("rtl", 2)]
    assert ends[1].state == ends[2].state == "landed"
    assert ends[1].t_landed_s == 30.0 and ends[2].t_landed_s == 60.0
    assert hub.t_s == 60.0  # waited exactly until the last one landed
    assert "vehicle sysid 2: landed and disarmed" in said


def test_a_drone_that_never_lands_times_out_after_its_own_limit() -> None:
    hub = _Hub({1: _state(1, 500.0, alt_m=100.0)}, {1: None})
    ends, _, said = _run(hub)
    # 1.5 x 500 m / 5 m/s + 100 m / 0.5 m/s + 120 s
    limit = 1.5 * 500 / 5 + 100 / 0.5 + 120
    assert ends[1].state == "airborne" and ends[1].t_landed_s is None
    assert hub.t_s == pytest.approx(math.ceil(limit))
    assert any("not landed within 470 s" in t for t in said), said


def test_a_drone_taken_out_of_rtl_is_sent_rtl_again() -> None:
    hub = _Hub({1: _state(1, 100.0)}, {1: None})
    clock = _Clock(hub)

    def wait_until(t_s: float) -> float:
        hub.t_s = t_s
        if t_s == 10.0:  # someone switches it to GUIDED
            hub.states[1] = dataclasses.replace(hub.states[1], custom_mode=4)
            hub.rtl_at[1] = 10.0
            hub.land_after_s[1] = 20.0
        return t_s

    clock.wait_until = wait_until  # type: ignore[method-assign]
    ends, _, _ = _run(hub, clock)
    rtls = [c[2] for c in hub.commands if c[0] == "rtl"]
    assert rtls == [0.0, 10.0] and ends[1].state == "landed"


def test_armed_on_the_ground_is_disarmed_not_sent_home() -> None:
    hub = _Hub({1: _state(1, 0.0, alt_m=0.0, landed=1), 2: _state(2, 0.0, alt_m=0.0,
                                                                     armed=False, landed=1)},
               {})
    ends, _, _ = _run(hub)
    assert [c[:2] for c in hub.commands] == [("disarm", 1)]
    assert ends[1].state == ends[2].state == "landed"
    assert ends[1].rtl == ends[2].rtl == "not_needed"


def test_a_stop_signal_a_failing_terminal_and_a_failing_send_do_not_cut_it_short() -> None:
    hub = _Hub({1: _state(1, 100.0), 2: _state(2, 100.0)}, {1: 40.0, 2: 40.0})
    hub.fail_rtl.add(2)
    clock = _Clock(hub, interrupt_at_s=5.0)

    def say(text: str) -> None:
        raise OSError("stderr is gone")

    ends, late = return_and_land(hub, clock, [1, 2], FRAME, 5.0, say)
    by = {e.sysid: e for e in ends}
    assert isinstance(late, KeyboardInterrupt)
    assert by[1].state == "landed" and by[1].t_landed_s == 40.0
    assert by[2].rtl.startswith("not confirmed (network is unreachable")
    assert len([c for c in hub.commands if c[:2] == ("rtl", 2)]) >= 2  # retried


def test_a_stalled_clock_ends_the_wait_with_the_drones_unconfirmed() -> None:
    hub = _Hub({1: _state(1, 100.0)}, {1: None})
    clock = _Clock(hub)

    def stalled(t_s: float) -> float:
        raise VehicleTimeout("vehicle time stood still")

    clock.wait_until = stalled  # type: ignore[method-assign]
    ends, _, said = _run(hub, clock)
    assert ends[1].state == "airborne"
    assert any("stops waiting" in t for t in said)


def test_staggered_altitudes_are_spaced_at_least_the_stagger() -> None:
    alts = stagger_altitudes_m([100.0, 120.0, 100.0], 30.0)
    assert alts[0] == 120.0 and all(b - a >= 30.0 for a, b in zip(alts, alts[1:], strict=False))
    hub = _Hub({1: _state(1, 100.0), 2: _state(2, 300.0)}, {1: 10.0, 2: 10.0})
    ends, _, said = _run(hub, settings=EndingSettings(stagger_m=30.0), altitude_m=[100.0, 100.0])
    first_rtl = min(i for i, c in enumerate(hub.commands) if c[0] == "rtl")
    # drone 1 is at its return altitude already; drone 2 climbs to 131 m before any RTL
    assert {c[1] for c in hub.commands[:first_rtl] if c[0] == "setpoint"} == {2}
    assert hub.states[2].relative_alt_m == 0.0 and ends[2].state == "landed"
    assert any(t.startswith("return altitudes: 1 at 100 m, 2 at 131 m") for t in said), said


# -- guided paths home (a ReturnArea) ------------------------------------------------------------


class _FlyingHub(_Hub):
    """Drones that fly toward their last guided setpoint at ``speed_mps`` (horizontally; the
    altitude is taken at once) every vehicle second, and after LAND descend and disarm
    ``land_after_s`` later; ``stuck`` drones ignore setpoints."""

    def __init__(self, states, homes_m, land_after_s=20.0, speed_mps=10.0):
        super().__init__(states, {})
        self.xy = {s: np.array(FRAME.to_local(st.lat_deg, st.lon_deg)[:2]) for s, st in
                   states.items()}
        self.target: dict[int, np.ndarray] = {}
        self.speed_mps, self.land_after = speed_mps, land_after_s
        self.land_at: dict[int, float] = {}
        self.stuck: set[int] = set()
        self.mode_lag_s = 0.0                         # heartbeats report LAND this much later
        self.trail: dict[int, list[np.ndarray]] = {s: [self.xy[s].copy()] for s in states}
        for s, h in homes_m.items():
            lat, lon, _ = FRAME.to_geodetic(h[0], h[1], 0.0)
            self.states[s] = dataclasses.replace(self.states[s], home_lat_deg=float(lat),
                                                 home_lon_deg=float(lon))

    def state(self, sysid):
        st = super().state(sysid)                    # landed after an RTL
        t0 = self.land_at.get(sysid)
        if t0 is not None and self.t_s >= t0 + self.mode_lag_s and st.custom_mode == 4:
            st = dataclasses.replace(st, custom_mode=9)  # the heartbeat catches up
            self.states[sysid] = st
        if t0 is not None and self.t_s >= t0 + self.land_after:
            st = dataclasses.replace(st, armed=False, landed_state=1, relative_alt_m=0.0)
            self.states[sysid] = st
        return st

    def send_position_target(self, sysid, lat, lon, alt, vn=0.0, ve=0.0, vd=0.0):
        super().send_position_target(sysid, lat, lon, alt)
        if sysid not in self.stuck:
            self.target[sysid] = np.array(FRAME.to_local(lat, lon)[:2])

    def land(self, sysid):
        self.commands.append(("land", sysid, self.t_s))
        if not self.mode_lag_s:
            self.states[sysid] = dataclasses.replace(self.states[sysid], custom_mode=9)
        self.land_at.setdefault(sysid, self.t_s)

    def advance(self, t_s: float) -> None:
        dt = t_s - self.t_s
        for s, tgt in self.target.items():
            st = self.states[s]
            if not st.armed or st.custom_mode != 4:
                continue
            step = tgt - self.xy[s]
            n = float(np.hypot(*step))
            self.xy[s] = tgt.copy() if n <= self.speed_mps * dt else \
                self.xy[s] + step / n * self.speed_mps * dt
            self.trail[s].append(self.xy[s].copy())
            lat, lon, _ = FRAME.to_geodetic(*self.xy[s], 0.0)
            self.states[s] = dataclasses.replace(st, lat_deg=float(lat), lon_deg=float(lon))
        self.t_s = t_s


class _FlyingClock(_Clock):
    def wait_until(self, t_s: float) -> float:
        self.hub.advance(t_s)
        return t_s


def _at(sysid: int, x_m: float, y_m: float, alt_m: float = 100.0) -> VehicleState:
    st = _state(sysid, alt_m=alt_m)
    lat, lon, _ = FRAME.to_geodetic(x_m, y_m, 0.0)
    return dataclasses.replace(st, lat_deg=float(lat), lon_deg=float(lon))


OBSTACLE = np.array([[300.0, 0.0, 80.0]])
AREA = ReturnArea(OBSTACLE, 20.0, np.array([[-3000, -3000], [3000, -3000], [3000, 3000],
                                             [-3000, 3000]], dtype=float), 30.0)


def _fly(hub: _FlyingHub, area: ReturnArea = AREA, **kw):
    said: list[str] = []
    ends, late = return_and_land(hub, _FlyingClock(hub), sorted(hub.states), FRAME, 10.0,
                                 said.append, area=area, **kw)
    return {e.sysid: e for e in ends}, late, said


def test_a_drone_flies_its_guided_path_around_the_obstacle_then_lands_over_home() -> None:
    hub = _FlyingHub({1: _at(1, 600.0, 0.0), 2: _at(2, 600.0, 300.0)},
                     {1: (0.0, 0.0), 2: (0.0, 300.0)})
    ends, late, said = _fly(hub)
    assert late is None
    assert [c[0] for c in hub.commands if c[0] in ("rtl", "land")] == ["land", "land"]
    assert all(ends[s].state == "landed" and ends[s].route == "guided" and
               ends[s].rtl == "confirmed" for s in (1, 2)), ends
    # every position drone 1 was at stays out of the obstacle with its margin (+ the extra)
    trail = np.array(hub.trail[1])
    assert np.hypot(*(trail - OBSTACLE[0, :2]).T).min() >= 80.0 + 20.0
    assert np.hypot(*trail[-1]) < 2.0                 # over home (home_tol_m)
    # drone 2's straight line was clear: one setpoint target, its home
    assert np.allclose(np.array(hub.trail[2])[:, 1], 300.0)
    assert any(t.startswith("guided paths home: 1 (") for t in said), said
    # LAND only once both were over their homes (no descent while another flies home)
    lands = [c[2] for c in hub.commands if c[0] == "land"]
    assert lands[0] == lands[1]


def test_a_home_inside_an_obstacle_falls_back_to_rtl_with_the_reason() -> None:
    hub = _FlyingHub({1: _at(1, 600.0, 0.0)}, {1: (300.0, 50.0)})
    hub.land_after_s[1] = 30.0                       # the RTL lands it
    ends, _, said = _fly(hub)
    assert [c[0] for c in hub.commands if c[0] in ("rtl", "land")][0] == "rtl"
    assert ends[1].route.startswith("rtl (no guided path home (home (300, 50) m is inside "
                                    "obstacle 0"), ends[1].route
    assert ends[1].state == "landed" and ends[1].rtl == "confirmed"
    assert any("RTL instead" in t for t in said)


def test_a_drone_that_does_not_follow_its_waypoints_gets_its_rtl_after_its_time_out() -> None:
    hub = _FlyingHub({1: _at(1, 600.0, 0.0)}, {1: (0.0, 0.0)})
    hub.stuck.add(1)
    hub.land_after_s[1] = 10.0
    ends, _, _ = _fly(hub)
    rtl = [c[2] for c in hub.commands if c[0] == "rtl"]
    assert len(rtl) == 1 and not [c for c in hub.commands if c[0] == "land"]
    # 1.5 x the path / 10 m/s + 60 s
    assert rtl[0] >= 1.5 * 600.0 / 10.0 + 60.0
    assert ends[1].route.startswith("rtl (not home by its guided path within")
    assert ends[1].state == "landed"


def test_a_drone_taken_out_of_guided_on_its_path_falls_back_to_rtl() -> None:
    hub = _FlyingHub({1: _at(1, 600.0, 0.0)}, {1: (0.0, 0.0)})
    hub.land_after_s[1] = 10.0
    real = hub.advance

    def advance(t_s: float) -> None:
        real(t_s)
        if t_s == 5.0:
            hub.states[1] = dataclasses.replace(hub.states[1], custom_mode=5)  # LOITER
    hub.advance = advance  # type: ignore[method-assign]
    ends, _, _ = _fly(hub)
    assert ends[1].route == "rtl (left GUIDED on its guided path)"
    assert [c[2] for c in hub.commands if c[0] == "rtl"][0] == 5.0


def test_homes_closer_than_the_separation_limit_land_one_at_a_time_from_the_lowest() -> None:
    hub = _FlyingHub({1: _at(1, -200.0, 0.0, alt_m=131.0), 2: _at(2, -200.0, 40.0)},
                     {1: (0.0, 0.0), 2: (0.0, 20.0)})
    ends, _, said = _fly(hub)
    lands = {c[1]: c[2] for c in hub.commands if c[0] == "land"}
    assert set(lands) == {1, 2}
    # drone 2 (100 m) first; drone 1 (131 m) only once drone 2 is down (20 s later)
    assert lands[1] - lands[2] >= 20.0
    assert any(t.startswith("homes closer than the separation limit") for t in said)
    assert ends[1].state == ends[2].state == "landed"


def test_without_guided_paths_every_drone_gets_its_rtl_as_before() -> None:
    hub = _FlyingHub({1: _at(1, 600.0, 0.0)}, {1: (0.0, 0.0)})
    hub.land_after_s[1] = 10.0
    ends, _, _ = _fly(hub, settings=EndingSettings(guided_paths=False))
    assert [c[0] for c in hub.commands] == ["rtl"]
    assert ends[1].route == "rtl"


def test_a_landing_drone_whose_heartbeat_still_says_guided_is_not_sent_rtl() -> None:
    """LAND is confirmed by its ACK; the heartbeat in LAND comes a little later (as on the real
    link): no RTL meanwhile (before the fix, one went out at once)."""
    hub = _FlyingHub({1: _at(1, 30.0, 0.0)}, {1: (0.0, 0.0)})
    hub.mode_lag_s = 2.0
    ends, _, _ = _fly(hub)
    assert [c[0] for c in hub.commands if c[0] in ("rtl", "land")] == ["land"]
    assert ends[1].route == "guided" and ends[1].state == "landed"


class _StaysArmedHub(_Hub):
    """Drones that touch down ``land_after_s`` after their RTL but stay armed on the ground
    until disarmed (as a slow auto-disarm leaves them)."""

    def state(self, sysid: int) -> VehicleState:
        st = self.states[sysid]
        t0, after = self.rtl_at.get(sysid), self.land_after_s.get(sysid)
        if t0 is not None and after is not None and self.t_s >= t0 + after \
                and st.landed_state != 1:
            st = dataclasses.replace(st, landed_state=1, relative_alt_m=0.0)
            self.states[sysid] = st
        return st


def test_a_drone_brought_down_by_its_confirmed_rtl_keeps_it_when_disarmed_on_the_ground() -> None:
    hub = _StaysArmedHub({1: _state(1, 200.0)}, {1: 30.0})
    ends, late, _ = _run(hub)
    assert late is None
    assert [c[:2] for c in hub.commands if c[0] in ("rtl", "disarm")][-1] == ("disarm", 1)
    assert ends[1].state == "landed"
    assert ends[1].rtl == "confirmed"  # the command that brought it down, not "not_needed"
