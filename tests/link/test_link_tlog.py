"""Tlog writer and reader: timestamps, mavutil compatibility, real logs, damaged files."""

from __future__ import annotations

import collections
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from linkpeer import FakeVehiclePeer
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav2

from gcs_loc.errors import LogError
from gcs_loc.link import LinkHub, VehicleSpec
from gcs_loc.link.tlog import TlogWriter, read_tlog

REAL = Path("/work/shared/data/real-tlogs")
if not REAL.is_dir():  # the repository's shared folder, wherever it is checked out
    REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "real-tlogs"
ARDUSUB = REAL / "ardusub_qgc_small.tlog"
DRONEKIT = REAL / "dronekit_flight.tlog"
needs_real = pytest.mark.skipif(not ARDUSUB.exists(), reason="real tlogs not available")

T0 = 1_700_000_000.0


def _frames() -> list[tuple[bytes, str]]:
    """A mix of MAVLink 2, MAVLink 1 and signed MAVLink 2 frames."""
    v2 = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
    signed = mav2.MAVLink(None, srcSystem=2, srcComponent=1)
    signed.signing.secret_key = bytes(range(32))
    signed.signing.sign_outgoing = True
    signed.signing.link_id = 3
    out = []
    for k in range(30):
        hb = mav2.MAVLink_heartbeat_message(2, 3, 0, k, 4, 3)
        out.append((hb.pack(v2), "HEARTBEAT"))
        gp = mav2.MAVLink_global_position_int_message(k * 100, 1, 2, 3, 4, 5, 6, 7, 8)
        out.append((gp.pack(v2, force_mavlink1=True), "GLOBAL_POSITION_INT"))
        nv = mav2.MAVLink_named_value_float_message(k * 100, b"RSS", -50.0 - k)
        out.append((nv.pack(signed), "NAMED_VALUE_FLOAT"))
        v2.seq = (v2.seq + 1) % 256
    return out


def _write(path: Path, frames, times, links=None) -> None:
    with TlogWriter(path) as w:
        for i, ((buf, _), t) in enumerate(zip(frames, times, strict=True)):
            w.write(buf, t, links[i] if links else 0)


def test_writer_round_trip_timestamps_link_ids_and_mavutil(tmp_path):
    frames = _frames()
    times = [T0 + 0.0137 * i for i in range(len(frames))]
    links = [i % 4 for i in range(len(frames))]
    path = tmp_path / "rt.tlog"
    _write(path, frames, times, links)
    raw = path.read_bytes()
    assert struct.unpack(">Q", raw[:8])[0] == int(round(T0 * 1e6)) & ~3
    assert len(raw) == sum(8 + len(b) for b, _ in frames)

    recs = list(read_tlog(path))
    assert len(recs) == len(frames)
    assert not any(r.bad for r in recs)
    assert [r.msg.get_type() for r in recs] == [t for _, t in frames]
    assert [r.link_id for r in recs] == links
    assert np.allclose([r.t_unix_s for r in recs], times, atol=4e-6, rtol=0)
    assert [bytes(r.raw) for r in recs] == [b for b, _ in frames]

    mlog = mavutil.mavlink_connection(str(path))
    got = []
    while (m := mlog.recv_match()) is not None:
        got.append((m.get_type(), m._timestamp))
    mlog.close()
    assert [t for t, _ in got] == [t for _, t in frames]
    assert np.allclose([ts for _, ts in got], times, atol=4e-6, rtol=0)


