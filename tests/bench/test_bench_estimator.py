"""The estimator benchmark (benchmarks/bench_estimator.py): its synthetic ticks follow the
channel, its Stone Soup measurement model is the same RSS likelihood, its one-core pin is undone
afterwards, and it runs end to end (with and without Stone Soup)."""

from __future__ import annotations

import json
import os
import sys

import numba
import numpy as np
import pytest
from scipy.stats import norm

from benchmarks import bench_estimator as bench
from benchmarks import common


def test_ticks_follow_the_channel():
    ticks = bench.make_ticks(4, np.random.default_rng(5))
    assert len(ticks) == 4
    res = []
    for i, t in enumerate(ticks):
        assert t.n == bench.M_DRONES * 60 and t.n_drones == bench.M_DRONES
        assert np.all((t.t_s >= i * bench.TICK_S) & (t.t_s < (i + 1) * bench.TICK_S))
        horiz_m = np.hypot(*(t.uav_m[:, :2] - bench.EMITTER_M).T)
        np.testing.assert_allclose(horiz_m, bench.RADIUS_M, rtol=1e-9)
        d_m = np.hypot(horiz_m, t.uav_m[:, 2])
        c = bench.CHANNEL
        res.append((t.rss_dbm - (c.p0_dbm - 10 * c.gamma * np.log10(d_m)))
                   / (c.sigma0_db * d_m ** (0.5 * c.alpha)))
    z = np.concatenate(res)  # 1200 standardised residuals
    assert abs(z.mean()) < 0.1 and 0.9 < z.std() < 1.1


def test_stonesoup_model_is_the_rss_likelihood():
    parts = bench.stonesoup_filter(7, 0)
    assert parts is not None
    t = bench.make_ticks(1, np.random.default_rng(3))[0]
    rng = np.random.default_rng(1)
    sv = np.vstack([rng.uniform(0, 4000, 7), rng.normal(0, 1, 7),
                    rng.uniform(0, 4000, 7), rng.normal(0, 1, 7)])  # (x, vx, y, vy)
    state = parts["ParticleState"](parts["StateVectors"](sv), log_weight=np.zeros(7))
    dt_s = t.t_s - t.t_mean_s
    model = parts["model"](ndim_state=4, mapping=(0, 2), uav_m=t.uav_m, dt_s=dt_s)
    det = parts["Detection"](parts["StateVector"](t.rss_dbm), measurement_model=model)
    expected = []
    for i in range(7):
        x, y = sv[0, i] + sv[1, i] * dt_s, sv[2, i] + sv[3, i] * dt_s
        d = np.sqrt((x - t.uav_m[:, 0]) ** 2 + (y - t.uav_m[:, 1]) ** 2 + t.uav_m[:, 2] ** 2)
        expected.append(norm.logpdf(t.rss_dbm, 30.0 - 25.0 * np.log10(d),
                                    0.13 * np.sqrt(d)).sum())
    np.testing.assert_allclose(model.logpdf(det, state), expected, rtol=1e-10)
    mean = np.asarray(model.function(state))  # (S, N) predicted RSS
    assert mean.shape == (t.n, 7)


def test_one_core_pins_then_restores():
    before = os.sched_getaffinity(0)
    threads = numba.get_num_threads()
    with bench.one_core() as pin:
        assert os.sched_getaffinity(0) == {pin["affinity_cpu"]}
        assert numba.get_num_threads() == 1
    assert os.sched_getaffinity(0) == before
    assert numba.get_num_threads() == threads


@pytest.mark.slow
def test_runs_end_to_end(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(common, "RESULTS", tmp_path)
    assert bench.main(["--repeats", "1", "--ticks", "3", "--particles", "800",
                       "--ss-particles", "1600"]) == 0
    out = json.loads((tmp_path / "estimator.json").read_text())
    names = [r["filter"] for r in out["rows"]]
    assert names[0].startswith("gcs_loc") and any("Stone Soup" in n for n in names)
    for r in out["rows"]:
        assert r["runs_ok"] + len(r["runs_failed"]) == 1
        if r["runs_ok"]:
            assert len(r["err_m_per_run_tick"][0]) == 3
            assert r["cpu_ms_median"] > 0 and np.isfinite(r["final_err_m_median"])
    assert names[-1].endswith("N=1600")
    assert out["rows"][0]["final_err_m_median"] < 1000.0  # 3 ticks of 5 drones at 1 km
    assert "| filter |" in capsys.readouterr().out


def test_without_stonesoup_says_so(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(common, "RESULTS", tmp_path)
    for name in [m for m in sys.modules if m == "stonesoup" or m.startswith("stonesoup.")]:
        monkeypatch.setitem(sys.modules, name, None)
    monkeypatch.setitem(sys.modules, "stonesoup", None)
    assert bench.main(["--repeats", "1", "--ticks", "2", "--particles", "500"]) == 0
    assert "Stone Soup is not installed" in capsys.readouterr().out
    rows = json.loads((tmp_path / "estimator.json").read_text())["rows"]
    assert [r["filter"] for r in rows] == ["gcs_loc RaoBlackwellParticleEstimator"]
