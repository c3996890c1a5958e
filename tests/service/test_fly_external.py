"""``gcs-loc fly`` against an externally started ``sitl-sim`` process, and against nobody."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from gcs_loc.cli import main
from gcs_loc.errors import VehicleTimeout
from gcs_loc.mission import load_mission
from gcs_loc.service.preflight import PreflightSettings
from gcs_loc.service.runner import RunnerSettings
from gcs_loc.service.session import fly_mission

ROOT = Path(__file__).resolve().parents[2]


def _mission(tmp_path: Path, n: int, duration_s: float, name: str = "mission.yaml") -> dict:
    d = yaml.safe_load((ROOT / "missions" / "quick.yaml").read_text())
    d["vehicles"] = d["vehicles"][:n]
    d["duration_s"] = duration_s
    d["planner"].update(particles=12, iterations=10, groups=2, samples=16)
    (tmp_path / name).write_text(yaml.safe_dump(d))
    return d


@pytest.mark.integration
def test_fly_against_an_externally_started_sitl_sim(tmp_path) -> None:
    d = _mission(tmp_path, 3, 90.0)
    err_log = open(tmp_path / "sitl-sim.err", "w")  # noqa: SIM115 - closed below
    sim = subprocess.Popen(
        [sys.executable, "-c", "import sys; from sitl_sim.cli import main; sys.exit(main())",
         "--mission", str(tmp_path / "mission.yaml"), "--base-port", "0", "--speedup", "60"],
        stdout=subprocess.PIPE, stderr=err_log, text=True,
    )
    try:
        ports: dict[int, int] = {}
        for line in sim.stdout:  # type: ignore[union-attr]
            m = re.match(r"vehicle sysid (\d+): udp [\d.]+:(\d+)", line)
            if m:
                ports[int(m.group(1))] = int(m.group(2))
            if line.startswith("sitl-sim:"):
                break
        assert sorted(ports) == [1, 2, 3], (tmp_path / "sitl-sim.err").read_text()
        for v in d["vehicles"]:
            v["connection"] = f"udpout:127.0.0.1:{ports[v['sysid']]}"
        (tmp_path / "fly.yaml").write_text(yaml.safe_dump(d))
        out = tmp_path / "out"
        assert main(["fly", str(tmp_path / "fly.yaml"), "--out", str(out), "--quiet", "--yes"]) == 0
    finally:
        sim.send_signal(signal.SIGINT)
        try:
            sim.wait(timeout=10)
        except subprocess.TimeoutExpired:
            sim.kill()
            sim.wait()
        sim.stdout.close()  # type: ignore[union-attr]
        err_log.close()
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed" and s["ticks"] == 3 and s["vehicles"] == 3
    assert s["rmse_m"] is None  # fly knows no truth
    assert s["final_estimate"]["x_m"] is not None
    lines = (out / "track.csv").read_text().splitlines()
    assert len(lines) == 4
    first = dict(zip(lines[0].split(","), lines[1].split(","), strict=True))
    assert first["true_x_m"] == "" and first["est_x_m"] != ""
    assert (out / "telemetry.tlog").stat().st_size > 10_000


@pytest.mark.integration
def test_fly_without_drones_fails_naming_the_silent_ones(tmp_path) -> None:
    _mission(tmp_path, 2, 60.0)
    mission = load_mission(tmp_path / "mission.yaml")
    # nobody listens on these ports
    vehicles = [v.model_copy(update={"connection": f"udpout:127.0.0.1:{9 + i}"})
                for i, v in enumerate(mission.vehicles)]
    mission = mission.model_copy(update={"vehicles": vehicles})
    settings = RunnerSettings(preflight=PreflightSettings(ready_timeout_s=1.5))
    result = fly_mission(mission, tmp_path / "out", settings=settings)
    assert result.status == "failed"
    assert isinstance(result.error, VehicleTimeout)
    assert "1" in str(result.error) and "2" in str(result.error)
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["status"] == "failed" and s["error"] == str(result.error)
    assert VehicleTimeout("x").exit_code == 3


@pytest.mark.parametrize("argv", [["fly", "nope.yaml"], ["sim", "nope.yaml", "--quiet"]])
def test_a_missing_mission_is_bad_input(argv, capsys) -> None:
    assert main(argv) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
