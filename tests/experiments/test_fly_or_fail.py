"""``fly_or_fail``: a lockstep run of an experiment, or its ``failed`` record when it crashes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs_loc.assembly import build_planner
from gcs_loc.experiments.definitions import get_experiment
from gcs_loc.experiments.definitions.estimators import mission_for
from gcs_loc.experiments.lockstep import fly_or_fail
from gcs_loc.prediction import build_predictor

from .conftest import TINY


class _PlannerThatBreaks:
    """The mission's real planner, until the tick it is told to break on."""

    def __init__(self, inner, after: int) -> None:
        self.inner, self.left = inner, after

    def reset(self) -> None:
        self.inner.reset()

    def plan(self, state, samples_m, rng):
        if self.left == 0:
            raise np.linalg.LinAlgError("covariance not positive definite")
        self.left -= 1
        return self.inner.plan(state, samples_m, rng)


def _task():
    return next(t for t in get_experiment("estimators").tasks(1, TINY) if t.method == "ml-kalman")


def test_a_build_that_raises_gives_a_failed_record() -> None:
    task = _task()

    def stages():
        raise ValueError("no weights at /nowhere.pt")

    rec = fly_or_fail(mission_for(TINY, task.method), task, stages)
    assert rec == {"method": "ml-kalman", "index": task.index,
                   "failed": "ValueError: no weights at /nowhere.pt"}


@pytest.mark.integration
def test_a_crash_in_flight_gives_a_failed_record_and_a_good_run_its_record() -> None:
    task = _task()
    mission = mission_for(TINY, task.method)
    rec = fly_or_fail(mission, task)  # the mission's own predictor and planner
    assert "failed" not in rec
    assert rec["ticks"] == TINY.ticks and math.isfinite(rec["rmse_m"])

    def breaking():
        return build_predictor(mission.predictor), _PlannerThatBreaks(build_planner(mission), 2)

    bad = fly_or_fail(mission, task, breaking)
    assert bad == {"method": "ml-kalman", "index": task.index,
                   "failed": "LinAlgError: covariance not positive definite"}
