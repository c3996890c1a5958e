"""The predictor interface and the Gaussian-mixture predictive distribution all methods share.

Every method reduces a window of fixes to a small Gaussian mixture per horizon step
(:class:`PredictiveMixture`): ``J`` components (motion modes for ``nn`` and ``imm``, one for ``cv``)
with weights, means and Cholesky factors. :meth:`MotionPredictor.predict_samples` then draws ``K``
samples in one vectorised step: a component per sample from the weights, and one standard-normal
vector per sample shared by all horizon steps, so that each sample is a coherent trajectory while
every step's marginal is exactly the mixture.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "MODES",
    "UNKNOWN_FIX_VAR_M2",
    "batch_dt",
    "batch_cov",
    "MotionPredictor",
    "PredictiveMixture",
    "check_window",
    "sample_mixture",
]

#: Variance given to a fix whose covariance is not finite (1 km standard deviation), m².
UNKNOWN_FIX_VAR_M2 = 1.0e6

#: The motion modes, in the order of every mode axis (class index = position here).
MODES: tuple[str, str, str] = ("cv", "ca", "ct")


@dataclass(frozen=True)
class PredictiveMixture:
    """A batch of Gaussian-mixture predictions over a horizon.

    Attributes
    ----------
    weights : ndarray, shape (B, J)
        Component probabilities (rows sum to 1).
    mean_m : ndarray, shape (B, J, H, 2)
        Component means, local frame, metres.
    chol_m : ndarray, shape (B, J, H, 2, 2)
        Lower Cholesky factors of the component covariances, metres.
    """

    weights: NDArray[np.float64]
    mean_m: NDArray[np.float64]
    chol_m: NDArray[np.float64]

    def point_m(self) -> NDArray[np.float64]:
        """Mixture mean, shape (B, H, 2), metres."""
        return np.einsum("bj,bjhd->bhd", self.weights, self.mean_m)


def check_window(
    fixes_m: ArrayLike, dt_s: float, cov_m2: ArrayLike | None = None
) -> tuple[NDArray[np.float64], float, NDArray[np.float64] | None]:
    """Validate one window of fixes.

    Parameters
    ----------
    fixes_m : array_like, shape (W, 2)
        Past fixes, oldest first, metres; ``W >= 1``.
    dt_s : float
        Tick between fixes, s (> 0).
    cov_m2 : array_like, shape (W, 2, 2), optional
        Covariance of each fix, m². A fix whose covariance is not finite (the CRLB of a degenerate
        geometry is ``inf``) is kept with an isotropic :data:`UNKNOWN_FIX_VAR_M2`, i.e. nearly
        ignored by the filters.

    Returns
    -------
    (fixes_m, dt_s, cov_m2) as float64 arrays.

    Raises
    ------
    ValueError
        On a wrong shape, a non-finite value or a non-positive tick.
    """
    x = np.asarray(fixes_m, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 2 or x.shape[0] < 1:
        raise ValueError(f"fixes_m must have shape (W, 2) with W >= 1, got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("fixes_m must be finite")
    dt = float(dt_s)
    if not (dt > 0 and np.isfinite(dt)):
        raise ValueError(f"dt_s must be a finite number > 0, got {dt_s!r}")
    cov = batch_cov(cov_m2, x.shape[:1])
    return x, dt, cov


def batch_dt(dt_s: float | ArrayLike, b: int) -> NDArray[np.float64]:
    """The tick per window, shape (B,), s; a scalar is broadcast."""
    dt = np.broadcast_to(np.asarray(dt_s, dtype=np.float64), (b,)).copy()
    if not np.all((dt > 0) & np.isfinite(dt)):
        raise ValueError("dt_s must be finite and > 0")
    return dt


def batch_cov(cov_m2: ArrayLike | None, lead: tuple[int, ...]) -> NDArray[np.float64] | None:
    """Fix covariances as float64 of shape ``(*lead, 2, 2)`` (None stays None), m².

    ``lead`` is (W,) for one window or (B, W) for a batch; a fix whose covariance is not finite
    gets an isotropic :data:`UNKNOWN_FIX_VAR_M2`. :class:`ValueError` on any other shape.
    """
    if cov_m2 is None:
        return None
    cov = np.asarray(cov_m2, dtype=np.float64)
    want = (*lead, 2, 2)
    if cov.shape != want:
        raise ValueError(f"cov_m2 must have shape {want}, got {cov.shape}")
    bad = ~np.all(np.isfinite(cov), axis=(-2, -1))
    if np.any(bad):
        cov = cov.copy()
        cov[bad] = UNKNOWN_FIX_VAR_M2 * np.eye(2)
    return cov


def sample_mixture(
    mix: PredictiveMixture, k: int, rng: np.random.Generator
) -> NDArray[np.float64]:
    """Draw ``k`` trajectories from every row of a mixture, in one vectorised step.

    Parameters
    ----------
    mix : PredictiveMixture
        B rows, J components, H steps.
    k : int
        Number of samples per row (>= 1).
    rng : numpy.random.Generator
        The only source of randomness.

    Returns
    -------
    ndarray, shape (B, H, k, 2)
        Sampled positions, metres.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator")
    k = int(k)
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    b, j = mix.weights.shape
    cdf = np.cumsum(mix.weights / mix.weights.sum(1, keepdims=True), axis=1)  # (B, J)
    u = rng.random((b, k))
    comp = np.minimum((u[:, :, None] > cdf[:, None, :]).sum(-1), j - 1)  # (B, K)
    eps = rng.standard_normal((b, k, 2))  # shared across the horizon
    rows = np.arange(b)[:, None]
    mean = mix.mean_m[rows, comp]  # (B, K, H, 2)
    chol = mix.chol_m[rows, comp]  # (B, K, H, 2, 2)
    out = mean + np.einsum("bkhij,bkj->bkhi", chol, eps)
    return np.ascontiguousarray(out.transpose(0, 2, 1, 3))


