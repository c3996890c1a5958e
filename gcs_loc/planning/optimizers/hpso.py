"""The paper's time-period hierarchical PSO (§4.2–4.4, eqs. 26–27).

Particles are grouped by hierarchical clustering of their positions (``scipy.cluster.hierarchy``,
Ward linkage, cut into at most G groups) and regrouped every ``t_g`` iterations. Three layers:

- bottom: every particle and its personal best;
- middle: each group's best, *refreshed only every* ``t_m`` iterations;
- high: the best of the middle layer, refreshed only every ``t_h`` iterations.

Velocity update (eq. 27, with both mod-weighted social terms scaled by ``social_scale`` = s;
``s = 1`` gives the paper's literal weights)::

    v ← w v + c1 r1 (pbest − x) + s · mod(t, t_m)/t_m · r2 (pM_g − x)
                                 + s · mod(t, t_h)/t_h · r3 (pH − x)

The default ``s = 2.0`` comes from the sweep in ``docs/planner.md``: the literal weights
(s = 1) were 5–8 % worse than plain PSO from a cold start; s = 2 was the least bad and tied
with warm starts.

Right after a refresh the mod weight is 0 (explore around the personal best), then it grows
towards 1 until the next refresh (the clock model of §4.4).
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numpy.typing import NDArray
from scipy.cluster.hierarchy import linkage

from gcs_loc.errors import PlanningError
from gcs_loc.planning.optimizers.base import Objective, SwarmOptimizer, update_personal_best

__all__ = ["TimePeriodHpsoOptimizer", "GroupedSwarmOptimizer", "cluster_groups"]


def cluster_groups(x: NDArray, groups: int) -> NDArray[np.intp]:
    """Group labels 0..G'-1 (G' ≤ groups) of the rows of x (P, D) by Ward hierarchical clustering."""
    if groups <= 1 or x.shape[0] < 2:
        return np.zeros(x.shape[0], dtype=np.intp)
    z = linkage(x, method="ward")
    return _cut_maxclust(z, x.shape[0], min(groups, x.shape[0]))


@nb.njit(cache=True, nogil=True)
def _cut_maxclust(z, n, groups):
    """Dense labels of ``fcluster(z, groups, criterion="maxclust")`` for a monotone linkage.

    Applies every merge up to the height of merge ``n − groups`` (ties included, as fcluster's
    threshold does) with a union–find; labels are numbered by first appearance. scipy's fcluster
    validates the whole linkage on each call, which cost more than the clustering itself here.
    """
    parent = np.arange(2 * n - 1)
    n_merge = n - groups
    if n_merge > 0:
        height = z[n_merge - 1, 2]
        for k in range(n - 1):
            if z[k, 2] > height:
                break
            parent[int(z[k, 0])] = n + k
            parent[int(z[k, 1])] = n + k
    labels = np.empty(n, dtype=np.intp)
    root_label = np.full(2 * n - 1, -1, dtype=np.intp)
    count = 0
    for i in range(n):
        r = i
        while parent[r] != r:
            r = parent[r]
        if root_label[r] < 0:
            root_label[r] = count
            count += 1
        labels[i] = root_label[r]
    return labels


def group_best(f: NDArray, labels: NDArray, n_groups: int) -> NDArray[np.intp]:
    """Index of the lowest f in each group (groups 0..n_groups-1, every group non-empty)."""
    order = np.lexsort((f, labels))
    first = np.searchsorted(labels[order], np.arange(n_groups))
    return order[first]


class GroupedSwarmOptimizer(SwarmOptimizer):
    """A PSO whose particles are grouped by :func:`cluster_groups` (``hpso``, ``hpso8020``).

    Parameters
    ----------
    groups : int
        G, the most groups, in [1, particles].
    """

    def __init__(self, particles: int = 60, iterations: int = 100, groups: int = 6, **kw):
        super().__init__(particles, iterations, **kw)
        if not 1 <= groups <= particles:
            raise PlanningError(f"groups must be in [1, particles], got {groups}")
        self.groups = int(groups)

    def _group(self, x: NDArray) -> tuple[NDArray[np.intp], int]:
        """The rows of x (P, D) grouped: labels (P,) and the number of groups."""
        labels = cluster_groups(x, self.groups)
        return labels, int(labels.max()) + 1

    def _start(self, fun: Objective, x: NDArray):
        """The first evaluation: personal bests (P, D) and (P,), evaluations, and the groups."""
        f = fun(x)
        return (x.copy(), f.copy(), x.shape[0], *self._group(x))


class TimePeriodHpsoOptimizer(GroupedSwarmOptimizer):
    """Hierarchical time-period PSO (the paper's method).

    Parameters
    ----------
    groups : int
        G, number of groups of the middle layer.
    t_m, t_h, t_g : int
        Refresh period of the middle-layer bests, of the high-layer best, and regrouping period.
    social_scale : float
        Factor on both mod-weighted social terms (1 = literal eq. 27; default 2.0, tuned).
    """

    name = "hpso"

    def __init__(
        self,
        particles: int = 60,
        iterations: int = 100,
        groups: int = 6,
        t_m: int = 3,
        t_h: int = 9,
        t_g: int = 30,
        social_scale: float = 2.0,
        **kw,
    ):
        super().__init__(particles, iterations, groups, **kw)
        if min(t_m, t_h, t_g) < 1:
            raise PlanningError("t_m, t_h and t_g must be >= 1")
        self.t_m, self.t_h, self.t_g = int(t_m), int(t_h), int(t_g)
        self.social_scale = float(social_scale)

    def _run(self, fun: Objective, x: NDArray, v: NDArray, rng: np.random.Generator):
        pbest_x, pbest_f, evals, labels, n_groups = self._start(fun, x)
        best = group_best(pbest_f, labels, n_groups)
        mid = pbest_x[best].copy()  # (G, D)
        mid_f = pbest_f[best].copy()
        high = mid[int(np.argmin(mid_f))].copy()
        history = [float(pbest_f.min())]
        for t in range(self.iterations):
            wm = (t % self.t_m) / self.t_m
            wh = (t % self.t_h) / self.t_h
            self._step(
                x, v, t, [pbest_x, (mid, labels), high],
                [self.c1, self.social_scale * wm, self.social_scale * wh], rng,
            )
            f = fun(x)
            evals += x.shape[0]
            update_personal_best(x, f, pbest_x, pbest_f)
            tt = t + 1
            if tt % self.t_g == 0:
                labels, n_groups = self._group(x)
            if tt % self.t_m == 0 or tt % self.t_g == 0:
                gb = group_best(pbest_f, labels, n_groups)
                mid, mid_f = pbest_x[gb].copy(), pbest_f[gb].copy()
            if tt % self.t_h == 0:
                high = mid[int(np.argmin(mid_f))].copy()
            history.append(float(pbest_f.min()))
        return pbest_x, pbest_f, history, evals
