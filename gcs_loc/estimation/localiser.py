"""Per-tick maximum-likelihood localisation through :func:`gcs_loc.rss.locate`, robust to RSS
outliers.

Robustness (``outlier_sigma``, default 4): a Gaussian likelihood lets a few +20 dB samples pull
a fix by hundreds of metres, or even prefer a far, flat mode. After each fit the standardised
residuals ``e_i = (r_i − μ(d_i)) / σ(d_i)`` are computed; samples with ``|e_i| > outlier_sigma``
are set aside and the fit repeated on the rest until the set no longer changes (an M-estimator
with a hard-redescending 0/1 weight: iteratively trimmed ML), and candidate fixes are compared on
the capped objective ``½ Σ min(e_i², k²) + ln v_i`` over every sample
(:func:`gcs_loc.rss.locate.capped_nll`), which is then ``Fix.nll``. Clean data are almost
untouched (Gaussian noise: ``P(|e| > 4) = 6·10⁻⁵``, under one sample of a 1,200-sample tick).
At most a quarter of a tick's samples are set aside (beyond that the data, not a few samples,
disagree with the model). ``Fix.extra["rejected"]`` counts the samples set aside.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from gcs_loc.errors import EstimationError
from gcs_loc.estimation.base import TickBatch
from gcs_loc.rss import Fix, LogDistanceRssModel, locate, slant_geometry
from gcs_loc.rss.locate import MAX_REJECT_FRACTION, MAX_TRIM_ROUNDS, capped_nll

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

    def _theta(self, fix: Fix) -> NDArray[np.float64]:
        return np.append(fix.pos_m, fix.p0_dbm)[None, : 3 if self.unknown_p0 else 2]

    def _robust_near(self, batch: TickBatch, start_m: NDArray, p0_dbm: float) -> Fix:
        """:meth:`_refine` from the start, then refits without the samples that stand out
        (the trimming of :func:`gcs_loc.rss.locate`, here from one start)."""
        fix = self._refine(batch, start_m, p0_dbm)
        k = self.outlier_sigma
        if k is None:
            return fix
        keep = np.ones(batch.n, bool)
        floor_n = max(self.min_samples, int(np.ceil((1.0 - MAX_REJECT_FRACTION) * batch.n)))
        for _ in range(MAX_TRIM_ROUNDS):
            _, e = capped_nll(self.model, batch.rss_dbm, batch.uav_m, self._theta(fix),
                              self.unknown_p0, k)
            new = np.isfinite(e[0]) & (np.abs(e[0]) <= k)
            if np.array_equal(new, keep) or int(new.sum()) < floor_n:
                break
            keep = new
            fix = self._refine(dataclasses.replace(
                batch, sysid=batch.sysid[keep], t_s=batch.t_s[keep], rss_dbm=batch.rss_dbm[keep],
                uav_m=batch.uav_m[keep]), fix.pos_m, fix.p0_dbm)
        cost, _ = capped_nll(self.model, batch.rss_dbm, batch.uav_m, self._theta(fix),
                             self.unknown_p0, k)
        return dataclasses.replace(fix, nll=float(cost[0]), n_samples=batch.n,
                                   extra={**fix.extra, "rejected": int(batch.n - keep.sum())})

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
        return self._robust_near(batch, np.asarray(start_m, dtype=np.float64).reshape(2),
                                 self.model.p0_dbm if p0_dbm is None else float(p0_dbm))

    def _refine(self, batch: TickBatch, start_m: NDArray, p0_dbm: float) -> Fix:
        """Trust-region refinement of the exact NLL from ``start_m`` (and ``p0_dbm``)."""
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
            x0 = np.append(x0, p0_dbm)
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
