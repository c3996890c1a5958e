"""End to end over real UDP MAVLink against sitl_sim: sim, a silent drone, replay of the log."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from gcs_loc.cli import main
from gcs_loc.link.tlog import read_tlog
from gcs_loc.mission import load_mission
from gcs_loc.service.live import NullView
from gcs_loc.service.session import sim_mission

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]


def short_mission(tmp_path: Path, duration_s: float, particles: int = 16, iterations: int = 12,
                  **over) -> Path:
    """missions/quick.yaml with fewer ticks and a smaller planner budget (fast tests)."""
    d = yaml.safe_load((ROOT / "missions" / "quick.yaml").read_text())
    d["duration_s"] = duration_s
    d["planner"].update(particles=particles, iterations=iterations, groups=2, samples=16)
    for k, v in over.items():
        d[k] = v
    path = tmp_path / "mission.yaml"
    path.write_text(yaml.safe_dump(d))
    return path


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _f(v: str) -> float:
    return float(v) if v != "" else math.nan


def test_sim_quick_mission_completes_safely_and_replay_reproduces_it(tmp_path) -> None:
    mpath = short_mission(tmp_path, 300.0, particles=24, iterations=30)
    out = tmp_path / "run"
    code = main(["sim", str(mpath), "--out", str(out), "--quiet", "--speedup", "60"])
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    mission = load_mission(mpath)
    c = mission.constraints
    assert s["status"] == "completed" and "error" not in s
    assert s["ticks"] == mission.ticks == 10
    assert s["vehicles"] == 5 and s["vehicles_lost"] == 0
    # every constraint held by the positions the drones reported
    assert s["min_separation_m"] >= c.min_separation_m
    assert 0.0 < s["max_speed_mps"] <= c.vmax_mps * 1.05
    assert s["obstacle_violations"] == 0 and s["geofence_violations"] == 0
    assert s["comm_connected_fraction"] == 1.0
    assert s["messages_rx"] > 1000 and s["messages_bad"] == 0
    assert s["origin"] == {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 488.0}
    rows = _rows(out / "track.csv")
    assert len(rows) == 10
    err = np.array([_f(r["err_m"]) for r in rows])
    assert np.all(np.isfinite(err))
    # the error falls over the mission: the last ticks beat the first ones
    assert np.mean(err[-3:]) < np.mean(err[:3])
    assert s["final_error_m"] == pytest.approx(float(np.mean(err[-10:])), rel=1e-6)
    # the drones moved: the plan is flown, not just computed
    moved = [np.hypot(_f(rows[-1][f"uav{i}_x_m"]) - _f(rows[0][f"uav{i}_x_m"]),
                      _f(rows[-1][f"uav{i}_y_m"]) - _f(rows[0][f"uav{i}_y_m"]))
             for i in range(1, 6)]
    assert max(moved) > 50.0
    assert (out / "report.png").stat().st_size > 10_000
    # the tlog holds what was said and heard, with timestamps in order of the run
    kinds = {}
    speed_caps, speed_acks = set(), set()
    for rec in read_tlog(out / "telemetry.tlog"):
        if rec.msg is not None:
            kinds[rec.msg.get_type()] = kinds.get(rec.msg.get_type(), 0) + 1
            if rec.msg.get_type() == "COMMAND_LONG" and rec.msg.command == 178:  # DO_CHANGE_SPEED
                assert rec.msg.param2 == pytest.approx(c.vmax_mps)
                speed_caps.add(rec.msg.target_system)
            elif rec.msg.get_type() == "COMMAND_ACK" and rec.msg.command == 178:
                assert rec.msg.result == 0
                speed_acks.add(rec.msg.get_srcSystem())
    # the pre-flight capped every autopilot at the mission's vmax, and each accepted
    assert speed_caps == speed_acks == {v.sysid for v in mission.vehicles}
    assert kinds["SET_POSITION_TARGET_GLOBAL_INT"] > 100
    assert kinds["NAMED_VALUE_FLOAT"] > 100 and kinds["COMMAND_ACK"] >= 20

    # replaying the log with the mission reproduces the live estimates tick for tick
    rep = tmp_path / "replay"
    assert main(["replay", str(out / "telemetry.tlog"), "--mission", str(mpath),
                 "--out", str(rep), "--quiet"]) == 0
    replayed = {r["t_s"]: r for r in _rows(rep / "track.csv")}
    same = 0
    for r in rows:
        q = replayed[r["t_s"]]
        d = math.hypot(_f(r["est_x_m"]) - _f(q["est_x_m"]), _f(r["est_y_m"]) - _f(q["est_y_m"]))
        same += d < 1e-3
    assert same == len(rows)


def test_a_drone_silent_in_flight_leaves_the_plan_and_rejoins(tmp_path) -> None:
    from sitl_sim import FaultConfig

    mission = load_mission(short_mission(tmp_path, 300.0))
    view = NullView()
    # at 30x, 150 s of sim time are 5 s of wall time: longer than the 3 s after which the
    # hub calls a drone lost
    faults = {3: FaultConfig(silent_from_s=150.0, silent_to_s=300.0)}
    result = sim_mission(mission, tmp_path / "run", speedup=30.0, view=view, faults=faults)
    s = result.summary
    # the loss is a safety event (docs/contracts.md §3.6): completed, with it
    assert result.status == "completed_with_events", s.get("error")
    assert [(e["sysid"], e["kind"]) for e in s["safety_events"]] == [(3, "link_lost")]
    assert s["vehicles_lost"] == 1
    said = "\n".join(view.messages)
    assert "uav3 (sysid 3) lost" in said and "uav3 (sysid 3) regained" in said
    rows = _rows(tmp_path / "run" / "track.csv")
    assert len(rows) == mission.ticks
    # planning went on while it was away (plans made on ticks inside the silent window)
    silent = [r for r in rows if 160.0 <= float(r["t_s"]) <= 290.0]
    assert silent and any(r["plan_ms"] != "" for r in silent)
    assert s["min_separation_m"] >= mission.constraints.min_separation_m
    assert s["obstacle_violations"] == 0 and s["geofence_violations"] == 0
    assert s["max_speed_mps"] <= mission.constraints.vmax_mps * 1.05
