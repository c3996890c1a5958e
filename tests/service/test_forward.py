"""``--forward CONN`` (docs/contracts.md §4.8): every drone's traffic passed on, byte for byte, to
other ground stations, the estimate each tick as ``ADSB_VEHICLE`` callsign ``EMITTER``, and
nothing from the forwarded side reaching the drones unless ``--forward-commands``.

Real parts throughout: UDP on loopback, real pymavlink clients on the forward endpoints, a real
``gcs-loc sim`` (the swarm in its own process, or in this one where its truth is read), and
MAVProxy itself on a forward port.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import select
import shutil
import socket
import subprocess
import sys
import threading
import time
from typing import Any

import pytest
from pymavlink import mavutil
from reliability.flights import FlightThread, SwarmTruth

from gcs_loc.cli import main
from gcs_loc.cli.run import _forwarder, _with_forward
from gcs_loc.errors import InputError
from gcs_loc.geo import LocalFrame
from gcs_loc.link.codec import make_codec, mavlink2
from gcs_loc.link.forward import ADSB_COMPID, EMITTER_CALLSIGN, EMITTER_ICAO, Forwarder
from gcs_loc.mission import load_mission
from gcs_loc.service.live import NullView
from gcs_loc.service.runner import RunnerSettings
from gcs_loc.service.session import sim_mission

from .test_sim_integration import short_mission

FRAME = LocalFrame(47.397742, 8.545594, 488.0)
CLIENT_SYSID = 250  # the forwarded station (not 255, the service's own)
COPTER_GUIDED, COPTER_LAND = 4, 9


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _Client:
    """A pymavlink station on a forward endpoint, collecting every datagram on a thread.
    ``conn`` is its own side: ``udpin:`` listens for a ``--forward udpout:``; ``udpout:`` talks
    to a ``--forward udpin:`` (and sends a HEARTBEAT every 0.2 s so that it is heard early).

    The reader thread only takes datagrams off the socket; they are parsed when read
    (:attr:`got`). Parsing each frame on the reader thread, as ``recv_match`` does, let a busy
    2-core machine overflow the socket's receive buffer at ``--speedup 60``, and a dropped
    datagram is an estimate the test then misses (CI, stop 22)."""

    def __init__(self, conn: str) -> None:
        self.mav = mavutil.mavlink_connection(conn, source_system=CLIENT_SYSID,
                                              source_component=190)
        self.talks = conn.startswith("udpout")
        self._datagrams: list[bytes] = []
        self._parsed = 0
        self._got: list[Any] = []
        self._raw: list[bytes] = []
        self._codec = make_codec(0, 0)
        # MAVLink 2 from the first frame: pymavlink's own sender starts in MAVLink 1 and
        # switches only when its reader hears MAVLink 2, which this reader bypasses
        self._tx = make_codec(CLIENT_SYSID, 190)
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        sock = self.mav.port
        next_hb = 0.0
        while not self._stop.is_set():
            if self.talks and time.monotonic() >= next_hb:
                self._send(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))  # GCS
                next_hb = time.monotonic() + 0.2
            ready, _, _ = select.select([sock], [], [], 0.05)
            while ready:
                try:
                    data = sock.recv(65536)
                except (BlockingIOError, ConnectionRefusedError):
                    break
                with self._lock:
                    self._datagrams.append(data)
                ready, _, _ = select.select([sock], [], [], 0.0)

    def command_long(self, *args: float) -> None:
        """``COMMAND_LONG_SEND(*args)``, not interleaved with the reader's heartbeats."""
        self._send(mavlink2.MAVLink_command_long_message(*args))

    def _send(self, msg: Any) -> None:
        with self._send_lock:  # one sequence, never two frames interleaved
            self.mav.write(msg.pack(self._tx))

    def _parse(self) -> None:
        with self._lock:
            new, self._parsed = self._datagrams[self._parsed:], len(self._datagrams)
        for data in new:
            for m in self._codec.parse_buffer(data) or []:
                if m.get_type() != "BAD_DATA":
                    self._got.append(m)
                    self._raw.append(bytes(m.get_msgbuf()))

    @property
    def got(self) -> list[Any]:
        self._parse()
        return self._got

    @property
    def raw(self) -> list[bytes]:
        self._parse()
        return self._raw

    def heartbeat_sysids(self) -> set[int]:
        return {m.get_srcSystem() for m in self.got if m.get_type() == "HEARTBEAT"
                and m.autopilot != 8}

    def estimates(self) -> list[Any]:
        return [m for m in self.got if m.get_type() == "ADSB_VEHICLE"]

    def wait(self, what: str, cond: Any, timeout_s: float = 60.0) -> None:
        t_end = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > t_end:
                raise AssertionError(f"the forwarded station never saw {what}")
            time.sleep(0.1)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.mav.close()


