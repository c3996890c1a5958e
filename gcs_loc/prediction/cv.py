"""Constant-velocity Kalman filter extrapolation: the simplest baseline behind the interface."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gcs_loc.prediction.base import MODES, MotionPredictor, PredictiveMixture, batch_dt

__all__ = ["CvKalmanPredictor", "cv_filter"]


def _safe_chol(cov: NDArray[np.float64], floor_m2: float = 1e-6) -> NDArray[np.float64]:
    """Cholesky of (..., 2, 2) covariances, symmetrised and with eigenvalues floored at
    ``floor_m2`` so it never fails (a Kalman update can leave a slightly indefinite matrix)."""
    c = 0.5 * (cov + np.swapaxes(cov, -1, -2))
    c = np.where(np.isfinite(c), c, 0.0)
    w, v = np.linalg.eigh(c)
    w = np.maximum(w, floor_m2)
    c = (v * w[..., None, :]) @ np.swapaxes(v, -1, -2)
    return np.asarray(np.linalg.cholesky(0.5 * (c + np.swapaxes(c, -1, -2))), dtype=np.float64)


def cv_filter(
    fixes_m: NDArray[np.float64],
    dt_s: NDArray[np.float64],
    r_m2: NDArray[np.float64],
    q_m2ps3: float,
    v0_sd_mps: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Run a batch of 4-state CV Kalman filters over windows of fixes.

    Parameters
    ----------
    fixes_m : ndarray, shape (B, W, 2)
    dt_s : ndarray, shape (B,)
    r_m2 : ndarray, shape (B, W, 2, 2)
        Measurement covariances.
    q_m2ps3 : float
        Power spectral density of the white acceleration noise, m²/s³.
    v0_sd_mps : float
        Prior standard deviation of each velocity component, m/s.

    Returns
    -------
    x : ndarray, shape (B, 4)
        Filtered state ``(x, y, vx, vy)`` at the last fix.
    p : ndarray, shape (B, 4, 4)
        Its covariance.
    """
    b, w, _ = fixes_m.shape
    f, q = cv_transition(dt_s, q_m2ps3)
    x = np.zeros((b, 4))
    x[:, :2] = fixes_m[:, 0]
    p = np.zeros((b, 4, 4))
    p[:, :2, :2] = r_m2[:, 0]
    p[:, 2, 2] = p[:, 3, 3] = v0_sd_mps**2
    hmat = np.zeros((2, 4))
    hmat[0, 0] = hmat[1, 1] = 1.0
    for i in range(1, w):
        x = np.einsum("bij,bj->bi", f, x)
        p = f @ p @ np.swapaxes(f, 1, 2) + q
        s = p[:, :2, :2] + r_m2[:, i]
        gain = p[:, :, :2] @ np.linalg.inv(s)  # (B, 4, 2)
        x = x + np.einsum("bij,bj->bi", gain, fixes_m[:, i] - x[:, :2])
        p = p - gain @ hmat @ p
        p = 0.5 * (p + np.swapaxes(p, 1, 2))
    return x, p


def cv_transition(
    dt_s: NDArray[np.float64], q_m2ps3: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """CV transition ``F`` (B, 4, 4) and process noise ``Q`` (B, 4, 4) for ticks ``dt_s`` (B,)."""
    t = dt_s[:, None, None]
    b = dt_s.shape[0]
    f = np.broadcast_to(np.eye(4), (b, 4, 4)).copy()
    f[:, 0, 2] = f[:, 1, 3] = dt_s
    q1 = np.array([[1.0 / 3.0, 0.5], [0.5, 1.0]])
    blk = q_m2ps3 * q1 * np.concatenate(
        [np.concatenate([t**3, t**2], 2), np.concatenate([t**2, t], 2)], 1
    )  # (B, 2, 2) over (pos, vel) of one axis
    q = np.zeros((b, 4, 4))
    for ax in (0, 1):
        idx = np.array([ax, ax + 2])
        q[:, idx[:, None], idx[None, :]] = blk
    return f, q


class CvKalmanPredictor(MotionPredictor):
    """Constant-velocity Kalman filter over the window, extrapolated over the horizon.

    The filter starts at the first fix with a zero-mean velocity prior (``v0_sd_mps`` per axis),
    so one fix gives a stationary prediction whose spread grows with that prior; the fix covariance
    (``cov_m2``) is the measurement noise when given, else ``default_fix_sd_m``.

    Parameters
    ----------
    q_m2ps3 : float
        White-acceleration spectral density, m²/s³ (manoeuvre allowance).
    v0_sd_mps : float
        Prior velocity standard deviation per axis, m/s.
    default_fix_sd_m : float
        Fix noise per axis when no covariance is given, m.

    Notes
    -----
    The default ``q_m2ps3`` (1e-2) was chosen on the generator's realistic windows so that the
    90 % ellipse covers ≈ 0.86 of the manoeuvring targets (``docs/prediction.md``).
    """

    method = "cv"

    def __init__(
        self, q_m2ps3: float = 1.0e-2, v0_sd_mps: float = 1.5, default_fix_sd_m: float = 10.0
    ):
        for name, v in (("q_m2ps3", q_m2ps3), ("v0_sd_mps", v0_sd_mps),
                        ("default_fix_sd_m", default_fix_sd_m)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        self.q_m2ps3 = float(q_m2ps3)
        self.v0_sd_mps = float(v0_sd_mps)
        self.default_fix_sd_m = float(default_fix_sd_m)

    def _r(self, b: int, w: int, cov_m2: NDArray[np.float64] | None) -> NDArray[np.float64]:
        if cov_m2 is not None:
            return np.asarray(cov_m2, dtype=np.float64) + 1e-6 * np.eye(2)
        return np.broadcast_to(self.default_fix_sd_m**2 * np.eye(2), (b, w, 2, 2)).copy()

    def predict_batch(self, fixes_m, dt_s, horizon, cov_m2=None) -> PredictiveMixture:
        x_in = np.asarray(fixes_m, dtype=np.float64)
        b, w, _ = x_in.shape
        dt = batch_dt(dt_s, b)
        x, p = cv_filter(x_in, dt, self._r(b, w, cov_m2), self.q_m2ps3, self.v0_sd_mps)
        f, q = cv_transition(dt, self.q_m2ps3)
        mean = np.empty((b, 1, horizon, 2))
        chol = np.empty((b, 1, horizon, 2, 2))
        for h in range(horizon):
            x = np.einsum("bij,bj->bi", f, x)
            p = f @ p @ np.swapaxes(f, 1, 2) + q
            mean[:, 0, h] = x[:, :2]
            chol[:, 0, h] = _safe_chol(p[:, :2, :2])
        return PredictiveMixture(np.ones((b, 1)), mean, chol)

    def modes_batch(self, fixes_m, dt_s, cov_m2=None):
        b = np.asarray(fixes_m).shape[0]
        return np.full(b, MODES[0])
