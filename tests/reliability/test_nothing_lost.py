"""Nothing lost: a ``gcs-loc sim`` killed with SIGKILL mid-mission leaves a readable tlog, a
track.csv and summary.json that agree with the last finished tick, and a log ``gcs-loc replay``
can replay; an output folder that cannot be written is reported before anything takes off."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

from gcs_loc.cli import main
from gcs_loc.link.tlog import read_tlog

from .flights import small_mission

ROOT = Path(__file__).resolve().parents[2]
GCS_LOC = [sys.executable, "-c", "import sys; from gcs_loc.cli import main; sys.exit(main())"]


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@contextlib.contextmanager
def _gcs_loc(args: list[str], **popen: object) -> Iterator[subprocess.Popen[str]]:
    """``gcs-loc ARGS`` as a subprocess whose stderr (the live view's lines) the test reads;
    killed (its process group, with ``start_new_session``) if the test leaves it running."""
    proc = subprocess.Popen([*GCS_LOC, *args], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, **popen)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            if popen.get("start_new_session"):
                os.killpg(proc.pid, signal.SIGKILL)
            else:
                proc.kill()
            proc.wait(10)
        if proc.stderr is not None:
            proc.stderr.close()


def _read_until(proc: subprocess.Popen[str], prefix: str, said: list[str]) -> None:
    """Blocking reads of ``proc``'s stderr lines into ``said`` up to one starting with
    ``prefix`` (no polling)."""
    assert proc.stderr is not None
    for line in proc.stderr:
        said.append(line)
        if line.startswith(prefix):
            return
    raise AssertionError(f"no line starting with {prefix!r}:\n" + "".join(said))


@pytest.mark.integration
def test_kill_9_mid_mission_loses_nothing_already_finished(tmp_path: Path) -> None:
    mpath = small_mission(tmp_path, 300.0)
    out = tmp_path / "run"
    said: list[str] = []
    with _gcs_loc(["sim", str(mpath), "--out", str(out), "--speedup", "30"]) as proc:
        _read_until(proc, "tick 4/", said)
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(30) == -signal.SIGKILL, "".join(said)
    # the tlog reads up to its last complete record: at most the torn last record is bad
    recs = list(read_tlog(out / "telemetry.tlog"))
    bad = [i for i, r in enumerate(recs) if r.bad]
    assert len(recs) > 500 and bad in ([], [len(recs) - 1])
    # track.csv and summary.json agree with the last finished tick (the kill may fall between
    # the row and the summary of one tick)
    rows = _rows(out / "track.csv")
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "running"
    assert len(rows) >= 4 and s["ticks"] in (len(rows), len(rows) - 1)
    assert not (out / "summary.json.tmp").exists() or s["ticks"] >= 1
    # the killed run's log replays
    rep = tmp_path / "replay"
    assert main(["replay", str(out / "telemetry.tlog"), "--mission", str(mpath),
                 "--out", str(rep), "--quiet"]) == 0
    replayed = _rows(rep / "track.csv")
    assert len(replayed) >= len(rows) - 1
    live = {r["t_s"]: r for r in rows}
    common = [r for r in replayed if r["t_s"] in live]
    assert len(common) >= len(rows) - 1
    for r in common:
        assert r["est_x_m"] == "" or abs(float(r["est_x_m"]) - float(live[r["t_s"]]["est_x_m"])) < 1e-3


def _external_swarm_mission(tmp_path: Path, ports: list[int]) -> Path:
    path = small_mission(tmp_path, 60.0)
    d = yaml.safe_load(path.read_text())
    for v, p in zip(d["vehicles"], ports, strict=True):
        v["connection"] = f"udpout:127.0.0.1:{p}"
    path.write_text(yaml.safe_dump(d))
    return path


def _unwritable_outs(tmp_path: Path) -> list[tuple[str, Path]]:
    a_file = tmp_path / "a_file"
    a_file.write_text("not a folder")
    outs = [("a file where the folder should be", a_file / "run"),
            ("the output folder is a file", a_file),
            ("a read-only file system", Path("/proc/gcs-loc-reliability-test"))]
    if os.geteuid() != 0:  # root writes into read-only folders anyway
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        outs.append(("a read-only folder", ro / "run"))
    return outs


@pytest.mark.integration
def test_an_unwritable_out_is_reported_before_take_off(tmp_path: Path, capsys) -> None:
    from sitl_sim import SwarmConfig, VehicleConfig, start_swarm

    cfg = SwarmConfig(vehicles=[VehicleConfig(sysid=i, start_x_m=60.0 * i) for i in range(1, 6)],
                      speedup=20.0, base_port=0)
    with start_swarm(cfg) as swarm:
        mpath = _external_swarm_mission(tmp_path, list(swarm.ports))
        for what, out in _unwritable_outs(tmp_path):
            code = main(["fly", str(mpath), "--out", str(out), "--quiet", "--yes"])
            err = capsys.readouterr().err.strip()
            assert code in (1, 2), what
            assert err and len(err.splitlines()) == 1 and "Traceback" not in err, (what, err)
            assert str(out) in err or "output" in err, (what, err)
            # no drone armed, none even spoken to
            for i in range(5):
                assert not swarm.vehicle(i).armed
                assert swarm.counters(i)["rx_packets"] == 0, (what, swarm.counters(i))


@pytest.mark.parametrize("cmd", [pytest.param("sim", marks=pytest.mark.integration), "replay"])
def test_sim_and_replay_refuse_an_unwritable_out_in_one_sentence(tmp_path, capsys, cmd) -> None:
    mpath = small_mission(tmp_path, 60.0)
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    arg = str(mpath) if cmd == "sim" else str(ROOT / "missing.tlog")
    if cmd == "replay":
        log = tmp_path / "x.tlog"
        from gcs_loc.link.tlog import TlogWriter

        from .frames import good_frames
        w = TlogWriter(log)
        for i, f in enumerate(good_frames([1]) * 10):
            w.write(f, 1.7e9 + i, 0)
        w.close()
        arg = str(log)
    code = main([cmd, arg, "--out", str(a_file / "run"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code in (1, 2) and len(err.splitlines()) == 1 and "Traceback" not in err, err


@pytest.mark.integration
def test_ctrl_c_at_a_terminal_returns_every_drone_and_exits_130(tmp_path: Path) -> None:
    """Ctrl-C reaches the terminal's whole process group: gcs-loc *and* the swarm process it
    started. The swarm must survive it (it ignores SIGINT) so that gcs-loc can command and
    confirm RTL for every drone; the summary says ``aborted``; the exit code is 130."""
    mpath = small_mission(tmp_path, 600.0)
    out = tmp_path / "run"
    said: list[str] = []
    with _gcs_loc(["sim", str(mpath), "--out", str(out), "--speedup", "30"],
                  start_new_session=True) as proc:  # its own group, as a terminal
        _read_until(proc, "tick 2/", said)
        os.killpg(proc.pid, signal.SIGINT)  # what the terminal does on Ctrl-C
        said.extend(proc.stderr)
        assert proc.wait(60) == 130, "".join(said)
    text = "".join(said)
    n = len(yaml.safe_load(mpath.read_text())["vehicles"])
    # sent home: the guided path then LAND over home, or the RTL (docs/contracts.md §3.6)
    assert all(f"vehicle sysid {i}: RTL confirmed" in text
               or f"vehicle sysid {i}: over home, LAND confirmed" in text
               for i in range(1, n + 1)), text
    assert json.loads((out / "summary.json").read_text())["status"] == "aborted"


@pytest.mark.integration
@pytest.mark.parametrize(("sig", "twice"), [(signal.SIGTERM, False), (signal.SIGHUP, False),
                                           (signal.SIGTERM, True)],
                         ids=["SIGTERM", "SIGHUP", "SIGTERM-during-the-return"])
def test_a_stop_signal_sends_every_drone_home_as_ctrl_c_does(tmp_path: Path, sig, twice) -> None:
    """SIGTERM (systemd, docker, ``timeout``) and SIGHUP (a closed terminal) to ``gcs-loc fly``
    mid-mission: exit 128 + signal, summary ``aborted``, and — judged by the vehicles' own
    state after gcs-loc has exited — every drone left in RTL, then landed and disarmed. A
    second signal while the drones are being sent home does not cut that short."""
    from sitl_sim import SwarmConfig, VehicleConfig, start_swarm

    cfg = SwarmConfig(vehicles=[VehicleConfig(sysid=i, start_x_m=60.0 * i) for i in range(1, 6)],
                      speedup=20.0, base_port=0)
    with start_swarm(cfg) as swarm:
        mpath = _external_swarm_mission(tmp_path, list(swarm.ports))
        out = tmp_path / "run"
        said: list[str] = []
        with _gcs_loc(["fly", str(mpath), "--out", str(out), "--yes"]) as proc:
            _read_until(proc, "tick 1/", said)
            assert any(swarm.vehicle(i).armed for i in range(5)), "".join(said)
            proc.send_signal(sig)  # to gcs-loc alone, as docker stop and timeout do
            if twice:
                _read_until(proc, "· stopped by", said)  # the return has begun
                proc.send_signal(sig)
            said.extend(proc.stderr)
            assert proc.wait(60) == 128 + sig, "".join(said)
        # the moment gcs-loc has exited, by the vehicles' own state: every drone down, disarmed
        snaps = [swarm.vehicle(i) for i in range(5)]
        assert not any(s.armed for s in snaps), snaps
        assert all(s.pos_m[2] < 0.2 for s in snaps), snaps
        summary = json.loads((out / "summary.json").read_text())
        assert summary["status"] == "aborted" and summary["vehicles_landed"] == 5, summary
