"""``gcs-loc experiment channel``: the estimators over the channel sweep (issue 15, item 2),
the effective-samples fraction behind its effective CRLB, and ``--methods``."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from gcs_loc.cli import main
from gcs_loc.errors import InputError
from gcs_loc.experiments.base import ExperimentOptions
from gcs_loc.experiments.definitions import get_experiment
from gcs_loc.experiments.definitions.channel import (
    channel_configs,
    effective_sample_fraction,
    mission_for,
    swarm_geometry,
)
from gcs_loc.experiments.runner import run_experiment, select_methods
from gcs_loc.mission.channel import Channel


def test_one_place_gives_the_closed_form_and_far_places_add_up() -> None:
    sd_sh, sig, n = 6.0, 4.0, 30
    at_one = np.zeros((n, 2))
    f = effective_sample_fraction(at_one, np.full(n, sig), sd_sh, 100.0)
    assert f == pytest.approx(1.0 / (1.0 + n * sd_sh ** 2 / sig ** 2), rel=1e-9)
    # three places 100 decorrelation distances apart: three independent copies of one place
    far = np.repeat(np.array([[0.0, 0.0], [1e4, 0.0], [0.0, 1e4]]), n, axis=0)
    assert effective_sample_fraction(far, np.full(3 * n, sig), sd_sh, 100.0) == \
        pytest.approx(f, rel=1e-6)
    assert effective_sample_fraction(far, np.full(3 * n, sig), 0.0, 100.0) == 1.0
    # spread out along a line, the fraction grows towards 1 as the spacing outgrows d_c
    line = np.c_[np.arange(n, dtype=float), np.zeros(n)]
    fs = [effective_sample_fraction(line * s, np.full(n, sig), sd_sh, 100.0)
          for s in (1.0, 10.0, 100.0, 1e4)]
    assert fs == sorted(fs) and f < fs[0] and fs[-1] == pytest.approx(
        1.0 / (1.0 + sd_sh ** 2 / sig ** 2), rel=1e-6)


def test_the_fraction_is_the_variance_ratio_of_the_best_linear_mean_by_monte_carlo() -> None:
    """Independent check: draw correlated samples, estimate a common level by generalised least
    squares, compare its variance with the independent-samples variance over f."""
    rng = np.random.default_rng(11)
    n, sd_sh, dc = 40, 5.0, 80.0
    pos = np.c_[np.cumsum(rng.uniform(0.0, 30.0, n)), rng.normal(0.0, 20.0, n)]
    sig = rng.uniform(3.0, 6.0, n)
    dist = np.hypot(*(pos[:, None] - pos[None]).transpose(2, 0, 1))
    cov = sd_sh ** 2 * np.exp(-dist / dc) + np.diag(sig ** 2)
    w = np.linalg.solve(cov, np.ones(n))
    w /= w.sum()
    draws = rng.multivariate_normal(np.zeros(n), cov, size=40000) @ w
    iid_var = 1.0 / np.sum(1.0 / sig ** 2)
    f = effective_sample_fraction(pos, sig, sd_sh, dc)
    assert np.var(draws) == pytest.approx(iid_var / f, rel=0.03)


def test_the_sweep_covers_the_issue_grid_and_its_missions_carry_the_channel() -> None:
    names = [c[0] for c in channel_configs()]
    assert len(names) == 20 and {"iid", "iid-rx", "sh3-dc20", "sh8-dc300-rx"} <= set(names)
    exp = get_experiment("channel")
    # particle-iid, particle-post and particle-np only where there is shadowing
    assert len(exp.methods) == 2 * (2 * 2 + 18 * 5)
    m = mission_for(ExperimentOptions(), "paper/particle/sh6-dc100-rx")
    ch = m.scenario.channel
    assert (ch.shadowing.sigma_db, ch.shadowing.decorrelation_m) == (6.0, 100.0)
    assert ch.antenna.pattern == "dipole" and ch.receiver.offset_db == 3.0
    assert (m.estimator.method, m.estimator.shadowing_sd_db,
            m.estimator.shadowing_decorrelation_m, m.estimator.receiver_offset_sd_db) == (
        "particle", 6.0, 100.0, 3.0)
    naive = mission_for(ExperimentOptions(), "paper/particle-iid/sh6-dc100")
    assert naive.estimator.shadowing_sd_db == 0.0 and naive.scenario.channel.antenna is None
    for est, objective in (("particle", "a-criterion"), ("particle-post", "posterior"),
                           ("particle-np", "new-places")):
        m = mission_for(ExperimentOptions(), f"paper/{est}/sh6-dc300")
        assert m.planner.objective == objective
        assert (m.estimator.shadowing_sd_db, m.estimator.shadowing_decorrelation_m) == (6.0, 300.0)
    with pytest.raises(ValueError, match="particle-np/iid"):
        mission_for(ExperimentOptions(), "paper/particle-np/iid")
    base = mission_for(ExperimentOptions(), "single/ml-kalman/iid")
    assert base.estimator.method == "ml-kalman" and base.scenario.channel == Channel()
    assert len(base.vehicles) == 1


def test_swarm_geometry_is_the_distance_to_the_truth_and_between_the_drones() -> None:
    # two ticks, three drones: on a 30-40-50 triangle, then all at the emitter
    rec = {"uav_m": [[[0.0, 0.0], [30.0, 0.0], [0.0, 40.0]], [[5.0, 5.0]] * 3],
           "true_x_m": [0.0, 5.0], "true_y_m": [0.0, 5.0]}
    to_truth, spread = swarm_geometry(rec)
    np.testing.assert_allclose(to_truth, [70.0 / 3.0, 0.0])
    np.testing.assert_allclose(spread, [40.0, 0.0])
    one = swarm_geometry({"uav_m": [[[3.0, 4.0]]], "true_x_m": [0.0], "true_y_m": [0.0]})
    assert one[0].tolist() == [5.0] and math.isnan(one[1][0])
    assert [a.size for a in swarm_geometry({"uav_m": [], "true_x_m": [], "true_y_m": []})] == [0, 0]


def test_methods_patterns_choose_and_a_pattern_matching_nothing_is_one_line(capsys) -> None:
    exp = get_experiment("channel")
    got = select_methods(exp.methods, "single/*/sh6-dc100, paper/ml-kalman/iid", exp.name)
    assert got == {"single/particle/sh6-dc100", "single/particle-iid/sh6-dc100",
                   "single/ml-kalman/sh6-dc100", "single/particle-post/sh6-dc100",
                   "single/particle-np/sh6-dc100", "paper/ml-kalman/iid"}
    with pytest.raises(InputError, match="no method of experiment channel matches"):
        select_methods(exp.methods, "single/kalman/*", exp.name)
    assert main(["experiment", "channel", "--methods", "nothing*", "--out", "/nonexistent"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--methods 'nothing*'" in err[0]


@pytest.mark.integration
def test_a_small_sweep_writes_its_table_runs_and_plots(tmp_path) -> None:
    out = tmp_path / "ch"
    run_experiment("channel", runs=2, out_dir=out, options=ExperimentOptions(ticks=8),
                   progress=False, methods="single/*/iid,single/particle/sh6-dc100,"
                   "single/particle-iid/sh6-dc100,single/ml-kalman/sh6-dc100,"
                   "single/particle-np/sh6-dc100")
    summary = json.loads((out / "summary.json").read_text())
    methods = summary["methods"]
    assert set(methods) == {"single/particle/iid", "single/ml-kalman/iid",
                            "single/particle/sh6-dc100", "single/particle-iid/sh6-dc100",
                            "single/ml-kalman/sh6-dc100", "single/particle-np/sh6-dc100"}
    assert all(s["n"] == 2 for s in methods.values())
    # the effective-samples fraction: 1 without shadowing, well below it with 6 dB
    assert methods["single/particle/iid"]["n_eff_fraction_median"] == 1.0
    assert 0.0 < methods["single/particle/sh6-dc100"]["n_eff_fraction_median"] < 0.5
    # the new-places planner is paired with the A-criterion run by run
    assert summary["paired"]["single/sh6-dc100 particle-np/particle rmse_m"]["n"] == 2
    with open(out / "runs.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 12
    # where the planner took the drone: a distance to the truth, no spread with one drone
    assert all(math.isfinite(float(r["truth_distance_final_m"])) for r in rows)
    assert all(r["spread_median_m"] == "" for r in rows)  # NaN cells are empty
    table = (out / "table.md").read_text()
    assert "| single | sh6-dc100 |" in table and "| single | iid |" in table
    assert (out / "single.png").stat().st_size > 10_000
    assert all(math.isfinite(float(r["rmse_m"])) for r in rows
               if r["method"].startswith("single/particle"))


def test_experiment_mission_option_is_a_file_or_one_line(tmp_path, capsys) -> None:
    import argparse

    from gcs_loc.cli.experiment import _mission

    assert main(["experiment", "baselines", "--mission", str(tmp_path / "none.yaml"),
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--mission" in err[0] and "none.yaml" in err[0]
    f = tmp_path / "m.yaml"
    f.write_text("x: 1\n")
    assert _mission(argparse.Namespace(mission=f)) == str(f.resolve())
    assert _mission(argparse.Namespace(mission=None)) is None
    # a file that is not a mission: the experiment's preflight names it, exit 2
    assert main(["experiment", "baselines", "--mission", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "m.yaml" in err[0]
