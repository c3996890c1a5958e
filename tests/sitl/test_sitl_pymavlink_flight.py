"""A pymavlink ground station flies a vehicle over real UDP: arm, takeoff, GUIDED target, RSS."""

from __future__ import annotations

import math

import numpy as np
import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2
from sitl_client import MavTestClient

from gcs_loc.rss import LogDistanceRssModel

pytestmark = pytest.mark.integration

ORIGIN = (47.397742, 8.545594, 488.0)
POS_VEL_MASK = 0x0DC0          # use position + velocity, ignore accel / yaw / yaw rate


def _geo(x_m, y_m):
    lat, lon, _ = pymap3d.enu2geodetic(x_m, y_m, 0.0, *ORIGIN)
    return float(lat), float(lon)


def _local(lat_e7, lon_e7):
    e, n, _ = pymap3d.geodetic2enu(lat_e7 / 1e7, lon_e7 / 1e7, ORIGIN[2], *ORIGIN)
    return float(e), float(n)


def test_arm_takeoff_guided_target_and_rss(swarm1):
    with MavTestClient(swarm1.ports[0]) as c:
        hb = c.wait("HEARTBEAT")
        assert hb.type == mav2.MAV_TYPE_QUADROTOR
        assert hb.autopilot == mav2.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert not hb.base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED
        st = c.wait("SYS_STATUS")
        for bit in (mav2.MAV_SYS_STATUS_PREARM_CHECK, mav2.MAV_SYS_STATUS_GEOFENCE,
                    mav2.MAV_SYS_STATUS_SENSOR_GPS, mav2.MAV_SYS_STATUS_SENSOR_3D_GYRO):
            assert st.onboard_control_sensors_present & bit
            assert st.onboard_control_sensors_health & bit
        assert not st.onboard_control_sensors_enabled & mav2.MAV_SYS_STATUS_GEOFENCE  # FENCE_ENABLE 0
        assert st.battery_remaining == 100 and st.voltage_battery > 14000
        home = c.wait("HOME_POSITION")
        assert _local(home.latitude, home.longitude) == pytest_approx((10.0, 20.0), 0.05)

        c.arm_takeoff(20.0)
        hb = c.wait("HEARTBEAT", lambda m: m.base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb.custom_mode == 4
        c.wait_altitude(20.0, tol_m=0.5, timeout_s=10)
        ext = c.wait("EXTENDED_SYS_STATE")
        assert ext.landed_state == mav2.MAV_LANDED_STATE_IN_AIR

        # GUIDED target 80 m east, 60 m north of home at 30 m, with a small velocity feed-forward
        tx, ty = 90.0, 80.0
        lat, lon = _geo(tx, ty)
        c.send(c.mav.set_position_target_global_int_encode(
            0, 1, 1, mav2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POS_VEL_MASK,
            int(round(lat * 1e7)), int(round(lon * 1e7)), 30.0, 0.0, 0.0, 0.0, 0, 0, 0, 0, 0))
        echo = c.wait("POSITION_TARGET_GLOBAL_INT", timeout_s=3)
        assert echo.coordinate_frame == mav2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        assert _local(echo.lat_int, echo.lon_int) == pytest_approx((tx, ty), 0.05)
        assert echo.alt == pytest_approx(30.0, 1e-3)
        assert echo.type_mask == POS_VEL_MASK

        def arrived(m):
            x, y = _local(m.lat, m.lon)
            return math.hypot(x - tx, y - ty) < 1.0 and abs(m.relative_alt / 1e3 - 30.0) < 0.5

        gpi = c.wait("GLOBAL_POSITION_INT", arrived, timeout_s=15)
        true = swarm1.vehicle(0)
        assert math.hypot(true.pos_m[0] - tx, true.pos_m[1] - ty) < 1.5
        # time_boot_ms is sim time
        assert abs(gpi.time_boot_ms / 1000.0 - swarm1.sim_time_s) < 5.0

        # RSS arrives as NAMED_VALUE_FLOAT on the same clock, once per sim second
        got = c.collect(("NAMED_VALUE_FLOAT", "GLOBAL_POSITION_INT"), 0.3)   # 6 s of sim time
        rss = [m for m in got if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "RSS"]
        gpi_t = np.array([m.time_boot_ms for m in got if m.get_type() == "GLOBAL_POSITION_INT"])
        times = np.array([m.time_boot_ms for m in rss])
        assert len(times) >= 4
        assert np.all(times % 1000 == 0)
        assert np.all(np.diff(times) == 1000)
        # each RSS sample is bracketed by position fixes at most 0.5 s (sim) either side
        inner = times[(times > gpi_t.min()) & (times < gpi_t.max())]
        assert len(inner) >= 3
        for t in inner:
            assert t - gpi_t[gpi_t <= t].max() <= 500 and gpi_t[gpi_t >= t].min() - t <= 500
        model = LogDistanceRssModel()
        d = math.sqrt(tx**2 + ty**2 + 30.0**2)        # the default emitter is at the origin
        for m in rss:
            assert abs(m.value - float(model.mean_dbm(d))) < 6 * float(model.std_db(d))


def pytest_approx(v, abs_):
    import pytest

    return pytest.approx(v, abs=abs_)


def test_position_targets_ignored_outside_guided(swarm1):
    with MavTestClient(swarm1.ports[0]) as c:
        c.arm_takeoff(10.0)
        c.wait_altitude(10.0, timeout_s=10)
        assert c.set_mode(5) == 0            # LOITER
        lat, lon = _geo(200.0, 200.0)
        for _ in range(3):
            c.send(c.mav.set_position_target_global_int_encode(
                0, 1, 1, 6, POS_VEL_MASK, int(lat * 1e7), int(lon * 1e7), 10.0, 0, 0, 0, 0, 0, 0,
                0, 0))
        c.collect("HEARTBEAT", 0.5)          # 10 s of sim time
        v = swarm1.vehicle(0)
        assert math.hypot(v.pos_m[0] - 10.0, v.pos_m[1] - 20.0) < 0.5
        # ... and honoured in GUIDED, LOCAL_NED offset frame (north 30 m)
        assert c.set_mode(4) == 0
        c.send(c.mav.set_position_target_local_ned_encode(
            0, 1, 1, mav2.MAV_FRAME_LOCAL_OFFSET_NED, 0x0DF8, 30.0, 0.0, 0.0, 0, 0, 0, 0, 0, 0, 0,
            0))
        c.wait("LOCAL_POSITION_NED", lambda m: abs(m.x - 30.0) < 0.5 and abs(m.y) < 0.5,
               timeout_s=10)
        # MAV_FRAME_GLOBAL_INT: altitude AMSL (origin 488 m + 25 m)
        lat, lon = _geo(-20.0, 0.0)
        c.send(c.mav.set_position_target_global_int_encode(
            0, 1, 1, mav2.MAV_FRAME_GLOBAL_INT, 0x0DF8, int(round(lat * 1e7)),
            int(round(lon * 1e7)), ORIGIN[2] + 25.0, 0, 0, 0, 0, 0, 0, 0, 0))
        c.wait("LOCAL_POSITION_NED", lambda m: abs(m.x + 20.0) < 0.5 and abs(m.y + 30.0) < 0.5
               and abs(m.z + 25.0) < 0.3, timeout_s=10)


def test_velocity_target_times_out_and_stops(swarm1):
    with MavTestClient(swarm1.ports[0]) as c:
        c.arm_takeoff(10.0)
        c.wait_altitude(10.0, timeout_s=10)
        # velocity-only target 3 m/s east (NED vy)
        c.send(c.mav.set_position_target_local_ned_encode(
            0, 1, 1, mav2.MAV_FRAME_LOCAL_NED, 0x0DC7, 0, 0, 0, 0.0, 3.0, 0.0, 0, 0, 0, 0, 0))
        c.wait("LOCAL_POSITION_NED", lambda m: m.vy > 2.5, timeout_s=5)
        # GUID_TIMEOUT (3 s sim) later the vehicle brakes to a hold
        c.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms > 0 and abs(m.vy) < 0.05 and m.y > 5,
               timeout_s=10)


