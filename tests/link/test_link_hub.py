"""LinkHub against a real loopback peer (UDP sockets, the pymavlink codec, threads)."""

from __future__ import annotations

import math
import time

import pytest
from linkpeer import HOME_AMSL_M, LAT0_DEG, FakeVehiclePeer
from pymavlink.dialects.v20 import ardupilotmega as mav2

from gcs_loc.errors import CommandRejected, VehicleError, VehicleTimeout
from gcs_loc.link import LinkHub, VehicleSpec
from gcs_loc.link.base import SETPOINT_TYPE_MASK

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]


def _free_udp_port() -> int:
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _out(peer: FakeVehiclePeer) -> str:
    return f"udpout:127.0.0.1:{peer.port}"


def test_first_packet_is_a_gcs_heartbeat_and_ready_fills_state():
    with FakeVehiclePeer() as peer, LinkHub([VehicleSpec(1, _out(peer))]) as hub:
        hub.wait_ready(5.0)
        st = hub.wait_state(1, lambda s: s.battery_remaining_pct >= 0, 2.0, "report battery")
        first = peer.first_datagram
        assert first is not None and first[0] == 0xFD  # MAVLink 2
        m = mav2.MAVLink(None).parse_buffer(first)[0]
        assert m.get_type() == "HEARTBEAT"
        assert (m.get_srcSystem(), m.get_srcComponent()) == (255, 190)
        assert (m.type, m.autopilot) == (6, 8)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
    assert st.heard and not st.lost
    assert st.lat_deg == pytest.approx(LAT0_DEG + 1e-5, abs=1e-7)
    assert st.alt_amsl_m == pytest.approx(HOME_AMSL_M)
    assert (st.vn_mps, st.ve_mps, st.vd_mps) == pytest.approx((1.5, -2.5, 0.1))
    assert st.battery_voltage_v == pytest.approx(12.4)
    assert st.battery_remaining_pct == 87
    assert st.position_time_boot_ms >= 0 and st.time_boot_ms >= st.position_time_boot_ms


def test_wait_ready_names_the_silent_vehicles():
    silent_port = _free_udp_port()
    with FakeVehiclePeer(sysids=(1,)) as peer:
        specs = [
            VehicleSpec(1, _out(peer)),
            VehicleSpec(2, _out(peer)),  # shares the peer's link but nobody answers as 2
            VehicleSpec(3, f"udpout:127.0.0.1:{silent_port}"),
        ]
        with LinkHub(specs) as hub:
            t0 = time.monotonic()
            with pytest.raises(VehicleTimeout) as ei:
                hub.wait_ready(0.6)
            assert time.monotonic() - t0 == pytest.approx(0.6, abs=0.4)
    assert ei.value.sysids == [2, 3]
    msg = str(ei.value)
    assert "2 (no heartbeat or position)" in msg and "3 (no heartbeat or position)" in msg
    assert "1 (" not in msg


def test_mode_arm_takeoff_are_acknowledged_and_confirmed():
    with FakeVehiclePeer() as peer, LinkHub([VehicleSpec(1, _out(peer))]) as hub:
        hub.wait_ready(5.0)
        hub.set_mode(1, 4)
        assert hub.state(1).custom_mode == 4  # set_mode waits for the heartbeat in GUIDED
        hub.arm(1)
        hub.takeoff(1, 25.0)
        hub.wait_state(1, lambda s: s.armed, 2.0, "report armed")
        hub.rtl(1)
        hub.land(1)
        cmds = peer.received_of("COMMAND_LONG")
        counters = hub.counters
    assert [c.command for c in cmds] == [176, 400, 22, 20, 21]
    mode = cmds[0]
    assert (mode.param1, mode.param2, mode.target_system, mode.target_component) == (1, 4, 1, 1)
    assert cmds[1].param1 == 1
    assert cmds[2].param7 == pytest.approx(25.0)
    assert counters["commands_sent"] == 5 and counters["command_resends"] == 0


