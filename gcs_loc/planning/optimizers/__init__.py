"""Particle-swarm optimisers behind one interface (:class:`SwarmOptimizer`)."""

from __future__ import annotations

from gcs_loc.errors import PlanningError
from gcs_loc.planning.optimizers.base import OptimResult, SwarmOptimizer
from gcs_loc.planning.optimizers.hpso import TimePeriodHpsoOptimizer
from gcs_loc.planning.optimizers.hpso8020 import HolonicPsoOptimizer
from gcs_loc.planning.optimizers.ipso import RandomDirectionIpsoOptimizer
from gcs_loc.planning.optimizers.pso import GlobalBestPsoOptimizer

__all__ = [
    "OptimResult",
    "SwarmOptimizer",
    "GlobalBestPsoOptimizer",
    "TimePeriodHpsoOptimizer",
    "RandomDirectionIpsoOptimizer",
    "HolonicPsoOptimizer",
    "build_optimizer",
    "OPTIMIZERS",
]

OPTIMIZERS = ("hpso", "pso", "ipso", "hpso8020")


def build_optimizer(
    name: str,
    particles: int = 60,
    iterations: int = 100,
    groups: int = 6,
    t_m: int = 3,
    t_h: int = 9,
    t_g: int = 30,
) -> SwarmOptimizer:
    """The optimiser called ``name`` (``hpso`` | ``pso`` | ``ipso`` | ``hpso8020``)."""
    if name == "pso":
        return GlobalBestPsoOptimizer(particles, iterations)
    if name == "hpso":
        return TimePeriodHpsoOptimizer(particles, iterations, groups, t_m, t_h, t_g)
    if name == "ipso":
        return RandomDirectionIpsoOptimizer(particles, iterations)
    if name == "hpso8020":
        return HolonicPsoOptimizer(particles, iterations, min(groups, particles), t_g)
    raise PlanningError(f"unknown optimizer {name!r}; expected one of {', '.join(OPTIMIZERS)}")
