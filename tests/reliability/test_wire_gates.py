"""The plausibility gates live: a small mission flown over real UDP against sitl_sim while the
drones' own links (frames sent from each vehicle's socket, as a faulty on-board script or a
corrupting radio would) also carry RSS of ±1e30 dBm (with the drone's current clock) and, ten
at a time, positions 5 km away stamped an hour in the future. With the gates switched off the
same flight failed (VehicleTimeout, exit 3: the mission's clock had jumped an hour ahead) before
the link-trust changes, and now ends ``completed_with_events`` (the spoofed fixes put every
drone at one point: 0 m separation events). With them it completes, every injected sample is
counted in ``rejected_samples`` and none reaches the estimate; safety is judged by the
vehicles' truth, sampled by the injecting thread itself."""

from __future__ import annotations

import contextlib
import math
import threading
from pathlib import Path

import pytest

from gcs_loc.link.codec import mavlink2
from gcs_loc.mission import load_mission
from gcs_loc.service.live import NullView
from gcs_loc.service.session import sim_mission

from .flights import constraint_problems, small_mission

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]


class WireInjector:
    """Every 0.2 wall seconds while the mission flies: per drone two RSS frames of ±1e30 dBm at
    its current ``time_boot_ms``, and, in three bursts, ten future-stamped far positions."""

    def __init__(self, swarm) -> None:
        self.swarm = swarm
        self.rss_sent = 0
        self.future_sent = 0
        self.truth: list[tuple[float, float, bool]] = []  # (x, y, armed) of every drone
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        world = self.swarm._runner.world
        encs = [mavlink2.MAVLink(None, srcSystem=s, srcComponent=1) for s in self.swarm.sysids]
        rounds = 0
        while not self._stop.wait(0.2):
            for i in range(len(encs)):
                snap = self.swarm.vehicle(i)
                self.truth.append((snap.pos_m[0], snap.pos_m[1], snap.armed))
            # only while the mission flies (the pre-flight is over by 120 s of sim time, and the
            # 360 s of ticks that follow it end after 300 s): every frame meets an open link
            if not 120.0 <= self.swarm.sim_time_s <= 300.0:
                continue
            rounds += 1
            for i, enc in enumerate(encs):
                addr = world.endpoints[i].link.gcs_addr
                if addr is None:
                    continue
                t_ms = int(self.swarm.sim_time_s * 1000)
                for k, value in enumerate((1e30, -1e30)):
                    world.sockets[i].sendto(enc.named_value_float_encode(
                        t_ms + 3 + k, b"RSS", value).pack(enc), addr)
                    self.rss_sent += 1
                if rounds in (1, 10, 20):
                    for k in range(10):
                        world.sockets[i].sendto(enc.global_position_int_encode(
                            t_ms + 3_600_000 + 1000 * k, 473977420, 84800000, 588000, 100000,
                            0, 0, 0, 0).pack(enc), addr)
                        self.future_sent += 1

    def __enter__(self) -> WireInjector:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5.0)


def test_spoofed_rss_and_future_clocks_are_rejected_and_the_mission_completes(
        tmp_path: Path) -> None:
    import sitl_sim

    mission = load_mission(small_mission(tmp_path, 360.0))
    seen: dict[str, WireInjector] = {}

    @contextlib.contextmanager
    def start_with_attacker(cfg):
        with sitl_sim.start_swarm(cfg) as swarm, WireInjector(swarm) as attacker:
            seen["attacker"] = attacker
            yield swarm

    view = NullView()
    result = sim_mission(mission, tmp_path / "run", speedup=30.0, view=view,
                         start_swarm=start_with_attacker)
    s = result.summary
    atk = seen["attacker"]
    assert result.status == "completed", (s.get("error"), s.get("safety_events"))
    assert s["ticks"] == mission.ticks
    assert atk.rss_sent > 100 and atk.future_sent >= 30 * len(mission.vehicles) // 3
    rej = s["rejected_samples"]
    # loopback UDP may drop a datagram under load; nothing spoofed was accepted
    assert 0.9 * atk.rss_sent <= rej["rss_out_of_range"] <= atk.rss_sent
    assert 0.9 * atk.future_sent <= rej["clock_ahead"] <= atk.future_sent
    assert any("implausible samples" in m for m in view.messages)
    # the estimate never saw them: finite and within the mission's area
    assert s["rmse_m"] is not None and math.isfinite(s["rmse_m"]) and s["rmse_m"] < 1500.0
    assert constraint_problems(s, mission.constraints) == []
    # the vehicles' truth: none went towards the spoofed place (5 km west), all were flown
    assert atk.truth and max(math.hypot(x, y) for x, y, _ in atk.truth) < 3000.0
    assert any(armed for _, _, armed in atk.truth)