def test_denied_command_raises_command_rejected():
    with FakeVehiclePeer(ack_policy={400: 4}) as peer, LinkHub([VehicleSpec(1, _out(peer))]) as hub:
        hub.wait_ready(5.0)
        with pytest.raises(CommandRejected) as ei:
            hub.arm(1)
    assert (ei.value.result, ei.value.command, ei.value.sysid) == (4, 400, 1)
    assert "vehicle sysid 1 rejected arming" in str(ei.value)


def test_in_progress_then_accepted_is_one_send():
    with FakeVehiclePeer(ack_policy={22: [5, 0]}) as peer, LinkHub(
        [VehicleSpec(1, _out(peer))], command_resend_s=0.2
    ) as hub:
        hub.wait_ready(5.0)
        hub.takeoff(1, 10.0)
        assert len(peer.received_of("COMMAND_LONG")) == 1


def test_silence_resends_identical_command_then_times_out():
    with FakeVehiclePeer(ack_policy={22: None}) as peer, LinkHub(
        [VehicleSpec(1, _out(peer))], command_resend_s=0.1, command_tries=3
    ) as hub:
        hub.wait_ready(5.0)
        t0 = time.monotonic()
        with pytest.raises(VehicleTimeout, match="did not acknowledge takeoff"):
            hub.takeoff(1, 10.0)
        elapsed = time.monotonic() - t0
        counters = hub.counters
        sent = peer.received_of("COMMAND_LONG")
    assert len(sent) == 3
    assert len({bytes(m.get_payload()) for m in sent}) == 1  # identical payloads
    assert counters["command_resends"] == 2
    assert 0.25 <= elapsed < 1.5  # three waits of 0.1 s, no more


def test_foreign_sysids_companions_and_radios_are_counted_never_acted_on():
    with FakeVehiclePeer() as peer, LinkHub([VehicleSpec(1, _out(peer))]) as hub:
        hub.wait_ready(5.0)
        mode_before = hub.state(1).custom_mode
        hub.drain_positions()
        # a foreign vehicle (sysid 7), a radio (51/68), sysid 0, and a camera of vehicle 1
        peer.send_from(mav2.MAVLink_heartbeat_message(2, 3, 129, 9, 4, 3), 7, 1)
        peer.send_from(
            mav2.MAVLink_global_position_int_message(1, 0, 0, 0, 0, 0, 0, 0, 0), 7, 1
        )
        peer.send_from(mav2.MAVLink_radio_status_message(200, 190, 0, 80, 70, 0, 0), 51, 68)
        peer.send_from(mav2.MAVLink_heartbeat_message(2, 3, 129, 9, 4, 3), 0, 1)
        peer.send_from(mav2.MAVLink_heartbeat_message(30, 8, 0, 99, 4, 3), 1, 100)
        # HEARTBEAT with MAV_AUTOPILOT_INVALID even from component 1 is not the autopilot's
        peer.send_from(mav2.MAVLink_heartbeat_message(18, 8, 0, 99, 4, 3), 1, 1)
        # the predicate runs under the registry's (re-entrant) lock, on every update
        hub.wait_state(
            1,
            lambda s: hub.counters["messages_ignored"] >= 2 and hub.counters["messages_foreign"] >= 4,
            2.0,
            "see the strangers",
        )
        hub.wait_vehicle_time(hub.state(1).time_boot_ms / 1000 + 0.2, 2.0)
        counters = hub.counters
        st = hub.state(1)
        positions = hub.drain_positions()
        with pytest.raises(VehicleError, match="not in the mission"):
            hub.state(7)
    assert counters["messages_foreign"] == 4
    assert counters["messages_ignored"] == 2
    assert st.custom_mode == mode_before and not st.armed
    assert positions and {p.sysid for p in positions} == {1}


