"""A 20-vehicle swarm at speedup 60 keeps its clock while streaming to a GCS."""

from __future__ import annotations

import socket
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from sitl_sim import SwarmConfig, VehicleConfig, start_swarm

pytestmark = pytest.mark.integration


def test_twenty_vehicles_at_speedup_60_keep_the_clock():
    cfg = SwarmConfig(vehicles=[VehicleConfig(sysid=i + 1, start_x_m=10.0 * i) for i in range(20)],
                      speedup=60.0, base_port=0, seed=2)
    mav = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
    hb = mav.heartbeat_encode(mav2.MAV_TYPE_GCS, mav2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(mav)
    with start_swarm(cfg) as sw, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.settimeout(0.2)
        for p in sw.ports:                  # every vehicle now streams its telemetry to us
            s.sendto(hb, ("127.0.0.1", p))
        received = 0
        t_end = time.monotonic() + 0.3
        while time.monotonic() < t_end:     # warm-up
            s.recv(65535)
        w0, s0 = time.monotonic(), sw.sim_time_s
        t_end = w0 + 3.0
        while time.monotonic() < t_end:
            s.recv(65535)
            received += 1
        w1, s1 = time.monotonic(), sw.sim_time_s
    ratio = (s1 - s0) / (w1 - w0)
    assert ratio >= 55.0, f"sim/wall = {ratio:.1f}"
    assert received > 20 * 60 * 3 * 3     # positions (2 Hz sim), local position, RSS: >= 3 per sim s
