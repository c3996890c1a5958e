"""Torch modules: the mode CNN, the recurrent horizon predictor, and the window normalisation.

Networks never see metres or seconds. A window is expressed in its own frame
(:func:`normalise_windows`): origin at the last fix, x axis along the first-to-last displacement,
unit = the RMS step per tick. Mode signatures (turn per tick, relative speed change per tick) are
invariant under that map, so one network serves any tick and any speed.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

__all__ = [
    "NetConfig",
    "ModeCnn",
    "ModeCnnEnsemble",
    "HorizonRnn",
    "StackedHorizonRnn",
    "decode_horizon",
    "normalise_windows",
    "window_features",
    "cov_features",
    "COV_CHANNELS",
    "gaussian_nll",
    "ARCH",
]

#: architecture tag stored in (and required of) weights files.
ARCH = "cnn1d-modes+gru-horizon/v1"
MIN_SCALE_M = 1.0
LOG_SD_MIN, LOG_SD_MAX = -7.0, 6.0
#: per-fix input channels a covariance-reading mode CNN gets on top of :func:`window_features`.
COV_CHANNELS = 4
#: clip of the log standard deviations of :func:`cov_features` (in step units).
LOG_FIX_SD_MIN, LOG_FIX_SD_MAX = -8.0, 3.0


@dataclass(frozen=True)
class NetConfig:
    """Sizes of the networks (stored in the weights file).

    Attributes
    ----------
    window : int
        Fixes per window W.
    horizon : int
        Future ticks predicted H.
    cnn_channels : int
        Channels of each of the three convolution layers.
    hidden : int
        GRU hidden size.
    layers : int
        GRU layers.
    cnn_members : int
        Independently trained mode CNNs (:class:`ModeCnnEnsemble` if more than 1), whose class
        probabilities are averaged. Files without this key hold one CNN.
    cnn_cov : int
        1: the member also holds a mode CNN that reads each fix's covariance as well
        (:func:`cov_features`), used whenever the covariance is given; the covariance-blind CNN
        (``cnn_members``) serves calls without one. 0 (files without this key): no such CNN.
    """

    window: int = 6
    horizon: int = 10
    cnn_channels: int = 32
    hidden: int = 64
    layers: int = 1
    cnn_members: int = 1
    cnn_cov: int = 0

    def __post_init__(self) -> None:
        if self.cnn_members < 1:
            raise ValueError(f"cnn_members must be >= 1, got {self.cnn_members}")
        if self.cnn_cov not in (0, 1):
            raise ValueError(f"cnn_cov must be 0 or 1, got {self.cnn_cov}")

    def to_dict(self) -> dict[str, int]:
        return {k: int(v) for k, v in asdict(self).items()}


def normalise_windows(
    fixes_m: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Map windows into their own frame.

    Parameters
    ----------
    fixes_m : ndarray, shape (B, W, 2)
        Fixes, metres, W >= 2.

    Returns
    -------
    u : ndarray, shape (B, W, 2)
        Normalised window (dimensionless; last fix at the origin).
    origin_m : ndarray, shape (B, 2)
        The last fix.
    rot : ndarray, shape (B, 2, 2)
        Rotation from the window frame to the local frame.
    scale_m : ndarray, shape (B,)
        RMS step per tick, metres (>= 1 m).
    """
    origin = fixes_m[:, -1]
    d = fixes_m[:, -1] - fixes_m[:, 0]
    th = np.arctan2(d[:, 1], d[:, 0])
    c, s = np.cos(th), np.sin(th)
    rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (B, 2, 2)
    steps = np.diff(fixes_m, axis=1)
    scale = np.maximum(np.sqrt(np.mean(np.sum(steps**2, -1), -1)), MIN_SCALE_M)
    u = np.einsum("bji,bwj->bwi", rot, fixes_m - origin[:, None]) / scale[:, None, None]
    return u, origin, rot, scale


def window_features(u: NDArray[np.float64]) -> torch.Tensor:
    """Per-fix features (B, W, 4): normalised position and step (zero for the first fix)."""
    step = np.concatenate([np.zeros_like(u[:, :1]), np.diff(u, axis=1)], axis=1)
    return torch.from_numpy(np.concatenate([u, step], axis=-1).astype(np.float32))


