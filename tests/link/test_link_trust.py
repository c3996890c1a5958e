"""Trust only what a vehicle says on its own link (docs/contracts.md §3.6), over real UDP on
loopback against the link peer: second sources for a sysid (another connection, another
address, another identity) are refused and reported, signed frames replayed onto another
connection are refused by signing, and what the vehicle did or another station commanded
without us is reported."""

from __future__ import annotations

import socket
import time

from linkpeer import FakeVehiclePeer
from pymavlink.dialects.v20 import ardupilotmega as mav2

from gcs_loc.link import LinkHub, VehicleSpec
from gcs_loc.link.tlog import read_tlog

KEY = bytes(range(32))


def _out(peer: FakeVehiclePeer) -> str:
    return f"udpout:127.0.0.1:{peer.port}"


def _events(hub: LinkHub, kind: str, timeout_s: float = 3.0) -> list:
    """Wait (on the registry's condition) until an event of ``kind`` was queued; every event
    drained meanwhile."""
    got: list = []

    def seen() -> bool:
        got.extend(hub.drain_events())
        return any(e.kind == kind for e in got)

    hub.registry.wait_for(seen, timeout_s)
    return got


def _hub_socket(hub: LinkHub, index: int) -> tuple[str, int]:
    return hub._conns[index].port._sock.getsockname()  # the attacker sniffed the link


def test_a_sysid_on_another_vehicles_link_is_refused_and_reported() -> None:
    # p2 hosts a second "vehicle 1" on vehicle 2's connection, in LAND (9) and armed
    with FakeVehiclePeer(sysids=(1,)) as p1, FakeVehiclePeer(sysids=(1, 2)) as p2, LinkHub(
        [VehicleSpec(1, _out(p1)), VehicleSpec(2, _out(p2))]
    ) as hub:
        p2.vehicles[1].custom_mode, p2.vehicles[1].armed = 9, True
        hub.wait_ready(5.0)
        events = _events(hub, "duplicate")
        # ten rounds of the impostor's telemetry (4 frames each), every one refused
        assert hub.registry.wait_for(lambda: hub.counters["messages_refused"] >= 40, 3.0)
        st = hub.state(1)
    dup = [e for e in events if e.kind == "duplicate"]
    assert [e.sysid for e in dup] == [1], events
    assert f"127.0.0.1:{p2.port}" in dup[0].text and "not on its own link" in dup[0].text
    assert st.custom_mode == 0 and not st.armed  # p1's vehicle 1, never the impostor's


def test_frames_from_another_address_on_a_udpout_link_are_refused() -> None:
    with FakeVehiclePeer() as peer, LinkHub([VehicleSpec(1, _out(peer))]) as hub, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as atk:
        hub.wait_ready(5.0)
        hub.set_mode(1, 4)
        hub.arm(1)
        hub.wait_state(1, lambda st: st.armed, 3.0, "arm")
        hub.drain_events()
        m = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
        disarmed_land = m.heartbeat_encode(2, 3, 1, 9, 4).pack(m)  # the vehicle's own identity
        for _ in range(120):
            atk.sendto(disarmed_land, _hub_socket(hub, 0))
        events = _events(hub, "duplicate")
        assert hub.registry.wait_for(lambda: hub.counters["messages_refused"] >= 120, 3.0)
        st = hub.state(1)
    dup = [e for e in events if e.kind == "duplicate"]
    assert len(dup) == 1 and dup[0].sysid == 1, events  # reported once, counted every time
    assert f"not 127.0.0.1:{peer.port}" in dup[0].text
    assert st.armed and st.custom_mode == 4


def test_a_heartbeat_claiming_another_identity_is_refused() -> None:
    with FakeVehiclePeer() as peer, LinkHub([VehicleSpec(1, _out(peer))]) as hub:
        hub.wait_ready(5.0)
        hub.set_mode(1, 4)
        hub.arm(1)
        hub.wait_state(1, lambda st: st.armed, 3.0, "arm")
        hub.drain_events()
        for _ in range(5):  # "disarmed, fixed-wing (1), PX4 (12)" from the vehicle's own address
            peer.send_from(mav2.MAVLink_heartbeat_message(1, 12, 0, 0, 3, 3), 1, 1)
        events = _events(hub, "duplicate")
        time.sleep(0.2)
        st = hub.state(1)
    dup = [e for e in events if e.kind == "duplicate"]
    assert len(dup) == 1 and "MAV_TYPE 1, autopilot 12" in dup[0].text, events
    assert st.armed and st.custom_mode == 4


def test_what_the_vehicle_did_without_our_command_is_reported() -> None:
    with FakeVehiclePeer() as peer, LinkHub([VehicleSpec(1, _out(peer))]) as hub:
        hub.wait_ready(5.0)
        hub.set_mode(1, 4)
        hub.arm(1)
        hub.set_mode(1, 5)  # commanded: not reported
        time.sleep(0.3)
        assert [e.kind for e in hub.drain_events()] == []
        with peer.lock:
            peer.vehicles[1].custom_mode = 9  # someone else switched it to LAND
        changed = _events(hub, "mode_change")
        with peer.lock:
            peer.vehicles[1].armed = False
        disarmed = _events(hub, "disarmed")
        hub.rtl(1)  # once we command RTL, it may land and disarm
        with peer.lock:
            peer.vehicles[1].armed = True
        time.sleep(0.2)
        with peer.lock:
            peer.vehicles[1].armed = False
        time.sleep(0.3)
        after_rtl = hub.drain_events()
        engaged = hub.engaged_sysids
    assert [(e.sysid, e.kind) for e in changed] == [(1, "mode_change")]
    assert "LAND (9)" in changed[0].text
    assert [(e.sysid, e.kind) for e in disarmed] == [(1, "disarmed")]
    assert [e.kind for e in after_rtl] == []
    assert engaged == [1]


