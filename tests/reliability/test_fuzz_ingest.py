"""Fuzzing the ingest path: mutated and random MAVLink frames into the parser/registry seam
(100,000 in-process), into a live LinkHub over real UDP loopback (100,000 datagrams from a raw
socket playing the vehicles, ~20 s), and corrupted or truncated tlogs into the tlog reader.

Checked: nothing raises, nothing hangs (every wait has a timeout), every frame is accounted for
(``messages_rx + messages_bad`` equals what a reference parse of the same bytes gives), and no
non-finite RSS or impossible position reaches the estimate's batches.
"""

from __future__ import annotations

import socket
from pathlib import Path

import numpy as np
import pytest

from gcs_loc.errors import LogError
from gcs_loc.estimation.ingest import InterpolatingRssIngest
from gcs_loc.geo import LocalFrame
from gcs_loc.link import LinkHub, VehicleSpec
from gcs_loc.link.codec import make_codec
from gcs_loc.link.registry import VehicleRegistry
from gcs_loc.link.tlog import TlogWriter, read_tlog

from .frames import good_frames, mutate, nonsense_frames, real_frames

SYSIDS = [1, 2, 3, 4, 5]
FRAME = LocalFrame(47.397742, 8.545594, 488.0)


def _corpus(rng: np.random.Generator) -> list[bytes]:
    return real_frames(2000) + good_frames(SYSIDS) * 40 + nonsense_frames(rng, SYSIDS, 800)


def _reference_counts(frames: list[bytes]) -> tuple[int, int, int]:
    """(decoded, bad, impossible) from a fresh codec parsing the same byte stream."""
    rx = make_codec(255, 190)
    good = bad = impossible = 0
    for f in frames:
        for m in rx.parse_buffer(f) or []:
            if m.get_type() == "BAD_DATA":
                bad += 1
            elif m.get_srcSystem() in SYSIDS and m.get_srcComponent() == 1 and (
                    m.get_type() == "GLOBAL_POSITION_INT"
                    and not (abs(m.lat) <= 900_000_000 and abs(m.lon) <= 1_800_000_000)
                    or m.get_type() == "NAMED_VALUE_FLOAT" and not np.isfinite(m.value)):
                impossible += 1
            else:
                good += 1
    return good, bad, impossible


def _assert_nothing_garbage_reaches_the_estimate(reg: VehicleRegistry) -> int:
    rss = reg.drain_rss()
    pos = reg.drain_positions()
    assert all(np.isfinite(r.rss_dbm) for r in rss)
    assert all(abs(p.lat_deg) <= 90.0 and abs(p.lon_deg) <= 180.0 for p in pos)
    ingest = InterpolatingRssIngest(FRAME, SYSIDS)
    ingest.add_positions(pos)
    ingest.add_rss(rss)
    batch = ingest.close_tick(0.0, 2.0**32 / 1000.0)
    assert np.all(np.isfinite(batch.rss_dbm)) and np.all(np.isfinite(batch.uav_m))
    return int(batch.rss_dbm.size)


@pytest.mark.slow
def test_100k_mutated_frames_through_the_parser_and_registry() -> None:
    """The hub's receive path (codec.parse_buffer -> BAD_DATA count or registry.ingest), in-process."""
    rng = np.random.default_rng(20260101)
    frames = mutate(rng, _corpus(rng), 100_000)
    rx = make_codec(255, 190)
    reg = VehicleRegistry(SYSIDS)
    for f in frames:
        for m in rx.parse_buffer(f) or []:
            if m.get_type() == "BAD_DATA":
                reg.count("messages_bad")
            else:
                reg.ingest(m, 0.0)
    good, bad, impossible = _reference_counts(frames)
    c = reg.snapshot_counters()
    assert bad > 30_000 and impossible > 50 and good > 5_000  # the fuzz did hit every branch
    assert c["messages_bad"] == bad + impossible
    assert c["messages_rx"] == good + impossible
    _assert_nothing_garbage_reaches_the_estimate(reg)


