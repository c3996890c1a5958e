"""The swarm in a child process (what ``gcs-loc sim`` uses): real UDP to the child's ports."""

from __future__ import annotations

import os
import signal
import socket

import pytest
from sitl_client import MavTestClient

from sitl_sim import (
    Scenario,
    SitlRuntimeError,
    SwarmConfig,
    VehicleConfig,
    start_swarm_process,
)
from sitl_sim.process import SwarmProcess

pytestmark = pytest.mark.integration


def _cfg(**kw) -> SwarmConfig:
    scenario = Scenario.from_dict({
        "emitter_start": {"x_m": 300.0, "y_m": -200.0, "speed_mps": 2.0, "heading_deg": 45.0},
        "segments": [{"mode": "ct", "duration_s": 600.0, "turn_rate_dps": 1.0}],
    })
    base = {"vehicles": [VehicleConfig(sysid=1), VehicleConfig(sysid=2, start_x_m=50.0)],
            "speedup": 20.0, "seed": 3, "base_port": 0, "scenario": scenario}
    base.update(kw)
    return SwarmConfig(**base)


def test_child_swarm_flies_over_udp_and_reports_its_stats_at_stop() -> None:
    cfg = _cfg()
    with start_swarm_process(cfg) as swarm:
        assert len(swarm.ports) == 2 and swarm.pid != os.getpid() and swarm.running
        for sysid, port in zip((1, 2), swarm.ports, strict=True):
            with MavTestClient(port, target=sysid) as c:
                hb = c.wait("HEARTBEAT", timeout_s=5.0)
                assert hb.get_srcSystem() == sysid
                pos = c.wait("GLOBAL_POSITION_INT", timeout_s=5.0)
                assert pos.time_boot_ms > 0
        # the truth is computed here from the scenario: the same pure function the child uses
        for t_s in (0.0, 123.4, 599.0):
            assert swarm.emitter_truth(t_s) == cfg.effective_scenario.emitter_truth(t_s)
        # Ctrl-C at a terminal reaches the whole process group: the child must not die of it
        os.kill(swarm.pid, signal.SIGINT)
        with MavTestClient(swarm.ports[0]) as c:
            assert c.wait("HEARTBEAT", timeout_s=5.0) is not None
    assert not swarm.running and swarm.end_reason == "stopped"
    assert swarm.stats["steps"] > 0 and swarm.stats["rss_epochs"] > 0


def test_child_exits_by_itself_when_its_parent_is_gone() -> None:
    swarm = SwarmProcess(_cfg()).start()
    proc = swarm._proc
    assert proc is not None and proc.stdin is not None
    proc.stdin.close()  # what the OS does to the pipe when the parent is killed (-9)
    assert proc.wait(10.0) == 0
    swarm.stop()  # collects the child's last report
    assert swarm.end_reason == "parent gone" and "steps" in swarm.stats


def test_a_taken_port_fails_the_start_with_the_reason() -> None:
    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    blocker.bind(("127.0.0.1", 0))
    try:
        port = blocker.getsockname()[1]
        with pytest.raises(SitlRuntimeError, match="failed to start"):
            with start_swarm_process(_cfg(base_port=port, vehicles=[VehicleConfig(sysid=1)])):
                pass
    finally:
        blocker.close()
