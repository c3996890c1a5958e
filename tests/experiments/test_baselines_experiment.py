"""``gcs-loc experiment baselines``, the held-back seed split and ``make results``' publishing."""

from __future__ import annotations

import csv
import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from gcs_loc.errors import InputError
from gcs_loc.experiments.base import ExperimentOptions, RunTask, seed_sequence
from gcs_loc.experiments.definitions import get_experiment
from gcs_loc.experiments.definitions.comparison import METHODS, mission_for, time_below_s
from gcs_loc.experiments.publish import publish
from gcs_loc.experiments.runner import run_experiment
from gcs_loc.experiments.stats import wilson_ci
from gcs_loc.experiments.store import RunStore

from .conftest import TINY


def _state(ss: np.random.SeedSequence) -> tuple[int, ...]:
    return tuple(int(v) for v in ss.generate_state(4))


def test_heldout_seeds_are_disjoint_from_dev_and_dev_fingerprints_unchanged() -> None:
    dev = {_state(seed_sequence("baselines", "common", i)) for i in range(50)}
    held = {_state(seed_sequence("baselines", "common", i, "heldout")) for i in range(50)}
    assert len(dev) == len(held) == 50 and not dev & held
    with pytest.raises(ValueError, match="seed split"):
        seed_sequence("baselines", "common", 0, "test")
    t_dev = RunTask("fig13", 3, "ours", 0, ExperimentOptions())
    t_held = RunTask("fig13", 3, "ours", 0, ExperimentOptions(seeds="heldout"))
    assert _state(t_dev.seeds) != _state(t_held.seeds)
    assert t_dev.fingerprint() != t_held.fingerprint()
    # the default split adds nothing to the fingerprint: runs stored before it are still reused
    assert "seeds" not in t_dev.options.as_dict()
    assert t_held.options.as_dict()["seeds"] == "heldout"


def test_every_method_is_a_mission_a_user_can_fly() -> None:
    for m, (predictor, kind, estimator) in METHODS.items():
        mission = mission_for(TINY, m)
        assert mission.predictor.method == predictor and mission.planner.kind == kind
        assert mission.estimator.method == (estimator or "particle")
    tasks = get_experiment("baselines").tasks(2, TINY)
    assert len({_state(t.seeds) for t in tasks if t.index == 0}) == 1  # common random numbers


def test_time_below_is_the_start_of_the_last_run_below_the_level() -> None:
    t = np.arange(6) * 60.0
    assert time_below_s(t, np.array([900, 50, 150, 90, 80, 70.0])) == 180.0
    assert time_below_s(t, np.array([50, 50, 50, 50, 50, 50.0])) == 0.0
    assert math.isnan(time_below_s(t, np.array([50, 50, 50, 50, 50, 150.0])))
    assert time_below_s(t, np.array([np.nan, 50, 50, 50, 50, 50])) == 60.0


def _stored_runs(out: Path, opts: ExperimentOptions) -> dict[str, dict[int, dict]]:
    """The per-run records as the store holds them (NaN stored as null)."""
    store = RunStore(out)
    runs: dict[str, dict[int, dict]] = {}
    for t in get_experiment("baselines").tasks(5, opts):
        rec = store.load(t)
        assert rec is not None, t
        runs.setdefault(t.method, {})[t.index] = rec
    return runs


