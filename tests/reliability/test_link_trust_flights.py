"""Trust and in-flight monitoring end to end (docs/contracts.md §3.6): the small quick mission
flown by ``sim_mission`` over real UDP against sitl_sim, with an attacker or a fault on the
link. Each is judged by the SITL's truth taken when gcs-loc is done with the swarm (mode, armed
and altitude of every vehicle), and by what the run reported.

The attacker sniffs (it taps the vehicles' own transmissions, as a radio receiver would) and
injects from its own UDP socket at the ground station's ports, which it learns from the
vehicles."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from gcs_loc.link.tlog import read_tlog
from gcs_loc.mission import load_mission
from gcs_loc.service.live import NullView
from gcs_loc.service.session import sim_mission

from .flights import small_mission

pytestmark = pytest.mark.integration

KEY = bytes(range(32))
RTL, LAND = 6, 9
HOMEWARD = (RTL, LAND)  # the return: RTL, or LAND over home after the guided path
SPEEDUP = 30.0


class Tap:
    """Keeps the first frames each vehicle of an in-process swarm transmits."""

    def __init__(self, swarm: Any, keep: int = 4000):
        self.frames: list[list[bytes]] = [[] for _ in swarm.ports]
        self.endpoints = swarm._runner.world.endpoints
        for i, ep in enumerate(self.endpoints):
            ep.link.transmit = self._wrap(i, ep.link.transmit, keep)

    def _wrap(self, i: int, send: Callable[[bytes], None], keep: int) -> Callable[[bytes], None]:
        def tapped(buf: bytes) -> None:
            if len(self.frames[i]) < keep:
                self.frames[i].append(bytes(buf))
            send(buf)
        return tapped

    def gcs_addr(self, i: int) -> tuple[str, int] | None:
        """Where vehicle ``i`` sends: the ground station's socket for it."""
        return self.endpoints[i].link.gcs_addr

    def disarmed_heartbeats(self, i: int, n: int) -> list[bytes]:
        """Up to ``n`` genuine HEARTBEATs of vehicle ``i`` sent before it armed."""
        codec = mav2.MAVLink(None)
        codec.robust_parsing = True
        out = []
        for buf in list(self.frames[i]):
            for m in codec.parse_buffer(buf) or []:
                if m.get_type() == "HEARTBEAT" and not m.base_mode & 0x80:
                    out.append(buf)
        return out[:n]


class Attacker:
    """A thread that runs ``attack(sock)`` every ``period_s`` once every vehicle flies (armed,
    above 50 m) and ``after_s`` more seconds of sim time have passed."""

    def __init__(self, swarm: Any, attack: Callable[[socket.socket], None],
                 period_s: float = 0.25, once: bool = False, after_s: float = 0.0):
        self.swarm = swarm
        self.attack = attack
        self.period_s = period_s
        self.once = once
        self.after_s = after_s
        self.rounds = 0
        self.t_flying_s: float | None = None
        self._stop = threading.Event()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _due(self) -> bool:
        if self.t_flying_s is None:
            n = len(self.swarm.ports)
            if not all(self.swarm.vehicle(i).armed and self.swarm.vehicle(i).pos_m[2] > 50.0
                       for i in range(n)):
                return False
            self.t_flying_s = self.swarm.sim_time_s
        return self.swarm.sim_time_s >= self.t_flying_s + self.after_s

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            if not self._due():
                continue
            if self.rounds == 0:
                self.t_first_s = self.swarm.sim_time_s
            self.attack(self._sock)
            self.rounds += 1
            self.t_last_s = self.swarm.sim_time_s
            if self.once:
                return

    def __enter__(self) -> Attacker:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self._sock.close()


