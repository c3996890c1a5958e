"""``gcs-loc experiment estimators``: paired runs on common random numbers."""

from __future__ import annotations

import json

import pytest

from gcs_loc.experiments.definitions import get_experiment
from gcs_loc.experiments.runner import run_experiment

from .conftest import TINY


def test_run_i_of_every_method_shares_its_seeds() -> None:
    def state(task) -> tuple[int, ...]:
        return tuple(int(v) for v in task.seeds.generate_state(4))

    tasks = get_experiment("estimators").tasks(3, TINY)
    by_index: dict[int, set] = {}
    for t in tasks:
        by_index.setdefault(t.index, set()).add(state(t))
    assert all(len(v) == 1 for v in by_index.values())  # one seed per run index
    assert len({next(iter(v)) for v in by_index.values()}) == 3  # and runs differ
    # without common random numbers (fig13) the methods of one run get their own seeds
    fig13 = get_experiment("fig13").tasks(1, TINY)
    assert len({state(t) for t in fig13}) == len(fig13) > 1


@pytest.mark.integration
def test_a_small_estimator_comparison_writes_its_paired_table(tmp_path) -> None:
    rep = run_experiment("estimators", runs=2, out_dir=tmp_path / "est", options=TINY,
                         progress=False)
    summary = json.loads((tmp_path / "est" / "summary.json").read_text())
    methods = summary["methods"]
    assert list(methods) == ["particle", "ml-kalman", "particle-unknown", "particle-posterior"]
    assert all(s["n"] == 2 for s in methods.values())
    assert "particle/ml-kalman rmse_m" in summary["paired"]
    assert summary["paired"]["particle-posterior/particle final_error_m"]["n"] == 2
    table = (tmp_path / "est" / "table.md").read_text()
    assert table.startswith("## ") and "no interval below 5 runs" in table
    assert "nan" not in table.split("\n\n")[1]  # no NaN interval printed for 2 runs
    assert rep.out_dir == tmp_path / "est"
