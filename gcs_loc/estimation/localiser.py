"""Per-tick maximum-likelihood localisation through :func:`gcs_loc.rss.locate` (global) and
:func:`gcs_loc.rss.locate.locate_near` (from a given start), robust to RSS outliers.

Robustness (``outlier_sigma``, default 4): a Gaussian likelihood lets a few +20 dB samples pull
a fix by hundreds of metres, or even prefer a far, flat mode. After each fit the standardised
residuals ``e_i = (r_i − μ(d_i)) / σ(d_i)`` are computed; samples with ``|e_i| > outlier_sigma``
are set aside and the fit repeated on the rest until the set no longer changes (an M-estimator
with a hard-redescending 0/1 weight: iteratively trimmed ML), and candidate fixes are compared on
the capped objective ``½ Σ min(e_i², k²) + ln v_i`` over every sample
(:func:`gcs_loc.rss.locate.capped_nll`), which is then ``Fix.nll``. Clean data are almost
untouched (Gaussian noise: ``P(|e| > 4) = 6·10⁻⁵``, under one sample of a 1,200-sample tick).
At most a quarter of a tick's samples are set aside (beyond that the data, not a few samples,
disagree with the model). ``Fix.extra["rejected"]`` counts the samples set aside. The trimming
and the refinement are those of :func:`gcs_loc.rss.locate.refine`, for both kinds of fix.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from gcs_loc.errors import EstimationError
from gcs_loc.estimation.base import TickBatch
from gcs_loc.rss import Fix, LogDistanceRssModel, locate
from gcs_loc.rss.locate import locate_near

__all__ = ["MaximumLikelihoodLocaliser"]


class MaximumLikelihoodLocaliser:
    """ML fix from all samples of a tick (several drones, or one drone along its path).

    Parameters
    ----------
    model : LogDistanceRssModel
        The path-loss model (its p0 is the guess when ``unknown_p0``).
    unknown_p0 : bool
        Estimate p0 jointly with the position (the mission's ``emitter.p0_dbm: unknown``).
    search_radius_m : float, optional
        Passed to :func:`locate`.
    outlier_sigma : float or None
        Standardised residual beyond which a sample is set aside (module docstring); None: the
        plain Gaussian ML fit.
    """

    def __init__(
        self,
        model: LogDistanceRssModel,
        unknown_p0: bool = False,
        search_radius_m: float | None = None,
        outlier_sigma: float | None = 4.0,
    ) -> None:
        if outlier_sigma is not None and not outlier_sigma > 0:
            raise ValueError(f"outlier_sigma must be > 0 or None, got {outlier_sigma}")
        self.model = model
        self.unknown_p0 = bool(unknown_p0)
        self.search_radius_m = search_radius_m
        self.outlier_sigma = outlier_sigma
        self.min_samples = 4 if self.unknown_p0 else 3

    def localise(self, batch: TickBatch) -> Fix:
        """Fix of one tick's batch; raises ``EstimationError`` when it has too few samples.

        Deterministic (no random multi-start), so a replay reproduces a live run's fixes.
        """
        if batch.n < self.min_samples:
            raise EstimationError(
                f"a fix needs at least {self.min_samples} aligned RSS samples in the tick, "
                f"got {batch.n}"
            )
        return locate(batch.rss_dbm, batch.uav_m, self.model, unknown_p0=self.unknown_p0,
                      rng=None, search_radius_m=self.search_radius_m,
                      outlier_sigma=self.outlier_sigma)

    def localise_near(self, batch: TickBatch, start_m: ArrayLike, p0_dbm: float | None = None
                      ) -> Fix:
        """The likelihood's local maximum nearest to ``start_m`` (e.g. the track's prediction).

        With the drones far from the emitter the likelihood has several modes (a ring, mirror
        images); the global search of :meth:`localise` may pick one that the track rules out.
        This refines from the given start instead (:func:`gcs_loc.rss.locate.locate_near`:
        the Levenberg–Marquardt refinement and outlier trimming of :meth:`localise`'s fix, from
        one start), so the caller can choose.

        Parameters
        ----------
        batch : TickBatch
        start_m : array_like, shape (2,)
            East, north start, metres.
        p0_dbm : float, optional
            Start for p0 when it is estimated, dBm (default: the model's).

        Returns
        -------
        Fix
            As :meth:`localise`'s (``nll`` on the same objective, so the two compare).
        """
        if batch.n < self.min_samples:
            raise EstimationError(
                f"a fix needs at least {self.min_samples} aligned RSS samples in the tick, "
                f"got {batch.n}"
            )
        start = np.append(np.asarray(start_m, dtype=np.float64).reshape(2),
                          self.model.p0_dbm if p0_dbm is None else float(p0_dbm))
        return locate_near(batch.rss_dbm, batch.uav_m, self.model, start[None],
                           unknown_p0=self.unknown_p0, outlier_sigma=self.outlier_sigma,
                           method="trf")
