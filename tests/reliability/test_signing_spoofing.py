"""Signing end to end: a signed mission against a signed sitl_sim swarm, with an attacker on the
link who does not hold the key. The attacker sends, at every vehicle, unsigned and wrongly signed
disarm, LAND, RTL and far-away setpoints (some with a forged far-future timestamp), and at the
ground station spoofed RSS and positions. Nothing of it is obeyed or estimated from, and the real
ground station is never locked out."""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from gcs_loc.errors import InputError
from gcs_loc.link import LinkHub, VehicleSpec
from gcs_loc.link.codec import mavlink2
from gcs_loc.link.tlog import read_tlog
from gcs_loc.mission import CheckScope, load_mission
from gcs_loc.service.live import NullView
from gcs_loc.service.session import _signing_key, sim_mission

from .flights import constraint_problems, small_mission

KEY = bytes(range(32))
WRONG = bytes(range(100, 132))
FAR_FUTURE = int((time.time() + 10 * 365 * 86400 - 1420070400) * 1e5)


def _codec(sysid: int, compid: int, key: bytes | None, future: bool = False) -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = FAR_FUTURE if future else int((time.time() - 1420070400) * 1e5)
    return mav


def _attack_frames(target: int) -> list[bytes]:
    """What a keyless attacker playing the GCS (sysid 255) sends to vehicle ``target``."""
    out = []
    for key, future in ((None, False), (WRONG, False), (WRONG, True)):
        m = _codec(255, 190, key, future)
        out += [
            m.command_long_encode(target, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0).pack(m),  # disarm
            m.command_long_encode(target, 1, 176, 0, 1, 9, 0, 0, 0, 0, 0).pack(m),  # LAND
            m.command_long_encode(target, 1, 20, 0, 0, 0, 0, 0, 0, 0, 0).pack(m),  # RTL
            m.set_position_target_global_int_encode(  # 5 km west, outside the geofence
                0, target, 1, 6, 3576, 473977420, 84800000, 100.0, 0, 0, 0, 0, 0, 0, 0, 0
            ).pack(m),
        ]
    return out


class KeylessAttacker:
    """A thread that floods every vehicle port with :func:`_attack_frames` at ~20 Hz."""

    def __init__(self, ports: list[int]):
        self.ports = ports
        self.sent = 0
        self._stop = threading.Event()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        frames = [(p, _attack_frames(i + 1)) for i, p in enumerate(self.ports)]
        while not self._stop.wait(0.05):
            for port, fs in frames:
                for f in fs:
                    self._sock.sendto(f, ("127.0.0.1", port))
                    self.sent += 1

    def __enter__(self) -> KeylessAttacker:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self._sock.close()


@pytest.mark.integration
def test_signed_mission_is_flown_while_a_keyless_attacker_floods_the_vehicles(
        tmp_path: Path) -> None:
    import sitl_sim

    key_file = tmp_path / "mission.key"
    key_file.write_text(KEY.hex() + "\n")
    mission = load_mission(small_mission(tmp_path, 240.0, signing_key=str(key_file)))
    seen: dict[str, object] = {}
    real_start = sitl_sim.start_swarm

    @contextlib.contextmanager
    def start_with_attacker(cfg):  # the attacker is on the link from before the pre-flight
        with real_start(cfg) as swarm, KeylessAttacker(list(swarm.ports)) as attacker:
            seen["swarm"], seen["attacker"] = swarm, attacker
            yield swarm
            seen["counters"] = [swarm.counters(i) for i in range(len(swarm.ports))]

    out = tmp_path / "run"
    result = sim_mission(mission, out, speedup=30.0, view=NullView(),
                         start_swarm=start_with_attacker)
    s = result.summary
    assert result.status == "completed", s.get("error")
    assert s["ticks"] == mission.ticks and s["vehicles_lost"] == 0
    assert constraint_problems(s, mission.constraints) == []
    assert seen["attacker"].sent > 1000
    for c in seen["counters"]:
        assert c["rx_unsigned"] > 50 and c["rx_bad_signature"] > 50
    # gcs-loc signed everything it sent; no vehicle ever reported LAND (9) before gcs-loc's
    # own LAND over its home at the end (docs/contracts.md §3.6)
    sent, landing = 0, set()
    for rec in read_tlog(out / "telemetry.tlog"):
        if rec.msg is None:
            continue
        if rec.msg.get_srcSystem() == 255:
            sent += 1
            assert rec.raw[2] & 0x01, f"unsigned {rec.msg.get_type()} sent"  # incompat: signed
            if rec.msg.get_type() == "COMMAND_LONG" and rec.msg.command == 21:
                landing.add(rec.msg.target_system)
        elif rec.msg.get_type() == "HEARTBEAT" and rec.msg.get_srcSystem() not in landing:
            assert rec.msg.custom_mode != 9
    assert sent > 500