def _fly(tmp_path: Path, attack_for: Callable[[Any, Tap], Callable[[socket.socket], None]],
         signed: bool = False, duration_s: float = 240.0, once: bool = False,
         extra: Callable[[Any, Tap], contextlib.AbstractContextManager] | None = None,
         period_s: float = 0.25, after_s: float = 0.0,
         ) -> tuple[Any, list[Any], Attacker, Path]:
    """Fly the quick mission with an attacker; (result, truth at the end, attacker, out dir)."""
    import sitl_sim

    over: dict[str, Any] = {}
    if signed:
        key_file = tmp_path / "mission.key"
        key_file.write_text(KEY.hex() + "\n")
        over["signing_key"] = str(key_file)
    mission = load_mission(small_mission(tmp_path, duration_s, **over))
    seen: dict[str, Any] = {}

    @contextlib.contextmanager
    def start(cfg: Any) -> Iterator[Any]:
        with sitl_sim.start_swarm(cfg) as swarm:
            tap = Tap(swarm)
            side = extra(swarm, tap) if extra is not None else contextlib.nullcontext()
            with side, Attacker(swarm, attack_for(swarm, tap), period_s, once, after_s) as atk:
                seen["attacker"] = atk
                yield swarm
                # gcs-loc is done: the vehicles' truth now
                seen["truth"] = [swarm.vehicle(i) for i in range(len(swarm.ports))]

    out = tmp_path / "run"
    result = sim_mission(mission, out, speedup=SPEEDUP, view=NullView(), start_swarm=start)
    return result, seen["truth"], seen["attacker"], out


def _sent_home(out: Path) -> set[int]:
    """The sysids gcs-loc sent home (from its own tlog): MAV_CMD_NAV_RETURN_TO_LAUNCH, or
    MAV_CMD_NAV_LAND over home after the guided path (docs/contracts.md §3.6)."""
    return {r.msg.target_system for r in read_tlog(out / "telemetry.tlog")
            if r.msg is not None and r.msg.get_srcSystem() == 255
            and r.msg.get_type() == "COMMAND_LONG" and r.msg.command in (20, 21)}


def _kinds(summary: dict[str, Any]) -> set[tuple[int | None, str]]:
    return {(e["sysid"], e["kind"]) for e in summary["safety_events"]}


# The mission's end, as the attacker estimates it: the 240 s mission starts on the 30 s tick
# boundary before the swarm reaches its altitude (some 20 s after it passed 50 m), so it ends
# 230..260 s after that. From 200 s on (1..2 s of wall time before the end) the replays flood
# every link far faster than the vehicles' genuine heartbeats come, so that at the closing RTL
# the last heartbeat of a drone is most likely a replayed "disarmed" one.
END_FLOOD_AFTER_S = 150.0


def _replay_everywhere(swarm: Any, tap: Tap, per_round: int = 1) -> Callable[[socket.socket], None]:
    """Genuine early (disarmed) heartbeats of every vehicle (a pool of 120 each), ``per_round``
    of each onto its own connection and onto every other vehicle's."""
    cache: dict[int, list[bytes]] = {}
    k = [0]

    def attack(sock: socket.socket) -> None:
        n = len(swarm.ports)
        for i in range(n):
            if i not in cache:
                cache[i] = tap.disarmed_heartbeats(i, 120)
            hbs = cache[i]
            for j in range(n):
                addr = tap.gcs_addr(j)
                if addr is None:
                    continue
                for _ in range(per_round):
                    sock.sendto(hbs[k[0] % len(hbs)], addr)
                    k[0] += 1
    return attack


