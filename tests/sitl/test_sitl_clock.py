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


def _latest_boot_ms(s: socket.socket, mav, for_s: float, wait_s: float = 2.0) -> int:
    """Drain the socket for ``for_s`` wall seconds (longer, up to ``wait_s``, until a position
    arrives); the newest ``time_boot_ms`` of GLOBAL_POSITION_INT seen (-1: none)."""
    latest = -1
    t0 = time.monotonic()
    while True:
        now = time.monotonic()
        if now >= t0 + wait_s or (now >= t0 + for_s and latest >= 0):
            return latest
        try:
            data = s.recv(65535)
        except TimeoutError:
            continue
        for m in mav.parse_buffer(data) or []:
            if m.get_type() == "GLOBAL_POSITION_INT":
                latest = max(latest, int(m.time_boot_ms))


def test_a_stalled_swarm_slips_its_clock_instead_of_bursting():
    """A stall of 0.3 s wall at speedup 60 (18 s of sim time) costs the sim ~1 s, not 18.

    After a stall the runner re-bases its clock once it is 1 s of sim time behind instead of
    stepping the lost time in a burst: the autopilots' timeouts count sim time (``GUID_TIMEOUT``
    3 s), and the station's setpoints cannot follow a burst (docs/sitl.md). Stopped with SIGSTOP,
    as a loaded machine stops a low-priority process.
    """
    import os
    import signal

    from sitl_sim import start_swarm_process

    cfg = SwarmConfig(vehicles=[VehicleConfig(sysid=1)], speedup=60.0, base_port=0, seed=2)
    rx = mav2.MAVLink(None)
    mav = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
    hb = mav.heartbeat_encode(mav2.MAV_TYPE_GCS, mav2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(mav)
    with start_swarm_process(cfg) as sw, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.settimeout(0.02)
        s.sendto(hb, ("127.0.0.1", sw.ports[0]))
        before_ms = _latest_boot_ms(s, rx, 0.5)
        assert before_ms > 0
        os.kill(sw.pid, signal.SIGSTOP)
        try:
            time.sleep(0.3)
        finally:
            os.kill(sw.pid, signal.SIGCONT)
        after_ms = _latest_boot_ms(s, rx, 0.05)
    # 0.05 s wall of running is 3 s sim; the burst the old runner stepped was the whole 18 s
    advanced_s = (after_ms - before_ms) / 1000.0
    assert 0.0 < advanced_s < 8.0, advanced_s
    assert sw.stats["clock_slips"] >= 1, sw.stats  # 0.3 s wall behind: the old bound was 0.5 s