# ---------------------------------------------------------------------- bad input


@pytest.mark.parametrize("conn", ["tcp:127.0.0.1:5760", "udpout:127.0.0.1", "udpout::14550",
                                  "udpin:0.0.0.0:99999", "/dev/ttyUSB0", "14550"])
def test_a_bad_forward_connection_is_one_line_naming_the_option(tmp_path, capsys, conn) -> None:
    mission = short_mission(tmp_path, 60.0)
    assert main(["sim", str(mission), "--quiet", "--forward", conn]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--forward" in err[0] and conn in err[0], err


def test_forward_commands_without_forward_and_a_port_in_use_are_bad_input(tmp_path,
                                                                          capsys) -> None:
    mission = short_mission(tmp_path, 60.0)
    assert main(["sim", str(mission), "--quiet", "--out", str(tmp_path / "a"),
                 "--forward-commands"]) == 2
    assert "--forward-commands needs --forward" in capsys.readouterr().err
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        with pytest.raises(InputError, match=f"--forward: cannot listen on udpin:127.0.0.1:{port}"):
            Forwarder([f"udpin:127.0.0.1:{port}"])


# ---------------------------------------------------------------------- the forwarder alone


def test_frames_go_out_byte_for_byte_signed_ones_too_and_the_estimate_is_adsb() -> None:
    port = _free_udp_port()
    client = _Client(f"udpin:127.0.0.1:{port}")
    dead = _free_udp_port()  # nobody listens there: costs nothing, fails nothing
    fwd = Forwarder([f"udpout:127.0.0.1:{dead}", f"udpout:127.0.0.1:{port}"],
                    estimate_sysids=[2, 4])
    try:
        key = bytes(range(32))
        vehicle = make_codec(3, 1, key, link_id=7)  # a signed vehicle frame
        signed = bytes(mavlink2.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(vehicle))
        assert signed[2] & 0x01  # the signed flag
        for _ in range(200):
            fwd.forward(signed)
        assert fwd.send_estimate(47.4, 8.55, 488.0, 90.0, 2.5)
        assert fwd.send_estimate(47.4, 8.55, 488.0, 90.0, 2.5)
        client.wait("the estimates", lambda: len(client.estimates()) >= 4)
    finally:
        fwd.close()
        client.stop()
    assert client.raw[:200] == [signed] * 200  # as received, the signature kept
    est = client.estimates()
    # once from each estimate system id, each with its own sequence numbers
    assert [(m.get_srcSystem(), m.get_srcComponent(), m.get_seq()) for m in est] == [
        (2, ADSB_COMPID, 0), (4, ADSB_COMPID, 0), (2, ADSB_COMPID, 1), (4, ADSB_COMPID, 1)]
    for m in est:
        assert m.callsign == EMITTER_CALLSIGN and m.ICAO_address == EMITTER_ICAO
        assert (m.lat, m.lon, m.altitude) == (474000000, 85500000, 488000)
        assert (m.heading, m.hor_velocity) == (9000, 250) and m.flags & 0x1F == 0x1F
    s = fwd.summary()
    assert s["frames_forwarded"] == 200 and s["estimates_sent"] == 2 and s["send_errors"] == 0


@pytest.mark.parametrize("commands", [False, True], ids=["dropped", "relayed"])
def test_what_the_forwarded_side_sends_is_dropped_and_counted_unless_commands_are_relayed(
        commands) -> None:
    port = _free_udp_port()
    fwd = Forwarder([f"udpin:127.0.0.1:{port}"], commands=commands)
    relayed: list[tuple[bytes, int]] = []
    fwd.relay_to = lambda buf, target: relayed.append((buf, target)) or True
    client = _Client(f"udpout:127.0.0.1:{port}")
    try:
        client.command_long(3, 1, 176, 0, 1, COPTER_LAND, 0, 0, 0, 0, 0)
        client.wait("its frames counted", lambda: fwd.summary()["frames_received"] >= 2)
        # the udpin endpoint learnt the client's address: forwarded frames reach it
        fwd.forward(bytes(mavlink2.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(
            make_codec(1, 1))))
        client.wait("a forwarded frame", lambda: client.heartbeat_sysids() == {1})
    finally:
        client.stop()
        fwd.close()
    s = fwd.summary()
    if commands:
        assert s["frames_dropped"] == 0 and s["frames_relayed"] == s["frames_received"]
        cmd = [(b, t) for b, t in relayed if b[7:10] == (76).to_bytes(3, "little")]
        assert len(cmd) == 1 and cmd[0][1] == 3  # COMMAND_LONG, byte for byte, to sysid 3
    else:
        assert relayed == [] and s["frames_relayed"] == 0
        assert s["frames_dropped"] == s["frames_received"] >= 2 and s["commands_dropped"] == 1


# ---------------------------------------------------------------------- a real gcs-loc sim


@pytest.mark.integration
def test_two_forward_stations_see_every_drone_and_the_estimate_every_tick(tmp_path) -> None:
    mpath = short_mission(tmp_path, 120.0)
    out = tmp_path / "run"
    p_out, p_in = _free_udp_port(), _free_udp_port()
    listening = _Client(f"udpin:127.0.0.1:{p_out}")  # gcs-loc sends to it (udpout)
    talking = _Client(f"udpout:127.0.0.1:{p_in}")  # it talks to gcs-loc's udpin
    try:
        code = main(["sim", str(mpath), "--out", str(out), "--quiet", "--speedup", "60",
                     "--forward", f"udpout:127.0.0.1:{p_out}",
                     "--forward", f"udpin:127.0.0.1:{p_in}"])
    finally:
        listening.stop()
        talking.stop()
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    with open(out / "track.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["est_x_m"]]
    assert s["ticks"] == 4 and len(rows) == 4
    for client in (listening, talking):
        assert client.heartbeat_sysids() == {1, 2, 3, 4, 5}
        kinds = {m.get_type() for m in client.got}
        assert {"GLOBAL_POSITION_INT", "NAMED_VALUE_FLOAT", "SYS_STATUS"} <= kinds
        for sysid in range(1, 6):  # from every drone's system id, one per tick with an estimate
            est = [m for m in client.estimates() if m.get_srcSystem() == sysid]
            assert len(est) == len(rows), (sysid, len(est))
            for m, row in zip(est, rows, strict=True):
                lat, lon, _ = FRAME.to_geodetic(float(row["est_x_m"]), float(row["est_y_m"]),
                                                0.0)
                assert m.callsign == "EMITTER" and m.get_srcComponent() == ADSB_COMPID
                assert abs(m.lat - float(lat) * 1e7) <= 1 and abs(m.lon - float(lon) * 1e7) <= 1
    f = s["forward"]
    assert list(s)[-1] == "forward"
    assert f["endpoints"] == [f"udpout:127.0.0.1:{p_out}", f"udpin:127.0.0.1:{p_in}"]
    assert f["estimates_sent"] == 4 and f["frames_forwarded"] > 100 and not f["commands_relayed"]
    # the talking station's heartbeats: dropped, counted, never relayed
    assert f["frames_dropped"] == f["frames_received"] > 0 and f["frames_relayed"] == 0


@pytest.mark.integration
@pytest.mark.parametrize("relay", [False, True], ids=["dropped", "forward-commands"])
def test_a_command_from_the_forwarded_side_reaches_the_drones_only_with_forward_commands(
        tmp_path, relay) -> None:
    mission = load_mission(short_mission(tmp_path, 600.0))
    port = _free_udp_port()
    args = argparse.Namespace(forward=[f"udpin:127.0.0.1:{port}"], forward_commands=relay)
    fwd = _forwarder(args, mission)
    sim = SwarmTruth()
    client = _Client(f"udpout:127.0.0.1:{port}")
    flight = FlightThread(lambda: sim_mission(mission, tmp_path / "out", 10.0, 3,
                                              _with_forward(NullView(), fwd, mission),
                                              settings=RunnerSettings(solver_process=False),
                                              start_swarm=sim, forwarder=fwd)).start()
    try:
        client.wait("a first estimate", lambda: client.estimates(), timeout_s=120.0)
        truth = sim.swarm
        assert truth.vehicle(2).custom_mode == COPTER_GUIDED and truth.vehicle(2).armed
        for _ in range(3):  # uav3: LAND, as QGroundControl's Land button sends it
            client.command_long(3, 1, 176, 0, 1, COPTER_LAND, 0, 0, 0, 0, 0)
            time.sleep(0.3)
        t_end = time.monotonic() + 5.0
        while time.monotonic() < t_end and truth.vehicle(2).custom_mode != COPTER_LAND:
            time.sleep(0.1)
        mode_now = truth.vehicle(2).custom_mode  # the SITL's own state
        others = [truth.vehicle(i).custom_mode for i in (0, 1, 3, 4)]
    finally:
        client.stop()
        flight.join()
        fwd.close()
    s = flight.outcome().summary
    events = [e for e in s["safety_events"] if e["kind"] == "mode_change"]
    assert others == [COPTER_GUIDED] * 4
    if relay:
        assert mode_now == COPTER_LAND
        assert [e["sysid"] for e in events] == [3], s["safety_events"]
        assert s["forward"]["frames_relayed"] >= 3 and s["forward"]["commands_dropped"] == 0
    else:
        assert mode_now == COPTER_GUIDED
        assert events == [], s["safety_events"]
        assert s["forward"]["commands_dropped"] == 3 and s["forward"]["frames_relayed"] == 0
    assert s["vehicles_landed"] == 5, s["vehicle_end_states"]
    # the SITL's truth once the service let go: every drone down and disarmed (uav3, landed
    # where it was by the relayed command, is not home)
    assert len(sim.at_exit) == 5 and sim.not_down() == []


# ---------------------------------------------------------------------- MAVProxy


@pytest.mark.integration
def test_mavproxy_on_a_forward_port_sees_every_drone_and_the_estimate(tmp_path) -> None:
    mavproxy = shutil.which("mavproxy.py", path=os.path.dirname(sys.executable))
    if mavproxy is None:
        pytest.fail("mavproxy.py is needed (the Makefile's dev install puts MAVProxy in the venv)")
    mpath = short_mission(tmp_path, 300.0)
    port = _free_udp_port()
    # MAVProxy reads its commands from stdin (the notes: --cmd runs before the first heartbeat)
    proc = subprocess.Popen(
        [sys.executable, mavproxy, f"--master=udpin:127.0.0.1:{port}", "--no-state",
         "--state-basedir", str(tmp_path), "--default-modules", "adsb"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        cwd=tmp_path, text=True, env={**os.environ, "TERM": "dumb"})
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")),
                              daemon=True)
    reader.start()
    box: dict[str, Any] = {}

    def ask() -> None:  # what MAVProxy made of the estimate, every second of the mission
        while "code" not in box:
            time.sleep(1.0)
            try:
                proc.stdin.write("adsb status\nstatus ADSB_VEHICLE\n")
                proc.stdin.flush()
            except (BrokenPipeError, ValueError):
                return

    asker = threading.Thread(target=ask, daemon=True)
    asker.start()
    try:
        box["code"] = main(["sim", str(mpath), "--out", str(tmp_path / "run"), "--quiet",
                            "--speedup", "20", "--forward", f"udpout:127.0.0.1:{port}"])
    finally:
        box.setdefault("code", None)
        asker.join(timeout=5)
        proc.terminate()  # MAVProxy has no exit command on a piped console
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=15)
        reader.join(timeout=5)
        proc.stdin.close()
        proc.stdout.close()
    text = "".join(lines)
    (tmp_path / "mavproxy.out").write_text(text)
    assert box["code"] == 0
    for sysid in range(1, 6):
        assert f"Detected vehicle {sysid}:1 on link 0" in text, text[-3000:]
    # its adsb module holds the estimate as traffic (MAVProxy 1.8.75 never computes a threat's
    # distance, so the per-threat line of "adsb status" fails; the count is right) ...
    assert "total threat count: 1" in text, text[-3000:]
    # ... and the message itself, from drone 1's ADS-B component, callsign EMITTER
    assert "callsign : EMITTER" in text and "ICAO_address : 999" in text, text[-3000:]
