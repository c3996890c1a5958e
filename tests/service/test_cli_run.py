"""Issue 17, items 3-4: outputs never overwrite a run, and the command line an operator of
MAVProxy or QGroundControl expects (``--version``, connection overrides, a connection wait that
says what it waits for, mode names, ``--quiet`` that still gives the answer)."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from gcs_loc.cli import main
from gcs_loc.errors import InputError
from gcs_loc.experiments.definitions import EXPERIMENTS
from gcs_loc.link.hub import copter_mode_name
from gcs_loc.service.outputs import RUN_FILES, claim_out_dir

ROOT = Path(__file__).resolve().parents[2]
QUICK = ROOT / "missions" / "quick.yaml"


def test_an_out_folder_holding_a_run_is_refused_and_left_alone(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "telemetry.tlog").write_bytes(b"a real flight")
    (out / "notes.txt").write_text("mine")
    for argv in (["fly", str(QUICK), "--yes"], ["sim", str(QUICK), "--quiet"]):
        assert main([*argv, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"gcs-loc: error: --out {out} already holds a run (telemetry.tlog); give "
                       "--overwrite to replace it, or choose another folder"]
    assert (out / "telemetry.tlog").read_bytes() == b"a real flight"
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "telemetry.tlog"]


def test_claim_out_dir_rules(tmp_path):
    out = tmp_path / "x"
    assert claim_out_dir(out, "m") == out and out.is_dir()  # new
    assert claim_out_dir(out, "m") == out  # exists, holds no run: reused
    for name in RUN_FILES:
        (out / name).write_text("")
        with pytest.raises(InputError, match=name):
            claim_out_dir(out, "m")
        assert claim_out_dir(out, "m", overwrite=True) == out
        (out / name).unlink()
    (tmp_path / "file").write_text("")
    with pytest.raises(InputError, match="not a folder"):
        claim_out_dir(tmp_path / "file", "m", overwrite=True)


def test_default_folders_stay_unique_within_one_second(tmp_path):
    made = [claim_out_dir(None, "quick", root=tmp_path / "runs") for _ in range(5)]
    assert len(set(made)) == 5 and all(p.is_dir() for p in made)
    assert made[1].name == made[0].name + "-2" or made[1].name.startswith("quick-")


def test_version(capsys):
    assert main(["--version"]) == 0
    out = capsys.readouterr().out.strip()
    assert out.startswith("gcs-loc ") and out != "gcs-loc "


def test_experiment_help_lists_the_experiments(capsys):
    assert main(["experiment", "--help"]) == 0
    text = capsys.readouterr().out
    assert EXPERIMENTS and all(name in text for name in EXPERIMENTS)


@pytest.mark.parametrize("arg,words", [
    ("2", "expected SYSID=CONNECTION"), ("x=udp:1.2.3.4:5", "expected SYSID=CONNECTION"),
    ("255=udp:1.2.3.4:5", "sysid must be in 1..254"), ("3=", "expected SYSID=CONNECTION"),
])
def test_bad_connection_arguments_are_one_sentence(capsys, arg, words):
    assert main(["fly", str(QUICK), "--connection", arg]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0]


def test_override_to_a_bad_port_is_refused_like_the_file(capsys, tmp_path):
    assert main(["fly", str(QUICK), "--base-port", "65530", "--out", str(tmp_path / "o")]) == 2
    assert "not in 1..65535" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
    # validate checks the same overrides, and lists every problem
    assert main(["validate", str(QUICK), "--base-port", "65530", "--connection",
                 "9=udp:1.2.3.4:5"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert f"{QUICK}: vehicles[1].connection: port 65540 of 'udpout:127.0.0.1:65540' is not in " \
           "1..65535" in err
    assert f"{QUICK}: --connection 9=udp:1.2.3.4:5: no vehicle has sysid 9" in err
    assert main(["validate", str(QUICK), "--base-port", "14550"]) == 0


def test_mode_names():
    assert copter_mode_name(4) == "GUIDED (4)"
    assert copter_mode_name(6) == "RTL (6)"
    assert copter_mode_name(0) == "STABILIZE (0)"
    assert copter_mode_name(99) == "mode 99"
    assert copter_mode_name(-1).startswith("unknown")


def _silent_base_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1]) % 50000 + 10000


@pytest.mark.integration
def test_waiting_for_dead_ports_says_which_and_fails_once_naming_them(tmp_path):
    d = yaml.safe_load(QUICK.read_text())
    d["vehicles"] = d["vehicles"][:2]
    mission = tmp_path / "m.yaml"
    mission.write_text(yaml.safe_dump(d))
    port = _silent_base_port()
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-c", "import sys; from gcs_loc.cli import main; sys.exit(main())",
         "fly", str(mission), "--yes", "--base-port", str(port), "--connect-timeout", "6",
         "--out", str(out)],
        capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 3, proc.stderr
    conns = [f"udpout:127.0.0.1:{port}", f"udpout:127.0.0.1:{port + 10}"]
    # the progress (the live view, on stderr, wrapped by rich): which drones, on which
    # connection, for how long
    said = " ".join(ln for ln in proc.stderr.splitlines() if not ln.startswith("gcs-loc: "))
    said = " ".join(said.split())
    assert f"connecting to 2 drone(s): sysid 1 on {conns[0]}, sysid 2 on {conns[1]}" in said
    assert (f"waiting 5 s of 6 s for sysid 1 on {conns[0]} (nothing heard), sysid 2 on "
            f"{conns[1]} (nothing heard)") in said, said
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("gcs-loc: error:")]
    assert errors == [f"gcs-loc: error: no heartbeat and position within 6 s from sysid 1 on "
                      f"{conns[0]} (nothing heard), sysid 2 on {conns[1]} (nothing heard)"]
    assert proc.stderr.count("no heartbeat and position") == 1
    assert proc.stdout.count("no heartbeat and position") == 0  # printed once, on stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and "sysid 2 on" in s["error"]
    # the end of the run still names the folder and the (missing) answer
    assert f"outputs in {out}" in proc.stdout and "no emitter fix" in proc.stdout


def test_planner_sentences_name_drones_by_id_and_sysid():
    import numpy as np

    from gcs_loc.mission import load_mission
    from gcs_loc.planning import check_positions
    from gcs_loc.planning.constraints import ConstraintArrays
    from gcs_loc.service.runner import name_drones

    m = load_mission(QUICK)
    m = m.model_copy(update={"vehicles": [v.model_copy(update={"sysid": v.sysid + 10})
                                          for v in m.vehicles]})
    # a real sentence of the guard: the second drone (index 1) leaves the geofence
    prev = np.array([[v.start_x_m, v.start_y_m] for v in m.vehicles])
    nxt = prev.copy()
    nxt[1] = (9000.0, 0.0)
    reasons = check_positions(prev, nxt, ConstraintArrays.from_mission(m.constraints),
                              np.ones(len(prev), bool))
    assert reasons and any("drone 1" in r for r in reasons)
    named = [name_drones(r, m.vehicles) for r in reasons]
    assert any("uav2 (sysid 12)" in r for r in named), named
    assert not any("drone 1" in r for r in named)
    assert name_drones("drone 99 and drones", m.vehicles) == "drone 99 and drones"


@pytest.mark.integration
def test_quiet_sim_prints_the_answer_and_the_folder_and_a_rerun_is_refused(tmp_path):
    d = yaml.safe_load(QUICK.read_text())
    d["duration_s"] = 60.0
    d["planner"].update(particles=12, iterations=10, groups=2, samples=16)
    mission = tmp_path / "m.yaml"
    mission.write_text(yaml.safe_dump(d))
    out = tmp_path / "out"
    argv = [sys.executable, "-c", "import sys; from gcs_loc.cli import main; sys.exit(main())",
            "sim", str(mission), "--out", str(out), "--quiet"]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    s = json.loads((out / "summary.json").read_text())
    fin = s["final_estimate"]
    assert fin["lat_deg"] is not None
    ell = fin["ellipse95"]
    assert proc.stdout.splitlines() == [
        f"quick: completed after {s['ticks']} ticks; emitter at {fin['lat_deg']:.6f}, "
        f"{fin['lon_deg']:.6f} (local {fin['x_m']:.0f}, {fin['y_m']:.0f} m), 95 % ellipse "
        f"{ell['semi_major_m']:.0f} × {ell['semi_minor_m']:.0f} m (major axis "
        f"{ell['orientation_deg']:.0f}° from east); outputs in {out}"]
    before = (out / "telemetry.tlog").read_bytes()
    again = subprocess.run(argv, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert again.returncode == 2
    assert "already holds a run" in again.stderr and "--overwrite" in again.stderr
    assert (out / "telemetry.tlog").read_bytes() == before
