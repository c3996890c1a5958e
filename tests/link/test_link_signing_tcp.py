"""Signing (ours verified by the peer, the peer's unsigned frames refused), TCP and serial links."""

from __future__ import annotations

import time

import pytest
from linkpeer import FakeVehiclePeer
from pymavlink.dialects.v20 import ardupilotmega as mav2

from gcs_loc.errors import VehicleTimeout
from gcs_loc.link import LinkHub, VehicleSpec
from gcs_loc.link.codec import make_codec

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]
KEY = bytes(range(1, 33))


def _out(peer: FakeVehiclePeer) -> str:
    return f"udpout:127.0.0.1:{peer.port}"


def test_signed_link_works_both_ways():
    with FakeVehiclePeer(sysids=(1, 2), signing_key=KEY) as peer, LinkHub(
        [VehicleSpec(1, _out(peer)), VehicleSpec(2, _out(peer))], signing_key=KEY
    ) as hub:
        hub.wait_ready(5.0)
        hub.set_mode(1, 4)
        hub.arm(2)
        got = list(peer.received)
        counters = hub.counters
    assert peer.bad == 0  # the peer's verifying codec refused nothing of ours
    assert got and all(m.get_signed() for _, m in got)
    assert {m.get_link_id() for _, m in got} == {0}
    assert counters["messages_unsigned"] == 0 and counters["messages_bad"] == 0


@pytest.mark.parametrize("peer_key,sign", [(KEY, False), (bytes(32), True)], ids=["unsigned", "wrong-key"])
def test_unsigned_or_wrongly_signed_vehicle_frames_are_refused(peer_key, sign):
    with FakeVehiclePeer(signing_key=peer_key, sign=sign) as peer, LinkHub(
        [VehicleSpec(1, _out(peer))], signing_key=KEY
    ) as hub:
        with pytest.raises(VehicleTimeout, match="1 \\(no heartbeat or position\\)"):
            hub.wait_ready(0.5)
        counters = hub.counters
        st = hub.state(1)
    assert not st.heard
    assert counters["messages_rx"] == 0
    assert counters["messages_unsigned"] >= 5 and counters["messages_bad"] >= 5


def test_a_forged_far_future_frame_does_not_lock_out_the_genuine_stream():
    gcs = make_codec(255, 190, KEY, link_id=0, sign_outgoing=False)
    genuine = make_codec(1, 1, KEY, link_id=0)
    forger = make_codec(1, 1, bytes(32), link_id=0)
    forger.signing.timestamp = genuine.signing.timestamp + 10**9  # far in the future
    hb = mav2.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)
    forged = gcs.parse_buffer(hb.pack(forger))
    real = gcs.parse_buffer(hb.pack(genuine))
    assert forged[0].get_type() == "BAD_DATA"
    assert real[0].get_type() == "HEARTBEAT" and real[0].get_signed()
    # pymavlink's own check would have refused the genuine frame after the forgery
    stock = mav2.MAVLink(None, 255, 190)
    stock.robust_parsing = True
    stock.signing.secret_key = KEY
    stock.signing.timestamp = gcs.signing.timestamp
    forger.signing.timestamp = genuine.signing.timestamp + 10**9
    stock.parse_buffer(hb.pack(forger))
    assert stock.parse_buffer(hb.pack(genuine))[0].get_type() == "BAD_DATA"


def test_tcp_link_reconnects_after_the_vehicle_closes_it():
    with FakeVehiclePeer(tcp=True) as peer, LinkHub([VehicleSpec(1, f"tcp:127.0.0.1:{peer.port}")]) as hub:
        hub.wait_ready(5.0)
        hub.set_mode(1, 4)
        peer.drop_tcp()
        t0 = time.monotonic()
        hub.wait_state(1, lambda s: peer.accepted >= 2, 5.0, "reconnect")
        t_before = hub.state(1).time_boot_ms
        hub.wait_vehicle_time(t_before / 1000 + 0.2, 5.0)
        hub.arm(1)
        reconnect_s = time.monotonic() - t0
        commands = [m.command for m in peer.received_of("COMMAND_LONG")]
    assert commands == [176, 400]
    assert reconnect_s < 4.0


def test_serial_link_over_a_pseudo_terminal():
    with FakeVehiclePeer(pty=True) as peer, LinkHub([VehicleSpec(1, f"{peer.device},115200")]) as hub:
        hub.wait_ready(5.0)
        hub.set_mode(1, 4)
        hub.arm(1)
        hub.drain_rss()
        hub.wait_vehicle_time(hub.state(1).time_boot_ms / 1000 + 0.3, 5.0)
        rss = hub.drain_rss()
        first = peer.first_datagram
    assert first is not None and first[0] == 0xFD  # our heartbeat came first, raw bytes intact
    assert [m.command for m in peer.received_of("COMMAND_LONG")] == [176, 400]
    assert len(rss) >= 3


def test_serial_errors_are_vehicle_errors(tmp_path):
    from gcs_loc.errors import VehicleError

    plain = tmp_path / "not-a-tty"
    plain.write_bytes(b"")
    with pytest.raises(VehicleError, match="not a serial device"):
        LinkHub([VehicleSpec(1, str(plain))]).start()
    with pytest.raises(VehicleError, match="neither"):
        LinkHub([VehicleSpec(1, str(tmp_path / "ttyNOPE"))]).start()
