"""Per-tick maximum-likelihood localisation through :func:`gcs_loc.rss.locate`."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from gcs_loc.errors import EstimationError
from gcs_loc.estimation.base import TickBatch
from gcs_loc.rss import Fix, LogDistanceRssModel, locate, slant_geometry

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
    """

    def __init__(
        self,
        model: LogDistanceRssModel,
        unknown_p0: bool = False,
        search_radius_m: float | None = None,
    ) -> None:
        self.model = model
        self.unknown_p0 = bool(unknown_p0)
        self.search_radius_m = search_radius_m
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
        return locate(
            batch.rss_dbm, batch.uav_m, self.model, unknown_p0=self.unknown_p0, rng=None,
            search_radius_m=self.search_radius_m,
        )

    def localise_near(self, batch: TickBatch, start_m: ArrayLike, p0_dbm: float | None = None
                      ) -> Fix:
        """The likelihood's local maximum nearest to ``start_m`` (e.g. the track's prediction).

        With the drones far from the emitter the likelihood has several modes (a ring, mirror
        images); the global search of :meth:`localise` may pick one that the track rules out.
        This refines from the given start instead (Gauss-Newton / trust region on the exact
        negative log-likelihood written as a sum of squares), so the caller can choose.

        Parameters
        ----------
        batch : TickBatch
        start_m : array_like, shape (2,)
        p0_dbm : float, optional
            Start for p0 when it is estimated (default: the model's).
        """
        if batch.n < self.min_samples:
            raise EstimationError(
                f"a fix needs at least {self.min_samples} aligned RSS samples in the tick, "
                f"got {batch.n}"
            )
        m = self.model
        rss, uav = batch.rss_dbm, batch.uav_m
        unknown = self.unknown_p0

        def residuals(theta: NDArray) -> NDArray:
            d, _ = slant_geometry(uav, theta[:2])
            p0 = theta[2] if unknown else m.p0_dbm
            sig = np.sqrt(m.var_db2(d))
            e = (rss - p0 + m.kappa * np.log(d)) / sig
            return np.concatenate([e, np.sqrt(np.maximum(m.alpha * np.log(d), 0.0))])

        x0 = np.asarray(start_m, dtype=np.float64).reshape(2)
        if unknown:
            x0 = np.append(x0, m.p0_dbm if p0_dbm is None else float(p0_dbm))
        res = least_squares(residuals, x0, method="trf", x_scale="jac", max_nfev=200)
        if not np.all(np.isfinite(res.x)):
            raise EstimationError("the local refinement of the fix diverged")
        pos = np.asarray(res.x[:2], dtype=np.float64)
        p0 = float(res.x[2]) if unknown else m.p0_dbm
        fit = LogDistanceRssModel(p0, m.gamma, m.alpha, m.sigma0_db)
        d, _ = slant_geometry(uav, pos)
        var = m.var_db2(d)
        mu = p0 - 10.0 * m.gamma * np.log10(d)
        nll = float(0.5 * np.sum((rss - mu) ** 2 / var + np.log(var)))
        return Fix(pos_m=pos, cov_m2=fit.crlb(uav, pos, unknown_p0=unknown), p0_dbm=p0,
                   nll=nll, n_samples=int(batch.n), p0_estimated=unknown)
