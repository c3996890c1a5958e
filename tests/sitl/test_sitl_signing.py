"""MAVLink 2 signing: unsigned and wrongly signed packets are dropped and counted, replies signed,
and a forged far-future timestamp does not lock the real GCS out (pymavlink's pitfall)."""

from __future__ import annotations

import hashlib
import struct

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2
from sitl_client import MavTestClient

from sitl_sim import SwarmConfig, VehicleConfig, start_swarm

pytestmark = pytest.mark.integration

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))


@pytest.fixture
def signed_swarm():
    cfg = SwarmConfig(vehicles=[VehicleConfig(sysid=1)], speedup=20.0, base_port=0,
                      signing_key=KEY.hex())
    with start_swarm(cfg) as sw:
        yield sw


def test_unsigned_and_wrong_key_are_dropped(signed_swarm):
    sw = signed_swarm
    with MavTestClient(sw.ports[0]) as c:
        c.command_long(mav2.MAV_CMD_DO_SET_MODE, 1, 5)
        assert c.collect(("COMMAND_ACK", "HEARTBEAT"), 0.4) == []     # silence: not our GCS
    with MavTestClient(sw.ports[0], key=OTHER) as c:
        c.command_long(mav2.MAV_CMD_DO_SET_MODE, 1, 5)
        assert c.collect(("COMMAND_ACK", "HEARTBEAT"), 0.4) == []
    n = sw.counters(0)
    assert n["rx_unsigned"] >= 2 and n["rx_bad_signature"] >= 2
    assert sw.vehicle(0).custom_mode == 0


def test_signed_gcs_is_served_with_signed_replies(signed_swarm):
    sw = signed_swarm
    with MavTestClient(sw.ports[0], key=KEY) as c:
        assert c.set_mode(5) == mav2.MAV_RESULT_ACCEPTED
        hb = c.wait("HEARTBEAT")
        assert hb._signed                      # pymavlink verified the vehicle's signature
        assert sw.vehicle(0).custom_mode == 5


def _forge(buf: bytes, timestamp: int) -> bytes:
    """Re-sign ``buf`` (a signed frame) with a wrong key and the given timestamp."""
    body = bytearray(buf[:-13])
    body += struct.pack("<BQ", 0, timestamp)[:7]
    body += hashlib.sha256(OTHER + bytes(body)).digest()[:6]
    return bytes(body)


def test_forged_future_timestamp_does_not_lock_out(signed_swarm):
    sw = signed_swarm
    with MavTestClient(sw.ports[0], key=KEY) as c:
        assert c.set_mode(5) == mav2.MAV_RESULT_ACCEPTED
        template = c.mav.command_long_encode(1, 1, mav2.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0,
                                             0).pack(c.mav)
        # same stream (link 0, sysid 255, compid 190), timestamp a year ahead, bad signature
        c.send_raw(_forge(template, c.mav.signing.timestamp + 100_000 * 86400 * 365))
        assert c.set_mode(4) == mav2.MAV_RESULT_ACCEPTED        # the real GCS still gets through
        # a fresh packet is accepted once; its replay is refused (as is the now-stale template)
        fresh = c.mav.command_long_encode(1, 1, mav2.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0,
                                          0).pack(c.mav)
        c.send_raw(fresh)
        c.send_raw(fresh)
        c.send_raw(template)
        c.collect("HEARTBEAT", 0.3)
        n = sw.counters(0)
        assert n["rx_bad_signature"] >= 1 and n["rx_replayed"] >= 1
        assert sw.vehicle(0).custom_mode == 6
        assert n["rx_replayed"] >= 2
