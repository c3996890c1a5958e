"""IPSO (paper ref. [31]): global-best PSO with near-random search directions.

Each iteration every particle, with probability ``p_random``, replaces its velocity by a random
direction of the same speed (at least ``min_speed_frac`` of the speed limit), so that particles
keep probing new directions instead of collapsing onto the global best. When the global best has
not improved for ``stall_iters`` iterations the probability is doubled until it improves.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gcs_loc.planning.optimizers.base import Objective, SwarmOptimizer, update_personal_best

__all__ = ["RandomDirectionIpsoOptimizer"]


class RandomDirectionIpsoOptimizer(SwarmOptimizer):
    """Global-best PSO with random-direction restarts of particle velocities."""

    name = "ipso"

    def __init__(
        self,
        particles: int = 60,
        iterations: int = 100,
        p_random: float = 0.1,
        stall_iters: int = 10,
        min_speed_frac: float = 0.05,
        **kw,
    ):
        super().__init__(particles, iterations, **kw)
        self.p_random = float(p_random)
        self.stall_iters = int(stall_iters)
        self.min_speed_frac = float(min_speed_frac)

    def _run(self, fun: Objective, x: NDArray, v: NDArray, rng: np.random.Generator):
        f = fun(x)
        pbest_x, pbest_f = x.copy(), f.copy()
        g = int(np.argmin(pbest_f))
        history = [float(pbest_f[g])]
        evals = x.shape[0]
        stall = 0
        for t in range(self.iterations):
            p_rand = self.p_random * (2.0 if stall >= self.stall_iters else 1.0)
            jump = rng.random(x.shape[0]) < p_rand
            jump[g] = False  # the leader keeps its course
            x_from = x[jump].copy()
            self._step(x, v, t, [pbest_x, pbest_x[g]], [self.c1, self.c2], rng)
            if np.any(jump):
                # the jumping particles keep their new speed but take a random direction
                d = rng.standard_normal((int(jump.sum()), x.shape[1]))
                d /= np.linalg.norm(d, axis=1, keepdims=True)
                speed = np.maximum(np.linalg.norm(v[jump], axis=1), self.min_speed_frac * self.vmax)
                x[jump], v[jump] = self._move(x_from, d * speed[:, None])
            f = fun(x)
            evals += x.shape[0]
            g_new = update_personal_best(x, f, pbest_x, pbest_f)
            stall = 0 if pbest_f[g_new] < history[-1] else stall + 1
            g = g_new
            history.append(float(pbest_f[g]))
        return pbest_x, pbest_f, history, evals
