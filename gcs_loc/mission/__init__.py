"""Mission files: pydantic models and the YAML loader."""

from gcs_loc.mission.checks import CheckScope, signing_key_bytes
from gcs_loc.mission.loader import (
    ConnectionOverrides,
    load_mission,
    mission_schema,
    parse_mission,
)
from gcs_loc.mission.models import (
    Constraints,
    Emitter,
    Estimator,
    Mission,
    Obstacle,
    Origin,
    Planner,
    Predictor,
    Scenario,
    Segment,
    SimSettings,
    Vehicle,
)

__all__ = [
    "Mission", "Origin", "Vehicle", "Emitter", "Planner", "Predictor", "Estimator", "Constraints",
    "Obstacle", "Scenario", "Segment", "SimSettings", "load_mission", "parse_mission",
    "mission_schema", "CheckScope", "ConnectionOverrides", "signing_key_bytes",
]
