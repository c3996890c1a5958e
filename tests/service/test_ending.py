"""Unit tests of the return-and-land sequence's rules (``gcs_loc.guidance.ending``) over one seam:
a scripted hub and clock (the SITL integration tests in ``tests/reliability/test_return_and_land
.py`` judge the real thing by the vehicles' truth)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from gcs_loc.errors import VehicleTimeout
from gcs_loc.geo import LocalFrame
from gcs_loc.guidance.ending import (
    EndingSettings,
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
