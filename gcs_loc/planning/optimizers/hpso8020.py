"""Holonic (hierarchical) PSO with an 80 %/20 % switch of update equations (paper ref. [32]).

Particles are grouped into holons by hierarchical clustering (as in
:mod:`gcs_loc.planning.optimizers.hpso`). During the first ``switch`` fraction (80 %) of the
iterations a particle follows its personal best and its holon's best, updated every iteration
(local search inside each holon); during the last 20 % it follows its personal best and the
global best (convergence)::

    t <  0.8 T:  v ← w v + c1 r1 (pbest − x) + c2 r2 (holon_best − x)
    t >= 0.8 T:  v ← w v + c1 r1 (pbest − x) + c2 r2 (gbest − x)
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gcs_loc.errors import PlanningError
from gcs_loc.planning.optimizers.base import Objective, update_personal_best
from gcs_loc.planning.optimizers.hpso import GroupedSwarmOptimizer, group_best

__all__ = ["HolonicPsoOptimizer"]


class HolonicPsoOptimizer(GroupedSwarmOptimizer):
    """Holonic PSO: holon-best guidance for 80 % of the iterations, global best after."""

    name = "hpso8020"

    def __init__(
        self,
        particles: int = 60,
        iterations: int = 100,
        groups: int = 6,
        t_g: int = 30,
        switch: float = 0.8,
        **kw,
    ):
        super().__init__(particles, iterations, groups, **kw)
        if not 0.0 <= switch <= 1.0:
            raise PlanningError(f"switch must be in [0, 1], got {switch}")
        self.t_g = int(t_g)
        self.switch = float(switch)

    def _run(self, fun: Objective, x: NDArray, v: NDArray, rng: np.random.Generator):
        pbest_x, pbest_f, evals, labels, n_groups = self._start(fun, x)
        history = [float(pbest_f.min())]
        t_switch = int(round(self.switch * self.iterations))
        for t in range(self.iterations):
            if t < t_switch:
                guide = (pbest_x, group_best(pbest_f, labels, n_groups)[labels])
            else:
                guide = pbest_x[int(np.argmin(pbest_f))]
            self._step(x, v, t, [pbest_x, guide], [self.c1, self.c2], rng)
            f = fun(x)
            evals += x.shape[0]
            update_personal_best(x, f, pbest_x, pbest_f)
            if (t + 1) % self.t_g == 0:
                labels, n_groups = self._group(x)
            history.append(float(pbest_f.min()))
        return pbest_x, pbest_f, history, evals
