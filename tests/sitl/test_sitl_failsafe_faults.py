"""GCS-loss failsafe and the fault injection (loss, latency, silence, GPS glitch, RSS outliers)."""

from __future__ import annotations

import math
import time

import numpy as np
import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2
from sitl_client import MavTestClient

from gcs_loc.rss import LogDistanceRssModel
from sitl_sim import FaultConfig, RfConfig, Scenario, SwarmConfig, VehicleConfig, start_swarm

pytestmark = pytest.mark.integration

ORIGIN = (47.397742, 8.545594, 488.0)


def _one(faults=FaultConfig(), speedup=20.0, **kw):
    return SwarmConfig(vehicles=[VehicleConfig(sysid=1, faults=faults)], speedup=speedup,
                       base_port=0, seed=3, **kw)


def test_gcs_heartbeat_loss_triggers_rtl_and_landing_at_home(swarm1):
    with MavTestClient(swarm1.ports[0]) as c:
        for name, value in ((b"FS_GCS_ENABLE", 1.0), (b"FS_GCS_TIMEOUT", 1.0)):
            c.send(c.mav.param_set_encode(1, 1, name, value, mav2.MAV_PARAM_TYPE_REAL32))
            c.wait("PARAM_VALUE", lambda m, n=name: m.param_id == n.decode())
        c.arm_takeoff(15.0)
        c.wait_altitude(15.0, timeout_s=10)
        lat, lon, _ = pymap3d.enu2geodetic(60.0, 70.0, 0.0, *ORIGIN)
        c.send(c.mav.set_position_target_global_int_encode(0, 1, 1, 6, 0x0DF8, int(lat * 1e7),
                                                           int(lon * 1e7), 15.0, 0, 0, 0, 0, 0,
                                                           0, 0, 0))
        # 1.5 s wall (30 s sim) of heartbeats: no failsafe while the GCS is there
        modes = {m.custom_mode for m in c.collect("HEARTBEAT", 1.5)}
        assert modes == {4}
        c.heartbeats = False
        t0 = time.monotonic()
        c.wait("STATUSTEXT", lambda m: "Failsafe" in m.text, timeout_s=4)
        assert time.monotonic() - t0 >= 0.45    # FS_GCS_TIMEOUT (wall s) after the last heartbeat
        hb = c.wait("HEARTBEAT", timeout_s=1)
        assert hb.custom_mode == 6 and hb.system_status == mav2.MAV_STATE_CRITICAL
        c.wait("HEARTBEAT", lambda m: not m.base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED,
               timeout_s=15)
        v = swarm1.vehicle(0)
        assert math.hypot(v.pos_m[0] - 10.0, v.pos_m[1] - 20.0) < 1.5 and v.pos_m[2] < 0.1


def test_silent_window_sends_and_hears_nothing():
    cfg = _one(FaultConfig(silent_from_s=8.0, silent_to_s=14.0), speedup=10.0)
    with start_swarm(cfg) as sw, MavTestClient(sw.ports[0]) as c:
        msgs = c.collect(("GLOBAL_POSITION_INT", "ATTITUDE", "NAMED_VALUE_FLOAT"), 1.8)
        t = np.array([m.time_boot_ms for m in msgs])
        assert t.min() < 8000 and t.max() > 14000
        assert not np.any((t >= 8000) & (t < 14000))
        assert sw.stats["rx_dropped"] >= 1                   # our heartbeats in the window


def test_packet_loss_fraction():
    cfg = _one(FaultConfig(loss_pct=40.0), speedup=80.0, rf=RfConfig(rate_hz=10.0))
    with start_swarm(cfg) as sw, MavTestClient(sw.ports[0]) as c:
        got = len(c.collect(("HEARTBEAT", "GLOBAL_POSITION_INT", "SYS_STATUS", "ATTITUDE",
                             "NAMED_VALUE_FLOAT", "VFR_HUD", "GPS_RAW_INT"), 1.5))
        sent = sw.counters(0)["tx_packets"]
        dropped = sw.stats["tx_dropped"]
    assert sent > 1000
    assert dropped / sent == pytest.approx(0.40, abs=0.06)
    assert got <= sent - dropped


def test_added_latency_delays_both_ways():
    cfg = _one(FaultConfig(latency_s=0.25))
    with start_swarm(cfg) as sw, MavTestClient(sw.ports[0]) as c:
        c.wait("HEARTBEAT", timeout_s=3)
        t0 = time.monotonic()
        assert c.set_mode(5) == 0
        rtt = time.monotonic() - t0
        assert 0.45 <= rtt < 1.5
        assert sw.vehicle(0).custom_mode == 5


def test_gps_glitch_jumps_reported_position_only():
    cfg = _one(FaultConfig(gps_glitch_at_s=5.0, gps_glitch_duration_s=5.0,
                           gps_glitch_offset_m=(50.0, -20.0)))
    with start_swarm(cfg) as sw, MavTestClient(sw.ports[0]) as c:
        msgs = c.collect("GLOBAL_POSITION_INT", 1.0)
        assert sw.vehicle(0).pos_m[:2] == (0.0, 0.0)
    t = np.array([m.time_boot_ms for m in msgs]) / 1000.0
    en = np.array([pymap3d.geodetic2enu(m.lat / 1e7, m.lon / 1e7, ORIGIN[2], *ORIGIN)[:2]
                   for m in msgs])
    inside = (t >= 5.0) & (t < 10.0)
    assert inside.sum() >= 5 and (~inside).sum() >= 5
    np.testing.assert_allclose(en[inside], np.tile([50.0, -20.0], (inside.sum(), 1)), atol=0.05)
    np.testing.assert_allclose(en[~inside], 0.0, atol=0.05)


def test_rss_outliers_fraction():
    rf = RfConfig(rate_hz=10.0)
    cfg = _one(FaultConfig(rss_outlier_fraction=0.3, rss_outlier_db=40.0), speedup=40.0, rf=rf,
               scenario=Scenario.stationary(300.0, 400.0))
    with start_swarm(cfg) as sw, MavTestClient(sw.ports[0]) as c:
        rss = np.array([m.value for m in c.collect("NAMED_VALUE_FLOAT", 1.0)])
    model = LogDistanceRssModel()
    high = rss > float(model.mean_dbm(500.0)) + 20.0
    assert len(rss) > 150
    assert high.mean() == pytest.approx(0.3, abs=0.1)


def test_battery_drains_and_an_empty_battery_lands():
    cfg = SwarmConfig(vehicles=[VehicleConfig(sysid=1, battery_mah=150.0)], speedup=40.0,
                      base_port=0)
    with start_swarm(cfg) as sw, MavTestClient(sw.ports[0]) as c:
        c.arm_takeoff(20.0)
        b0 = c.wait("BATTERY_STATUS")
        c.wait("STATUSTEXT", lambda m: "Battery failsafe" in m.text, timeout_s=10)
        hb = c.wait("HEARTBEAT", timeout_s=2)
        assert hb.custom_mode == 9                                   # LAND
        b1 = c.wait("BATTERY_STATUS")
        assert b1.current_consumed > b0.current_consumed and b1.battery_remaining == 0
        st = c.wait("SYS_STATUS")
        assert not st.onboard_control_sensors_health & mav2.MAV_SYS_STATUS_PREARM_CHECK
        c.wait("HEARTBEAT", lambda m: not m.base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED,
               timeout_s=10)
        assert c.set_mode(4) == mav2.MAV_RESULT_ACCEPTED
        assert c.command(mav2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav2.MAV_RESULT_DENIED  # empty
