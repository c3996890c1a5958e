"""The new-places objective's shadowing weights (:mod:`gcs_loc.planning.cost`, issue 15 item 3).

Under spatially correlated shadowing (sd σ_sh, correlation ``ρ(Δ) = exp(−Δ/d_c)``, counted out
to ``CORRELATION_CUTOFF`` d_c) a place's samples are worth the weight
:func:`gcs_loc.rss.shadowing.group_weight` of them given the correlated samples taken before:

- :func:`place_weights`: each gathered place's weight, in time order;
- :class:`CountField`: ``N_g(x) = Σ_g n_g ρ(|x − u_g|)``, the gathered places' correlated
  samples at x, sampled on a grid of ``d_c / 8`` over the box the plan can reach and
  interpolated bilinearly: exact on the nodes; between them it cuts the cusp of
  ``exp(−Δ/d_c)`` at a place by less than a tenth of that place's count (half a cell's
  diagonal over d_c), and stays within 2 % of the field's peak elsewhere (tested); the float64
  reference and the numba kernel read the same grid — one place at a time the exact sum would
  cost the kernel G exponentials per drone-step (×1.9 the tick with 150 places);
- :func:`step_weights`: each drone-step's weight of one plan, ``N_prev`` = the field at the
  step's end plus the plan's earlier steps (exact pairwise).

Units: metres, dB. Pure numerics: no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_loc.planning.kernels import count_grid_kernel
from gcs_loc.rss.shadowing import CORRELATION_CUTOFF, group_weight

if TYPE_CHECKING:
    from gcs_loc.planning.cost import CostSpec

__all__ = ["CountField", "place_weights", "step_weights", "sample_var", "GRID_PER_DC",
           "MAX_GRID_NODES"]

#: grid nodes per decorrelation distance of the gathered places' count field
GRID_PER_DC = 8
#: at most this many nodes a side: a larger box gets a coarser grid
MAX_GRID_NODES = 512


def correlation(dist_m: ArrayLike, decorrelation_m: float) -> NDArray[np.float64]:
    """Shadowing correlation ``exp(−Δ/d_c)``, none from ``CORRELATION_CUTOFF`` d_c on."""
    d = np.asarray(dist_m, dtype=np.float64)
    dc = float(decorrelation_m)
    return np.where(d < CORRELATION_CUTOFF * dc, np.exp(-d / dc), 0.0)


def sample_var(spec: CostSpec, dxy_m: ArrayLike, altitude_m: ArrayLike) -> NDArray[np.float64]:
    """σ0² d^α (dB²) at the slant range from horizontal offsets ``dxy_m`` (..., 2), m, and
    altitudes (...,), m."""
    d = np.sqrt(np.sum(np.square(dxy_m), axis=-1) + np.square(altitude_m))
    return spec.model.var_db2(d)


def place_weights(spec: CostSpec, uav_m: ArrayLike, weight_ticks: ArrayLike,
                  target_m: ArrayLike) -> NDArray[np.float64]:
    """Each gathered place's shadowing weight, in time order (G,).

    Place g holds ``n_g = weight_ticks[g] · n_per_tick`` samples; its weight is
    :func:`gcs_loc.rss.shadowing.group_weight` of them given ``Σ_{j<g} n_j ρ(|u_g − u_j|)``, with
    the noise variance at the slant range from the place (east, north, altitude: ``uav_m``
    (G, 3), m) to ``target_m`` (2,). All ones without shadowing (``spec.new_places`` false).
    """
    u = np.asarray(uav_m, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(weight_ticks, dtype=np.float64).reshape(-1) * float(spec.n_per_tick)
    if not spec.new_places or u.shape[0] == 0:
        return np.ones(u.shape[0])
    dist = np.hypot(*(u[:, None, :2] - u[None, :, :2]).transpose(2, 0, 1))
    n_prev = np.tril(correlation(dist, spec.shadowing_decorrelation_m), -1) @ n
    var = sample_var(spec, u[:, :2] - np.asarray(target_m, dtype=np.float64), u[:, 2])
    return group_weight(n_prev, n, var, float(spec.shadowing_sd_db) ** 2)


@dataclass(frozen=True)
class CountField:
    """``N_g(x) = Σ_g n_g ρ(|x − u_g|)`` on a grid (module docstring).

    Attributes
    ----------
    grid : ndarray, shape (ny, nx)
        The exact sum at node (j, i) = ``(x0_m + i·cell_m, y0_m + j·cell_m)``.
    x0_m, y0_m, cell_m : float
        The first node and the spacing, m. A point outside the grid reads the border.
    """

    grid: NDArray[np.float64]
    x0_m: float
    y0_m: float
    cell_m: float

    @classmethod
    def build(cls, places_xy_m: ArrayLike, counts: ArrayLike, lo_m: ArrayLike, hi_m: ArrayLike,
              decorrelation_m: float) -> CountField:
        """The field of places (G, 2) with their sample counts (G,) over the box [lo, hi] (2,)
        (m): ``d_c / GRID_PER_DC`` apart, at most ``MAX_GRID_NODES`` nodes a side."""
        lo = np.asarray(lo_m, dtype=np.float64)
        hi = np.maximum(np.asarray(hi_m, dtype=np.float64), lo)
        dc = float(decorrelation_m)
        cell = max(dc / GRID_PER_DC, float(np.max(hi - lo)) / (MAX_GRID_NODES - 1))
        nx, ny = (int(math.ceil((hi[k] - lo[k]) / cell)) + 2 for k in (0, 1))
        places = np.column_stack([np.asarray(places_xy_m, dtype=np.float64).reshape(-1, 2),
                                  np.asarray(counts, dtype=np.float64).reshape(-1)])
        grid = np.zeros((ny, nx))
        count_grid_kernel(np.ascontiguousarray(places), float(lo[0]), float(lo[1]), cell,
                          1.0 / dc, CORRELATION_CUTOFF * dc, grid)
        return cls(grid, float(lo[0]), float(lo[1]), cell)

    def __call__(self, xy_m: ArrayLike) -> NDArray[np.float64]:
        """The field at points (..., 2), m: bilinear between the nodes."""
        xy = np.asarray(xy_m, dtype=np.float64)
        ny, nx = self.grid.shape
        fx = (xy[..., 0] - self.x0_m) / self.cell_m
        fy = (xy[..., 1] - self.y0_m) / self.cell_m
        ix = np.clip(np.floor(fx), 0, nx - 2).astype(np.int64)
        iy = np.clip(np.floor(fy), 0, ny - 2).astype(np.int64)
        tx = np.clip(fx - ix, 0.0, 1.0)
        ty = np.clip(fy - iy, 0.0, 1.0)
        g = self.grid
        return ((1 - ty) * ((1 - tx) * g[iy, ix] + tx * g[iy, ix + 1])
                + ty * ((1 - tx) * g[iy + 1, ix] + tx * g[iy + 1, ix + 1]))


def step_weights(spec: CostSpec, pos_m: ArrayLike, altitude_m: ArrayLike, tmean_m: ArrayLike,
                 field: CountField) -> NDArray[np.float64]:
    """The shadowing weight of each drone's step of one plan (M, H).

    Parameters
    ----------
    spec : CostSpec
    pos_m : array_like, shape (M, H, 2)
        The plan's positions at the end of each step, m.
    altitude_m : array_like, shape (M,)
    tmean_m : array_like, shape (H, 2)
        Each step's mean emitter sample, m (the range of the noise variance).
    field : CountField
        The gathered places' correlated samples.

    Returns
    -------
    ndarray, shape (M, H)
        Step (i, h) holds ``n_per_tick`` samples; the correlated samples before it are the
        field's and the plan's earlier steps' (steps before h, and drones before i at step h).
        All ones without shadowing.
    """
    pos = np.asarray(pos_m, dtype=np.float64)
    alt = np.asarray(altitude_m, dtype=np.float64)
    tm = np.asarray(tmean_m, dtype=np.float64)
    m, h_count, _ = pos.shape
    n = float(spec.n_per_tick)
    out = np.ones((m, h_count))
    if not spec.new_places:
        return out
    dc = float(spec.shadowing_decorrelation_m)
    for h in range(h_count):
        for i in range(m):
            here = pos[i, h]
            n_prev = float(field(here))
            for h2 in range(h + 1):
                for i2 in range(m if h2 < h else i):
                    n_prev += n * float(correlation(np.hypot(*(pos[i2, h2] - here)), dc))
            var = sample_var(spec, here - tm[h], alt[i])
            out[i, h] = float(group_weight(n_prev, n, var, float(spec.shadowing_sd_db) ** 2))
    return out
