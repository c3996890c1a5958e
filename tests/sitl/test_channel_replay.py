"""The replay check (benchmarks/replay_channel.py) on the measured data: the realistic preset's
statistics sit beside the outdoor measurements, and the statistics tell channels apart."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT.parent / "shared" / "data" / "real-rss"
sys.path.insert(0, str(ROOT))

from benchmarks.replay_channel import (  # noqa: E402
    load_ble,
    load_powder,
    powder_stats,
    simulate_like,
)
from sitl_sim.channel import ChannelConfig  # noqa: E402

pytestmark = pytest.mark.slow


def _sim(recs, names, over: dict, seeds=range(4)) -> dict:
    cfg = ChannelConfig.from_dict({"preset": "realistic", **over})
    runs = [powder_stats(simulate_like(recs, cfg, len(names), 10.0, s), np.random.default_rng(s))
            for s in seeds]
    return {k: float(np.mean([r[k] for r in runs]))
            for k in ("corrected_sigma_db", "spatial_sigma_db", "temporal_sigma_db", "sigma_db")}


def test_realistic_preset_resembles_the_outdoor_measurements():
    recs, names = load_powder(DATA / "powder-frs")
    assert len(recs) == 13 and sum(len(r.rss_db) for r in recs) > 15000
    real = powder_stats(recs, np.random.default_rng(0))
    sim = _sim(recs, names, {})
    for k in ("corrected_sigma_db", "spatial_sigma_db", "temporal_sigma_db"):
        assert sim[k] == pytest.approx(real[k], abs=1.0), k
    # the measure is sharp enough to reject a channel 2 dB off either way
    for sg in (4.0, 8.0):
        other = _sim(recs, names, {"shadowing": {"sigma_db": sg}})
        assert abs(other["corrected_sigma_db"] - real["corrected_sigma_db"]) > abs(
            sim["corrected_sigma_db"] - real["corrected_sigma_db"])
    # POWDER's receivers differ by far more than the preset's +-3 dB (docs/channel.md)
    assert real["sigma_db"] > sim["sigma_db"] + 3.0


def test_ble_set_loads_with_six_nodes():
    recs = load_ble(DATA / "ble-calib2021")
    assert len(recs) == 6
    assert all(len(r.rss_db) > 1000 and np.all(np.isfinite(r.rss_db)) for r in recs)
