"""Training of the mode CNN, the per-mode GRUs and the single GRU (``gcs-loc train``).

Seeded end to end: data from ``numpy.random.default_rng(seed)``, network initialisation under
``torch.random.fork_rng`` seeded with ``seed`` (the caller's global torch state is untouched),
batches shuffled by the numpy generator. A size (``--size``) is a tuple of member recipes, one
per window length, all written to one weights file (:class:`.store.WindowBundles`): ``default``
is what the package ships as ``weights/default.pt`` (a 6-fix and a 12-fix member), ``long`` the
same windows with 30 % of the training windows in mission noise, ``tiny`` a seconds-long run for
tests. The first member draws its data from ``default_rng(seed)`` (so the 6-fix member of
``default`` is the network of the version 1 ``default.pt``), member ``i > 0`` from
``default_rng([seed, window])``. A member whose ``NetConfig.cnn_members`` is above 1 trains an
ensemble of mode CNNs (:class:`.networks.ModeCnnEnsemble`): the first as a one-CNN member would,
CNN ``i > 0`` on the same windows, initialised after the GRUs and with batches shuffled by
``default_rng([seed, window, i])``, so the first CNN and the GRUs are unchanged by the others.
A member with ``NetConfig.cnn_cov`` = 1 (both members of ``default``) also trains, last, a
mode CNN that reads each fix's covariance (:func:`.networks.cov_features`), on the same windows
as the first CNN, initialised after every other network and with batches shuffled by
``default_rng([seed, window, COV_CNN_STREAM])``: the other networks are as without it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from gcs_loc.prediction.base import MODES
from gcs_loc.prediction.data import TrajectoryBatch, generate_windows
from gcs_loc.prediction.networks import (
    NetConfig,
    cov_features,
    gaussian_nll,
    normalise_windows,
    window_features,
)
from gcs_loc.prediction.store import NetBundle, WindowBundles

__all__ = [
    "TrainSize",
    "SIZES",
    "train_bundle",
    "train_members",
    "train_steps",
    "member_streams",
    "file_meta",
    "fit_spread",
]

#: third entry of the batch-order seed ``[seed, window, ·]`` of the covariance-reading CNN.
COV_CNN_STREAM = 100


@dataclass(frozen=True)
class TrainSize:
    """Recipe of one member (one window length) of a training run.

    Attributes
    ----------
    net : NetConfig
        Network sizes and window.
    n_train, n_val : int
        Training and validation windows.
    epochs : int
        Epochs of every network (``cnn_epochs`` for the CNN if given).
    batch : int
        Batch size.
    lr : float
        Adam learning rate (cosine decay to 0).
    mission_frac : float
        Share of training and validation windows with the ``mission`` fix noise.
    cnn_n_train : int, optional
        Training windows of the CNN if more than ``n_train`` (the first ``n_train`` of them are
        the GRUs' windows): the CNN is cheap to train and the mode accuracy grows with data.
    cnn_epochs : int, optional
        Epochs of the CNN (default ``epochs``); of each CNN where ``net.cnn_members`` > 1.
    """

    net: NetConfig
    n_train: int
    n_val: int
    epochs: int
    batch: int
    lr: float
    mission_frac: float = 0.0
    cnn_n_train: int | None = None
    cnn_epochs: int | None = None


def _draw(n: int, rng: np.random.Generator, size: TrainSize) -> TrajectoryBatch:
    """``n`` training windows: the ``default`` noise mix, plus ``mission_frac`` mission noise."""
    cfg = size.net
    n_m = int(round(n * size.mission_frac))
    a = generate_windows(n - n_m, rng, window=cfg.window, horizon=cfg.horizon)
    if n_m == 0:
        return a
    b = generate_windows(n_m, rng, window=cfg.window, horizon=cfg.horizon, noise="mission")
    return TrajectoryBatch(*(np.concatenate([getattr(a, f), getattr(b, f)]) for f in (
        "fixes_m", "cov_m2", "truth_m", "future_m", "dt_s", "mode", "switched",
        "new_mode_steps")))


_TINY = TrainSize(NetConfig(cnn_channels=8, hidden=16), 3000, 600, 2, 256, 3e-3)
_W6 = TrainSize(NetConfig(cnn_cov=1), 300_000, 6000, 10, 256, 3e-3)
_W12 = TrainSize(NetConfig(window=12, cnn_cov=1), 200_000, 6000, 8, 256, 3e-3, mission_frac=0.3,
                 cnn_n_train=600_000, cnn_epochs=10)

#: members (one per window length) of each ``--size``; ``default`` is the shipped file.
SIZES: dict[str, tuple[TrainSize, ...]] = {
    "tiny": (_TINY, replace(_TINY, net=replace(_TINY.net, window=12, cnn_members=2, cnn_cov=1))),
    "default": (_W6, _W12),
    "long": (replace(_W6, mission_frac=0.3), replace(_W12, mission_frac=0.3)),
    # the default as it was before the covariance CNNs, with two mode CNNs in the 12-fix
    # member: the ensemble tried for issue 5 and not shipped (docs/prediction.md, "CNN
    # ensembles"; benchmarks/bench_cnn_ensemble.py)
    "ensemble2": tuple(replace(size, net=replace(size.net, cnn_members=members, cnn_cov=0))
                       for size, members in ((_W6, 1), (_W12, 2))),
}


def _tensors(
    data: TrajectoryBatch, with_cov: bool = False
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Features (B, W, 4) — (B, W, 8) with the covariance channels if ``with_cov`` —,
    normalised future (B, H, 2) and mode labels (B,)."""
    u, origin, rot, scale = normalise_windows(data.fixes_m)
    fut = np.einsum("bji,bhj->bhi", rot, data.future_m - origin[:, None]) / scale[:, None, None]
    feats = window_features(u)
    if with_cov:
        feats = torch.cat([feats, cov_features(data.cov_m2, rot, scale)], -1)
    return (
        feats,
        torch.from_numpy(fut.astype(np.float32)),
        torch.from_numpy(data.mode.astype(np.int64)),
    )


def _batches(n: int, batch: int, rng: np.random.Generator) -> list[NDArray[np.int64]]:
    perm = rng.permutation(n)
    return [perm[i: i + batch] for i in range(0, n, batch)]


def train_steps(size: TrainSize) -> int:
    """Optimiser steps of one member (progress total; the per-mode subsets are approximated)."""
    nb = (size.n_train + size.batch - 1) // size.batch
    cnn_n = max(size.n_train, size.cnn_n_train or 0)
    cnn_ep = size.cnn_epochs or size.epochs
    n_cnns = size.net.cnn_members + size.net.cnn_cov
    cnn_steps = n_cnns * cnn_ep * ((cnn_n + size.batch - 1) // size.batch)
    return cnn_steps + size.epochs * (2 * nb + 3)


def train_bundle(
    size: TrainSize,
    seed: int,
    progress: Callable[[int, int, str], None] | None = None,
    stream: int | None = None,
) -> NetBundle:
    """Train the networks of one member (one window length).

    Parameters
    ----------
    size : TrainSize
    seed : int
    progress : callable(done, total, description), optional
        Called after every optimiser step.
    stream : int, optional
        Data stream: ``None`` draws from ``default_rng(seed)``, else ``default_rng([seed,
        stream])`` (independent data for the members of one run).

    Returns
    -------
    NetBundle
        With ``meta``: seed, sizes, validation accuracy and NLLs, seconds taken.
    """
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed if stream is None else [seed, stream])
    cfg = size.net
    train = _draw(size.n_train, rng, size)
    val = _draw(size.n_val, rng, size)
    xf, yf, lab = _tensors(train)
    vxf, vyf, vlab = _tensors(val)
    cnn_x, cnn_lab = xf, lab
    cnn_data = [train]
    if size.cnn_n_train is not None and size.cnn_n_train > size.n_train:
        cnn_data.append(_draw(size.cnn_n_train - size.n_train, rng, size))
        extra_x, _, extra_lab = _tensors(cnn_data[-1])
        cnn_x, cnn_lab = torch.cat([xf, extra_x]), torch.cat([lab, extra_lab])
    cnn_epochs = size.cnn_epochs or size.epochs
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        bundle = NetBundle(cfg)

    n = size.n_train
    total = train_steps(size)
    done = 0

    def fit(module: torch.nn.Module, idx_all: NDArray[np.int64], loss_fn, name: str,
            epochs: int, gen: np.random.Generator = rng) -> None:
        nonlocal done
        opt = torch.optim.Adam(module.parameters(), lr=size.lr)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(
            opt, T_max=epochs * max(1, (idx_all.size + size.batch - 1) // size.batch)
        )
        module.train()
        for ep in range(epochs):
            for b in _batches(idx_all.size, size.batch, gen):
                idx = torch.from_numpy(idx_all[b])
                loss = loss_fn(module, idx)
                opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(module.parameters(), 5.0)
                opt.step()
                sched.step()
                done += 1
                if progress is not None:
                    progress(min(done, total), total, f"{name} epoch {ep + 1}/{epochs}")
        module.eval()

    def ce(module, idx):
        return torch.nn.functional.cross_entropy(module(cnn_x[idx]), cnn_lab[idx])

    def nll(module, idx):
        mean, chol = module(xf[idx])
        return gaussian_nll(mean, chol, yf[idx])

    all_idx = np.arange(n)
    cnns = bundle.cnns
    fit(cnns[0], np.arange(cnn_x.shape[0]), ce, "mode CNN", cnn_epochs)
    # more CNNs of an ensemble: own batch order, the main stream (hence the GRUs) untouched
    for i, cnn in enumerate(cnns[1:], start=1):
        fit(cnn, np.arange(cnn_x.shape[0]), ce, f"mode CNN {i + 1}/{len(cnns)}", cnn_epochs,
            np.random.default_rng([seed, cfg.window, i]))
    for j, rnn in enumerate(bundle.rnns):
        fit(rnn, np.flatnonzero(train.mode == j), nll, f"{MODES[j]} GRU", size.epochs)
    fit(bundle.single, all_idx, nll, "single GRU", size.epochs)
    vcov = None
    if bundle.cov_cnn is not None:
        # last, with its own batch order: every other network trains exactly as without it
        cov_x = torch.cat([_tensors(d, with_cov=True)[0] for d in cnn_data])
        vcov = _tensors(val, with_cov=True)[0]

        def ce_cov(module, idx):
            return torch.nn.functional.cross_entropy(module(cov_x[idx]), cnn_lab[idx])

        fit(bundle.cov_cnn, np.arange(cov_x.shape[0]), ce_cov, "mode CNN (covariance)",
            cnn_epochs, np.random.default_rng([seed, cfg.window, COV_CNN_STREAM]))
        del cov_x
    if progress is not None:
        progress(total, total, "done")

    with torch.inference_mode():
        acc = float((bundle.cnn(vxf).argmax(-1) == vlab).float().mean())
        acc_each = [float((c(vxf).argmax(-1) == vlab).float().mean()) for c in cnns]
        acc_cov = None if vcov is None else float(
            (bundle.cov_cnn(vcov).argmax(-1) == vlab).float().mean())
        per_mode = {}
        for j, rnn in enumerate(bundle.rnns):
            sel = vlab == j
            m, c = rnn(vxf[sel])
            per_mode[MODES[j]] = float(gaussian_nll(m, c, vyf[sel]))
        m, c = bundle.single(vxf)
        single_nll = float(gaussian_nll(m, c, vyf))
    bundle.spread = {
        "nn": fit_spread(bundle, val, single=False, seed=seed),
        "single": fit_spread(bundle, val, single=True, seed=seed),
    }
    bundle.meta = {
        "created_by": "gcs-loc train",
        "seed": int(seed),
        "stream": None if stream is None else int(stream),
        "window": int(cfg.window),
        "n_train": int(size.n_train),
        "epochs": int(size.epochs),
        "cnn_n_train": int(cnn_x.shape[0]),
        "cnn_epochs": int(cnn_epochs),
        "mission_frac": float(size.mission_frac),
        "val_mode_accuracy": acc,
        "val_mode_accuracy_per_cnn": acc_each,
        "val_mode_accuracy_with_cov": acc_cov,
        "val_nll_per_mode": per_mode,
        "val_nll_single": single_nll,
        "spread": dict(bundle.spread),
        "train_seconds": float(time.perf_counter() - t0),
        "torch": str(torch.__version__),
    }
    return bundle


def member_streams(sizes: tuple[TrainSize, ...]) -> list[int | None]:
    """Data stream of each member: None (``default_rng(seed)``) for the first, its window
    (``default_rng([seed, window])``) for the others."""
    return [None if i == 0 else size.net.window for i, size in enumerate(sizes)]


def file_meta(
    sizes: tuple[TrainSize, ...], seed: int, name: str, seconds: float, jobs: int = 1
) -> dict[str, Any]:
    """File-level ``meta`` of a training run's weights file."""
    return {
        "created_by": "gcs-loc train",
        "seed": int(seed),
        "size": name,
        "windows": [int(s.net.window) for s in sizes],
        "train_seconds": float(seconds),
        "jobs": int(jobs),
        "torch": str(torch.__version__),
    }


def train_members(
    sizes: tuple[TrainSize, ...],
    seed: int,
    progress: Callable[[int, int, str], None] | None = None,
    name: str = "",
) -> WindowBundles:
    """Train every member of a size (:data:`SIZES`), one after the other, into one
    :class:`WindowBundles`.

    The first member's data come from ``default_rng(seed)``, member ``i > 0``'s from
    ``default_rng([seed, window])`` (:func:`member_streams`); the networks are initialised
    from ``seed``. Members are independent: ``gcs-loc train`` trains them in worker processes
    at once (:mod:`gcs_loc.cli.train`), with exactly this function's result (tested).

    Returns
    -------
    WindowBundles
        With file-level ``meta`` (:func:`file_meta`).
    """
    t0 = time.perf_counter()
    grand = sum(train_steps(s) for s in sizes)
    members = []
    offset = 0
    for size, stream in zip(sizes, member_streams(sizes), strict=True):
        w = size.net.window

        def tick(done: int, total: int, desc: str, _off=offset, _w=w) -> None:
            if progress is not None:
                progress(_off + done, grand, f"W={_w} {desc}")

        members.append(train_bundle(size, seed, tick, stream=stream))
        offset += train_steps(size)
    return WindowBundles(members, file_meta(sizes, seed, name, time.perf_counter() - t0))


def fit_spread(
    bundle: NetBundle, val: TrajectoryBatch, single: bool, seed: int, k: int = 64
) -> float:
    """Factor on the predicted spread that brings the 90 % sample-ellipse coverage to 0.90.

    The coverage (over all validation windows and horizon steps, ``k`` samples each, the same
    draws for every candidate) grows with the factor; bisection on a log scale in [0.5, 4].
    """
    from gcs_loc.prediction.base import sample_mixture
    from gcs_loc.prediction.evaluation import ellipse_coverage
    from gcs_loc.prediction.nn import NnPredictor

    bundle.spread["single" if single else "nn"] = 1.0
    mix = NnPredictor(bundle, single=single).predict_batch(
        val.fixes_m, val.dt_s, bundle.cfg.horizon
    )

    def coverage(f: float) -> float:
        scaled = type(mix)(mix.weights, mix.mean_m, mix.chol_m * f)
        samples = sample_mixture(scaled, k, np.random.default_rng(seed))
        return float(ellipse_coverage(samples, val.future_m).mean())

    lo, hi = np.log(0.5), np.log(4.0)
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        if coverage(float(np.exp(mid))) < 0.90:
            lo = mid
        else:
            hi = mid
    return float(np.exp(0.5 * (lo + hi)))