def cov_features(
    cov_m2: NDArray[np.float64], rot: NDArray[np.float64], scale_m: NDArray[np.float64]
) -> torch.Tensor:
    r"""Per-fix covariance channels (B, W, 4) in the window's frame and step unit.

    With :math:`C' = R^T C R / s^2` (``rot`` :math:`R` and ``scale_m`` :math:`s` from
    :func:`normalise_windows`): :math:`\ln\sqrt{C'_{xx}}`, :math:`\ln\sqrt{C'_{yy}}` (both
    clipped to [-8, 3]), the correlation :math:`C'_{xy}/\sqrt{C'_{xx}C'_{yy}}`, and a
    constant 1 (the "covariance given" flag). Invariant, like the positions, under rotations,
    translations and changes of scale of the window (the covariance rotated and scaled along).

    Parameters
    ----------
    cov_m2 : ndarray, shape (B, W, 2, 2)
        Fix covariances, m² (non-finite ones should have been replaced, see
        :func:`gcs_loc.prediction.base.check_window`).
    rot : ndarray, shape (B, 2, 2)
    scale_m : ndarray, shape (B,)
    """
    c = np.einsum("bji,bwjk,bkl->bwil", rot, cov_m2, rot) / (scale_m**2)[:, None, None, None]
    sx = np.sqrt(np.maximum(c[..., 0, 0], 1e-12))
    sy = np.sqrt(np.maximum(c[..., 1, 1], 1e-12))
    rho = np.clip(c[..., 0, 1] / (sx * sy), -1.0, 1.0)
    g = np.stack([
        np.clip(np.log(sx), LOG_FIX_SD_MIN, LOG_FIX_SD_MAX),
        np.clip(np.log(sy), LOG_FIX_SD_MIN, LOG_FIX_SD_MAX),
        rho, np.ones_like(sx),
    ], -1)
    return torch.from_numpy(g.astype(np.float32))


class ModeCnn(nn.Module):
    """1-D CNN over a window of W fixes → logits over (cv, ca, ct).

    Input (B, W, 4) features (:func:`window_features`), or (B, W, 8) with ``with_cov``
    (followed by :func:`cov_features`); three 3-tap convolutions with ReLU, then two dense
    layers.
    """

    def __init__(self, cfg: NetConfig, with_cov: bool = False):
        super().__init__()
        c = cfg.cnn_channels
        self.conv = nn.Sequential(
            nn.Conv1d(4 + (COV_CHANNELS if with_cov else 0), c, 3, padding=1), nn.ReLU(),
            nn.Conv1d(c, c, 3, padding=1), nn.ReLU(),
            nn.Conv1d(c, c, 3, padding=1), nn.ReLU(),
        )
        self.head = nn.Sequential(
            nn.Flatten(), nn.Linear(c * cfg.window, 64), nn.ReLU(), nn.Linear(64, 3)
        )

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        return self.head(self.conv(feats.transpose(1, 2)))


class ModeCnnEnsemble(nn.Module):
    """Several :class:`ModeCnn` of one shape → the log of their mean class probabilities.

    The output (B, 3) is used as logits (``softmax`` of it is the mean of the members'
    softmax outputs), so callers treat the ensemble exactly like a single :class:`ModeCnn`.

    Parameters
    ----------
    nets : list of ModeCnn
        At least two.
    """

    def __init__(self, nets: list[ModeCnn]):
        super().__init__()
        if len(nets) < 2:
            raise ValueError("an ensemble needs at least two CNNs")
        self.nets = nn.ModuleList(nets)

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        logp = torch.stack([torch.log_softmax(net(feats), -1) for net in self.nets])
        return torch.logsumexp(logp, 0) - float(np.log(len(self.nets)))  # stable log-mean-exp