def test_lost_after_silence_and_regained_companion_heartbeats_do_not_count():
    with FakeVehiclePeer() as peer, LinkHub([VehicleSpec(1, _out(peer))], lost_after_s=0.4) as hub:
        hub.wait_ready(5.0)
        assert hub.drain_events() == []
        peer.set_heartbeat(1, False)
        t_silent = time.time()
        for _ in range(5):  # a companion keeps talking: it must not keep vehicle 1 alive
            peer.send_from(mav2.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3), 1, 194)
        hub.wait_state(1, lambda s: s.lost, 3.0, "get lost")
        t_lost = time.time()
        lost_events = hub.drain_events()
        with pytest.raises(VehicleTimeout, match="none is alive"):
            hub.wait_vehicle_time(1e6, 0.2)
        peer.set_heartbeat(1, True)
        hub.wait_state(1, lambda s: not s.lost, 3.0, "come back")
        regained = hub.drain_events()
    assert [(e.sysid, e.kind) for e in lost_events] == [(1, "lost")]
    assert t_silent + 0.3 <= lost_events[0].t_unix_s <= t_lost
    assert t_lost - t_silent < 0.4 + 1.5
    assert [(e.sysid, e.kind) for e in regained] == [(1, "regained")]
    assert regained[0].t_unix_s > lost_events[0].t_unix_s


def test_rss_and_positions_are_drained_in_order():
    with FakeVehiclePeer(sysids=(1, 2)) as peer, LinkHub(
        [VehicleSpec(1, _out(peer)), VehicleSpec(2, _out(peer))]
    ) as hub:
        hub.wait_ready(5.0)
        hub.drain_rss()
        hub.drain_positions()
        t_now = hub.state(1).time_boot_ms / 1000.0
        hub.wait_vehicle_time(t_now + 0.5, 5.0)
        rss = hub.drain_rss()
        pos = hub.drain_positions()
        again = hub.drain_rss()
    for sysid in (1, 2):
        mine = [r for r in rss if r.sysid == sysid]
        assert len(mine) >= 5
        t = [r.time_boot_ms for r in mine]
        assert t == sorted(t)
        # the peer's RSS law: -40 - 0.5 (k mod 20) - sysid
        assert all(-50.5 - sysid <= r.rss_dbm <= -40.0 - sysid for r in mine)
        p = [q for q in pos if q.sysid == sysid]
        assert len(p) >= 5
        assert p[0].lat_deg == pytest.approx(LAT0_DEG + 1e-5 * sysid, abs=1e-7)
        assert (p[0].vn_mps, p[0].ve_mps) == pytest.approx((1.5, -2.5))
    # drained: only what arrived in between, all newer than what the first drain returned
    assert len(again) <= 4
    newest = {s: max(r.time_boot_ms for r in rss if r.sysid == s) for s in (1, 2)}
    assert all(r.time_boot_ms > newest[r.sysid] for r in again)


def test_two_vehicles_on_one_shared_connection_are_demultiplexed():
    with FakeVehiclePeer(sysids=(1, 2)) as peer, LinkHub(
        [VehicleSpec(1, _out(peer)), VehicleSpec(2, _out(peer))]
    ) as hub:
        hub.wait_ready(5.0)
        hub.set_mode(2, 4)
        hub.arm(2)
        hub.wait_state(2, lambda s: s.armed, 2.0, "arm")
        s1, s2 = hub.state(1), hub.state(2)
        hb_to_peer = peer.received_of("HEARTBEAT")
    assert s2.custom_mode == 4 and s2.armed
    assert s1.custom_mode == 0 and not s1.armed
    assert s1.lat_deg != s2.lat_deg
    assert len(hb_to_peer) >= 1  # one connection: one heartbeat stream, not one per vehicle
    assert len(hb_to_peer) <= 3


def test_udpin_hub_answers_each_vehicle_at_its_own_address():
    port = _free_udp_port()
    target = ("127.0.0.1", port)
    with FakeVehiclePeer(sysids=(1,), target=target) as p1, FakeVehiclePeer(
        sysids=(2,), target=target
    ) as p2, LinkHub(
        [VehicleSpec(1, f"udpin:127.0.0.1:{port}"), VehicleSpec(2, f"udpin:127.0.0.1:{port}")]
    ) as hub:
        hub.wait_ready(5.0)
        hub.set_mode(1, 4)
        hub.set_mode(2, 5)
        c1 = p1.received_of("COMMAND_LONG")
        c2 = p2.received_of("COMMAND_LONG")
    assert [c.target_system for c in c1] == [1]
    assert [c.target_system for c in c2] == [2]


