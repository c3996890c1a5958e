"""The lockstep loop agrees statistically with ``gcs-loc sim`` (real UDP MAVLink on loopback).

Same mission (five drones, a still emitter 1.5 km away, ten 30 s ticks, a light planner so that
the service's planning latency stays small against the tick at speedup 60), flown by
:func:`gcs_loc.service.session.sim_mission` for three seeds and by
:func:`gcs_loc.experiments.lockstep.fly_lockstep` for five. A coarse band on medians over runs,
not an identity (the noise streams and the start differ): both must converge (the error of the
last three ticks below three quarters of that of the first three), their final errors must agree within a
factor of four, and the drones must fly alike (path length between tick ends within a factor of
three: the sim's real-time planning latency grows with the machine's load).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import yaml

from gcs_loc.assembly import build_planner
from gcs_loc.experiments.lockstep import fly_lockstep
from gcs_loc.mission import load_mission
from gcs_loc.prediction import build_predictor

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]


def _mission(tmp_path: Path):
    d = yaml.safe_load((ROOT / "missions" / "quick.yaml").read_text())
    d["scenario"] = {"emitter_start": {"x_m": 1200, "y_m": 900, "speed_mps": 0.0},
                     "segments": [{"mode": "cv", "duration_s": 3600}]}
    d["duration_s"] = 300
    d["planner"].update(particles=20, iterations=15, groups=4)
    p = tmp_path / "still.yaml"
    p.write_text(yaml.safe_dump(d))
    return load_mission(p)


def _path_m(uav_m) -> float:
    """Mean over drones of the distance flown between tick ends, (T, M, 2) -> m."""
    u = np.asarray(uav_m, dtype=np.float64)
    return float(np.mean(np.sum(np.linalg.norm(np.diff(u, axis=0), axis=-1), axis=0)))


def _first_last(err) -> tuple[float, float]:
    e = np.asarray(err, dtype=np.float64)
    return float(np.nanmean(e[:3])), float(np.nanmean(e[-3:]))


def test_lockstep_agrees_with_gcs_loc_sim(tmp_path):
    from gcs_loc.service.session import sim_mission

    mission = _mission(tmp_path)
    sim_first, sim_last, sim_path = [], [], []
    for seed in (1, 2, 3):
        out = tmp_path / f"sim{seed}"
        res = sim_mission(mission, out, speedup=60, seed=seed)
        assert res.status == "completed"
        with open(out / "track.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        err = [float(r["err_m"]) if r["err_m"] else np.nan for r in rows]
        m = len(mission.vehicles)
        uav = [[(float(r[f"uav{i}_x_m"]), float(r[f"uav{i}_y_m"])) for i in range(1, m + 1)]
               for r in rows]
        assert len(err) == mission.ticks
        a, b = _first_last(err)
        sim_first.append(a)
        sim_last.append(b)
        sim_path.append(_path_m(uav))
    lock_first, lock_last, lock_path = [], [], []
    for seed in (1, 2, 3, 4, 5):
        rec = fly_lockstep(mission, build_predictor(mission.predictor), build_planner(mission),
                           np.random.SeedSequence(seed))
        assert rec["ticks"] == mission.ticks
        a, b = _first_last(rec["err_m"])
        lock_first.append(a)
        lock_last.append(b)
        lock_path.append(_path_m(rec["uav_m"]))
    # medians over runs: one run whose track locks onto a mirror image must not decide it
    sim_f, lock_f = np.median(sim_last), np.median(lock_last)
    # converging: the last three ticks' error well below the first three's. With the particle
    # filter the first ticks' posterior mean is already a few hundred metres off, not a
    # kilometre: over five sim seeds the ratio was 0.49-0.64 (2026-12-21), so half was a coin
    # toss; three quarters still fails a run that does not converge
    assert sim_f < 0.75 * np.median(sim_first), (sim_first, sim_last)
    assert lock_f < 0.75 * np.median(lock_first), (lock_first, lock_last)
    assert 0.25 < sim_f / lock_f < 4.0, (sim_last, lock_last)
    # the sim runs in real time: under CPU load its planning latency grows (in sim seconds)
    # and its drones fly less, so this is a coarse check that both fly the same kind of mission
    assert 1 / 3 < np.median(sim_path) / np.median(lock_path) < 3.0, (sim_path, lock_path)