@pytest.mark.integration
def test_spoofed_rss_and_positions_never_reach_the_ground_station() -> None:
    from sitl_sim import SwarmConfig, VehicleConfig, start_swarm

    cfg = SwarmConfig(vehicles=[VehicleConfig(sysid=1)], speedup=20.0, base_port=0,
                      signing_key=KEY.hex())
    with start_swarm(cfg) as swarm:
        hub = LinkHub([VehicleSpec(1, f"udpout:127.0.0.1:{swarm.ports[0]}")], signing_key=KEY)
        with hub, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as atk:
            hub.wait_ready(10.0)
            gcs_addr = hub._conns[0].port._sock.getsockname()  # the attacker sniffed the link
            frames = []
            for key, future in ((None, False), (WRONG, False), (WRONG, True)):
                m = _codec(1, 1, key, future)
                frames += [m.named_value_float_encode(10**6, b"RSS", 99.0).pack(m),
                           m.global_position_int_encode(10**6, 0, 0, 0, 0, 0, 0, 0, 0).pack(m),
                           m.heartbeat_encode(2, 3, 0x81, 9, 4).pack(m)]
            bad0 = hub.counters["messages_bad"]
            for _ in range(20):
                for f in frames:
                    atk.sendto(f, gcs_addr)
            n = 20 * len(frames)
            assert hub.registry.wait_for(lambda: hub.counters["messages_bad"] >= bad0 + n, 5.0)
            assert hub.counters["messages_unsigned"] >= n
            # the genuine vehicle is still heard after the forged far-future frames
            hb0 = hub.state(1).time_boot_ms
            st = hub.wait_state(1, lambda s: s.time_boot_ms > hb0 + 2000, 5.0, "keep talking")
            assert st.custom_mode != 9 and not st.lost
            rss = hub.drain_rss()
            pos = hub.drain_positions()
            assert rss and all(r.rss_dbm != 99.0 for r in rss)
            assert pos and all(abs(p.lat_deg - 47.397742) < 0.01 for p in pos)
            # and it still obeys the real GCS
            hub.set_mode(1, 4)
            hub.arm(1)
            assert hub.wait_state(1, lambda s: s.armed, 5.0, "arm").armed


def test_a_malformed_signing_key_is_refused_before_anything_flies(tmp_path: Path) -> None:
    for bad in ("abc", "zz" * 32, str(tmp_path / "missing.key")):
        path = small_mission(tmp_path, 60.0, signing_key=bad)
        with pytest.raises(InputError, match="signing_key: must be 64 hex digits"):
            load_mission(path)  # validate, fly and sim refuse it when reading the mission
        # and the key itself, should a Mission be made some other way
        mission = load_mission(path, CheckScope(files=False))
        with pytest.raises(InputError, match="signing_key"):
            _signing_key(mission)
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    assert _signing_key(load_mission(small_mission(tmp_path, 60.0, signing_key=str(raw)))) == KEY
    assert np.array_equal(np.frombuffer(_signing_key(load_mission(small_mission(
        tmp_path, 60.0, signing_key=KEY.hex()))), np.uint8), np.arange(32, dtype=np.uint8))
