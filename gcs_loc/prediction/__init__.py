"""Target-motion prediction: where the emitter will be over the planning horizon (paper §3.3).

Public API (contract)::

    from gcs_loc.prediction import build_predictor, classify_modes
    predictor = build_predictor(mission.predictor)        # "nn" | "imm" | "cv" | "last-fix"
    samples = predictor.predict_samples(fixes_m, dt_s, horizon, k, rng, cov_m2=None)  # (H, K, 2)
    mode = predictor.mode_of(fixes_m, dt_s, cov_m2=None)   # "cv" | "ca" | "ct"
    modes = classify_modes(fixes_m, dt_s)                  # (B, W, 2) -> (B,) with shipped weights
    modes = classify_modes(fixes_m, dt_s, cov_m2=cov_m2)   # fix covariances (B, W, 2, 2) known

Methods: ``nn`` — a 1-D CNN picks the motion mode, a per-mode GRU predicts the horizon with its own
Gaussian uncertainty (:mod:`gcs_loc.prediction.nn`; the shipped weights hold networks for 6 and for
12 fixes, and the longest that fits the fixes given is used); ``imm`` — a compact CV/CA/CT IMM-EKF
(:mod:`gcs_loc.prediction.imm`); ``cv`` — a constant-velocity Kalman filter
(:mod:`gcs_loc.prediction.cv`); ``last-fix`` — no prediction: the last fix held over the horizon
(:mod:`gcs_loc.prediction.last_fix`).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_loc.prediction.base import MODES, MotionPredictor, PredictiveMixture
from gcs_loc.prediction.cv import CvKalmanPredictor

if TYPE_CHECKING:  # pragma: no cover
    from gcs_loc.mission import Predictor

__all__ = [
    "MODES",
    "MotionPredictor",
    "PredictiveMixture",
    "CvKalmanPredictor",
    "build_predictor",
    "classify_modes",
    "default_weights_path",
]


def default_weights_path() -> Path:
    """The weights shipped in the package (``gcs_loc/prediction/weights/default.pt``)."""
    return Path(__file__).resolve().parent / "weights" / "default.pt"


def build_predictor(cfg: Predictor | None = None) -> MotionPredictor:
    """The predictor a mission's ``predictor`` section asks for.

    Parameters
    ----------
    cfg : gcs_loc.mission.Predictor, optional
        ``method`` (``nn`` | ``imm`` | ``cv`` | ``last-fix``), ``weights`` (path, or ``None`` for the shipped
        weights; ``nn`` only) and ``window`` (fixes kept, default 6; the shipped weights use their
        12-fix networks once 12 fixes are there). ``None``: the defaults.

    Returns
    -------
    MotionPredictor

    Raises
    ------
    gcs_loc.errors.WeightsError
        ``nn`` with a missing, corrupt or incompatible weights file.
    """
    if cfg is None:
        from gcs_loc.mission import Predictor as _Predictor

        cfg = _Predictor()
    method = cfg.method
    window = int(cfg.window)
    if method == "cv":
        return CvKalmanPredictor()
    if method == "last-fix":
        from gcs_loc.prediction.last_fix import LastFixPredictor

        return LastFixPredictor()
    if method == "imm":
        from gcs_loc.prediction.imm import ImmPredictor

        return ImmPredictor(window=window)
    if method == "nn":
        from gcs_loc.prediction.nn import NnPredictor

        path = Path(cfg.weights) if cfg.weights is not None else default_weights_path()
        return NnPredictor.from_file(path, window=window)
    raise ValueError(f"unknown predictor method {method!r}")


def classify_modes(
    fixes_m: ArrayLike,
    dt_s: float | ArrayLike,
    weights: str | Path | None = None,
    cov_m2: ArrayLike | None = None,
) -> NDArray[np.str_]:
    """Motion mode of each window by the CNN of the shipped (or given) weights.

    Parameters
    ----------
    fixes_m : array_like, shape (B, W, 2)
        Windows of fixes, oldest first, metres; ``W`` >= the weights' shortest window (6 for the
        shipped weights). The longest network whose window fits is used, on the last fixes:
        with the shipped weights the 6-fix CNN for ``W`` = 6..11, the 12-fix CNN for ``W >= 12``.
    dt_s : float or array_like, shape (B,)
        Tick, s.
    weights : path, optional
        A weights file from ``gcs-loc train``; default the shipped one.
    cov_m2 : array_like, shape (B, W, 2, 2), optional
        Covariance of each fix, m². Given, a member that has a covariance-reading CNN uses it
        (the shipped 12-fix member does; its accuracy with and without the covariance is in
        ``docs/prediction.md``); without it the covariance-blind CNN decides.

    Returns
    -------
    ndarray of str, shape (B,)
        ``"cv" | "ca" | "ct"`` per window.
    """
    from gcs_loc.prediction.nn import NnPredictor

    net = NnPredictor.from_file(Path(weights) if weights is not None else default_weights_path())
    x = np.asarray(fixes_m, dtype=np.float64)
    if x.ndim != 3 or x.shape[2] != 2:
        raise ValueError(f"fixes_m must have shape (B, W, 2), got {x.shape}")
    return net.classify(x, np.asarray(dt_s, dtype=np.float64), cov_m2)