@pytest.mark.integration
def test_100k_fuzzed_datagrams_to_a_live_hub_over_udp(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    frames = mutate(rng, _corpus(rng), 100_000)
    good, bad, impossible = _reference_counts(frames)
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    vehicle.settimeout(5.0)
    port = vehicle.getsockname()[1]
    specs = [VehicleSpec(s, f"udpout:127.0.0.1:{port}") for s in SYSIDS]
    hub = LinkHub(specs, tlog_path=tmp_path / "fuzz.tlog")
    try:
        with hub:
            _, gcs_addr = vehicle.recvfrom(4096)  # the hub's first heartbeat: learn its address
            reg = hub.registry

            def seen() -> int:
                c = reg.snapshot_counters()
                return c["messages_rx"] + c["messages_bad"]

            # paced by what the hub has processed (no loss in the kernel's receive buffer)
            ref = make_codec(255, 190)
            sentinel = good_frames([1])[0]
            expected = 0
            for k in range(0, len(frames), 100):
                # a good heartbeat closes each chunk: the registry notifies waiters on good
                # frames only, and a partial frame left in the parser is flushed as bad
                for f in [*frames[k:k + 100], sentinel]:
                    vehicle.sendto(f, gcs_addr)
                    expected += len(ref.parse_buffer(f) or [])
                target = expected
                assert reg.wait_for(lambda t=target: seen() >= t, 10.0), (seen(), target)
            c = hub.counters
            assert not hub.reader_errors, list(hub.reader_errors)
            n_chunks = len(range(0, len(frames), 100))
            # every frame accounted for (a few more may be seen than the reference parse finds:
            # the hub's parser state differs where a datagram ends inside a frame)
            assert c["messages_bad"] + c["messages_rx"] >= expected
            assert c["messages_bad"] >= bad + impossible - n_chunks
            assert c["messages_rx"] >= good + impossible
            # the hub still works after the storm: a sane heartbeat makes vehicle 2 heard
            for f in good_frames([2]):
                vehicle.sendto(f, gcs_addr)
            st = hub.wait_state(2, lambda s: s.heard and not s.lost, 5.0, "be heard")
            assert st.heard
            _assert_nothing_garbage_reaches_the_estimate(reg)
    finally:
        vehicle.close()
    # what the hub logged reads back: good frames only
    recs = list(read_tlog(tmp_path / "fuzz.tlog"))
    assert len(recs) >= good and not any(r.bad for r in recs)


def _write_tlog(path: Path, frames: list[bytes]) -> None:
    w = TlogWriter(path)
    t = 1.7e9
    for i, f in enumerate(frames):
        w.write(f, t + 0.01 * i, 0)
    w.close()


@pytest.mark.parametrize("seed", range(6))
def test_corrupted_and_truncated_tlogs_read_without_error(tmp_path: Path, seed: int) -> None:
    rng = np.random.default_rng(seed)
    frames = good_frames(SYSIDS) * 60 + nonsense_frames(rng, SYSIDS, 200)
    path = tmp_path / "clean.tlog"
    _write_tlog(path, frames)
    clean = path.read_bytes()
    n_good = sum(1 for r in read_tlog(path) if not r.bad)
    assert n_good == len(frames)
    for trial in range(25):
        b = bytearray(clean)
        op = trial % 5
        if op == 0:  # truncated anywhere
            b = b[: int(rng.integers(200, len(b)))]
        elif op == 1:  # bit flips
            for k in rng.integers(0, len(b), size=int(rng.integers(1, 50))).tolist():
                b[k] ^= 1 << int(rng.integers(0, 8))
        elif op == 2:  # a run of random bytes written over the middle
            k = int(rng.integers(0, len(b) - 600))
            b[k:k + 500] = rng.integers(0, 256, size=500, dtype=np.uint8).tobytes()
        elif op == 3:  # a block cut out (a lost write)
            k = int(rng.integers(0, len(b) - 600))
            del b[k:k + int(rng.integers(1, 500))]
        bad_path = tmp_path / f"bad{trial}.tlog"
        if op == 4:  # timestamps going back and jumping: every record is still read, as written
            w = TlogWriter(bad_path)
            ts = 1.7e9 + rng.normal(0.0, 1e4, size=len(frames))
            for f, t in zip(frames, ts, strict=True):
                w.write(f, float(t), 0)
            w.close()
            recs = list(read_tlog(bad_path))
            assert [r.bad for r in recs] == [False] * len(frames)
            assert np.allclose([r.t_unix_s for r in recs], ts, atol=1e-5)
            continue
        bad_path.write_bytes(bytes(b))
        try:
            recs = list(read_tlog(bad_path))
        except LogError:
            # allowed only where the file has no verified record in its first 64 KiB
            assert op in (1, 2) and len(b) < 70_000
            continue
        good = [r for r in recs if not r.bad]
        assert all(r.msg is not None for r in good)
        if op == 0:
            # everything up to the cut is there
            assert len(good) >= n_good * (len(b) - 300) / len(clean) - 2
        else:
            assert len(good) >= n_good - 60


@pytest.mark.parametrize("content", [b"", b"\x00" * 10, b"garbage" * 1000,
                                     np.random.default_rng(3).bytes(100_000)])
def test_junk_tlogs_give_one_log_error(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "junk.tlog"
    path.write_bytes(content)
    with pytest.raises(LogError):
        list(read_tlog(path))