def test_velocity_feed_forward_moves_the_target_until_guid_timeout(swarm1):
    """ArduCopter pos-vel control: the target advances at the feed-forward for GUID_TIMEOUT s."""
    with MavTestClient(swarm1.ports[0]) as c:
        c.arm_takeoff(10.0)
        c.wait_altitude(10.0, timeout_s=10)
        lat, lon = _geo(60.0, 20.0)
        # vx = north 0, vy = east 2 m/s (NED)
        c.send(c.mav.set_position_target_global_int_encode(
            0, 1, 1, 6, POS_VEL_MASK, int(round(lat * 1e7)), int(round(lon * 1e7)), 10.0,
            0.0, 2.0, 0.0, 0, 0, 0, 0, 0))
        echo = c.wait("POSITION_TARGET_GLOBAL_INT", timeout_s=3)
        assert _local(echo.lat_int, echo.lon_int) == pytest_approx((60.0, 20.0), 0.05)
        assert (echo.vx, echo.vy) == (0.0, 2.0)                 # the setpoint as sent
        c.collect("HEARTBEAT", 1.5)                              # 30 s of sim time
        v = swarm1.vehicle(0)
        # 3 s (GUID_TIMEOUT) x 2 m/s past the commanded point, then holding there
        assert v.pos_m[0] == pytest_approx(66.0, 0.7)
        assert abs(v.pos_m[1] - 20.0) < 0.5 and math.hypot(*v.vel_mps[:2]) < 0.05
