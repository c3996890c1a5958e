"""Every experiment, 2 runs x 5 ticks, on both engines: outputs, contract, identity, resume."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from gcs_loc.errors import InputError
from gcs_loc.experiments.base import RunTask, seed_sequence
from gcs_loc.experiments.definitions import EXPERIMENTS, get_experiment
from gcs_loc.experiments.engines import execute
from gcs_loc.experiments.runner import run_experiment

from .conftest import NAMES, RUNS, TINY

FILES = {
    "fig10": ["modes_over_time.csv", "modes_over_time.png", "runs.csv", "confusion.csv"],
    "fig11": ["rmse_per_step.csv", "rmse_per_step.png", "runs.csv"],
    "fig13": ["error_over_time.csv", "error_over_time.png", "error_over_time_median.png", "runs.csv"],
    "fig14": ["error_over_time.csv", "error_over_time.png", "runs.csv"],
    "tables": ["tables.csv", "time_per_point.png"],
}
TIMING = ("time", "_ms")


def _finite_numbers(obj):
    """Every number in ``obj`` (nested dicts/lists)."""
    if isinstance(obj, dict):
        for v in obj.values():
            yield from _finite_numbers(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _finite_numbers(v)
    elif isinstance(obj, int | float) and not isinstance(obj, bool):
        yield obj


def _without_timing(obj):
    if isinstance(obj, dict):
        return {k: _without_timing(v) for k, v in obj.items()
                if not any(t in k for t in TIMING)}
    return obj


def test_every_definition_is_registered():
    assert set(EXPERIMENTS) == set(NAMES) | {"estimators", "baselines", "channel"}
    for name in (*NAMES, "estimators", "baselines", "channel"):
        exp = get_experiment(name)
        assert exp.name == name and exp.version >= 1 and exp.methods
    with pytest.raises(InputError, match="unknown experiment"):
        get_experiment("fig99")


@pytest.mark.integration
@pytest.mark.parametrize("engine", ["local", "ray"])
@pytest.mark.parametrize("name", NAMES)
def test_outputs_and_summary_contract(experiment_outputs, engine, name):
    rep = experiment_outputs[engine][name]
    for f in ["summary.json", "table.md", *FILES[name]]:
        p = rep.out_dir / f
        assert p.is_file() and p.stat().st_size > 0, f"{name}: {f} missing"
    assert (rep.out_dir / "table.md").read_text().startswith("## ")
    png = (rep.out_dir / FILES[name][1]).read_bytes() if name != "tables" else \
        (rep.out_dir / "time_per_point.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((rep.out_dir / "summary.json").read_text())
    assert summary["experiment"] == name and summary["runs"] == RUNS
    exp = get_experiment(name)
    assert list(summary["methods"]) == list(exp.methods)
    for method, s in summary["methods"].items():
        assert s["n"] == RUNS
        if name == "fig10":
            keys = ("accuracy_mean", "accuracy_ci95", "time_per_point_s")
            assert 0.0 <= s["accuracy_mean"] <= 1.0
        elif name == "fig11":
            keys = ("rmse_per_step_m", "rmse_mean_m", "rmse_ci95_m", "time_per_point_s")
            assert len(s["rmse_per_step_m"]) == 10
        else:
            keys = ("rmse_mean_m", "rmse_ci95_m", "final_error_mean_m", "time_per_point_s")
        for k in keys:
            assert k in s, f"{name}/{method}: {k} missing"
        lo_hi = s.get("rmse_ci95_m", s.get("accuracy_ci95"))
        assert len(lo_hi) == 2 and lo_hi[0] <= lo_hi[1]
        nums = list(_finite_numbers({k: s[k] for k in keys}))
        assert nums and all(math.isfinite(v) for v in nums), f"{name}/{method}: {s}"
        assert s["time_per_point_s"] > 0


@pytest.mark.integration
@pytest.mark.parametrize("name", NAMES)
def test_engines_give_identical_numbers(experiment_outputs, name):
    a = experiment_outputs["local"][name].summary
    b = experiment_outputs["ray"][name].summary
    assert _without_timing(a) == _without_timing(b)
    # and the same per-run records, run by run
    for f in sorted((experiment_outputs["local"][name].out_dir / "runs").rglob("*.json")):
        rel = f.relative_to(experiment_outputs["local"][name].out_dir)
        ra = json.loads(f.read_text())["record"]
        rb = json.loads((experiment_outputs["ray"][name].out_dir / rel).read_text())["record"]
        assert _without_timing(ra) == _without_timing(rb), str(rel)


@pytest.mark.integration
def test_tables_reuse_the_runs_of_fig13_and_fig14(experiment_outputs):
    for engine in ("local", "ray"):
        rep = experiment_outputs[engine]["tables"]
        assert rep.computed == 0 and rep.reused == RUNS * len(get_experiment("tables").methods)
        t = experiment_outputs[engine]["tables"].summary["methods"]["ours"]
        f = experiment_outputs[engine]["fig13"].summary["methods"]["ours"]
        assert t["rmse_mean_m"] == f["rmse_mean_m"]


@pytest.mark.integration
def test_resume_skips_finished_runs_and_redoes_missing_ones(experiment_outputs, local_engine):
    rep = experiment_outputs["local"]["fig13"]
    again = run_experiment("fig13", runs=RUNS, out_dir=rep.out_dir, engine=local_engine,
                           options=TINY, progress=False)
    assert again.computed == 0 and again.reused == RUNS * 3
    assert again.summary == rep.summary  # reused records give the very same summary
    victim = rep.out_dir / "runs" / "imm" / "run-00001.json"
    victim.unlink()
    redo = run_experiment("fig13", runs=RUNS, out_dir=rep.out_dir, engine=local_engine,
                          options=TINY, progress=False)
    assert redo.computed == 1 and redo.reused == RUNS * 3 - 1 and victim.is_file()
    assert _without_timing(redo.summary) == _without_timing(rep.summary)
    # a run stored with other options is not reused
    other = TINY.__class__(**{**TINY.as_dict(), "iterations": 7})
    task = RunTask("fig13", 1, "imm", 1, other)
    assert task.fingerprint() != RunTask("fig13", 1, "imm", 1, TINY).fingerprint()


def test_seeds_come_from_experiment_method_and_index():
    a = seed_sequence("fig13", "ours", 0).generate_state(4)
    assert np.array_equal(a, seed_sequence("fig13", "ours", 0).generate_state(4))
    for other in (("fig14", "ours", 0), ("fig13", "imm", 0), ("fig13", "ours", 1)):
        assert not np.array_equal(a, seed_sequence(*other).generate_state(4))


def test_a_run_is_reproducible_in_process_and_runs_differ():
    t0 = RunTask("fig13", 1, "static", 0, TINY)
    t1 = RunTask("fig13", 1, "static", 1, TINY)
    r0, r0b, r1 = execute(t0), execute(t0), execute(t1)
    assert r0["err_m"] == r0b["err_m"] and r0["uav_m"] == r0b["uav_m"]
    assert r0["err_m"] != r1["err_m"]
    assert len(r0["err_m"]) == 5 and np.all(np.isfinite(r0["err_m"]))


def test_cli_refuses_bad_arguments(capsys):
    from gcs_loc.cli import main

    assert main(["experiment", "nope"]) == 2
    assert "unknown experiment" in capsys.readouterr().err
    assert main(["experiment", "fig10", "--address", "auto"]) == 2


@pytest.mark.integration
def test_a_crashed_run_is_counted_and_left_out(experiment_outputs, tmp_path):
    rep = experiment_outputs["local"]["fig13"]
    exp = get_experiment("fig13")
    recs = {m: [json.loads(p.read_text())["record"]
                for p in sorted((rep.out_dir / "runs" / m).glob("*.json"))] for m in exp.methods}
    recs["imm"].append({"method": "imm", "index": 2, "failed": "LinAlgError: not positive"})
    s = exp.aggregate(recs, tmp_path, TINY)["methods"]
    assert s["imm"]["failed_runs"] == 1 and s["imm"]["n"] == RUNS
    assert "LinAlgError" in s["imm"]["failure"]
    assert s["imm"]["rmse_mean_m"] == rep.summary["methods"]["imm"]["rmse_mean_m"]
    assert s["ours"]["failed_runs"] == 0
