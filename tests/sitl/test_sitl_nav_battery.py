"""Navigation health (GPS fix, EKF) and the battery as a vehicle reports them, their faults, the
low-battery failsafe (RTL home, land, disarm) and LAND ending disarmed on the ground (issue 16)."""

from __future__ import annotations

import math

import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2
from sitl_client import MavTestClient

from sitl_sim import FaultConfig, SitlConfigError, SwarmConfig, VehicleConfig, start_swarm
from sitl_sim.services.telemetry import EKF_GOOD_FLAGS

ARM = mav2.MAV_CMD_COMPONENT_ARM_DISARM
ORIGIN = (47.397742, 8.545594, 488.0)


def _one(vehicle: VehicleConfig, speedup: float = 20.0) -> SwarmConfig:
    return SwarmConfig(vehicles=[vehicle], speedup=speedup, base_port=0, seed=2)


@pytest.mark.integration
def test_a_healthy_vehicle_reports_3d_fix_good_ekf_home_and_arms():
    with start_swarm(_one(VehicleConfig(sysid=1))) as sw, MavTestClient(sw.ports[0]) as c:
        assert c.wait("GPS_RAW_INT").fix_type == 3
        assert c.wait("EKF_STATUS_REPORT").flags == EKF_GOOD_FLAGS
        st = c.wait("SYS_STATUS")
        need = (mav2.MAV_SYS_STATUS_SENSOR_GPS | mav2.MAV_SYS_STATUS_AHRS
                | mav2.MAV_SYS_STATUS_PREARM_CHECK)
        assert st.onboard_control_sensors_health & need == need
        assert st.battery_remaining == 100
        c.wait("HOME_POSITION", timeout_s=3)
        assert c.set_mode(4) == mav2.MAV_RESULT_ACCEPTED
        assert c.command(ARM, 1) == mav2.MAV_RESULT_ACCEPTED


@pytest.mark.integration
@pytest.mark.parametrize("faults", [FaultConfig(gps_fix_type=1), FaultConfig(gps_fix_type=2),
                                    FaultConfig(ekf_unhealthy=True)],
                         ids=["no-fix", "2d-fix", "ekf-bad"])
def test_a_navigation_fault_shows_in_telemetry_and_denies_arming(faults):
    with start_swarm(_one(VehicleConfig(sysid=1, faults=faults))) as sw, \
            MavTestClient(sw.ports[0]) as c:
        assert c.wait("GPS_RAW_INT").fix_type == faults.gps_fix_type
        ekf = c.wait("EKF_STATUS_REPORT")
        health = c.wait("SYS_STATUS").onboard_control_sensors_health
        assert not health & mav2.MAV_SYS_STATUS_PREARM_CHECK
        if faults.ekf_unhealthy:
            assert ekf.flags == mav2.EKF_ATTITUDE and not health & mav2.MAV_SYS_STATUS_AHRS
            c.wait("HOME_POSITION", timeout_s=3)
        else:
            assert ekf.flags == EKF_GOOD_FLAGS and not health & mav2.MAV_SYS_STATUS_SENSOR_GPS
            # no home without a 3D fix: 6 s wall = 120 s sim, 24 HOME_POSITION intervals
            assert c.collect("HOME_POSITION", 6.0) == []
        assert c.set_mode(4) == mav2.MAV_RESULT_ACCEPTED
        assert c.command(ARM, 1) == mav2.MAV_RESULT_DENIED
        assert not sw.vehicle(0).armed


def test_bad_battery_and_gps_settings_are_refused():
    with pytest.raises(SitlConfigError, match="gps_fix_type"):
        FaultConfig(gps_fix_type=7)
    with pytest.raises(SitlConfigError, match="battery_start_pct"):
        VehicleConfig(sysid=1, battery_start_pct=120.0)
    with pytest.raises(SitlConfigError, match="battery_low_mah"):
        VehicleConfig(sysid=1, battery_low_mah=-1.0)


