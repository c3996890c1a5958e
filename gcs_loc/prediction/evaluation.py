"""Held-out evaluation of predictors: mode accuracy, RMSE per horizon step, sample calibration."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gcs_loc.prediction.base import MotionPredictor, sample_mixture
from gcs_loc.prediction.data import TrajectoryBatch

__all__ = [
    "PredictorScore",
    "evaluate_predictor",
    "ellipse_coverage",
    "noise_to_step",
    "CHI2_2DOF_90",
]

#: 90 % quantile of the chi-square distribution with 2 degrees of freedom (= -2 ln 0.1).
CHI2_2DOF_90 = float(-2.0 * np.log(0.1))


@dataclass
class PredictorScore:
    """Scores of one predictor on one held-out batch.

    Attributes
    ----------
    name : str
    mode_accuracy : float or None
        Fraction of windows whose mode decision equals the true current mode (None for ``cv``).
    confusion : ndarray (3, 3) or None
        Rows: true mode, columns: decided mode, over :data:`MODES`.
    rmse_m : ndarray, shape (H,)
        RMSE of the point prediction (mixture mean) per horizon step, metres.
    coverage90 : ndarray, shape (H,)
        Fraction of true positions inside the 90 % ellipse of the K samples, per step.
    decisions : ndarray of int, shape (B,), or None
        The mode decided for each window (index into :data:`MODES`).
    """

    name: str
    mode_accuracy: float | None
    confusion: NDArray[np.int64] | None
    rmse_m: NDArray[np.float64]
    coverage90: NDArray[np.float64]
    decisions: NDArray[np.int64] | None = None


def ellipse_coverage(samples_m: NDArray[np.float64], truth_m: NDArray[np.float64]) -> NDArray:
    """Whether each truth lies inside the 90 % Gaussian ellipse fitted to its samples.

    Parameters
    ----------
    samples_m : ndarray, shape (B, H, K, 2)
    truth_m : ndarray, shape (B, H, 2)

    Returns
    -------
    ndarray of bool, shape (B, H)
    """
    mean = samples_m.mean(2)
    d = samples_m - mean[:, :, None]
    k = samples_m.shape[2]
    cov = np.einsum("bhki,bhkj->bhij", d, d) / max(k - 1, 1) + 1e-9 * np.eye(2)
    r = truth_m - mean
    maha = np.einsum("bhi,bhij,bhj->bh", r, np.linalg.inv(cov), r)
    return maha <= CHI2_2DOF_90


def evaluate_predictor(
    name: str,
    predictor: MotionPredictor,
    data: TrajectoryBatch,
    horizon: int,
    k: int,
    rng: np.random.Generator,
    use_cov: bool = True,
    with_modes: bool = True,
    chunk: int = 1200,
) -> PredictorScore:
    """Score ``predictor`` on ``data`` (first ``horizon`` future steps, ``k`` samples per window)."""
    n = len(data)
    se = np.zeros(horizon)
    inside = np.zeros(horizon)
    decided = []
    for lo in range(0, n, chunk):
        sl = slice(lo, min(n, lo + chunk))
        cov = data.cov_m2[sl] if use_cov else None
        mix = predictor.predict_batch(data.fixes_m[sl], data.dt_s[sl], horizon, cov)
        truth = data.future_m[sl, :horizon]
        se += np.sum((mix.point_m() - truth) ** 2, axis=(0, 2))
        inside += ellipse_coverage(sample_mixture(mix, k, rng), truth).sum(0)
        if with_modes and mix.weights.shape[1] == 3:
            decided.append(np.argmax(mix.weights, 1))
    acc = conf = d = None
    if decided:
        d = np.concatenate(decided)
        acc = float(np.mean(d == data.mode))
        conf = np.zeros((3, 3), dtype=np.int64)
        np.add.at(conf, (data.mode, d), 1)
    return PredictorScore(name, acc, conf, np.sqrt(se / n), inside / n, d)


def noise_to_step(data: TrajectoryBatch) -> NDArray[np.float64]:
    """Fix noise (RMS per axis, m) over the mean true step per tick (m), shape (B,).

    The signal-to-noise measure that decides how separable the modes are in a window.
    """
    sd = np.sqrt(np.trace(data.cov_m2, axis1=-2, axis2=-1).mean(1) / 2.0)
    step = np.linalg.norm(np.diff(data.truth_m, axis=1), axis=-1).mean(1)
    return sd / np.maximum(step, 1e-9)
