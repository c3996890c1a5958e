"""Shared fixtures: every experiment run once, small (2 runs, 5 ticks), on both engines.

One warm local process pool serves every local run and one Ray session (started once for the
module) every Ray run, so the whole area stays well under two minutes on two cores.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from gcs_loc.experiments.base import ExperimentOptions
from gcs_loc.experiments.engines import LocalEngine, RayEngine
from gcs_loc.experiments.runner import run_experiment

NAMES = ("fig10", "fig11", "fig13", "fig14", "tables")
SMALL_MISSION = Path(__file__).with_name("small.yaml")
TINY = ExperimentOptions(mission=str(SMALL_MISSION), ticks=5, windows=200)
RUNS = 2


@pytest.fixture(scope="session")
def tiny_options() -> ExperimentOptions:
    return TINY


@pytest.fixture(scope="session")
def local_engine():
    with LocalEngine(workers=2) as eng:
        yield eng


@pytest.fixture(scope="session")
def ray_engine():
    ray = pytest.importorskip("ray")
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield RayEngine()
    finally:
        ray.shutdown()


@pytest.fixture(scope="session")
def experiment_outputs(tmp_path_factory, local_engine, ray_engine):
    """{engine: {name: ExperimentReport}}, the experiments run in order (tables last, so that it
    finds the runs of fig13 and fig14)."""
    root = tmp_path_factory.mktemp("experiments")
    out: dict[str, dict] = {}
    for label, eng in (("local", local_engine), ("ray", ray_engine)):
        out[label] = {
            name: run_experiment(name, runs=RUNS, out_dir=Path(root, label, name), engine=eng,
                                 options=TINY, progress=False)
            for name in NAMES
        }
    return out