def test_setpoint_is_global_int_relative_alt_and_echo_is_compared():
    with FakeVehiclePeer() as peer, LinkHub([VehicleSpec(1, _out(peer))]) as hub:
        hub.wait_ready(5.0)
        lat, lon = LAT0_DEG + 0.001, 8.546
        assert not hub.echo_matches(1, lat, lon, 30.0)
        hub.send_position_target(1, lat, lon, 30.0, 2.0, -1.0, 0.5)
        assert hub.wait_echo(1, lat, lon, 30.0, 2.0, tol_m=0.5)
        assert hub.echo_matches(1, lat, lon, 30.0)
        assert not hub.echo_matches(1, lat + 2e-5, lon, 30.0, tol_m=1.0)  # 2.2 m north
        assert not hub.echo_matches(1, lat, lon, 32.0, tol_m=1.0)
        sp = peer.received_of("SET_POSITION_TARGET_GLOBAL_INT")
        with pytest.raises(ValueError, match="finite"):
            hub.send_position_target(1, math.nan, lon, 30.0)
    assert len(sp) == 1
    m = sp[0]
    assert (m.target_system, m.target_component, m.coordinate_frame) == (1, 1, 6)
    assert m.type_mask == SETPOINT_TYPE_MASK == 3520
    assert (m.lat_int, m.lon_int) == (round(lat * 1e7), round(lon * 1e7))
    assert (m.alt, m.vx, m.vy, m.vz) == pytest.approx((30.0, 2.0, -1.0, 0.5))


def test_echo_in_an_amsl_frame_is_converted_with_home_altitude():
    with FakeVehiclePeer(echo_frame=5) as peer, LinkHub([VehicleSpec(1, _out(peer))]) as hub:
        hub.wait_ready(5.0)
        hub.send_position_target(1, LAT0_DEG, 8.5456, 15.0)
        assert hub.wait_echo(1, LAT0_DEG, 8.5456, 15.0, 2.0)


def test_wait_vehicle_time_follows_an_accelerated_vehicle_clock():
    with FakeVehiclePeer(time_scale=20.0) as peer, LinkHub([VehicleSpec(1, _out(peer))]) as hub:
        hub.wait_ready(5.0)
        t_boot_s = hub.state(1).time_boot_ms / 1000.0
        w0 = time.monotonic()
        got = hub.wait_vehicle_time(t_boot_s + 4.0, 5.0)  # 4 s of vehicle time = 0.2 s wall
        wall = time.monotonic() - w0
        with pytest.raises(VehicleTimeout, match="boot time"):
            hub.wait_vehicle_time(got + 1000.0, 0.2)
    assert got >= t_boot_s + 4.0
    assert wall < 1.5


def test_bad_connection_strings_raise_vehicle_error():
    for conn in ("udpout:nohostport", "carrier-pigeon:1", "tcpin:127.0.0.1:5760"):
        with pytest.raises(VehicleError):
            LinkHub([VehicleSpec(1, conn)]).start()
    with pytest.raises(VehicleError, match="not started"):
        LinkHub([VehicleSpec(1, "udpout:127.0.0.1:9")]).arm(1)


def test_gcs_heartbeat_timer_runs_at_its_rate_on_every_link():
    with FakeVehiclePeer() as p1, FakeVehiclePeer(sysids=(2,)) as p2, LinkHub(
        [VehicleSpec(1, _out(p1)), VehicleSpec(2, _out(p2))], heartbeat_hz=10.0
    ) as hub:
        hub.wait_ready(5.0)
        n0 = [len(p.received_of("HEARTBEAT")) for p in (p1, p2)]
        t0 = time.monotonic()
        hub.wait_vehicle_time(hub.state(1).time_boot_ms / 1000 + 1.0, 5.0)
        elapsed = time.monotonic() - t0
        n1 = [len(p.received_of("HEARTBEAT")) for p in (p1, p2)]
    for a, b in zip(n0, n1, strict=True):
        assert b - a == pytest.approx(10.0 * elapsed, abs=3.0)


