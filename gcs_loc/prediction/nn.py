"""The paper's combined network behind the predictor interface: CNN mode → per-mode GRU.

Prediction method (``docs/prediction.md``): the window is normalised (:mod:`.networks`); the CNN
gives mode probabilities; each per-mode GRU gives a Gaussian per horizon step (trained by negative
log-likelihood on noisy windows, so its spread is the network's own uncertainty about the true
future given noisy fixes). The predictive distribution is the mixture over modes weighted by the CNN
probabilities; ``K`` samples are drawn from it in one vectorised step (:func:`.base.sample_mixture`).
One forward pass serves any ``K``.

A weights file may hold networks for several window lengths (the shipped default: 6 and 12 fixes,
:class:`gcs_loc.prediction.store.WindowBundles`): a window of ``W`` fixes is given to the longest
member whose window is at most ``W``, on its last fixes. Fewer fixes than the shortest member's
window (early in a mission) fall back to the CV Kalman filter. Horizons beyond the trained one are
extended at the last predicted velocity with a linearly growing spread.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray

from gcs_loc.errors import WeightsError
from gcs_loc.prediction.base import (
    MODES,
    MotionPredictor,
    PredictiveMixture,
    batch_cov,
    batch_dt,
)
from gcs_loc.prediction.cv import CvKalmanPredictor
from gcs_loc.prediction.networks import (
    StackedHorizonRnn,
    cov_features,
    normalise_windows,
    window_features,
)
from gcs_loc.prediction.store import NetBundle, WindowBundles, load_weights

__all__ = ["NnPredictor", "single_thread"]


@contextmanager
def single_thread() -> Iterator[None]:
    """Run torch single-threaded inside the block, restoring the caller's setting after.

    These networks are tiny and latency-bound: on a busy CPU intra-op threads cost 20× in
    latency (measured: 1.6 ms vs 43 ms median per call at load 6 on 2 cores).
    """
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class NnPredictor(MotionPredictor):
    """CNN + per-mode GRU predictor (``method: nn``), or the single GRU (``single=True``).

    Parameters
    ----------
    bundle : WindowBundles or NetBundle
        Trained networks (:func:`gcs_loc.prediction.store.load_weights`); one or more window
        lengths.
    window : int, optional
        The mission's window; must be >= the shortest member's window.
    single : bool
        Use the mode-blind single GRU instead of CNN + per-mode GRUs (paper Fig. 11 comparison).

    Attributes
    ----------
    net_window : int
        The fewest fixes the networks use (the shortest member's window); fewer fall back to CV.
    windows : tuple of int
        The members' windows, shortest first.
    """

    method = "nn"

    def __init__(
        self, bundle: WindowBundles | NetBundle, window: int | None = None, single: bool = False
    ):
        self.bundle = WindowBundles.of(bundle).eval()
        self.windows = self.bundle.windows
        self.net_window = self.bundle.min_window
        if window is not None and int(window) < self.net_window:
            raise WeightsError(
                f"the weights need a window of at least {self.net_window} fixes, "
                f"the mission gives {window}"
            )
        self.single = bool(single)
        self.fallback = CvKalmanPredictor()
        # per member, the three mode GRUs in one call
        self.stacked = {m.cfg.window: StackedHorizonRnn(m.rnns) for m in self.bundle.members}

    @classmethod
    def from_file(cls, path: Path, window: int | None = None, single: bool = False) -> NnPredictor:
        """Load weights from ``path`` (:class:`gcs_loc.errors.WeightsError` if unusable)."""
        return cls(load_weights(Path(path)), window=window, single=single)

    def member_for(self, n_fixes: int) -> NetBundle | None:
        """The networks used for windows of ``n_fixes`` fixes (None: too few, CV fallback)."""
        return self.bundle.for_fixes(n_fixes)

    # -- network evaluation ------------------------------------------------------------------
    @staticmethod
    def _mode_logits(
        member: NetBundle, feats: torch.Tensor, rot: NDArray, scale: NDArray,
        cov_m2: NDArray[np.float64] | None,
    ) -> torch.Tensor:
        """Mode logits (B, 3): the covariance-reading CNN if the member has one and ``cov_m2``
        (B, W, 2, 2) is given, else the covariance-blind CNN. Call under inference mode."""
        if cov_m2 is not None and member.cov_cnn is not None:
            return member.cov_cnn(torch.cat([feats, cov_features(cov_m2, rot, scale)], -1))
        return member.cnn(feats)

    def mode_probs(
        self, fixes_m: NDArray[np.float64], cov_m2: NDArray[np.float64] | None = None
    ) -> NDArray[np.float64]:
        """CNN mode probabilities (B, 3) over :data:`MODES` for windows (B, W, 2).

        ``W`` >= :attr:`net_window`; the longest member that fits is used, on the last fixes;
        with ``cov_m2`` (B, W, 2, 2) its covariance-reading CNN where it has one.
        """
        member = self.member_for(fixes_m.shape[1])
        if member is None:
            raise ValueError(f"need windows of >= {self.net_window} fixes, got {fixes_m.shape[1]}")
        x, cov = _member_window(member, fixes_m, cov_m2)
        u, _, rot, scale = normalise_windows(x)
        with single_thread(), torch.inference_mode():
            logits = self._mode_logits(member, window_features(u), rot, scale, cov)
            return torch.softmax(logits, -1).double().numpy()

    def classify(
        self, fixes_m: NDArray[np.float64], dt_s: float | NDArray,
        cov_m2: NDArray[np.float64] | None = None,
    ) -> NDArray[np.str_]:
        """Mode names (B,) for windows (B, W, 2), W >= :attr:`net_window` (longest member used;
        ``cov_m2`` (B, W, 2, 2) as in :meth:`mode_probs`)."""
        x = np.asarray(fixes_m, dtype=np.float64)
        if x.ndim != 3 or x.shape[1] < self.net_window:
            raise ValueError(f"need windows of >= {self.net_window} fixes, got shape {x.shape}")
        batch_dt(dt_s, x.shape[0])
        return np.asarray(MODES)[np.argmax(self.mode_probs(x, cov_m2), axis=1)]

    def modes_batch(self, fixes_m, dt_s, cov_m2=None):
        x = np.asarray(fixes_m, dtype=np.float64)
        if x.shape[1] < self.net_window:
            return np.full(x.shape[0], MODES[0])
        return self.classify(x, dt_s, cov_m2)

    def predict_batch(self, fixes_m, dt_s, horizon, cov_m2=None) -> PredictiveMixture:
        x = np.asarray(fixes_m, dtype=np.float64)
        b = x.shape[0]
        batch_dt(dt_s, b)
        member = self.member_for(x.shape[1])
        if member is None:
            return self.fallback.predict_batch(x, dt_s, horizon, cov_m2)
        x, cov = _member_window(member, x, cov_m2)
        u, origin, rot, scale = normalise_windows(x)
        feats = window_features(u)
        with single_thread(), torch.inference_mode():
            if self.single:
                mean_t, chol_t = member.single(feats)
                mean_t, chol_t = mean_t[:, None], chol_t[:, None]
                w = np.ones((b, 1))
            else:
                logits = self._mode_logits(member, feats, rot, scale, cov)
                w = torch.softmax(logits, -1).double().numpy()
                mean_t, chol_t = self.stacked[member.cfg.window](feats)
            mean_u = mean_t.double().numpy()  # (B, J, Hn, 2)
            chol_u = chol_t.double().numpy()  # (B, J, Hn, 2, 2)
        chol_u = chol_u * member.spread["single" if self.single else "nn"]
        mean_u, chol_u = _extend(mean_u, chol_u, int(horizon))
        s = scale[:, None, None, None]
        mean = origin[:, None, None] + s * np.einsum("bij,bkhj->bkhi", rot, mean_u)
        chol = s[..., None] * np.einsum("bij,bkhjl->bkhil", rot, chol_u)
        return PredictiveMixture(w, mean, chol)


def _member_window(
    member: NetBundle, fixes_m: NDArray[np.float64], cov_m2: NDArray | None
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """The last ``member.cfg.window`` fixes (B, W, 2) and their covariances (B, W, 2, 2), or
    None without ``cov_m2`` (checked and cleaned by :func:`.base.batch_cov`)."""
    w = member.cfg.window
    cov = batch_cov(cov_m2, fixes_m.shape[:2])
    return fixes_m[:, -w:], None if cov is None else cov[:, -w:]


def _extend(
    mean: NDArray[np.float64], chol: NDArray[np.float64], horizon: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Cut or extend (B, J, Hn, 2) means and (B, J, Hn, 2, 2) factors to ``horizon`` steps."""
    hn = mean.shape[2]
    if horizon <= hn:
        return mean[:, :, :horizon], chol[:, :, :horizon]
    extra = np.arange(1, horizon - hn + 1)[None, None, :, None]
    vel = mean[:, :, -1] - (mean[:, :, -2] if hn > 1 else 0.0)
    grow = chol[:, :, -1] / hn  # spread per step, roughly linear growth
    mean_x = mean[:, :, -1:] + extra * vel[:, :, None]
    chol_x = chol[:, :, -1:] + extra[..., None] * grow[:, :, None]
    return np.concatenate([mean, mean_x], 2), np.concatenate([chol, chol_x], 2)
