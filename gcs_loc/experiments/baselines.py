"""The fig13 ``static`` baseline's predictor, and the ring planner it flies (re-exported).

:class:`CurrentEstimatePredictor` hands the planner the current estimate as the "prediction" (the
last fix repeated over the horizon, without a spread), so the baseline plugs into the same seams
as the others. The planner is :class:`gcs_loc.planning.ring.StaticGeometryPlanner` (a mission
selects it with ``planner.kind: ring``; the mission-selectable predictor without motion is
``predictor.method: last-fix``, :mod:`gcs_loc.prediction.last_fix`).
"""

from __future__ import annotations

import numpy as np

from gcs_loc.planning.ring import StaticGeometryPlanner, ideal_radius_m
from gcs_loc.prediction.base import MotionPredictor, PredictiveMixture, batch_dt

__all__ = ["CurrentEstimatePredictor", "StaticGeometryPlanner", "ideal_radius_m"]


class CurrentEstimatePredictor(MotionPredictor):
    """No sequence information: the emitter stays at the last fix over the whole horizon."""

    method = "static"

    def predict_batch(self, fixes_m, dt_s, horizon, cov_m2=None) -> PredictiveMixture:
        x = np.asarray(fixes_m, dtype=np.float64)
        b = x.shape[0]
        batch_dt(dt_s, b)
        mean = np.broadcast_to(x[:, -1][:, None, None, :], (b, 1, int(horizon), 2)).copy()
        return PredictiveMixture(np.ones((b, 1)), mean, np.zeros((b, 1, int(horizon), 2, 2)))

    def modes_batch(self, fixes_m, dt_s, cov_m2=None):
        return np.full(np.asarray(fixes_m).shape[0], "cv")