@pytest.mark.integration
def test_a_small_comparison_writes_files_whose_statistics_are_those_of_its_runs(tmp_path) -> None:
    out = tmp_path / "baselines"
    opts = ExperimentOptions(mission=TINY.mission, ticks=3, seeds="heldout")
    run_experiment("baselines", runs=5, out_dir=out, options=opts, workers=1, progress=False)
    for f in ("summary.json", "table.md", "paired.md", "runs.csv",
              "error_over_time_median.png"):
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seeds"] == "heldout" and summary["runs"] == 5
    assert summary["provenance"]["weights_sha256"]
    runs = _stored_runs(out, opts)
    assert set(runs) == set(METHODS) and all(len(v) == 5 for v in runs.values())
    with open(out / "runs.csv", newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 5 * len(METHODS)
    for row in rows:
        want = runs[row["method"]][int(row["run"])]["final_error_m"]
        assert float(row["final_error_m"]) == pytest.approx(want, rel=1e-5)
    for m, s in summary["methods"].items():
        fin = np.array([runs[m][i]["final_error_m"] for i in range(5)])
        rmse = np.array([runs[m][i]["rmse_m"] for i in range(5)])
        assert s["n"] == 5
        assert s["rmse_median_m"][0] == pytest.approx(np.median(rmse))
        med, lo, hi = s["final_error_median_m"]
        assert med == pytest.approx(np.median(fin)) and fin.min() <= lo <= med <= hi <= fin.max()
        assert s["cep95_m"] == pytest.approx(np.percentile(fin, 95))
        lost = int(np.count_nonzero(fin > summary["lost_m"]))
        assert s["lost"] == pytest.approx([lost, *wilson_ci(lost, 5)[1:]])
    ours = np.array([runs["ours"][i]["rmse_m"] for i in range(5)])
    for m in METHODS:
        if m == "ours":
            continue
        other = np.array([runs[m][i]["rmse_m"] for i in range(5)])
        p = summary["paired"][f"ours/{m} rmse_m"]
        assert p["n"] == 5
        assert p["median_ratio"][0] == pytest.approx(np.median(ours) / np.median(other))
        assert p["median_diff_m"][0] == pytest.approx(np.median(ours - other))
        assert p["first_better_runs"] == int(np.count_nonzero(ours < other))
        if np.any(ours != other):
            assert p["wilcoxon_p"] == pytest.approx(stats.wilcoxon(ours, other).pvalue)
    table = (out / "table.md").read_text()
    assert "nan" not in table and all(f"`{m}`" in table for m in METHODS)

    # make results' second step: the block between the markers, and only it, is rewritten
    results = tmp_path / "RESULTS.md"
    results.write_text("# R\n\nbefore\n<!-- generated: baselines begin -->\nold\n"
                       "<!-- generated: baselines end -->\nafter\n")
    publish(out, results)
    text = results.read_text()
    assert text.startswith("# R\n\nbefore\n") and text.endswith("after\n") and "old" not in text
    assert "seeds `heldout`" in text and "Paired comparisons" in text
    assert "mpc-last-fix/ring rmse_m" in summary["paired"]
    assert (tmp_path / "figures" / "baselines_error_over_time_median.png").is_file()
    bare = tmp_path / "nothing.md"
    bare.write_text("no markers\n")
    with pytest.raises(InputError, match="block"):
        publish(out, bare)
    # --block: the same runs into another block (the pursuit case is experiment baselines);
    # the baselines block and its figure stay as they were
    results.write_text(text + "<!-- generated: pursuit begin -->\n<!-- generated: pursuit end -->\n")
    publish(out, results, block="pursuit")
    both = results.read_text()
    assert both.startswith(text) and both.count("experiment `baselines`") == 2
    assert (tmp_path / "figures" / "pursuit_error_over_time_median.png").is_file()
    with pytest.raises(InputError, match="'<!-- generated: fig10 begin -->'"):
        publish(out, results, block="fig10")


def test_the_command_line_refuses_an_unknown_seed_split(capsys) -> None:
    from gcs_loc.cli import main

    assert main(["experiment", "baselines", "--seeds", "test"]) == 2
    err = capsys.readouterr().err
    assert "--seeds" in err and "heldout" in err and len(err.strip().splitlines()) == 1


def test_provenance_is_dirty_for_code_changes_only(tmp_path) -> None:
    """make results writes docs/RESULTS.md between experiments: that is not a dirty tree."""
    from gcs_loc.experiments.publish import provenance

    def git(*args: str) -> None:
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)

    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "RESULTS.md").write_text("r\n")
    (tmp_path / "a.py").write_text("x = 1\n")
    git("init", "-q")
    git("add", "-A")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "c")
    assert provenance(tmp_path)["dirty"] is False
    (tmp_path / "docs" / "RESULTS.md").write_text("published\n")
    assert provenance(tmp_path)["dirty"] is False
    (tmp_path / "a.py").write_text("x = 2\n")
    prov = provenance(tmp_path)
    assert prov["dirty"] is True and len(prov["commit"]) == 40
