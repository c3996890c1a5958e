"""Faults in flight: the small quick mission flown over real UDP against sitl_sim with one fault
each. Every run must complete with every constraint held by the positions the drones reported;
the RMSE against the fault-free run is printed (benchmarks/bench_reliability.py records it)."""

from __future__ import annotations

import math

import pytest

from gcs_loc.mission import load_mission
from gcs_loc.service.live import NullView
from gcs_loc.service.session import sim_mission

from .flights import constraint_problems, fault_cases, small_mission

pytestmark = pytest.mark.integration

CASES = fault_cases()


@pytest.mark.parametrize("name", [n for n in CASES if n != "baseline"])
def test_mission_completes_safely_under_fault(tmp_path, name: str) -> None:
    faults, speedup = CASES[name]
    # the link faults make every wall second count: a shorter mission keeps CI fast
    short = name in ("loss_30pct_all", "latency_500ms_all")
    mission = load_mission(small_mission(tmp_path, 180.0 if short else 300.0))
    view = NullView()
    result = sim_mission(mission, tmp_path / "run", speedup=speedup, view=view, faults=faults)
    s = result.summary
    # a lost drone is a safety event (docs/contracts.md §3.7): the run completes with it
    silent = name == "one_silent_5_ticks"
    assert result.status == ("completed_with_events" if silent else "completed"), (
        s.get("error"), s["safety_events"])
    assert s["ticks"] == mission.ticks
    assert constraint_problems(s, mission.constraints) == []
    assert s["rmse_m"] is not None and math.isfinite(s["rmse_m"])
    said = "\n".join(view.messages)
    if name == "one_silent_5_ticks":
        assert s["vehicles_lost"] == 1
        assert "uav3 (sysid 3) lost" in said and "uav3 (sysid 3) regained" in said
        assert {(e["sysid"], e["kind"]) for e in s["safety_events"]} == {(3, "link_lost")}
    else:
        assert s["vehicles_lost"] == 0, said
    print(f"{name}: rmse {s['rmse_m']:.1f} m, final {s['final_error_m']:.1f} m")


def test_a_drone_that_refuses_guided_stops_the_mission_before_anything_arms(tmp_path) -> None:
    """Decision: a drone that will not enter GUIDED cannot be flown by gcs-loc, and flying the
    others would silently change the planned swarm; the pre-flight refuses, exit 3 naming it."""
    from gcs_loc.errors import CommandRejected, exit_code_for
    from gcs_loc.link.tlog import read_tlog
    from sitl_sim import FaultConfig

    mission = load_mission(small_mission(tmp_path, 120.0))
    result = sim_mission(mission, tmp_path / "run", speedup=30.0, view=NullView(),
                         faults={3: FaultConfig(refuse_modes=(4,))})
    assert result.status == "failed"
    assert isinstance(result.error, CommandRejected) and exit_code_for(result.error) == 3
    assert "3" in str(result.error), str(result.error)
    assert result.summary["ticks"] == 0
    armed = [r.msg.get_srcSystem() for r in read_tlog(tmp_path / "run" / "telemetry.tlog")
             if r.msg is not None and r.msg.get_type() == "HEARTBEAT"
             and r.msg.get_srcSystem() != 255 and r.msg.base_mode & 0x80]
    assert armed == []