def test_garbage_and_truncated_frames_are_counted_and_mavlink1_is_understood():
    with FakeVehiclePeer() as peer, LinkHub([VehicleSpec(1, _out(peer))]) as hub:
        hub.wait_ready(5.0)
        bad0 = hub.counters["messages_bad"]
        peer.send_bytes(b"\x00\x01 not mavlink at all \xff" * 3)
        hb = mav2.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(mav2.MAVLink(None, 1, 1))
        peer.send_bytes(hb[:-3])  # cut short: the codec waits for the rest ...
        peer.send_bytes(hb[:5] + bytes([hb[5] ^ 0x55]) + hb[6:])  # ... and a corrupted one
        t_ms = peer.time_boot_ms()
        rss = mav2.MAVLink_named_value_float_message(t_ms, b"RSS", -77.5)
        peer.send_from(rss, 1, 1, mavlink1=True)
        other = mav2.MAVLink_named_value_float_message(t_ms, b"CamTilt", -1.25)
        peer.send_from(other, 1, 1)  # another name: not RSS
        hub.wait_state(1, lambda s: hub.counters["messages_bad"] >= bad0 + 2, 2.0, "count junk")
        hub.wait_vehicle_time(hub.state(1).time_boot_ms / 1000 + 0.3, 3.0)
        samples = hub.drain_rss()
        st = hub.state(1)
    assert not st.lost
    assert any(r.rss_dbm == pytest.approx(-77.5) for r in samples)
    assert not any(r.rss_dbm == pytest.approx(-1.25) for r in samples)


def test_commands_from_several_threads_to_several_vehicles():
    import threading

    with FakeVehiclePeer(sysids=(1, 2, 3)) as peer, LinkHub(
        [VehicleSpec(s, _out(peer)) for s in (1, 2, 3)]
    ) as hub:
        hub.wait_ready(5.0)
        errors: list[BaseException] = []

        def preflight(sysid: int) -> None:
            try:
                hub.set_mode(sysid, 4)
                hub.arm(sysid)
                hub.takeoff(sysid, 5.0 + sysid)
            except BaseException as exc:  # noqa: BLE001 - reported below
                errors.append(exc)

        threads = [threading.Thread(target=preflight, args=(s,)) for s in (1, 2, 3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(10.0)
        cmds = peer.received_of("COMMAND_LONG")
        counters = hub.counters
    assert errors == []
    for s in (1, 2, 3):
        mine = [c for c in cmds if c.target_system == s]
        assert [c.command for c in mine] == [176, 400, 22]
        assert mine[2].param7 == pytest.approx(5.0 + s)
    assert counters["command_resends"] == 0


def test_close_wakes_a_blocked_caller_with_a_vehicle_error():
    import threading

    with FakeVehiclePeer(ack_policy={22: None}) as peer:
        hub = LinkHub([VehicleSpec(1, _out(peer))], command_resend_s=5.0, command_tries=2)
        hub.start()
        hub.wait_ready(5.0)
        caught: list[BaseException] = []

        def blocked() -> None:
            try:
                hub.takeoff(1, 10.0)  # would wait 10 s for an ack that never comes
            except BaseException as exc:  # noqa: BLE001 - inspected below
                caught.append(exc)

        t = threading.Thread(target=blocked)
        t.start()
        assert hub.registry.wait_for(lambda: hub.counters["commands_sent"] == 1, 2.0)
        t0 = time.monotonic()
        hub.close()
        t.join(5.0)
        woke_s = time.monotonic() - t0
    assert len(caught) == 1 and isinstance(caught[0], VehicleError)
    assert "closed" in str(caught[0])
    assert woke_s < 2.0


def test_sample_queues_are_bounded_and_drops_counted():
    from gcs_loc.link.registry import VehicleRegistry

    reg = VehicleRegistry([1], queue_max=5)
    codec = mav2.MAVLink(None, 1, 1)
    for k in range(8):
        buf = mav2.MAVLink_named_value_float_message(k, b"RSS", -float(k)).pack(codec)
        reg.ingest(codec.parse_buffer(buf)[0], 0.0)
    got = reg.drain_rss()
    assert [r.time_boot_ms for r in got] == [3, 4, 5, 6, 7]  # the oldest went first
    assert reg.snapshot_counters()["samples_dropped"] == 3
    assert reg.drain_rss() == []
