"""Pre-flight refusals (issue 16): a drone without a 3D fix, with a bad EKF, a low battery, no
home, outside the geofence or far from its start makes ``gcs-loc fly`` refuse to arm with one
sentence naming the drone and the check, exit 3 — and, by the vehicles' own state, nothing was
armed. ``fly`` asks the operator before arming unless ``--yes``; with stdin not a terminal it
refuses (exit 2) before sending anything."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml

from gcs_loc.cli import main
from gcs_loc.errors import PreflightRefused
from gcs_loc.mission import load_mission
from gcs_loc.service.runner import RunnerSettings
from gcs_loc.service.session import fly_mission

from .flights import small_mission

pytestmark = pytest.mark.integration


def _swarm_cfg(**per_vehicle: dict[str, Any]) -> Any:
    from sitl_sim import SwarmConfig, VehicleConfig

    vs = []
    for i in range(1, 6):
        kw: dict[str, Any] = {"start_x_m": 60.0 * i}
        kw.update(per_vehicle.get(f"v{i}", {}))
        vs.append(VehicleConfig(sysid=i, **kw))
    return SwarmConfig(vehicles=vs, speedup=20.0, base_port=0)


def _mission_for(tmp_path: Path, ports: list[int], **over: Any) -> Path:
    path = small_mission(tmp_path, 60.0)
    d = yaml.safe_load(path.read_text())
    for v, p in zip(d["vehicles"], ports, strict=True):
        v["connection"] = f"udpout:127.0.0.1:{p}"
    for key, value in over.items():
        section, _, name = key.partition(".")
        d.setdefault(section, {})[name] = value
    path.write_text(yaml.safe_dump(d))
    return path


def _faults(**kw: Any) -> Any:
    from sitl_sim import FaultConfig

    return FaultConfig(**kw)


# case -> (per-vehicle swarm settings, mission overrides, words the sentence must hold)
CASES = {
    "no-3d-fix": ({"v3": {"faults": _faults(gps_fix_type=2)}}, {},
                  ["vehicle 3 (uav3)", "GPS fix type 2", "home not set"]),
    "ekf-bad": ({"v2": {"faults": _faults(ekf_unhealthy=True)}}, {},
                ["vehicle 2 (uav2)", "EKF not healthy"]),
    "low-battery": ({"v4": {"battery_start_pct": 30.0}}, {"safety.min_battery_pct": 60},
                    ["vehicle 4 (uav4)", "battery 30 %", "needs 60 %"]),
    "far-from-start": ({"v5": {"start_x_m": 5000.0}}, {},
                       ["vehicle 5 (uav5)", "from its start", "max_start_distance_m"]),
    "outside-geofence": ({}, {"constraints.geofence": [[-500, -500], [250, -500], [250, 500],
                                                       [-500, 500]],
                              # the simulated emitter inside the fence too (validate's rule)
                              "scenario.emitter_start": {"x_m": 0.0, "y_m": 200.0,
                                                         "speed_mps": 1.0}},
                         ["vehicle 5 (uav5)", "outside the geofence"]),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_failed_check_refuses_to_arm_naming_the_drone(tmp_path: Path, capsys, case) -> None:
    from sitl_sim import start_swarm

    swarm_over, mission_over, words = CASES[case]
    with start_swarm(_swarm_cfg(**swarm_over)) as swarm:
        mpath = _mission_for(tmp_path, list(swarm.ports), **mission_over)
        code = main(["fly", str(mpath), "--out", str(tmp_path / "run"), "--quiet", "--yes"])
        err = capsys.readouterr().err.strip()
        assert code == 3, err
        assert len(err.splitlines()) == 1 and err.startswith("gcs-loc: error: pre-flight"), err
        for w in words:
            assert w in err, (w, err)
        others = [f"vehicle {i} " for i in range(1, 6) if f"vehicle {i} " not in words[0]]
        assert not any(o in err for o in others), err  # only the failing drone is named
        # by the vehicles' own state: none armed, none left the ground
        for i in range(5):
            v = swarm.vehicle(i)
            assert not v.armed and v.pos_m[2] < 0.01, (i, v)


def test_fly_without_yes_and_without_a_terminal_refuses_before_sending(tmp_path: Path,
                                                                       capsys) -> None:
    from sitl_sim import start_swarm

    with start_swarm(_swarm_cfg()) as swarm:
        mpath = _mission_for(tmp_path, list(swarm.ports))
        code = main(["fly", str(mpath), "--out", str(tmp_path / "run"), "--quiet"])
        err = capsys.readouterr().err.strip()
        assert code == 2 and "--yes" in err and len(err.splitlines()) == 1, err
        assert all(swarm.counters(i)["rx_packets"] == 0 for i in range(5))


def test_the_operator_sees_the_plan_and_a_no_arms_nothing(tmp_path: Path) -> None:
    from sitl_sim import start_swarm

    asked: list[str] = []

    def no(plan: str) -> bool:
        asked.append(plan)
        return False

    with start_swarm(_swarm_cfg()) as swarm:
        mission = load_mission(_mission_for(tmp_path, list(swarm.ports)))
        result = fly_mission(mission, tmp_path / "run", confirm=no,
                             settings=RunnerSettings(solver_process=False))
        assert result.status == "failed" and isinstance(result.error, PreflightRefused)
        assert "did not confirm" in str(result.error)
        assert len(asked) == 1
        plan = asked[0]
        assert "5 drone(s)" in plan and "sysids 1, 2, 3, 4, 5" in plan, plan
        # the farthest drone is uav5: spawned at (300, 0), its start is (0, -60)
        assert "up to 306 m to its start" in plan, plan
        assert "climbs to 100 m" in plan and "60 s at up to 8 m/s" in plan, plan
        for i in range(5):
            assert not swarm.vehicle(i).armed


@pytest.mark.parametrize("answer", ["n", ""], ids=["no", "just-enter"])
def test_fly_at_a_terminal_asks_and_anything_but_yes_arms_nothing(tmp_path: Path,
                                                                  answer: str) -> None:
    """``gcs-loc fly`` with its stdin a terminal (a pty): the plan and the question come on
    stderr after the checks; the answer ``n`` (or just Enter) stops it, exit 3, nothing armed."""
    import os
    import pty
    import subprocess
    import sys

    from sitl_sim import start_swarm

    root = Path(__file__).resolve().parents[2]
    with start_swarm(_swarm_cfg()) as swarm:
        mpath = _mission_for(tmp_path, list(swarm.ports))
        master, slave = pty.openpty()
        proc = subprocess.Popen(
            [sys.executable, "-c", "import sys; from gcs_loc.cli import main; sys.exit(main())",
             "fly", str(mpath), "--out", str(tmp_path / "run"), "--quiet"],
            cwd=root, stdin=slave, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        os.close(slave)
        try:
            said = []
            assert proc.stderr is not None
            for line in proc.stderr:
                said.append(line)
                if line.startswith("Arm and fly?"):
                    break
            assert any("about to arm 5 drone(s)" in t for t in said), said
            assert not any(swarm.vehicle(i).armed for i in range(5))
            os.write(master, (answer + "\n").encode())
            said.extend(proc.stderr)
            assert proc.wait(30) == 3, said
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)
            if proc.stderr is not None:
                proc.stderr.close()
            os.close(master)
        assert "did not confirm" in said[-1], said
        assert not any(swarm.vehicle(i).armed for i in range(5))
