"""Every command is answered by a COMMAND_ACK: ACCEPTED, DENIED or UNSUPPORTED, never silence."""

from __future__ import annotations

import math
import struct

import numpy as np
import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2
from sitl_client import MavTestClient

pytestmark = pytest.mark.integration

ACCEPTED, DENIED, UNSUPPORTED = (mav2.MAV_RESULT_ACCEPTED, mav2.MAV_RESULT_DENIED,
                                 mav2.MAV_RESULT_UNSUPPORTED)
ORIGIN = (47.397742, 8.545594, 488.0)
INT32_MIN = -(2**31)


def test_nonsense_is_denied_and_unknown_unsupported(swarm1):
    with MavTestClient(swarm1.ports[0]) as c:
        assert c.command(mav2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == DENIED   # disarmed
        assert c.command(mav2.MAV_CMD_COMPONENT_ARM_DISARM, 5) == DENIED            # param1 not 0/1
        assert c.set_mode(99) == DENIED                                              # no such mode
        assert c.set_mode(3) == DENIED                                               # AUTO, no mission
        assert c.set_mode(6) == ACCEPTED                                             # RTL ...
        assert c.command(mav2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == DENIED             # ... cannot arm
        assert c.command(mav2.MAV_CMD_DO_SET_SERVO, 1, 1500) == UNSUPPORTED
        assert c.command(mav2.MAV_CMD_REQUEST_MESSAGE, 9999) == UNSUPPORTED
        assert c.command(mav2.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1e5) == UNSUPPORTED
        assert c.command(mav2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, float("nan")) == DENIED
        # the ACK goes back to the sender
        c.command_long(mav2.MAV_CMD_DO_SET_SERVO)
        ack = c.wait("COMMAND_ACK")
        assert (ack.target_system, ack.target_component) == (255, 190)
        assert not swarm1.vehicle(0).armed


def test_resent_commands_are_idempotent(swarm1):
    with MavTestClient(swarm1.ports[0]) as c:
        for _ in range(3):
            assert c.set_mode(4) == ACCEPTED
        for conf in range(3):           # MAVSDK resends with the same or an increased confirmation
            c.command_long(mav2.MAV_CMD_COMPONENT_ARM_DISARM, 1, confirmation=conf)
            assert c.ack(mav2.MAV_CMD_COMPONENT_ARM_DISARM) == ACCEPTED
        for _ in range(3):
            assert c.command(mav2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 15) == ACCEPTED
        c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == mav2.MAV_LANDED_STATE_IN_AIR,
               timeout_s=10)                                  # takeoff complete
        assert c.command(mav2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 15) == ACCEPTED  # a resend
        assert c.command(mav2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 40) == DENIED  # flying
        assert c.command(mav2.MAV_CMD_COMPONENT_ARM_DISARM, 0) == DENIED             # in the air
        v = swarm1.vehicle(0)
        assert v.armed and abs(v.pos_m[2] - 15.0) < 0.6


def test_reposition_via_command_int_like_mavsdk(swarm1):
    with MavTestClient(swarm1.ports[0]) as c:
        c.arm_takeoff(10.0)
        c.wait_altitude(10.0, timeout_s=10)
        # MAVSDK before it knows a position: INT32_MIN and NaN -> DENIED
        c.command_int(mav2.MAV_CMD_DO_REPOSITION, 0, -1, 1, 0, float("nan"), INT32_MIN, INT32_MIN,
                      float("nan"))
        assert c.ack(mav2.MAV_CMD_DO_REPOSITION) == DENIED
        lat, lon, alt = pymap3d.enu2geodetic(-40.0, 50.0, 25.0, *ORIGIN)
        for _ in range(2):
            c.command_int(mav2.MAV_CMD_DO_REPOSITION, 0, -1, 1, 0, float("nan"),
                          int(round(lat * 1e7)), int(round(lon * 1e7)), float(alt))   # AMSL
            assert c.ack(mav2.MAV_CMD_DO_REPOSITION) == ACCEPTED
        c.wait("GLOBAL_POSITION_INT", lambda m: abs(m.relative_alt / 1e3 - 25.0) < 0.5
               and abs(m.lat / 1e7 - lat) < 1e-5 and abs(m.lon / 1e7 - lon) < 1e-5, timeout_s=15)
        # RTL and LAND as COMMAND_INT are ACKed as well
        c.command_int(mav2.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0)
        assert c.ack(mav2.MAV_CMD_NAV_RETURN_TO_LAUNCH) == ACCEPTED
        assert c.wait("HEARTBEAT").custom_mode == 6


def test_set_mode_message_and_requests(swarm1):
    with MavTestClient(swarm1.ports[0]) as c:
        c.send(c.mav.set_mode_encode(1, mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5))
        assert c.ack(11) == ACCEPTED
        assert c.wait("HEARTBEAT", lambda m: m.custom_mode == 5).custom_mode == 5
        c.command_long(mav2.MAV_CMD_REQUEST_MESSAGE, mav2.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert c.ack(mav2.MAV_CMD_REQUEST_MESSAGE) == ACCEPTED
        av = c.wait("AUTOPILOT_VERSION")
        assert av.capabilities & mav2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        assert av.capabilities & mav2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        assert c.command(mav2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == ACCEPTED
        c.wait("AUTOPILOT_VERSION")


def test_message_interval_and_data_stream(swarm1):
    with MavTestClient(swarm1.ports[0]) as c:
        gpi = mav2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
        assert c.command(mav2.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 200_000) == ACCEPTED  # 5 Hz sim
        c.collect("GLOBAL_POSITION_INT", 0.1)
        t = np.array([m.time_boot_ms for m in c.collect("GLOBAL_POSITION_INT", 0.4)])
        assert len(t) > 10 and np.median(np.diff(t)) == 200
        assert c.command(mav2.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, -1) == ACCEPTED
        c.collect("GLOBAL_POSITION_INT", 0.1)
        assert c.collect("GLOBAL_POSITION_INT", 0.4) == []
        # REQUEST_DATA_STREAM (MAVProxy) turns the POSITION group back on at 1 Hz
        c.send(c.mav.request_data_stream_encode(1, 1, mav2.MAV_DATA_STREAM_POSITION, 1, 1))
        c.collect("GLOBAL_POSITION_INT", 0.1)
        t = np.array([m.time_boot_ms for m in c.collect("GLOBAL_POSITION_INT", 0.4)])
        assert len(t) >= 4 and np.median(np.diff(t)) == 1000
        c.send(c.mav.request_data_stream_encode(1, 1, mav2.MAV_DATA_STREAM_ALL, 0, 0))
        c.collect("HEARTBEAT", 0.1)
        got = {m.get_type() for m in c.collect(("ATTITUDE", "SYS_STATUS", "HEARTBEAT"), 0.4)}
        assert got == {"HEARTBEAT"}          # heartbeats are not a stream


def test_malformed_frames_are_counted_not_fatal(swarm1):
    with MavTestClient(swarm1.ports[0]) as c:
        c.wait("HEARTBEAT")
        good = c.mav.command_long_encode(1, 1, mav2.MAV_CMD_DO_SET_MODE, 0, 1, 5, 0, 0, 0, 0,
                                         0).pack(c.mav)
        corrupt = bytearray(good)
        corrupt[-1] ^= 0xFF                                   # CRC wrong
        unknown = bytearray(good)
        unknown[7:10] = struct.pack("<I", 0xFFFFF0)[:3]       # message id nobody knows
        for junk in (b"\x00\x01\x02garbage", bytes(corrupt), bytes(good[:7]), bytes(unknown),
                     b"\xfd" * 300, bytes(range(256))):
            c.send_raw(junk)
        assert c.set_mode(4) == ACCEPTED                      # still alive and answering
        n = swarm1.counters(0)
        assert n["rx_bad"] + n["rx_unknown"] >= 3
        assert swarm1.vehicle(0).custom_mode == 4


def test_foreign_target_is_ignored(swarm1):
    with MavTestClient(swarm1.ports[0], target=7) as c:       # addressed to sysid 7
        c.command_long(mav2.MAV_CMD_DO_SET_MODE, 1, 4)
        assert c.collect("COMMAND_ACK", 0.3) == []
        assert swarm1.counters(0)["rx_foreign"] >= 1
        assert math.isfinite(swarm1.sim_time_s)
