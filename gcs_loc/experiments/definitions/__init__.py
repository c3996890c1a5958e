"""The named, versioned experiments (``gcs-loc experiment NAME``)."""

from __future__ import annotations

from gcs_loc.errors import InputError
from gcs_loc.experiments.base import Experiment

__all__ = ["EXPERIMENTS", "get_experiment"]

#: name -> "module:class" (imported on use)
EXPERIMENTS: dict[str, str] = {
    "fig10": "gcs_loc.experiments.definitions.modes:Fig10ModeRecognition",
    "fig11": "gcs_loc.experiments.definitions.horizon:Fig11PredictionError",
    "fig13": "gcs_loc.experiments.definitions.missions:Fig13Pipelines",
    "fig14": "gcs_loc.experiments.definitions.missions:Fig14Optimisers",
    "tables": "gcs_loc.experiments.definitions.missions:TablesTiming",
    "estimators": "gcs_loc.experiments.definitions.estimators:EstimatorComparison",
    "baselines": "gcs_loc.experiments.definitions.comparison:BaselineComparison",
    "channel": "gcs_loc.experiments.definitions.channel:ChannelSweep",
}


def get_experiment(name: str) -> Experiment:
    """The experiment called ``name``; :class:`InputError` (exit 2) for an unknown name."""
    import importlib

    spec = EXPERIMENTS.get(name)
    if spec is None:
        raise InputError(
            f"unknown experiment {name!r}: choose one of {', '.join(EXPERIMENTS)}")
    mod, cls = spec.split(":")
    return getattr(importlib.import_module(mod), cls)()