@pytest.mark.integration
def test_a_partly_charged_battery_reports_its_charge():
    v = VehicleConfig(sysid=1, battery_start_pct=40.0)
    with start_swarm(_one(v)) as sw, MavTestClient(sw.ports[0]) as c:
        assert c.wait("BATTERY_STATUS").battery_remaining in (39, 40)
        assert c.wait("SYS_STATUS").battery_remaining in (39, 40)
        assert sw.vehicle(0).battery_remaining_pct == pytest.approx(40.0, abs=1.0)


@pytest.mark.integration
def test_low_battery_failsafe_returns_home_lands_and_disarms():
    # 12 A hover = 3.33 mAh per sim second: 1000 - 800 mAh is ~60 s of flight
    v = VehicleConfig(sysid=1, start_x_m=-20.0, start_y_m=30.0, battery_mah=1000.0,
                      battery_low_mah=800.0)
    with start_swarm(_one(v, speedup=30.0)) as sw, MavTestClient(sw.ports[0]) as c:
        c.arm_takeoff(20.0)
        c.wait_altitude(20.0, timeout_s=10)
        lat, lon, _ = pymap3d.enu2geodetic(60.0, 90.0, 0.0, *ORIGIN)
        c.send(c.mav.set_position_target_global_int_encode(
            0, 1, 1, 6, 0x0DF8, int(lat * 1e7), int(lon * 1e7), 20.0, 0, 0, 0, 0, 0, 0, 0, 0))
        c.wait("STATUSTEXT", lambda m: "Battery failsafe: low, RTL" in m.text, timeout_s=10)
        away = sw.vehicle(0)
        assert away.custom_mode == 6 and math.hypot(away.pos_m[0] + 20, away.pos_m[1] - 30) > 20
        c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == mav2.MAV_LANDED_STATE_ON_GROUND,
               timeout_s=20)
        c.wait("HEARTBEAT", lambda m: not m.base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED,
               timeout_s=5)
        end = sw.vehicle(0)
        assert not end.armed and end.pos_m[2] < 0.1
        assert math.hypot(end.pos_m[0] + 20.0, end.pos_m[1] - 30.0) < 1.5   # at home
        assert 0.0 < end.battery_remaining_pct < 80.0


@pytest.mark.integration
def test_land_descends_and_disarms_on_the_ground_reporting_landing_states():
    with start_swarm(_one(VehicleConfig(sysid=1))) as sw, MavTestClient(sw.ports[0]) as c:
        c.arm_takeoff(15.0)
        c.wait_altitude(15.0, timeout_s=10)
        assert c.command(mav2.MAV_CMD_NAV_LAND) == mav2.MAV_RESULT_ACCEPTED
        c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == mav2.MAV_LANDED_STATE_LANDING,
               timeout_s=3)
        c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == mav2.MAV_LANDED_STATE_ON_GROUND,
               timeout_s=20)
        c.wait("HEARTBEAT", lambda m: not m.base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED,
               timeout_s=5)
        v = sw.vehicle(0)
        assert not v.armed and v.pos_m[2] < 0.1


def test_cli_navigation_and_battery_flags():
    from sitl_sim.cli import build_parser, config_from_args

    a = build_parser().parse_args([
        "--vehicles", "2", "--gps-fix-type", "2", "--ekf-bad", "--fault-sysids", "2",
        "--battery-mah", "3000", "--battery-start-pct", "80", "--battery-low-mah", "600"])
    cfg = config_from_args(a)
    assert cfg.vehicles[1].faults == FaultConfig(gps_fix_type=2, ekf_unhealthy=True)
    assert cfg.vehicles[0].faults == FaultConfig() and cfg.vehicles[0].faults.nav_ok
    assert not cfg.vehicles[1].faults.nav_ok
    for v in cfg.vehicles:
        assert (v.battery_mah, v.battery_start_pct, v.battery_low_mah) == (3000.0, 80.0, 600.0)
