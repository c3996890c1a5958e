"""Parameter and mission protocols round-trip; AUTO flies the uploaded mission."""

from __future__ import annotations

import math
import time

import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2
from sitl_client import MavTestClient

pytestmark = pytest.mark.integration

ORIGIN = (47.397742, 8.545594, 488.0)


def _name(m) -> str:
    return m.param_id if isinstance(m.param_id, str) else m.param_id.decode()


def test_param_list_read_set(swarm1):
    with MavTestClient(swarm1.ports[0]) as c:
        c.send(c.mav.param_request_list_encode(1, 1))
        first = c.wait("PARAM_VALUE")
        count = first.param_count
        got = {first.param_index: first}
        while len(got) < count:
            m = c.wait("PARAM_VALUE", timeout_s=2)
            got[m.param_index] = m
        names = {_name(m): m.param_value for m in got.values()}
        for required in ("SYSID_THISMAV", "WPNAV_SPEED", "FENCE_ENABLE", "FS_GCS_ENABLE",
                         "FS_GCS_TIMEOUT", "SYSID_MYGCS", "RTL_ALT"):
            assert required in names
        assert names["SYSID_THISMAV"] == 1
        # read by name and by index
        c.send(c.mav.param_request_read_encode(1, 1, b"WPNAV_SPEED", -1))
        m = c.wait("PARAM_VALUE", lambda m: _name(m) == "WPNAV_SPEED")
        assert m.param_value == pytest.approx(1200.0)
        c.send(c.mav.param_request_read_encode(1, 1, b"", m.param_index))
        assert _name(c.wait("PARAM_VALUE", lambda x: x.param_index == m.param_index)) == "WPNAV_SPEED"
        # set: echoed, read back, and it changes the flight speed
        c.send(c.mav.param_set_encode(1, 1, b"WPNAV_SPEED", 300.0, mav2.MAV_PARAM_TYPE_REAL32))
        m = c.wait("PARAM_VALUE", lambda m: _name(m) == "WPNAV_SPEED")
        assert m.param_value == pytest.approx(300.0)
        c.send(c.mav.param_request_read_encode(1, 1, b"WPNAV_SPEED", -1))
        assert c.wait("PARAM_VALUE", lambda m: _name(m) == "WPNAV_SPEED").param_value == 300.0
        # out of range: refused, the old value comes back
        c.send(c.mav.param_set_encode(1, 1, b"FENCE_ENABLE", 7.0, mav2.MAV_PARAM_TYPE_INT8))
        assert c.wait("PARAM_VALUE", lambda m: _name(m) == "FENCE_ENABLE").param_value == 0.0
        c.arm_takeoff(10.0)
        c.wait_altitude(10.0, timeout_s=10)
        lat, lon, _ = pymap3d.enu2geodetic(210.0, 20.0, 0.0, *ORIGIN)
        c.send(c.mav.set_position_target_global_int_encode(0, 1, 1, 6, 0x0DF8, int(lat * 1e7),
                                                           int(lon * 1e7), 10.0, 0, 0, 0, 0, 0,
                                                           0, 0, 0))
        speeds = [math.hypot(m.vx, m.vy) / 100 for m in c.collect("GLOBAL_POSITION_INT", 0.8)]
        assert max(speeds) == pytest.approx(3.0, abs=0.05)


