"""One tick of estimation: cut the batch, localise it, update the track."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike

from gcs_loc.errors import EstimationError
from gcs_loc.estimation.base import Localiser, TickBatch, Tracker, TrackEstimate
from gcs_loc.estimation.ingest import InterpolatingRssIngest
from gcs_loc.estimation.posterior import PosteriorSummary
from gcs_loc.rss import Fix, LogDistanceRssModel

__all__ = ["EstimationPipeline", "TickEstimate"]


@dataclass(frozen=True)
class TickEstimate:
    """What estimation made of one tick.

    Attributes
    ----------
    batch : TickBatch
        The aligned samples of the tick.
    fix : Fix or None
        The tick's ML fix (None when it could not be made; ``why`` says why).
    fix_used : bool
        Whether the tracker accepted the fix.
    track : TrackEstimate or None
        The track at the tick's end (None before the first usable fix).
    why : str or None
        Why there is no fix, as a sentence.
    posterior : PosteriorSummary or None
        The Bayesian estimator's posterior at the tick's end (None from the ML + Kalman
        pipeline).
    """

    batch: TickBatch
    fix: Fix | None
    fix_used: bool
    track: TrackEstimate | None
    why: str | None = None
    posterior: PosteriorSummary | None = None


class EstimationPipeline:
    """Ingest → localiser → tracker, tick by tick on vehicle time (live and replay alike).

    Parameters
    ----------
    ingest : InterpolatingRssIngest or None
        Cuts the ticks for :meth:`step` (None: batches come to :meth:`estimate` cut).
    localiser : Localiser
    tracker : Tracker
    model : LogDistanceRssModel
        For the CRLB of the flown geometry.
    unknown_p0 : bool
        Whether that CRLB accounts for an estimated p0.
    mode_margin_nll : float
        When the tick's global fix contradicts the track, the likelihood's mode next to the
        track is used instead if its negative log-likelihood is at most this much worse
        (a likelihood ratio of e^4 ≈ 55 by default).
    global_every : int
        With a track, the (costly) global search of the likelihood runs only every this many
        ticks, or when the local mode next to the track's prediction does not pass its gate;
        in between the local refinement from the prediction is the fix.
    compensate_max_mps : float or None
        Motion compensation: the localiser's model has the emitter static within a tick, but
        it moves while the drones chase it, which biases the fit and makes its CRLB
        over-confident (``docs/prediction.md``, "Limits"). With a track whose speed is at
        most this, every sample's drone position is moved into the emitter's frame,
        ``uav_xy − v_track · (t − t_mean)``, before fitting, so the fix is the emitter's
        position at the batch's mean epoch with a CRLB of the relative geometry. A faster
        track (likely a wrong one) is not trusted for it. None: never compensate.
    """

    def __init__(
        self,
        ingest: InterpolatingRssIngest | None,
        localiser: Localiser,
        tracker: Tracker,
        model: LogDistanceRssModel,
        unknown_p0: bool = False,
        mode_margin_nll: float = 4.0,
        global_every: int = 4,
        compensate_max_mps: float | None = 5.0,
    ) -> None:
        self.ingest = ingest
        self.localiser = localiser
        self.tracker = tracker
        self.model = model
        self.unknown_p0 = bool(unknown_p0)
        self.mode_margin_nll = float(mode_margin_nll)
        self.global_every = int(global_every)
        self.compensate_max_mps = None if compensate_max_mps is None else float(compensate_max_mps)
        self.compensated = 0
        self.near_modes = 0
        self.steps = 0
        self._last_p0: float | None = None

    def step(self, t_start_s: float, t_end_s: float) -> TickEstimate:
        """Close the tick ``[t_start_s, t_end_s)`` and estimate from its samples."""
        if self.ingest is None:
            raise ValueError("step() needs the pipeline's ingest; estimate() takes a batch")
        return self.estimate(self.ingest.close_tick(t_start_s, t_end_s))

    def estimate(self, batch: TickBatch) -> TickEstimate:
        """Localise a closed tick's batch and update the track (at the batch's mean epoch);
        the track is reported at the tick's end."""
        t_end_s = batch.t_end_s
        fix: Fix | None = None
        used = False
        why: str | None = None
        self.steps += 1
        seen = self._in_emitter_frame(batch)  # what the localiser fits
        try:
            fix = self._near_only(seen)
            if fix is None:
                fix = self.localiser.localise(seen)
                if self.tracker.initialised:
                    fix = self._track_consistent(seen, fix)
        except EstimationError as exc:
            why = str(exc)
        if fix is not None:
            self._last_p0 = fix.p0_dbm
            used = self.tracker.update(batch.t_mean_s, fix.pos_m, fix.cov_m2)
            if not used:
                why = "the tick's fix was rejected by the tracker (degenerate or an outlier)"
        track = self.tracker.estimate(t_end_s) if self.tracker.initialised else None
        return TickEstimate(batch, fix, used, track, why)

    def _in_emitter_frame(self, batch: TickBatch) -> TickBatch:
        """``batch`` with the drones' positions moved by the track's velocity into the frame of
        the emitter at the batch's mean epoch (see ``compensate_max_mps``); unchanged without
        a track, with a too-fast one, or with compensation off."""
        if self.compensate_max_mps is None or batch.n == 0 or not self.tracker.initialised:
            return batch
        t = batch.t_mean_s
        vel = np.asarray(self.tracker.estimate(t).vel_mps, dtype=np.float64)
        speed = float(np.hypot(*vel))
        if not np.isfinite(speed) or speed > self.compensate_max_mps:
            return batch
        uav = batch.uav_m.copy()
        uav[:, :2] -= (batch.t_s - t)[:, None] * vel[None, :]
        self.compensated += 1
        return replace(batch, uav_m=uav)

    def _near_only(self, batch: TickBatch) -> Fix | None:
        """Between global searches (every ``global_every`` ticks), the local mode next to an
        established track, if the track accepts it; None when a global search is due."""
        near_of = getattr(self.localiser, "localise_near", None)
        dist2 = getattr(self.tracker, "mahalanobis2", None)
        gate = getattr(self.tracker, "gate_chi2", None)
        if (near_of is None or dist2 is None or gate is None or not self.tracker.initialised
                or self.global_every <= 1 or self.steps % self.global_every == 0):
            return None
        t = batch.t_mean_s
        near = near_of(batch, self.tracker.estimate(t).pos_m, self._last_p0)
        if dist2(t, near.pos_m, near.cov_m2) <= gate:
            self._last_p0 = near.p0_dbm
            return near
        return None

    def _track_consistent(self, batch: TickBatch, fix: Fix) -> Fix:
        """The likelihood's local mode next to the track's prediction when the data hardly
        prefer the global fix over it (the track resolves the ring and mirror ambiguities of
        a bunched swarm), else the global fix."""
        gate = getattr(self.tracker, "gate_chi2", None)
        near_of = getattr(self.localiser, "localise_near", None)
        dist2 = getattr(self.tracker, "mahalanobis2", None)
        if gate is None or near_of is None or dist2 is None:
            return fix
        t = batch.t_mean_s
        try:
            near = near_of(batch, self.tracker.estimate(t).pos_m, fix.p0_dbm)
        except EstimationError:
            return fix
        if near.nll <= fix.nll + self.mode_margin_nll and dist2(t, near.pos_m, near.cov_m2) <= gate:
            self.near_modes += 1
            return near
        return fix

    def crlb_rmse_m(self, batch: TickBatch, target_m: ArrayLike) -> float:
        """sqrt(trace CRLB) of the batch's flown geometry at ``target_m`` (m; inf if degenerate,
        NaN for an empty batch)."""
        if batch.n == 0:
            return float("nan")
        tr = float(self.model.a_criterion(batch.uav_m, np.asarray(target_m, float),
                                          unknown_p0=self.unknown_p0))
        return float(np.sqrt(tr)) if np.isfinite(tr) else float("inf")
