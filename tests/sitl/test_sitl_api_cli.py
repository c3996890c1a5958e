"""The in-process API (ports, clock, truth, truth CSV, config checks) and the sitl-sim CLI."""

from __future__ import annotations

import csv
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from sitl_client import MavTestClient

from sitl_sim import (
    FaultConfig,
    RfConfig,
    Scenario,
    SitlConfigError,
    SitlRuntimeError,
    SwarmConfig,
    VehicleConfig,
    start_swarm,
)
from sitl_sim.cli import main

ROOT = Path(__file__).resolve().parents[2]
SCEN = Scenario.from_dict({"emitter_start": {"x_m": 500, "y_m": 300, "speed_mps": 2.0,
                                             "heading_deg": 45},
                           "segments": [{"mode": "ct", "duration_s": 60, "turn_rate_dps": 1.0}]})


def _free_base(n: int) -> int:
    """A base port whose n ports (step 10) are free now."""
    for base in range(31000 + os.getpid() % 500 * 40, 60000, 1370):
        socks = []
        try:
            for i in range(n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + 10 * i))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free ports")


@pytest.mark.integration
def test_ports_follow_base_plus_ten_i_and_sysids():
    base = _free_base(3)
    cfg = SwarmConfig(vehicles=[VehicleConfig(sysid=i + 1) for i in range(3)], base_port=base,
                      speedup=20.0)
    with start_swarm(cfg) as sw:
        assert sw.ports == [base, base + 10, base + 20]
        for i, p in enumerate(sw.ports):
            with MavTestClient(p, target=i + 1) as c:
                assert c.wait("HEARTBEAT").get_srcSystem() == i + 1
        # a second swarm on the same ports fails with a clear error
        with pytest.raises(SitlRuntimeError, match=f"cannot listen on UDP 127.0.0.1:{base}"):
            with start_swarm(cfg):
                pass
    with start_swarm(cfg) as sw:          # the ports were released
        assert sw.ports[0] == base


@pytest.mark.integration
def test_free_ports_clock_truth_and_csv(tmp_path):
    path = tmp_path / "truth.csv"
    cfg = SwarmConfig(vehicles=[VehicleConfig(sysid=1, start_x_m=0.0),
                                VehicleConfig(sysid=2, start_x_m=50.0, start_y_m=-20.0)],
                      scenario=SCEN, rf=RfConfig(rate_hz=2.0), speedup=40.0, base_port=0,
                      truth_csv=path, seed=4)
    with start_swarm(cfg) as sw:
        assert len(set(sw.ports)) == 2 and all(p > 0 for p in sw.ports)
        with MavTestClient(sw.ports[0]) as c:
            c.wait("HEARTBEAT")
            w0, s0 = time.monotonic(), sw.sim_time_s
            rss = {m.time_boot_ms: m.value for m in c.collect("NAMED_VALUE_FLOAT", 1.0)}
            ratio = (sw.sim_time_s - s0) / (time.monotonic() - w0)
        assert 0.5 * 40.0 < ratio < 1.1 * 40.0          # never faster than asked
        assert sw.emitter_truth(12.5) == SCEN.emitter_truth(12.5)
    rows = list(csv.DictReader(path.read_text().splitlines()))
    assert rows[0].keys() >= {"t_s", "time_boot_ms", "emitter_x_m", "emitter_y_m", "mode",
                              "uav1_rss_dbm", "uav2_x_m", "uav2_y_m", "uav2_alt_m"}
    t = np.array([float(r["t_s"]) for r in rows])
    np.testing.assert_allclose(np.diff(t), 0.5, atol=1e-6)
    for r in rows[::7]:
        ex, ey = SCEN.emitter_truth(float(r["t_s"]))
        assert float(r["emitter_x_m"]) == pytest.approx(ex, abs=1e-3)
        assert float(r["emitter_y_m"]) == pytest.approx(ey, abs=1e-3)
        assert (float(r["uav2_x_m"]), float(r["uav2_y_m"])) == (50.0, -20.0)
    by_ms = {int(r["time_boot_ms"]): float(r["uav1_rss_dbm"]) for r in rows}
    common = set(rss) & set(by_ms)
    assert len(common) > 20
    assert all(abs(rss[k] - by_ms[k]) < 1e-3 for k in common)      # what was sent is the truth


