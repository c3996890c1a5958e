"""Estimation stage: RSS ingest (time alignment), localisation per tick, target tracking."""

from gcs_loc.estimation.base import Estimator, Localiser, TickBatch, Tracker, TrackEstimate
from gcs_loc.estimation.ingest import IngestCounters, InterpolatingRssIngest, PlausibilityGate
from gcs_loc.estimation.localiser import MaximumLikelihoodLocaliser
from gcs_loc.estimation.pipeline import EstimationPipeline, TickEstimate
from gcs_loc.estimation.tracker import ConstantVelocityKalmanTracker

__all__ = [
    "TickBatch",
    "TrackEstimate",
    "Localiser",
    "Tracker",
    "Estimator",
    "InterpolatingRssIngest",
    "IngestCounters",
    "PlausibilityGate",
    "MaximumLikelihoodLocaliser",
    "ConstantVelocityKalmanTracker",
    "EstimationPipeline",
    "TickEstimate",
]
