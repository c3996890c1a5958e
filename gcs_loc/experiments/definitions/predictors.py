"""Predictors of the prediction experiments (fig10, fig11), built from the options."""

from __future__ import annotations

from pathlib import Path

from gcs_loc.experiments.base import ExperimentOptions

__all__ = ["build_named_predictor", "PREDICTOR_LABELS"]

PREDICTOR_LABELS = {
    "cnn": "CNN", "imm": "IMM-EKF", "cnn_rnn": "CNN+RNN", "rnn": "single RNN",
    "cv": "CV Kalman",
}


def build_named_predictor(name: str, options: ExperimentOptions, window: int = 6):
    """``cnn``/``cnn_rnn`` (CNN + per-mode GRUs), ``rnn`` (the single GRU), ``imm``, ``cv``."""
    from gcs_loc.mission import Predictor
    from gcs_loc.prediction import build_predictor, default_weights_path
    from gcs_loc.prediction.nn import NnPredictor

    if name in ("cnn", "cnn_rnn", "rnn"):
        path = Path(options.weights) if options.weights else default_weights_path()
        return NnPredictor.from_file(path, window=window, single=(name == "rnn"))
    if name in ("imm", "cv"):
        return build_predictor(Predictor(method=name, window=window))
    raise ValueError(f"unknown predictor {name!r}")