@pytest.mark.parametrize("make", [
    lambda: VehicleConfig(sysid=0),
    lambda: VehicleConfig(sysid=1, max_speed_mps=float("inf")),
    lambda: VehicleConfig(sysid=1, signing_key="abcd"),
    lambda: SwarmConfig(vehicles=[VehicleConfig(sysid=1), VehicleConfig(sysid=1)]),
    lambda: SwarmConfig(vehicles=[]),
    lambda: SwarmConfig(base_port=65530, vehicles=[VehicleConfig(sysid=1), VehicleConfig(sysid=2)]),
    lambda: SwarmConfig(speedup=0.0),
    lambda: SwarmConfig(scenario={"segments": []}),
    lambda: RfConfig(rss_name="ELEVENCHARS"),
    lambda: FaultConfig(loss_pct=120.0),
    lambda: FaultConfig(silent_from_s=3.0),
    lambda: FaultConfig(silent_from_s=5.0, silent_to_s=1.0),
])
def test_bad_config_raises(make):
    with pytest.raises(SitlConfigError):
        make()


@pytest.mark.parametrize("argv, text", [
    (["--vehicles", "0"], "--vehicles"),
    (["--speedup", "-1"], "--speedup"),
    (["--signing-key", "xyz"], "signing key"),
    (["--origin", "1,2,3,4"], "--origin"),
    (["--silent", "5"], "--silent"),
    (["--scenario", "/nonexistent.yaml"], "cannot read"),
    (["--bogus"], "unrecognized"),
    (["--loss-pct", "150"], "loss_pct"),
])
def test_cli_bad_arguments_exit_2_with_one_line(argv, text, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and text in err and "Traceback" not in err


def _cli(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "sitl_sim.cli", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.integration
def test_cli_runs_for_a_sim_duration_and_stops_on_sigterm():
    p = _cli("--vehicles", "3", "--base-port", "0", "--speedup", "50", "--duration-s", "20",
             "--mission", str(ROOT / "missions" / "quick.yaml"))
    out, err = p.communicate(timeout=30)
    assert p.returncode == 0, err
    assert out.count("vehicle sysid") == 5          # the mission's five vehicles
    assert "stopped at sim time 20.0 s" in out
    p = _cli("--vehicles", "2", "--base-port", "0", "--speedup", "5")
    line = p.stdout.readline()                       # printed once the sockets are bound
    assert line.startswith("vehicle sysid 1: udp 127.0.0.1:")
    port = int(line.split(":")[2].split()[0])
    with MavTestClient(port) as c:
        assert c.wait("HEARTBEAT").get_srcSystem() == 1
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=10)
    assert p.returncode == 0 and "stopped at sim time" in out and err == ""


def test_cli_fault_flags_build_per_vehicle_faults():
    from sitl_sim.cli import build_parser, config_from_args

    a = build_parser().parse_args([
        "--vehicles", "3", "--loss-pct", "5", "--latency-s", "0.2", "--silent", "10,20",
        "--gps-glitch", "30,5,-5,3", "--rss-outliers", "0.1,15", "--fault-sysids", "2",
        "--origin", "10.5,20.25", "--seed", "9", "--signing-key", "ab" * 32])
    cfg = config_from_args(a)
    f = cfg.vehicles[1].faults
    assert (f.loss_pct, f.latency_s, f.silent_from_s, f.silent_to_s) == (5.0, 0.2, 10.0, 20.0)
    assert (f.gps_glitch_at_s, f.gps_glitch_offset_m, f.gps_glitch_duration_s) == (30.0, (5.0, -5.0), 3.0)
    assert (f.rss_outlier_fraction, f.rss_outlier_db) == (0.1, 15.0)
    assert cfg.vehicles[0].faults == FaultConfig() == cfg.vehicles[2].faults
    assert (cfg.origin_lat_deg, cfg.origin_lon_deg, cfg.origin_alt_m) == (10.5, 20.25, 0.0)
    assert cfg.seed == 9 and cfg.signing_key == bytes([0xAB]) * 32
    assert [v.sysid for v in cfg.vehicles] == [1, 2, 3]
    assert [v.start_x_m for v in cfg.vehicles] == [0.0, 10.0, 20.0]


@pytest.mark.integration
def test_udp_out_streams_without_being_asked():
    """QGroundControl style: the GCS listens, the vehicles send first."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:
        gcs.bind(("127.0.0.1", 0))
        gcs.settimeout(3.0)
        port = gcs.getsockname()[1]
        cfg = SwarmConfig(vehicles=[VehicleConfig(sysid=1), VehicleConfig(sysid=2)],
                          speedup=10.0, base_port=0, udp_out=f"127.0.0.1:{port}")
        from pymavlink.dialects.v20 import ardupilotmega as mav2

        mav = mav2.MAVLink(None)
        with start_swarm(cfg) as sw:
            seen = set()
            while len(seen) < 2:
                data, addr = gcs.recvfrom(65535)
                for m in mav.parse_buffer(data) or []:
                    if m.get_type() == "HEARTBEAT":
                        seen.add((m.get_srcSystem(), addr[1]))
            assert seen == {(1, sw.ports[0]), (2, sw.ports[1])}
    with pytest.raises(SitlConfigError, match="HOST:PORT"):
        SwarmConfig(udp_out="nowhere")