class HorizonRnn(nn.Module):
    """GRU over a window → Gaussian prediction of the next H normalised positions.

    The mean is a correction on top of straight-line extrapolation of the window's mean step; the
    covariance of each step is a lower Cholesky factor ``[[e^a, 0], [b, e^c]]``.

    Returns (from :meth:`forward`)
    -------
    mean : Tensor (B, H, 2); chol : Tensor (B, H, 2, 2)
    """

    def __init__(self, cfg: NetConfig):
        super().__init__()
        self.horizon = cfg.horizon
        self.window = cfg.window
        self.gru = nn.GRU(4, cfg.hidden, num_layers=cfg.layers, batch_first=True)
        self.head = nn.Sequential(
            nn.Linear(cfg.hidden, cfg.hidden), nn.ReLU(), nn.Linear(cfg.hidden, cfg.horizon * 5)
        )

    def forward(self, feats: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out, _ = self.gru(feats)
        z = self.head(out[:, -1]).view(-1, self.horizon, 5)
        return decode_horizon(z, feats)


def decode_horizon(z: torch.Tensor, feats: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Raw head outputs (..., H, 5) → mean (..., H, 2) and Cholesky factors (..., H, 2, 2).

    ``feats`` (B, W, 4) gives the straight-line extrapolation the mean corrects; leading axes of
    ``z`` after B (e.g. a stacked mode axis) broadcast.
    """
    horizon = z.shape[-2]
    u = feats[..., :2]
    vel = (u[:, -1] - u[:, 0]) / (u.shape[1] - 1)  # (B, 2)
    vel = vel.view(vel.shape[:1] + (1,) * (z.dim() - 3) + (1, 2))
    steps = torch.arange(1, horizon + 1, dtype=feats.dtype)[:, None]
    mean = steps * vel + z[..., :2]
    la = z[..., 2].clamp(LOG_SD_MIN, LOG_SD_MAX)
    lc = z[..., 4].clamp(LOG_SD_MIN, LOG_SD_MAX)
    zero = torch.zeros_like(la)
    chol = torch.stack(
        [torch.stack([la.exp(), zero], -1), torch.stack([z[..., 3], lc.exp()], -1)], -2
    )
    return mean, chol


class StackedHorizonRnn(nn.Module):
    """Several :class:`HorizonRnn` run as one wider GRU with block-diagonal weights.

    Exactly the same outputs as running each network alone (the GRU gates are element-wise, so
    block-diagonal recurrent weights keep the members independent), in one call: for a single
    window the cost is dominated by per-call overhead, so this is ~3× faster than three calls.

    Returns (from :meth:`forward`) mean (B, J, H, 2) and chol (B, J, H, 2, 2).
    """

    def __init__(self, rnns: list[HorizonRnn]):
        super().__init__()
        j = len(rnns)
        first = rnns[0]
        hid = first.gru.hidden_size
        layers = first.gru.num_layers
        self.members = j
        self.horizon = first.horizon
        with torch.random.fork_rng():  # the layers' random init is overwritten: keep global RNG
            self.gru = nn.GRU(first.gru.input_size, j * hid, num_layers=layers, batch_first=True)
            self.head = nn.Sequential(
                nn.Linear(j * hid, j * hid), nn.ReLU(),
                nn.Linear(j * hid, j * rnns[0].head[2].out_features),
            )
        with torch.no_grad():
            for name, param in self.gru.named_parameters():
                parts = [getattr(r.gru, name) for r in rnns]  # each (3*hid, ·) or (3*hid,)
                gates = [torch.chunk(p, 3, 0) for p in parts]  # [member][gate]
                rows = []
                for g in range(3):
                    blocks = [gates[m][g] for m in range(j)]
                    if name.startswith("bias") or (name.startswith("weight_ih_l0")):
                        rows.append(torch.cat(blocks, 0))
                    else:
                        rows.append(torch.block_diag(*blocks))
                param.copy_(torch.cat(rows, 0))
        lin1 = [r.head[0] for r in rnns]
        lin2 = [r.head[2] for r in rnns]
        with torch.no_grad():
            self.head[0].weight.copy_(torch.block_diag(*[m.weight for m in lin1]))
            self.head[0].bias.copy_(torch.cat([m.bias for m in lin1]))
            self.head[2].weight.copy_(torch.block_diag(*[m.weight for m in lin2]))
            self.head[2].bias.copy_(torch.cat([m.bias for m in lin2]))
        self.eval()

    def forward(self, feats: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out, _ = self.gru(feats)
        z = self.head(out[:, -1]).view(-1, self.members, self.horizon, 5)
        return decode_horizon(z, feats)


def gaussian_nll(mean: torch.Tensor, chol: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean 2-D Gaussian negative log-likelihood (constant dropped).

    Parameters
    ----------
    mean, target : Tensor (..., 2)
    chol : Tensor (..., 2, 2)
        Lower Cholesky factors.
    """
    r = target - mean
    l11, l21, l22 = chol[..., 0, 0], chol[..., 1, 0], chol[..., 1, 1]
    y1 = r[..., 0] / l11
    y2 = (r[..., 1] - l21 * y1) / l22
    return (0.5 * (y1 * y1 + y2 * y2) + torch.log(l11) + torch.log(l22)).mean()