def test_signed_heartbeats_replayed_onto_every_link_are_refused_and_every_drone_gets_its_rtl(
        tmp_path: Path) -> None:
    result, truth, atk, out = _fly(tmp_path, _replay_everywhere, signed=True, period_s=0.002,
                                   after_s=END_FLOOD_AFTER_S)
    s = result.summary
    assert atk.rounds >= 100, "the attack never ran"
    # every drone sent home and in RTL or LAND (over its home), per the SITL
    assert _sent_home(out) == {1, 2, 3, 4, 5}
    assert all(v.custom_mode in HOMEWARD for v in truth), truth
    # and the return-and-land sequence saw each of them down: on the ground, disarmed
    assert all(not v.armed and v.pos_m[2] < 1.0 for v in truth), truth
    # every replay refused by signing (counted bad, never decoded: the tlog holds every frame
    # that decoded, and no drone's heartbeat says "disarmed" once it armed)
    assert s["messages_bad"] >= 1000
    armed: set[int] = set()
    for r in read_tlog(out / "telemetry.tlog"):
        if r.msg is None or r.msg.get_type() != "HEARTBEAT" or r.msg.get_srcSystem() == 255:
            continue
        if r.msg.base_mode & 0x80:
            armed.add(r.msg.get_srcSystem())
        elif r.msg.custom_mode not in HOMEWARD:  # the vehicles' own disarm after landing
            assert r.msg.get_srcSystem() not in armed, "a replayed disarmed heartbeat decoded"
    assert armed == {1, 2, 3, 4, 5}
    assert s["status"] == "completed", s["safety_events"]
    assert s["vehicles_lost"] == 0


def test_unsigned_replays_and_a_spoofed_fixed_wing_heartbeat_do_not_stop_any_rtl(
        tmp_path: Path) -> None:
    def attack_for(swarm: Any, tap: Tap) -> Callable[[socket.socket], None]:
        replay = _replay_everywhere(swarm, tap)
        m = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
        spoof = m.heartbeat_encode(1, 12, 0, 0, 3).pack(m)  # disarmed, fixed-wing, PX4

        def attack(sock: socket.socket) -> None:
            sock.sendto(spoof, tap.gcs_addr(0))
            replay(sock)
        return attack

    result, truth, atk, out = _fly(tmp_path, attack_for, period_s=0.002,
                                   after_s=END_FLOOD_AFTER_S)
    s = result.summary
    assert atk.rounds >= 100, "the attack never ran"
    assert _sent_home(out) == {1, 2, 3, 4, 5}
    # in RTL or LAND, in the air or already landed (the duplicates sent them home early)
    assert all(v.custom_mode in HOMEWARD for v in truth), truth
    # each vehicle's sysid heard from a second source: reported, its drone sent home (policy)
    assert {(k, "duplicate_sysid") for k in range(1, 6)} <= _kinds(s)
    assert s["status"] == "completed_with_events"


def test_a_second_vehicle_with_sysid_1_is_reported_as_a_duplicate(tmp_path: Path) -> None:
    import sitl_sim

    def impostor(swarm: Any, tap: Tap) -> contextlib.AbstractContextManager:
        """A second SITL vehicle with sysid 1, 200 m away, talking to vehicle 1's ground
        station socket once the mission flies (30 s of sim time after vehicle 1 is up)."""
        @contextlib.contextmanager
        def run() -> Iterator[None]:
            started = threading.Event()
            holder: dict[str, Any] = {}

            def go() -> None:
                t_up = None
                while not started.wait(0.1):
                    addr = tap.gcs_addr(0)
                    if t_up is None and swarm.vehicle(0).pos_m[2] > 95.0:
                        t_up = swarm.sim_time_s
                    if addr is not None and t_up is not None and swarm.sim_time_s > t_up + 30:
                        cfg = sitl_sim.SwarmConfig(
                            vehicles=[sitl_sim.VehicleConfig(sysid=1, start_x_m=200.0)],
                            speedup=SPEEDUP, base_port=0, udp_out=f"{addr[0]}:{addr[1]}")
                        holder["swarm"] = sitl_sim.start_swarm(cfg)
                        return
            t = threading.Thread(target=go, daemon=True)
            t.start()
            try:
                yield
            finally:
                started.set()
                t.join(5.0)
                if "swarm" in holder:
                    holder["swarm"].stop()
        return run()

    result, truth, _atk, out = _fly(tmp_path, lambda swarm, tap: lambda sock: None,
                                    extra=impostor)
    s = result.summary
    assert (1, "duplicate_sysid") in _kinds(s), s["safety_events"]
    assert s["status"] == "completed_with_events", (s.get("error"), s["safety_events"])
    assert _sent_home(out) == {1, 2, 3, 4, 5}
    assert all(v.custom_mode in HOMEWARD for v in truth), truth


