"""What spatially correlated shadowing leaves of a group of RSS samples (``docs/math.md``).

Log-normal shadowing adds to every sample taken at a place one value ``s ~ N(0, σ_sh²)`` shared
by the samples taken close by (correlation ``ρ(Δ) = exp(−Δ/d_c)`` at a distance Δ). N samples
sharing one shadowing value, each with measurement noise σ², tell about their mean (and so about
the emitter) as much as::

    I(N) = N / (σ² + N σ_sh²)          ≤ 1 / σ_sh², however many

A group of n samples taken where ``N_prev = Σ_j n_j ρ(Δ_j)`` samples were taken before adds
``I(N_prev + n) − I(N_prev)``; its *weight* is that over the ``n / σ²`` its samples would add if
independent — in (0, 1]: a first visit gets ``1 / (1 + n σ_sh² / σ²)``, a place re-measured ever
less. The particle filter tempers its likelihood by these weights
(:meth:`gcs_loc.estimation.particle.RaoBlackwellParticleEstimator.shadowing_tau`), and the
planner's ``new-places`` objective scales each place's information by them
(:mod:`gcs_loc.planning.cost`): the same model of the channel on both sides.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["group_weight", "CORRELATION_CUTOFF"]

#: the planner counts correlation out to this many decorrelation distances (ρ = e⁻⁶ ≈ 0.25 %
#: there) and none beyond: what it leaves out is below the model's own accuracy
CORRELATION_CUTOFF = 6.0


def group_weight(n_prev: ArrayLike, n: ArrayLike, var_db2: ArrayLike,
                 shadowing_var_db2: float) -> NDArray[np.float64]:
    """Weight in (0, 1] of ``n`` samples taken where ``n_prev`` correlated samples were taken.

    Parameters
    ----------
    n_prev : array_like
        ``Σ_j n_j ρ(Δ_j)``, the correlated samples taken before (≥ 0).
    n : array_like
        Samples in the group (> 0; a group of none gets weight 1).
    var_db2 : array_like
        Measurement-noise variance σ² of one sample, dB² (> 0).
    shadowing_var_db2 : float
        σ_sh², dB².

    Returns
    -------
    ndarray
        ``min(1, (I(n_prev + n) − I(n_prev)) σ² / n)``, broadcast over the arguments.
    """
    n_prev = np.asarray(n_prev, dtype=np.float64)
    n = np.asarray(n, dtype=np.float64)
    var = np.asarray(var_db2, dtype=np.float64)
    vs = float(shadowing_var_db2)
    tot = n_prev + n
    info = tot / (var + tot * vs) - n_prev / (var + n_prev * vs)
    safe = np.where(n > 0, n, 1.0)
    return np.where(n > 0, np.minimum(1.0, info * var / safe), 1.0)