def _upload(c, items):
    """Upload ``items`` (seq 0 = home placeholder) as a GCS does; returns the MISSION_ACK."""
    c.send(c.mav.mission_count_encode(1, 1, len(items), 0))
    while True:
        m = c.wait(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"), timeout_s=3)
        if m.get_type() == "MISSION_ACK":
            return m
        it = items[m.seq]
        c.send(c.mav.mission_item_int_encode(1, 1, m.seq, *it))


def _download(c):
    c.send(c.mav.mission_request_list_encode(1, 1, 0))
    n = c.wait("MISSION_COUNT").count
    out = []
    for seq in range(n):
        c.send(c.mav.mission_request_int_encode(1, 1, seq, 0))
        out.append(c.wait("MISSION_ITEM_INT", lambda m, s=seq: m.seq == s))
    c.send(c.mav.mission_ack_encode(1, 1, 0, 0))
    return out


def test_mission_round_trip_and_auto_flight(swarm1):
    def item(cmd, x_m, y_m, alt, p1=0.0):
        lat, lon, _ = pymap3d.enu2geodetic(x_m, y_m, 0.0, *ORIGIN)
        return (6, cmd, 0, 1, p1, 0.0, 0.0, float("nan"), int(round(lat * 1e7)),
                int(round(lon * 1e7)), alt)

    items = [
        (0, 16, 0, 1, 0, 0, 0, 0, 0, 0, 0.0),                     # home placeholder
        (6, mav2.MAV_CMD_NAV_TAKEOFF, 0, 1, 0, 0, 0, 0, 0, 0, 12.0),
        item(mav2.MAV_CMD_NAV_WAYPOINT, 60.0, 20.0, 15.0),
        item(mav2.MAV_CMD_NAV_WAYPOINT, 60.0, 80.0, 20.0, p1=2.0),  # hold 2 s
        item(mav2.MAV_CMD_NAV_LAND, 10.0, 80.0, 0.0),
    ]
    with MavTestClient(swarm1.ports[0]) as c:
        ack = _upload(c, items)
        assert ack.type == mav2.MAV_MISSION_ACCEPTED
        back = _download(c)
        assert len(back) == len(items)
        home = back[0]
        e, n, _ = pymap3d.geodetic2enu(home.x / 1e7, home.y / 1e7, ORIGIN[2], *ORIGIN)
        assert (e, n) == (pytest.approx(10.0, abs=0.05), pytest.approx(20.0, abs=0.05))
        for sent, got in zip(items[1:], back[1:], strict=True):
            assert (got.frame, got.command, got.x, got.y) == (sent[0], sent[1], sent[8], sent[9])
            assert got.z == pytest.approx(sent[10])
            assert got.param1 == pytest.approx(sent[4])
        # other mission types: empty, uploads refused
        c.send(c.mav.mission_request_list_encode(1, 1, mav2.MAV_MISSION_TYPE_FENCE))
        assert c.wait("MISSION_COUNT").count == 0
        # AUTO cannot arm (ArduCopter); arm in GUIDED on the ground, then AUTO takes off itself
        assert c.set_mode(4) == 0
        assert c.command(mav2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert c.set_mode(3) == 0
        reached = set()
        end_seen = False
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            for m in c.recv(2.0):
                if m.get_type() == "MISSION_ITEM_REACHED":
                    reached.add(m.seq)
                if m.get_type() == "HEARTBEAT" and 4 in reached and \
                        not m.base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED:
                    end_seen = True
            if end_seen:
                break
        assert reached == {1, 2, 3, 4}
        assert end_seen                                      # landed and disarmed
        v = swarm1.vehicle(0)
        assert math.hypot(v.pos_m[0] - 10.0, v.pos_m[1] - 80.0) < 1.5 and v.pos_m[2] < 0.1
        # clearing works
        c.send(c.mav.mission_clear_all_encode(1, 1, 0))
        assert c.wait("MISSION_ACK").type == mav2.MAV_MISSION_ACCEPTED
        assert _download(c) == []


def test_mission_upload_survives_a_lost_request(swarm1):
    items = [(0, 16, 0, 1, 0, 0, 0, 0, 0, 0, 0.0), (6, 22, 0, 1, 0, 0, 0, 0, 0, 0, 5.0)]
    with MavTestClient(swarm1.ports[0]) as c:
        c.send(c.mav.mission_count_encode(1, 1, 2, 0))
        first = c.wait("MISSION_REQUEST_INT")
        assert first.seq == 0
        # ignore it: the vehicle asks again
        again = c.wait("MISSION_REQUEST_INT", timeout_s=2)
        assert again.seq == 0
        for seq in (0, 1):
            c.send(c.mav.mission_item_int_encode(1, 1, seq, *items[seq]))
            if seq == 0:
                c.wait("MISSION_REQUEST_INT", lambda m: m.seq == 1)
        assert c.wait("MISSION_ACK").type == mav2.MAV_MISSION_ACCEPTED


def test_guided_goto_as_mission_item_current_2(swarm1):
    """MAVProxy's ``guided LAT LON ALT`` sends MISSION_ITEM_INT with current=2."""
    with MavTestClient(swarm1.ports[0]) as c:
        c.arm_takeoff(10.0)
        c.wait_altitude(10.0, timeout_s=10)
        lat, lon, _ = pymap3d.enu2geodetic(-30.0, 40.0, 0.0, *ORIGIN)
        c.send(c.mav.mission_item_int_encode(1, 1, 0, 6, mav2.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0, 0,
                                             0, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                             18.0))
        assert c.wait("MISSION_ACK").type == mav2.MAV_MISSION_ACCEPTED
        c.wait("LOCAL_POSITION_NED", lambda m: abs(m.x - 20.0) < 0.5 and abs(m.y + 40.0) < 0.5
               and abs(m.z + 18.0) < 0.5, timeout_s=10)
        assert c.set_mode(5) == 0                       # not GUIDED: refused
        c.send(c.mav.mission_item_int_encode(1, 1, 0, 6, 16, 2, 0, 0, 0, 0, 0,
                                             int(round(lat * 1e7)), int(round(lon * 1e7)), 30.0))
        assert c.wait("MISSION_ACK").type == mav2.MAV_MISSION_ERROR