@pytest.mark.integration
def test_hub_tlog_holds_every_frame_in_and_out_with_wall_clock_times(tmp_path):
    path = tmp_path / "telemetry.tlog"
    t_start = time.time()
    with FakeVehiclePeer() as peer, LinkHub(
        [VehicleSpec(1, f"udpout:127.0.0.1:{peer.port}")], tlog_path=path
    ) as hub:
        hub.wait_ready(5.0)
        hub.set_mode(1, 4)
        hub.send_position_target(1, 47.4, 8.55, 20.0)
        hub.wait_echo(1, 47.4, 8.55, 20.0, 2.0)
        hub.flush_tlog()
        size_mid = path.stat().st_size
    t_end = time.time()
    counters = hub.counters
    assert size_mid > 0  # flushed while running
    recs = list(read_tlog(path))
    assert not any(r.bad for r in recs)
    sent = [r for r in recs if r.msg.get_srcSystem() == 255]
    rcvd = [r for r in recs if r.msg.get_srcSystem() == 1]
    assert len(sent) == counters["messages_tx"]
    assert len(rcvd) == counters["messages_rx"]
    types_out = {r.msg.get_type() for r in sent}
    assert {"HEARTBEAT", "COMMAND_LONG", "SET_POSITION_TARGET_GLOBAL_INT"} <= types_out
    types_in = {r.msg.get_type() for r in rcvd}
    assert {"HEARTBEAT", "GLOBAL_POSITION_INT", "COMMAND_ACK", "POSITION_TARGET_GLOBAL_INT"} <= types_in
    ts = [r.t_unix_s for r in recs]
    assert t_start - 1e-3 <= min(ts) and max(ts) <= t_end + 1e-3
    assert all(b >= a - 0.05 for a, b in zip(ts, ts[1:], strict=False))  # threads interleave
    assert recs[0].msg.get_type() == "HEARTBEAT" and recs[0].msg.get_srcSystem() == 255
    # mavutil (mavlogdump's reader) sees the same frames
    mlog = mavutil.mavlink_connection(str(path))
    n = 0
    while mlog.recv_match() is not None:
        n += 1
    mlog.close()
    assert n == len(recs)
    # and mavlogdump.py, the command-line tool, prints one line per frame
    tool = Path(sys.executable).parent / "mavlogdump.py"
    if tool.exists():
        out = subprocess.run(
            [sys.executable, str(tool), str(path)], capture_output=True, text=True, timeout=60
        )
        assert out.returncode == 0
        lines = out.stdout.splitlines()
        assert len(lines) == len(recs)
        assert "HEARTBEAT" in lines[0] and "SET_POSITION_TARGET_GLOBAL_INT" in out.stdout


@pytest.mark.slow
@needs_real
def test_real_qgc_ardusub_log_reads_to_the_end_like_mavutil():
    recs = list(read_tlog(ARDUSUB))
    bad = sum(r.bad for r in recs)
    types = collections.Counter(r.msg.get_type() for r in recs if not r.bad)
    assert len(recs) == 35916 and bad == 4
    mlog = mavutil.mavlink_connection(str(ARDUSUB))
    ref = collections.Counter()
    while (m := mlog.recv_match()) is not None:
        ref[m.get_type()] += 1
    mlog.close()
    assert ref.pop("BAD_DATA") == bad
    assert types == ref
    comps = {r.msg.get_srcComponent() for r in recs if not r.bad and r.msg.get_type() == "HEARTBEAT"
             and r.msg.get_srcSystem() == 1}
    assert {1, 100, 194} <= comps


@pytest.mark.slow
@needs_real
def test_real_dronekit_log_mavlink1_with_bad_crc_frames_and_a_truncated_tail():
    recs = list(read_tlog(DRONEKIT))
    good = [r for r in recs if not r.bad]
    bad = [r for r in recs if r.bad]
    assert len(recs) == 76792
    assert len(bad) == 1315  # ~1300 frames of message 142 fail CRC, plus the truncated tail
    assert all(r.raw[0] == 0xFE for r in good)  # MAVLink 1 throughout
    tail = recs[-1].raw  # the last record is cut short: timestamp + part of a frame
    assert recs[-1].bad and tail[8] == 0xFE and len(tail) < 8 + tail[9] + 8
    sysids = collections.Counter(r.msg.get_srcSystem() for r in good)
    assert {1, 51, 255} <= set(sysids)
    t = np.array([r.t_unix_s for r in good])
    assert 1_436_000_000 < t[0] < t[-1] and t[-1] - t[0] == pytest.approx(1377, abs=30)


def _good_records(path) -> list[tuple[float, bytes]]:
    return [(r.t_unix_s, r.raw) for r in read_tlog(path) if not r.bad]


