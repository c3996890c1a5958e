"""Regression tests for bounded replay reading and the plausibility gates in replay
(issue 17): a ``time_boot_ms`` near 2^32, a jump that stays, future clocks, ±1e30 RSS,
impossible first positions, junk that made resynchronisation quadratic, a probe limited to the
head of the file, files that are not regular, and the progress line without a total."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gcs_loc.cli import main
from gcs_loc.errors import LogError
from gcs_loc.link.codec import mavlink2
from gcs_loc.link.tlog import read_tlog, tlog_timestamp

from .tlog_corpus import T_WALL0, fake_v2_headers, swarm_records, write_records

ROOT = Path(__file__).resolve().parents[2]


def _enc(sysid: int) -> mavlink2.MAVLink:
    return mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)


def _replay(tmp_path: Path, records: list[tuple[float, bytes]], name: str,
            capsys: pytest.CaptureFixture[str]) -> tuple[int, dict, str]:
    log = write_records(tmp_path / f"{name}.tlog", records)
    out = tmp_path / f"{name}-out"
    code = main(["replay", str(log), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text()) if code == 0 else {}
    return code, summary, err


def _insert(records: list[tuple[float, bytes]], at: int, frames: list[bytes]
            ) -> list[tuple[float, bytes]]:
    t_w = records[at][0]
    return records[:at] + [(t_w + 1e-4 * k, f) for k, f in enumerate(frames)] + records[at:]


@pytest.fixture(scope="module")
def clean() -> list[tuple[float, bytes]]:
    return swarm_records(240.0, seed=3)


@pytest.fixture
def clean_summary(tmp_path, clean, capsys) -> dict:
    code, s, err = _replay(tmp_path, clean, "clean", capsys)
    assert code == 0, err
    return s


def test_one_frame_with_time_boot_ms_near_2_32_is_rejected_not_ticked(
        tmp_path, clean, clean_summary, capsys) -> None:
    enc = _enc(2)
    spike = enc.named_value_float_encode(2**32 - 5, b"RSS", -70.0).pack(enc)
    t0 = time.perf_counter()
    code, s, err = _replay(tmp_path, _insert(clean, len(clean) // 3, [spike]), "spike", capsys)
    assert code == 0, err
    assert time.perf_counter() - t0 < 5.0
    assert s["ticks"] == clean_summary["ticks"] <= 6  # not 71,578 empty ticks
    assert s["rejected_samples"]["clock_ahead"] == 1
    assert s["final_estimate"] == clean_summary["final_estimate"]  # it never reached it


def test_a_jump_in_vehicle_time_that_stays_starts_a_new_segment(tmp_path, clean, capsys) -> None:
    """The second half of the log is 10^6 s later (a clock that jumped and stayed): its ticks
    restart there instead of filling the gap with 16,000 empty ones."""
    half = len(clean) // 2
    moved = []
    for t_w, frame in clean[half:]:
        m = mavlink2.MAVLink(None).decode(bytearray(frame))
        enc = _enc(m.get_srcSystem())
        if m.get_type() == "GLOBAL_POSITION_INT":
            frame = enc.global_position_int_encode(m.time_boot_ms + 10**9, m.lat, m.lon, m.alt,
                                                   m.relative_alt, 0, 0, 0, 0).pack(enc)
        elif m.get_type() == "NAMED_VALUE_FLOAT":
            frame = enc.named_value_float_encode(m.time_boot_ms + 10**9, m.name.encode(), m.value
                                                 ).pack(enc)
        moved.append((t_w, frame))
    t0 = time.perf_counter()
    code, s, err = _replay(tmp_path, clean[:half] + moved, "jump", capsys)
    assert code == 0, err
    assert time.perf_counter() - t0 < 5.0
    assert 2 <= s["ticks"] <= 8
    assert s["rejected_samples"]["clock_ahead"] == 0  # a jump that stays is kept
    assert s["final_estimate"]["x_m"] is not None


def test_ten_positions_with_a_future_clock_are_rejected(tmp_path, clean, clean_summary,
                                                        capsys) -> None:
    enc = _enc(1)
    future = [enc.global_position_int_encode(3_600_000 + 10_000 * k, 465100000, 72100000,
                                             680000, 80000, 0, 0, 0, 0).pack(enc)
              for k in range(10)]
    code, s, err = _replay(tmp_path, _insert(clean, len(clean) // 2, future), "future", capsys)
    assert code == 0, err
    assert s["rejected_samples"]["clock_ahead"] == 10
    assert s["ticks"] == clean_summary["ticks"]
    assert s["final_estimate"] == clean_summary["final_estimate"]


def test_rss_of_plus_minus_1e30_never_reaches_the_estimate(tmp_path, clean, clean_summary,
                                                          capsys) -> None:
    frames = []
    for k in range(20):
        enc = _enc(1 + k % 3)
        frames.append(enc.named_value_float_encode(60_000 + 37 * k, b"RSS",
                                                   1e30 if k % 2 else -1e30).pack(enc))
    code, s, err = _replay(tmp_path, _insert(clean, len(clean) // 4, frames), "huge", capsys)
    assert code == 0, err
    assert "RuntimeWarning" not in err
    assert s["rejected_samples"]["rss_out_of_range"] == 20
    assert s["final_estimate"] == clean_summary["final_estimate"]


def test_a_mission_key_narrows_the_rss_range(tmp_path, clean, capsys) -> None:
    import yaml

    from gcs_loc.mission import load_mission

    log = write_records(tmp_path / "m.tlog", clean)
    d = {"name": "narrow", "origin": {"lat_deg": 46.5, "lon_deg": 7.2, "alt_m": 600.0},
         "vehicles": [{"id": f"u{s}", "sysid": s, "connection": "udpout:127.0.0.1:14550",
                       "start_x_m": 0.0, "start_y_m": 40.0 * s} for s in (1, 2, 3)],
         "emitter": {"rss_min_dbm": -40.0, "rss_max_dbm": 20.0}, "duration_s": 240.0}
    mission = tmp_path / "m.yaml"
    mission.write_text(yaml.safe_dump(d))
    assert load_mission(mission).emitter.rss_min_dbm == -40.0
    out = tmp_path / "m-out"
    assert main(["replay", str(log), "--mission", str(mission), "--out", str(out),
                 "--quiet"]) == 0, capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    assert s["rejected_samples"]["rss_out_of_range"] > 100  # the RSS here is about -50 dBm
    d["emitter"] = {"rss_min_dbm": 20.0, "rss_max_dbm": -40.0}
    mission.write_text(yaml.safe_dump(d))
    assert main(["validate", str(mission)]) == 2
    assert "emitter: rss_min_dbm must be below rss_max_dbm" in capsys.readouterr().err


def test_an_impossible_first_position_is_skipped_and_counted(tmp_path, clean, capsys) -> None:
    enc = _enc(1)
    bad = enc.global_position_int_encode(5_000, 2**31 - 1, -(2**31), 0, 0, 0, 0, 0, 0).pack(enc)
    code, s, err = _replay(tmp_path, [(T_WALL0, bad)] + clean, "badfirst", capsys)
    assert code == 0, err
    assert s["rejected_samples"]["position_invalid"] == 1
    assert abs(s["origin"]["lat_deg"] - 46.5) < 0.01  # the origin is the first good fix


def test_a_lone_first_fix_at_the_pole_is_neither_the_origin_nor_the_estimate(
        tmp_path, clean, clean_summary, capsys) -> None:
    enc = _enc(1)
    pole = enc.global_position_int_encode(5_000, 900_000_000, 1_800_000_000, 0, 0, 0, 0, 0,
                                          0).pack(enc)
    code, s, err = _replay(tmp_path, [(T_WALL0, pole)] + clean, "pole", capsys)
    assert code == 0, err
    assert s["origin"] == clean_summary["origin"]
    assert s["rejected_samples"]["position_out_of_region"] == 1
    assert s["final_estimate"] == clean_summary["final_estimate"]


def test_a_log_whose_only_positions_are_impossible_is_one_sentence_exit_2(tmp_path,
                                                                        capsys) -> None:
    enc = _enc(1)
    recs = []
    for k in range(30):
        recs.append((T_WALL0 + k, enc.global_position_int_encode(
            1000 * k, 900_000_001, 1_800_000_001, 0, 0, 0, 0, 0, 0).pack(enc)))
        recs.append((T_WALL0 + k, enc.named_value_float_encode(1000 * k + 1, b"RSS",
                                                               -60.0).pack(enc)))
    code, _, err = _replay(tmp_path, recs, "allbad", capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "allbad.tlog" in lines[0] and "GLOBAL_POSITION_INT" in lines[0]


def test_the_probe_reads_only_the_head_of_the_file(tmp_path) -> None:
    """8 MB of junk, then a valid record: not a tlog (its head has no record), said at once."""
    enc = _enc(1)
    junk = np.random.default_rng(5).bytes(8 << 20)
    path = tmp_path / "late.tlog"
    path.write_bytes(junk + tlog_timestamp(T_WALL0) + enc.heartbeat_encode(2, 3, 0, 4, 4).pack(enc))
    t0 = time.perf_counter()
    with pytest.raises(LogError, match=r"late\.tlog is not a MAVLink telemetry log .*bytes 0 to "
                                       r"65535"):
        read_tlog(path)
    assert time.perf_counter() - t0 < 1.0


def test_a_fifo_or_a_device_is_refused_without_blocking(tmp_path) -> None:
    fifo = tmp_path / "pipe.tlog"
    os.mkfifo(fifo)
    for p in (fifo, Path("/dev/zero")):
        with pytest.raises(LogError, match="not a regular file"):
            read_tlog(p)


def test_replay_progress_shows_the_tick_without_a_total(tmp_path, clean, capsys) -> None:
    log = write_records(tmp_path / "p.tlog", clean)
    assert main(["replay", str(log), "--out", str(tmp_path / "p-out")]) == 0
    err = capsys.readouterr().err
    assert "tick 1 " in err and "tick 1/0" not in err


def test_resync_over_fake_headers_is_linear(tmp_path) -> None:
    """1 MB and 4 MB of fake MAVLink 2 headers between good records: time grows with the size,
    not its square, and every good record after the junk is found."""
    rng = np.random.default_rng(9)
    recs = swarm_records(20.0)
    head, tail = recs[:20], recs[20:]
    times = []
    for size in (1 << 20, 4 << 20):
        data = (b"".join(tlog_timestamp(t) + f for t, f in head) + fake_v2_headers(rng, size)
                + b"".join(tlog_timestamp(t) + f for t, f in tail))
        path = tmp_path / f"fake{size}.tlog"
        path.write_bytes(data)
        t0 = time.perf_counter()
        good = sum(1 for r in read_tlog(path) if not r.bad)
        times.append(time.perf_counter() - t0)
        assert good >= len(recs)  # (a fake frame may pass its checksum by chance: 1 in 65,536)
    assert times[1] < 8.0 * times[0] + 0.5, times  # 4x the junk: ~4x the time, not 16x


@pytest.mark.integration
@pytest.mark.parametrize("junk", ["fake_v2_headers", "all_fd"])
def test_50_mb_of_junk_replays_in_under_30_s_and_500_mb(tmp_path, junk) -> None:
    """The whole command in a process of its own: wall time and peak resident memory."""
    rng = np.random.default_rng(1)
    recs = swarm_records(240.0, seed=3)
    size = 50 << 20
    body = fake_v2_headers(rng, size) if junk == "fake_v2_headers" else b"\xfd" * size
    k = len(recs) // 2
    path = tmp_path / "junk.tlog"
    with open(path, "wb") as f:
        f.write(b"".join(tlog_timestamp(t) + fr for t, fr in recs[:k]))
        f.write(body)
        f.write(b"".join(tlog_timestamp(t) + fr for t, fr in recs[k:]))
    assert path.stat().st_size > size
    # the peak is VmHWM (of this process's own address space: ru_maxrss would carry over the
    # forking test process's peak)
    code = ("import sys; from gcs_loc.cli import main; c = main(sys.argv[1:]); "
            "hwm = [ln for ln in open('/proc/self/status') if ln.startswith('VmHWM')][0]; "
            "print('maxrss_kb', hwm.split()[1]); sys.exit(c)")
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code, "replay", str(path), "--out",
                           str(tmp_path / "out"), "--quiet"], capture_output=True, text=True,
                          timeout=120, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    wall_s = time.perf_counter() - t0
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    maxrss_mb = int(proc.stdout.split("maxrss_kb")[1].split()[0]) / 1024
    print(f"{junk}: {wall_s:.1f} s, {maxrss_mb:.0f} MB")
    assert wall_s < 30.0 and maxrss_mb < 500.0
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["messages_bad"] >= 1 and s["ticks"] >= 3  # the records after the junk were read
