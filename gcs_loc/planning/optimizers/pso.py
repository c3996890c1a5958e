"""Standard global-best PSO (paper eq. 24) with linearly decreasing inertia."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gcs_loc.planning.optimizers.base import Objective, SwarmOptimizer, update_personal_best

__all__ = ["GlobalBestPsoOptimizer"]


class GlobalBestPsoOptimizer(SwarmOptimizer):
    """``v ← w v + c1 r1 (pbest − x) + c2 r2 (gbest − x)``, ``x ← x + v``."""

    name = "pso"

    def _run(self, fun: Objective, x: NDArray, v: NDArray, rng: np.random.Generator):
        f = fun(x)
        pbest_x, pbest_f = x.copy(), f.copy()
        g = int(np.argmin(pbest_f))
        history = [float(pbest_f[g])]
        evals = x.shape[0]
        for t in range(self.iterations):
            self._step(x, v, t, [pbest_x, pbest_x[g]], [self.c1, self.c2], rng)
            f = fun(x)
            evals += x.shape[0]
            g = update_personal_best(x, f, pbest_x, pbest_f)
            history.append(float(pbest_f[g]))
        return pbest_x, pbest_f, history, evals