def test_an_unsigned_land_from_a_third_party_is_reported_and_that_drone_left_alone(
        tmp_path: Path) -> None:
    def attack_for(swarm: Any, tap: Tap) -> Callable[[socket.socket], None]:
        m = mav2.MAVLink(None, srcSystem=200, srcComponent=190)
        land = m.command_long_encode(2, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0).pack(m)

        def attack(sock: socket.socket) -> None:
            sock.sendto(land, ("127.0.0.1", swarm.ports[1]))
        return attack

    # 60 s of sim time after the swarm is up: the mission is flying (the pre-flight is done)
    result, truth, atk, out = _fly(tmp_path, attack_for, once=True, after_s=60.0)
    s = result.summary
    assert atk.rounds == 1
    ev = [e for e in s["safety_events"] if e["sysid"] == 2 and e["kind"] == "mode_change"]
    assert ev and "LAND (9)" in ev[0]["text"], s["safety_events"]
    assert s["status"] == "completed_with_events"
    # after the LAND was seen, no more setpoints to vehicle 2 (the other station flies it)
    recs = list(read_tlog(out / "telemetry.tlog"))
    t_land = min(r.t_unix_s for r in recs if r.msg is not None and r.msg.get_srcSystem() == 2
                 and r.msg.get_type() == "HEARTBEAT" and r.msg.custom_mode == 9)
    late = [r for r in recs if r.msg is not None and r.msg.get_type() ==
            "SET_POSITION_TARGET_GLOBAL_INT" and r.msg.target_system == 2
            and r.t_unix_s > t_land + 2.0]
    assert late == []
    # the others flew on and were sent home; vehicle 2 landed (or, still up, was sent home)
    v2 = truth[1]
    assert (not v2.armed and v2.pos_m[2] < 1.0) or v2.custom_mode == RTL, v2
    assert all(v.custom_mode in HOMEWARD for i, v in enumerate(truth) if i != 1), truth


class _TimedView(NullView):
    def __init__(self) -> None:
        super().__init__()
        self.said: list[tuple[float, str]] = []
        self.first_tick = threading.Event()

    def say(self, text: str) -> None:
        super().say(text)
        self.said.append((time.monotonic(), text))

    def tick(self, info: dict[str, Any]) -> None:
        super().tick(info)
        self.first_tick.set()


def test_a_killed_sitl_is_noticed_within_5_s(tmp_path: Path) -> None:
    import sitl_sim

    mission = load_mission(small_mission(tmp_path, 600.0))
    view = _TimedView()
    killed: dict[str, float] = {}

    @contextlib.contextmanager
    def start(cfg: Any) -> Iterator[Any]:
        swarm = sitl_sim.start_swarm_process(cfg)

        def kill() -> None:
            if view.first_tick.wait(300.0):
                killed["t"] = time.monotonic()
                os.kill(swarm.pid, signal.SIGKILL)
        t = threading.Thread(target=kill, daemon=True)
        t.start()
        try:
            yield swarm
        finally:
            t.join(5.0)
            with contextlib.suppress(Exception):
                swarm.stop()

    out = tmp_path / "run"
    result = sim_mission(mission, out, speedup=SPEEDUP, view=view, start_swarm=start)
    s = result.summary
    assert "t" in killed
    stalled = [t for t, text in view.said if "SAFETY link_stalled" in text]
    assert stalled, view.messages
    assert stalled[0] - killed["t"] <= 5.0, stalled[0] - killed["t"]
    assert (None, "link_stalled") in _kinds(s)
    assert {(k, "link_lost") for k in range(1, 6)} <= _kinds(s)
    assert s["status"] == "failed"
    print(f"killed SITL noticed after {stalled[0] - killed['t']:.2f} s")
