"""The "no prediction" baseline: the emitter stays at the last fix over the whole horizon.

``method: last-fix`` (issue 18's "MPC + last fix"): the planner is told that the emitter will be
where the last track position says, at every step of the horizon. Its spread is the last fix's
covariance (``cov_m2[-1]``, else ``default_fix_sd_m`` per axis) grown by an undirected drift of
``drift_sd_mps`` per axis: step ``h`` (1-based) has covariance ``R + (drift_sd_mps · h · dt)² I``,
so the planner still sees that an old fix is vaguer — but the mean never moves.
"""

from __future__ import annotations

import numpy as np

from gcs_loc.prediction.base import MODES, MotionPredictor, PredictiveMixture, batch_dt
from gcs_loc.prediction.cv import _safe_chol

__all__ = ["LastFixPredictor"]


class LastFixPredictor(MotionPredictor):
    """The last fix, held over the horizon (module docstring).

    Parameters
    ----------
    drift_sd_mps : float
        Speed per axis (m/s) by which the spread grows per second of horizon; 0: the fix's own
        covariance at every step.
    default_fix_sd_m : float
        Fix noise per axis when no covariance is given, m.
    """

    method = "last-fix"

    def __init__(self, drift_sd_mps: float = 1.0, default_fix_sd_m: float = 10.0) -> None:
        if not (np.isfinite(drift_sd_mps) and drift_sd_mps >= 0):
            raise ValueError(f"drift_sd_mps must be finite and >= 0, got {drift_sd_mps}")
        if not (np.isfinite(default_fix_sd_m) and default_fix_sd_m > 0):
            raise ValueError(f"default_fix_sd_m must be finite and > 0, got {default_fix_sd_m}")
        self.drift_sd_mps = float(drift_sd_mps)
        self.default_fix_sd_m = float(default_fix_sd_m)

    def predict_batch(self, fixes_m, dt_s, horizon, cov_m2=None) -> PredictiveMixture:
        """(B, W, 2) windows → one component per window at the last fix, shape (B, 1, H, 2)."""
        x = np.asarray(fixes_m, dtype=np.float64)
        b = x.shape[0]
        dt = batch_dt(dt_s, b)
        h = int(horizon)
        if cov_m2 is None:
            r = np.broadcast_to(self.default_fix_sd_m**2 * np.eye(2), (b, 2, 2))
        else:
            r = np.asarray(cov_m2, dtype=np.float64)[:, -1]
        steps = np.arange(1, h + 1, dtype=np.float64)
        grow = (self.drift_sd_mps * steps[None, :] * dt[:, None]) ** 2  # (B, H) m²
        cov = r[:, None] + grow[..., None, None] * np.eye(2)  # (B, H, 2, 2)
        mean = np.broadcast_to(x[:, -1][:, None, None, :], (b, 1, h, 2)).copy()
        return PredictiveMixture(np.ones((b, 1)), mean, _safe_chol(cov)[:, None])

    def modes_batch(self, fixes_m, dt_s, cov_m2=None):
        """No motion model: every window is called ``cv`` (shape (B,))."""
        return np.full(np.asarray(fixes_m).shape[0], MODES[0])
