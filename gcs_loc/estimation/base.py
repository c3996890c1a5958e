"""Small interfaces of the estimation stage: a tick's batch, a localiser, a tracker."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np
from numpy.typing import NDArray

from gcs_loc.rss import Fix

if TYPE_CHECKING:
    from gcs_loc.estimation.pipeline import TickEstimate

__all__ = ["TickBatch", "TrackEstimate", "Localiser", "Tracker", "Estimator"]


@dataclass(frozen=True)
class TickBatch:
    """Every aligned RSS sample of one planning tick ``[t_start_s, t_end_s)`` of vehicle time.

    Attributes
    ----------
    t_start_s, t_end_s : float
        The tick's interval on the vehicles' clock (``time_boot_ms / 1000``), seconds.
    sysid : ndarray of int, shape (N,)
        Which drone heard each sample.
    t_s : ndarray, shape (N,)
        Vehicle time of each sample, seconds.
    rss_dbm : ndarray, shape (N,)
        Received signal strength, dBm.
    uav_m : ndarray, shape (N, 3)
        The receiving drone's east, north (local frame) and altitude above the ground at the
        sample's instant, metres (interpolated between its position reports).
    """

    t_start_s: float
    t_end_s: float
    sysid: NDArray[np.int64]
    t_s: NDArray[np.float64]
    rss_dbm: NDArray[np.float64]
    uav_m: NDArray[np.float64]

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.rss_dbm.shape[0])

    @property
    def n_drones(self) -> int:
        """Number of distinct drones that contributed."""
        return int(np.unique(self.sysid).size)

    @property
    def t_mean_s(self) -> float:
        """Mean sample time (the epoch a fix of this batch refers to), or the tick's middle."""
        if self.n == 0:
            return 0.5 * (self.t_start_s + self.t_end_s)
        return float(np.mean(self.t_s))


@dataclass(frozen=True)
class TrackEstimate:
    """The tracker's state at one instant.

    Attributes
    ----------
    t_s : float
        Vehicle time, seconds.
    pos_m : ndarray, shape (2,)
        Emitter east/north position, metres.
    vel_mps : ndarray, shape (2,)
        Emitter east/north velocity, m/s.
    cov : ndarray, shape (4, 4)
        State covariance ordered (x, y, vx, vy), SI units squared.
    """

    t_s: float
    pos_m: NDArray[np.float64]
    vel_mps: NDArray[np.float64]
    cov: NDArray[np.float64]

    @property
    def pos_cov_m2(self) -> NDArray[np.float64]:
        """(2, 2) position block of the covariance, m²."""
        return self.cov[:2, :2]


class Localiser(Protocol):
    """Turns one tick's samples into a fix (raises ``EstimationError`` when it cannot)."""

    min_samples: int

    def localise(self, batch: TickBatch) -> Fix: ...


class Tracker(Protocol):
    """Fuses successive fixes into a position and velocity estimate."""

    @property
    def initialised(self) -> bool: ...

    def update(self, t_s: float, pos_m: NDArray, cov_m2: NDArray) -> bool: ...

    def estimate(self, t_s: float) -> TrackEstimate: ...


class Estimator(Protocol):
    """The estimation stage's seam: a closed tick's batch in, the tick's estimate out.

    :class:`gcs_loc.estimation.EstimationPipeline` (ML fix + Kalman tracker) and
    :class:`gcs_loc.estimation.particle.RaoBlackwellParticleEstimator` implement it.
    """

    def estimate(self, batch: TickBatch) -> TickEstimate: ...

    def crlb_rmse_m(self, batch: TickBatch, target_m: NDArray) -> float: ...
