"""LinkHub against the project's SITL swarm (sitl_sim) over real UDP on loopback."""

from __future__ import annotations

import pytest
from pymavlink import mavutil

from gcs_loc.link import LinkHub, VehicleSpec
from gcs_loc.link.tlog import read_tlog

sitl_sim = pytest.importorskip("sitl_sim")
pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]
KEY = bytes(range(100, 132))


def _specs(swarm) -> list[VehicleSpec]:
    return [VehicleSpec(s, f"udpout:127.0.0.1:{p}") for s, p in zip(swarm.sysids, swarm.ports, strict=True)]


def test_signed_preflight_setpoint_and_tlog_against_sitl(tmp_path):
    cfg = sitl_sim.SwarmConfig(
        vehicles=[sitl_sim.VehicleConfig(sysid=1), sitl_sim.VehicleConfig(sysid=2, start_x_m=10.0)],
        speedup=20.0,
        seed=1,
        base_port=0,
        signing_key=KEY,
    )
    tlog = tmp_path / "telemetry.tlog"
    with sitl_sim.start_swarm(cfg) as swarm, LinkHub(
        _specs(swarm), tlog_path=tlog, signing_key=KEY
    ) as hub:
        hub.wait_ready(10.0)
        for s in hub.sysids:
            hub.set_mode(s, 4)
            hub.arm(s)
            hub.takeoff(s, 10.0)
        states = {
            s: hub.wait_state(s, lambda st: st.relative_alt_m >= 9.0, 20.0, "climb to 9 m")
            for s in hub.sysids
        }
        st = states[2]
        lat, lon = st.lat_deg + 1e-4, st.lon_deg
        hub.send_position_target(2, lat, lon, 10.0, 1.0, 0.0, 0.0)
        assert hub.wait_echo(2, lat, lon, 10.0, 5.0)
        t_boot = hub.state(1).time_boot_ms / 1000.0
        hub.drain_rss()
        hub.wait_vehicle_time(t_boot + 4.0, 10.0)
        rss = hub.drain_rss()
        counters = hub.counters
    assert all(s.armed and s.custom_mode == 4 for s in states.values())
    assert {r.sysid for r in rss} == {1, 2}
    assert all(-150.0 < r.rss_dbm < 30.0 for r in rss)
    assert counters["messages_bad"] == 0 and counters["messages_foreign"] == 0
    assert counters["command_resends"] == 0
    recs = list(read_tlog(tlog))
    assert not any(r.bad for r in recs)
    ours = [r.raw for r in recs if r.msg.get_srcSystem() == 255]
    assert ours and all(b[0] == 0xFD and b[2] & 1 for b in ours)  # MAVLink 2, signed
    mlog = mavutil.mavlink_connection(str(tlog))
    n = 0
    while mlog.recv_match() is not None:
        n += 1
    mlog.close()
    assert n == len(recs)


def test_sitl_vehicle_going_silent_is_lost_then_regained():
    faults = sitl_sim.FaultConfig(silent_from_s=6.0, silent_to_s=26.0)  # 1 s wall at speedup 20
    cfg = sitl_sim.SwarmConfig(
        vehicles=[sitl_sim.VehicleConfig(sysid=1), sitl_sim.VehicleConfig(sysid=2, faults=faults)],
        speedup=20.0,
        seed=2,
        base_port=0,
    )
    with sitl_sim.start_swarm(cfg) as swarm, LinkHub(_specs(swarm), lost_after_s=0.4) as hub:
        hub.wait_ready(10.0)
        hub.wait_state(2, lambda st: st.lost, 10.0, "go silent")
        assert not hub.state(1).lost
        hub.wait_state(2, lambda st: not st.lost, 10.0, "come back")
        events = [(e.sysid, e.kind) for e in hub.drain_events()]
    assert events == [(2, "lost"), (2, "regained")]


def test_commands_get_through_a_lossy_sitl_link_by_resending():
    faults = sitl_sim.FaultConfig(loss_pct=35.0)
    cfg = sitl_sim.SwarmConfig(
        vehicles=[sitl_sim.VehicleConfig(sysid=1, faults=faults)], speedup=20.0, seed=5, base_port=0
    )
    with sitl_sim.start_swarm(cfg) as swarm, LinkHub(
        _specs(swarm), command_resend_s=0.15, command_tries=30
    ) as hub:
        hub.wait_ready(10.0)
        for _ in range(3):
            hub.set_mode(1, 4)
            hub.set_mode(1, 5)
        hub.set_mode(1, 4)
        hub.arm(1)
        counters = hub.counters
        st = hub.wait_state(1, lambda s: s.armed, 5.0, "report armed")
    assert st.custom_mode == 4
    assert counters["commands_sent"] >= 8
    assert counters["command_resends"] >= 1  # with 35 % loss each way, 8 commands needed resends