def test_commands_of_another_station_on_the_link_are_reported() -> None:
    with FakeVehiclePeer() as peer, LinkHub([VehicleSpec(1, _out(peer))]) as hub:
        hub.wait_ready(5.0)
        # another GCS (200) sends LAND; one spoofing us (255/190) a setpoint; the vehicle
        # answers the other GCS's command
        peer.send_from(mav2.MAVLink_command_long_message(1, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0),
                       200, 190)
        peer.send_from(mav2.MAVLink_set_position_target_global_int_message(
            0, 1, 1, 6, 3576, 473977420, 84800000, 100.0, 0, 0, 0, 0, 0, 0, 0, 0), 255, 190)
        peer.send_from(mav2.MAVLink_command_ack_message(21, 0, 0, 0, 200, 190), 1, 1)
        got: list = []

        def three() -> bool:
            got.extend(hub.drain_events())
            return sum(e.kind == "foreign_command" for e in got) >= 3

        hub.registry.wait_for(three, 3.0)
    texts = sorted(e.text for e in got if e.kind == "foreign_command")
    assert len(texts) == 3, got
    assert any("COMMAND_LONG 21 from system 200/190" in t for t in texts)
    assert any("SET_POSITION_TARGET_GLOBAL_INT from system 255/190" in t for t in texts)
    assert any("answered command 21 of system 200" in t for t in texts)


def test_a_signed_frame_replayed_onto_another_connection_is_refused_by_signing(tmp_path) -> None:
    tlog = tmp_path / "t.tlog"
    with FakeVehiclePeer(sysids=(1,), signing_key=KEY) as p1, \
            FakeVehiclePeer(sysids=(2,), signing_key=KEY) as p2, \
            LinkHub([VehicleSpec(1, _out(p1)), VehicleSpec(2, _out(p2))], tlog_path=tlog,
                    signing_key=KEY) as hub, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as atk:
        hub.wait_ready(5.0)
        # genuine signed frames of vehicle 1, as they were on its own link: at least 4 of them
        # (wait_ready needs only 2: take more frames as they arrive, each wait on the hub)
        captured: list = []
        deadline = time.monotonic() + 5.0
        while len(captured) < 4 and time.monotonic() < deadline:
            rx = hub.counters["messages_rx"]
            hub.registry.wait_for(lambda rx=rx: hub.counters["messages_rx"] > rx, 1.0)
            hub.flush_tlog()
            captured = [r.raw for r in read_tlog(tlog)
                        if r.msg is not None and r.msg.get_srcSystem() == 1]
        assert len(captured) >= 4 and all(raw[2] & 0x01 for raw in captured)
        before = hub.counters
        for raw in captured:
            atk.sendto(raw, _hub_socket(hub, 1))  # onto vehicle 2's connection
            atk.sendto(raw, _hub_socket(hub, 0))  # and back onto its own, from elsewhere
        n = 2 * len(captured)
        assert hub.registry.wait_for(
            lambda: hub.counters["messages_bad"] >= before["messages_bad"] + n, 3.0)
        after = hub.counters
        assert not hub.state(1).lost and not hub.state(2).lost
    # refused as replays by the shared signing streams, before any state was looked at
    assert after["messages_unsigned"] - before["messages_unsigned"] >= n
    assert after["messages_refused"] == before["messages_refused"]


def test_the_vehicle_clock_hands_over_a_loss_while_vehicle_time_stands_still() -> None:
    """Over UDP against the link peer: the drone falls silent, vehicle time stops; the clock's
    wait wakes for the loss event (noticed ~lost_after_s after the silence), then fails at its
    stall timeout."""
    import pytest

    from gcs_loc.errors import VehicleTimeout
    from gcs_loc.service.clock import HubVehicleClock

    noticed: list[tuple[float, list]] = []
    with FakeVehiclePeer() as peer, LinkHub([VehicleSpec(1, f"udpout:127.0.0.1:{peer.port}")],
                                            lost_after_s=0.4) as hub:
        hub.wait_ready(5.0)
        clock = HubVehicleClock(hub, [1], stall_timeout_s=1.5,
                                on_event=lambda: noticed.append((time.monotonic(),
                                                                 hub.drain_events())))
        t_now = clock.now_s()
        peer.set_heartbeat(1, False)
        t_silent = time.monotonic()
        with pytest.raises(VehicleTimeout, match="stood still"):
            clock.wait_until(t_now + 1e6)
        t_failed = time.monotonic()
    assert noticed and [(e.sysid, e.kind) for e in noticed[0][1]] == [(1, "lost")]
    assert noticed[0][0] - t_silent < 0.4 + 0.5
    assert 1.4 <= t_failed - t_silent < 1.5 + 0.5


def test_a_signed_frame_for_another_link_id_is_refused() -> None:
    """A vehicle signs for one link id on its connection; a genuinely keyed frame of it signed
    for another link (its other radio, say) is a second source there."""
    from linkpeer import _codec

    with FakeVehiclePeer(signing_key=KEY) as peer, LinkHub(
        [VehicleSpec(1, _out(peer))], signing_key=KEY
    ) as hub:
        hub.wait_ready(5.0)
        hub.drain_events()
        other = _codec(1, 1, KEY, True, link_id=7)
        for _ in range(3):  # LAND, disarmed, from the vehicle's own address
            peer.send_bytes(mav2.MAVLink_heartbeat_message(2, 3, 1, 9, 4, 3).pack(other))
        events = _events(hub, "duplicate")
        st = hub.state(1)
    dup = [e for e in events if e.kind == "duplicate"]
    assert len(dup) == 1 and "signed for link 7, while it signs for link 0" in dup[0].text, events
    assert st.custom_mode == 0
