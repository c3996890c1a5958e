"""A corpus of corrupted tlogs (tests/service/tlog_corpus.py) through ``gcs-loc replay`` and the
log reader: no traceback, exit 0 or 2 only (2 with one sentence), every run under 5 s, nothing
implausible kept, and a tick count bounded by the samples present.

CI time: 60 × 2 logs through the command line and 16 × 30 logs through ``read_log`` (600 in
all, each parameter about 2 s or less); ``-m slow`` adds 1,000 more through the command line.
"""

from __future__ import annotations

import contextlib
import io
import json
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_loc.cli import main
from gcs_loc.errors import LogError
from gcs_loc.service.replay import clock_spikes, read_log

from .tlog_corpus import OPS, corrupt, seeds

# the clean swarm log replays to 3 ticks; a corrupted copy may add segments, never thousands
MAX_TICKS = 40


@pytest.fixture(scope="module")
def corpus_seeds(tmp_path_factory: pytest.TempPathFactory) -> list[bytes]:
    return seeds(tmp_path_factory.mktemp("seeds"))


def _replay(path: Path, out: Path) -> tuple[int, str, float]:
    err = io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(["replay", str(path), "--out", str(out), "--quiet"])
    return code, err.getvalue(), time.perf_counter() - t0


def _check_cli_run(path: Path, out: Path) -> None:
    code, err, wall_s = _replay(path, out)
    assert "Traceback" not in err, err
    assert code in (0, 2), (path.name, code, err)
    assert wall_s < 5.0, (path.name, wall_s)
    if code == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("gcs-loc: error: "), err
        assert str(path) in lines[0], lines[0]  # the sentence names the file
    else:
        s = json.loads((out / "summary.json").read_text())
        assert s["status"] == "completed" and 1 <= s["ticks"] <= MAX_TICKS, s["ticks"]
        assert set(s["rejected_samples"]) >= {"clock_ahead", "rss_out_of_range"}


def _run_chunk(seeds_: list[bytes], tmp_path: Path, seed: int, n: int) -> list[str]:
    rng = np.random.default_rng(seed)
    done = []
    for k in range(n):
        op = OPS[int(rng.integers(0, len(OPS)))]
        clean = seeds_[int(rng.integers(0, len(seeds_)))]
        path = tmp_path / f"c{seed}-{k}-{op}.tlog"
        path.write_bytes(corrupt(rng, clean, op))
        _check_cli_run(path, tmp_path / f"out{k}")
        done.append(op)
    return done


@pytest.mark.parametrize("chunk", range(60))
def test_corrupted_logs_replay_with_exit_0_or_2_and_no_traceback(corpus_seeds, tmp_path,
                                                                   chunk) -> None:
    assert len(_run_chunk(corpus_seeds, tmp_path, 1000 + chunk, 2)) == 2


@pytest.mark.parametrize("chunk", range(16))
def test_corrupted_logs_read_to_plausible_samples_only(corpus_seeds, tmp_path, chunk) -> None:
    rng = np.random.default_rng(2000 + chunk)
    outcomes = {"read": 0, "refused": 0}
    for k in range(30):
        op = OPS[k % len(OPS)]
        path = tmp_path / f"r{k}.tlog"
        path.write_bytes(corrupt(rng, corpus_seeds[k % len(corpus_seeds)], op))
        t0 = time.perf_counter()
        try:
            content = read_log(path)
        except LogError as exc:
            assert str(path) in str(exc) and "\n" not in str(exc)
            outcomes["refused"] += 1
            continue
        assert time.perf_counter() - t0 < 5.0
        outcomes["read"] += 1
        for kind, s in content.events:
            if kind == "rss":
                assert np.isfinite(s.rss_dbm)
            else:
                assert abs(s.lat_deg) <= 90.0 and abs(s.lon_deg) <= 180.0
    assert outcomes["read"] > 15  # most corruptions leave a readable log


@pytest.mark.slow
@pytest.mark.parametrize("chunk", range(10))
def test_a_thousand_more_corrupted_logs_replay_cleanly(corpus_seeds, tmp_path, chunk) -> None:
    assert len(_run_chunk(corpus_seeds, tmp_path, 5000 + chunk, 100)) == 100


# --- clock spikes: properties ------------------------------------------------------------

steps_ms = st.lists(st.integers(0, 3000), min_size=2, max_size=60)


@settings(max_examples=200, deadline=None)
@given(steps=steps_ms, gap_at=st.integers(0, 59), gap_ms=st.integers(0, 10**9))
def test_a_clock_that_only_moves_forward_has_no_spike(steps, gap_at, gap_ms) -> None:
    t = np.cumsum(np.asarray(steps, dtype=np.int64))
    t[min(gap_at, t.size - 1):] += gap_ms  # a gap in the log: the clock stays on
    assert not clock_spikes(t).any()


@settings(max_examples=200, deadline=None)
@given(steps=steps_ms, at=st.integers(1, 58), width=st.integers(1, 10),
       ahead_ms=st.integers(10_001, 2**32))
def test_a_jump_ahead_that_comes_back_is_exactly_the_spike(steps, at, width, ahead_ms) -> None:
    base = np.cumsum(np.asarray(steps, dtype=np.int64)) + 1000
    at = min(at, base.size - 1)
    spike = np.full(width, base[at] + ahead_ms, dtype=np.int64)  # ahead of the next reading too
    t = np.concatenate([base[:at], spike, base[at:]])
    flagged = clock_spikes(t)
    assert flagged[at:at + width].all()
    assert not flagged[:at].any() and not flagged[at + width:].any()


def test_a_reboot_after_a_gap_keeps_every_reading() -> None:
    # 500 s of flight, a 200 s gap in the log, 100 s more, then the autopilot reboots
    t = np.array([0, 250_000, 500_000, 700_000, 800_000, 0, 500, 1000], dtype=np.int64)
    assert not clock_spikes(t).any()


@pytest.mark.integration
def test_corrupted_copies_of_our_own_sim_log_replay_cleanly(tmp_path) -> None:
    """A short sim flight over UDP against sitl_sim writes telemetry.tlog; 40 corrupted copies
    of its first 256 KiB replay with exit 0 or 2 and no traceback."""
    from reliability.flights import small_mission

    from gcs_loc.mission import load_mission
    from gcs_loc.service.live import NullView
    from gcs_loc.service.session import sim_mission

    mission = load_mission(small_mission(tmp_path, 120.0))
    result = sim_mission(mission, tmp_path / "run", speedup=30.0, view=NullView())
    assert result.status == "completed", result.summary.get("error")
    sim_seed = seeds(tmp_path, tmp_path / "run" / "telemetry.tlog")[-1]
    assert len(sim_seed) == 1 << 18
    ops = _run_chunk([sim_seed], tmp_path, 77, 40)
    assert set(ops) == set(OPS)  # every kind of corruption was tried