@needs_real
def test_truncated_log_keeps_every_complete_record(tmp_path):
    data = ARDUSUB.read_bytes()
    full = list(read_tlog(ARDUSUB))
    # cut 7 bytes into the frame of the 1001st record
    offset = sum(8 + len(r.raw) for r in full[:1000]) + 8 + 7
    path = tmp_path / "cut.tlog"
    path.write_bytes(data[:offset])
    recs = list(read_tlog(path))
    assert len(recs) == 1001 and recs[-1].bad and len(recs[-1].raw) == 8 + 7
    assert [(r.raw, r.bad, r.t_unix_s) for r in recs[:1000]] == [
        (r.raw, r.bad, r.t_unix_s) for r in full[:1000]
    ]


def test_garbage_crc_error_and_time_stepping_back_are_survived(tmp_path):
    frames = _frames()
    times = [T0 + i for i in range(len(frames))]
    times[10] = T0 - 100.0  # a clock stepping back
    clean = tmp_path / "clean.tlog"
    _write(clean, frames, times)
    data = bytearray(clean.read_bytes())
    ends = np.cumsum([8 + len(b) for b, _ in frames])
    rng = np.random.default_rng(3)
    garbage = rng.integers(0, 256, 500, dtype=np.uint8).tobytes()
    # flip a CRC byte of record 20 and put garbage after record 40
    data[ends[19] - 1] ^= 0xFF
    damaged = bytes(data[: ends[39]]) + garbage + bytes(data[ends[39] :])
    path = tmp_path / "damaged.tlog"
    path.write_bytes(damaged)
    recs = list(read_tlog(path))
    bad = [i for i, r in enumerate(recs) if r.bad]
    assert len(bad) == 2  # the CRC-damaged frame and the garbage stretch
    assert recs[bad[0]].raw == frames[19][0][:-1] + bytes([frames[19][0][-1] ^ 0xFF])
    assert recs[bad[1]].raw == garbage
    good = [r for r in recs if not r.bad]
    assert len(good) == len(frames) - 1
    assert good[10].t_unix_s == pytest.approx(T0 - 100.0)
    assert [r.msg.get_type() for r in good] == [t for i, (_, t) in enumerate(frames) if i != 19]


def test_unreadable_logs_raise_one_sentence_log_errors(tmp_path):
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    text = tmp_path / "notes.tlog"
    text.write_text("this is a shopping list, not telemetry\n" * 50)
    noise = tmp_path / "noise.tlog"
    noise.write_bytes(np.random.default_rng(1).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    cases = {
        tmp_path / "missing.tlog": "does not exist",
        empty: "is empty",
        tmp_path: "is a directory",
        text: "not a MAVLink telemetry log",
        noise: "not a MAVLink telemetry log",
    }
    for path, what in cases.items():
        with pytest.raises(LogError) as ei:
            read_tlog(path)  # raised on the call, before iteration
        msg = str(ei.value)
        assert what in msg and str(path) in msg
        assert "\n" not in msg and msg.count(". ") == 0


def test_log_starting_with_garbage_is_still_read(tmp_path):
    frames = _frames()
    clean = tmp_path / "c.tlog"
    _write(clean, frames, [T0 + i for i in range(len(frames))])
    path = tmp_path / "g.tlog"
    path.write_bytes(b"\x00\x13junk" * 10 + clean.read_bytes())
    recs = list(read_tlog(path))
    assert recs[0].bad and len(recs[0].raw) == 60
    assert [r.raw for r in recs[1:]] == [b for b, _ in frames]


def test_writer_refuses_after_close_and_reports_unwritable_paths(tmp_path):
    from gcs_loc.errors import OutputError

    w = TlogWriter(tmp_path / "a.tlog", fsync=True)
    w.write(_frames()[0][0], T0)
    w.flush()
    w.close()
    with pytest.raises(OutputError, match="closed"):
        w.write(b"\xfd", T0)
    with pytest.raises(OutputError, match="cannot create"):
        TlogWriter(tmp_path / "no" / "such" / "dir" / "a.tlog")
    assert (tmp_path / "a.tlog").stat().st_size == 8 + len(_frames()[0][0])