class MotionPredictor(ABC):
    """Predicts the emitter's positions over a horizon from a window of fixes.

    Subclasses implement :meth:`predict_batch`; sampling and mode decisions follow from it.
    """

    #: method name as in the mission file (``nn`` | ``imm`` | ``cv``).
    method: str = ""

    @abstractmethod
    def predict_batch(
        self,
        fixes_m: NDArray[np.float64],
        dt_s: float | NDArray[np.float64],
        horizon: int,
        cov_m2: NDArray[np.float64] | None = None,
    ) -> PredictiveMixture:
        """Predictive mixture for a batch of windows.

        Parameters
        ----------
        fixes_m : ndarray, shape (B, W, 2)
            Fixes, oldest first, metres.
        dt_s : float or ndarray, shape (B,)
            Tick, s (one per window, or one for all).
        horizon : int
            Number of future ticks H (>= 1).
        cov_m2 : ndarray, shape (B, W, 2, 2), optional
            Fix covariances, m².

        Returns
        -------
        PredictiveMixture
            With ``weights`` over :data:`MODES` for mode-aware methods.
        """

    @abstractmethod
    def modes_batch(
        self,
        fixes_m: NDArray[np.float64],
        dt_s: float | NDArray[np.float64],
        cov_m2: NDArray[np.float64] | None = None,
    ) -> NDArray[np.str_]:
        """Mode decision per window (fixes (B, W, 2), dt (B,) or scalar, optional fix
        covariances (B, W, 2, 2) m²): (B,) of mode names."""

    def predict_samples(
        self,
        fixes_m: ArrayLike,
        dt_s: float,
        horizon: int,
        k: int,
        rng: np.random.Generator,
        cov_m2: ArrayLike | None = None,
    ) -> NDArray[np.float64]:
        """Sample the emitter's future positions.

        Parameters
        ----------
        fixes_m : array_like, shape (W, 2)
            Past fixes, oldest first, metres (``W >= 1``).
        dt_s : float
            Tick, s.
        horizon : int
            Number of future ticks H.
        k : int
            Number of samples K.
        rng : numpy.random.Generator
            The only source of randomness.
        cov_m2 : array_like, shape (W, 2, 2), optional
            Covariance of each fix (e.g. the CRLB), m².

        Returns
        -------
        ndarray, shape (H, K, 2)
            Positions at ticks 1..H after the last fix, metres.
        """
        x, dt, cov = check_window(fixes_m, dt_s, cov_m2)
        if int(horizon) < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        mix = self.predict_batch(
            x[None], dt, int(horizon), None if cov is None else cov[None]
        )
        return sample_mixture(mix, k, rng)[0]

    def mode_of(self, fixes_m: ArrayLike, dt_s: float, cov_m2: ArrayLike | None = None) -> str:
        """The current motion mode, ``"cv" | "ca" | "ct"`` (``"cv"`` when too few fixes);
        ``cov_m2`` (W, 2, 2) as in :meth:`predict_samples`."""
        x, dt, cov = check_window(fixes_m, dt_s, cov_m2)
        return str(self.modes_batch(x[None], dt, None if cov is None else cov[None])[0])
