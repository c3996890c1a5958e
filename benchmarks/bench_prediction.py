"""Benchmark and evaluation of target-motion prediction (issue 5).

Prints markdown tables and writes ``benchmarks/results/prediction.json``:

1. mode accuracy of the CNN vs the IMM's mode decisions on held-out windows, on three sets:
   ``realistic`` (CRLB-derived / mixed / heavy-tailed fix noise, 20 % mode switches), ``paper``
   (the paper's §6.1 test: white Gaussian noise of 1 m, one mode per window), ``mission``
   (fix noise matched to what the service feeds the predictor in the shipped missions: RMS per
   axis 0.5–5 × the step per tick, ``docs/prediction.md``);
2. RMSE of the point prediction per horizon step, CNN+RNN vs single RNN vs IMM vs CV;
3. calibration: fraction of true positions inside the 90 % ellipse of the K samples;
4. latency of ``predict_samples`` at K = 64 (median of repeats) with the ratio against CV;
5. the same on 12-fix windows (``realistic_w12``, ``mission_w12``: the sets' definitions with
   ``window=12``, from their own seeds): the shipped weights use their 12-fix member there; the
   row "CNN+RNN, 6-fix member" gives the same windows' last 6 fixes to the 6-fix member, i.e.
   what the shipped weights of version 1 did; where the 12-fix member holds a CNN ensemble, the
   row "first of the N CNNs only" is the same member with its first CNN alone (its GRUs and
   spread factor unchanged), i.e. the paired comparison of the ensemble with one CNN; where it
   has a covariance-reading mode CNN (the shipped one does), the row "no covariance given" is
   the same predictor called without the fixes' covariances (its covariance-blind CNN decides);
6. with ``--ablation`` (≈ 1 min more): does the mode CNN gain from being told the fix noise? Two
   CNNs of the shipped shape trained alike (100 000 windows, 4 epochs, 30 % mission noise), one
   with two extra input channels (log of the fix noise per axis over the window's step unit, and
   a has-covariance flag, the covariance withheld from 30 % of training windows), and the same
   for one mode-blind GRU (NLL, RMSE, coverage);
7. with ``--tracks FILE ...``: RMSE and coverage on 6-fix windows cut from service ``track.csv``
   files (the tracked positions the service feeds the predictor).

Run: ``.venv/bin/python -m benchmarks prediction`` (defaults: 3600 windows per set, seed 2026), or
``.venv/bin/python -m benchmarks.bench_prediction --windows N --weights FILE``. Seeds: the W = 6
sets draw from ``default_rng(seed)`` (realistic, then paper) and ``default_rng(seed + 1)``
(mission), as in earlier runs; the 12-fix sets from ``default_rng(seed)`` (realistic) and
``default_rng(seed + 1)`` (mission) with ``window=12``.
"""

from __future__ import annotations

import argparse
import copy
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from benchmarks.common import time_repeats, write_result
from gcs_loc.prediction import default_weights_path
from gcs_loc.prediction.base import MotionPredictor
from gcs_loc.prediction.cv import CvKalmanPredictor
from gcs_loc.prediction.data import MISSION_RATIO_RANGE, TrajectoryBatch, generate_windows
from gcs_loc.prediction.evaluation import ellipse_coverage, evaluate_predictor, noise_to_step
from gcs_loc.prediction.imm import ImmPredictor
from gcs_loc.prediction.networks import normalise_windows, window_features
from gcs_loc.prediction.nn import NnPredictor
from gcs_loc.prediction.store import WindowBundles


def _paper_set(n: int, rng: np.random.Generator, horizon: int) -> TrajectoryBatch:
    """The paper's test: one motion state per window, white Gaussian noise of 1 m per axis."""
    d = generate_windows(n, rng, horizon=horizon, noise="none", switch_prob=0.0)
    fixes = d.truth_m + rng.standard_normal(d.truth_m.shape)
    cov = np.broadcast_to(np.eye(2), d.cov_m2.shape).copy()
    return TrajectoryBatch(fixes, cov, d.truth_m, d.future_m, d.dt_s, d.mode, d.switched)


def _by_noise(data: TrajectoryBatch, scores: dict, edges: list[float]) -> list[dict]:
    """Mode accuracy of CNN and IMM by noise-to-step ratio (windows without a switch)."""
    ratio = noise_to_step(data)
    rows = []
    print("\n#### mode accuracy by fix noise / step per tick (windows without a mode switch)\n")
    print("| noise / step | windows | CNN | IMM |")
    print("|---|---|---|---|")
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = (ratio >= lo) & (ratio < hi) & ~data.switched
        cnn = float(np.mean(scores["CNN+RNN (nn)"].decisions[sel] == data.mode[sel]))
        imm = float(np.mean(scores["IMM"].decisions[sel] == data.mode[sel]))
        rows.append({"lo": lo, "hi": hi, "windows": int(sel.sum()), "cnn": cnn, "imm": imm})
        print(f"| {lo:.2f}–{hi:.2f} | {sel.sum()} | {100 * cnn:.1f} % | {100 * imm:.1f} % |")
    sw = data.switched
    cnn = float(np.mean(scores["CNN+RNN (nn)"].decisions[sw] == data.mode[sw]))
    imm = float(np.mean(scores["IMM"].decisions[sw] == data.mode[sw]))
    print(f"| (mode switch in window/horizon) | {sw.sum()} | {100 * cnn:.1f} % | {100 * imm:.1f} % |")
    rows.append({"switched": True, "windows": int(sw.sum()), "cnn": cnn, "imm": imm})
    return rows


def _by_switch(data: TrajectoryBatch, scores: dict) -> list[dict]:
    """Mode accuracy of CNN and IMM by how many of the window's last intervals follow a switch.

    The label is the mode of the last interval, so a switch one tick ago leaves one interval of
    evidence for it: these windows are ambiguous by construction, whatever the classifier.
    """
    n_new = data.new_mode_steps
    rows = []
    print("\n#### mode accuracy by intervals since a switch inside the window\n")
    print("| window intervals under the new mode | windows | CNN | IMM | CNN errors |")
    print("|---|---|---|---|---|")
    w1 = data.fixes_m.shape[1] - 1
    for lo, hi in ((0, 0), (1, 1), (2, 2), (3, 3), (4, 5), (6, w1)):
        sel = (n_new >= lo) & (n_new <= hi)
        if not sel.any():
            continue
        ok = scores["CNN+RNN (nn)"].decisions[sel] == data.mode[sel]
        imm = float(np.mean(scores["IMM"].decisions[sel] == data.mode[sel]))
        rows.append({"lo": lo, "hi": hi, "windows": int(sel.sum()), "cnn": float(ok.mean()),
                     "imm": imm, "cnn_errors": int((~ok).sum())})
        label = "0 (no switch in the window)" if hi == 0 else (
            f"{lo}" if lo == hi else f"{lo}–{hi}")
        print(f"| {label} | {sel.sum()} | {100 * ok.mean():.1f} % | {100 * imm:.1f} % | "
              f"{(~ok).sum()} |")
    return rows


def _track_windows(paths: list[Path], window: int, horizon: int) -> TrajectoryBatch:
    """Windows of tracked positions from the service's ``track.csv`` files, with true futures.

    ``est_*`` are what the service feeds the predictor; the fix covariance is taken isotropic
    from ``crlb_rmse_m`` (the only covariance ``track.csv`` keeps); the mode is unknown (-1).
    """
    import csv

    fixes, cov, truth, future, dt = [], [], [], [], []
    for path in paths:
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
        get = np.array([[float(r[c] or "nan") for c in ("t_s", "est_x_m", "est_y_m", "true_x_m",
                                                            "true_y_m", "crlb_rmse_m")]
                        for r in rows])
        tick = np.median(np.diff(get[:, 0]))
        for i in range(len(get) - window - horizon + 1):
            g = get[i: i + window + horizon]
            if not (np.all(np.isfinite(g)) and np.allclose(np.diff(g[:, 0]), tick)):
                continue
            fixes.append(g[:window, 1:3])
            truth.append(g[:window, 3:5])
            future.append(g[window:, 3:5])
            cov.append((g[:window, 5] ** 2 / 2.0)[:, None, None] * np.eye(2))
            dt.append(tick)
    n = len(fixes)
    if n == 0:
        raise SystemExit("no complete windows in the track files")
    return TrajectoryBatch(np.array(fixes), np.array(cov), np.array(truth), np.array(future),
                           np.array(dt), np.full(n, -1), np.zeros(n, dtype=bool))


def _tracks(paths: list[Path], methods: dict, args, rng) -> dict:
    """RMSE and coverage of each method on windows cut from service runs (``--tracks``)."""
    h = min(args.horizon, 3)
    data = _track_windows(paths, 6, h)
    ratio = noise_to_step(data)
    err = np.linalg.norm(data.fixes_m - data.truth_m, axis=-1)
    step = np.linalg.norm(np.diff(data.truth_m, axis=1), axis=-1).mean(1)
    real = err.mean(1) / np.sqrt(2.0) / step
    q = np.quantile(real, [0.1, 0.5, 0.9])
    print(f"\n### windows from {len(paths)} service runs ({len(data)} windows, H = {h})\n")
    print(f"tracked-position error per axis / step: 10/50/90 % = {q[0]:.2f} / {q[1]:.2f} / "
          f"{q[2]:.2f}; CRLB per axis / step median {np.median(ratio):.2f}\n")
    print("| method | RMSE m: " + " | ".join(f"h={i + 1}" for i in range(h)) + " | coverage |")
    print("|---|" + "---|" * h + "---|")
    out: dict = {"files": [str(p) for p in paths], "windows": len(data),
                 "error_to_step_q10_50_90": q.tolist()}
    for name, pred in methods.items():
        sc = evaluate_predictor(name, pred, data, h, args.k, rng, with_modes=False)
        out[name] = {"rmse_m": sc.rmse_m.tolist(), "coverage90": sc.coverage90.tolist()}
        print(f"| {name} | " + " | ".join(f"{v:.1f}" for v in sc.rmse_m)
              + f" | {sc.coverage90.mean():.3f} |")
    return out


def _ca_detectability(data: TrajectoryBatch, scores: dict) -> list[dict]:
    """CNN accuracy on CA windows (no switch) by the signal-to-noise ratio of the speed change.

    SNR = the part of the along-track quadratic term ``0.5 · r · k²`` (r = speed change per tick
    over the step, k = 0..W-1) that no straight line explains, over the fix noise per axis, both
    in steps: ``0.5 · r · ‖k² − fit‖ / (noise / step)``.
    """
    w = data.fixes_m.shape[1]
    k = np.arange(w, dtype=float)
    basis = np.stack([np.ones(w), k], 1)
    resid = float(np.linalg.norm(k**2 - basis @ np.linalg.lstsq(basis, k**2, rcond=None)[0]))
    step = np.linalg.norm(np.diff(data.truth_m, axis=1), axis=-1)
    rate = np.abs(step[:, -1] - step[:, 0]) / (w - 2) / step[:, 0]
    snr = 0.5 * rate * resid / noise_to_step(data)
    ok = scores["CNN+RNN (nn)"].decisions == data.mode
    ca = (data.mode == 1) & ~data.switched
    rows = []
    print("\n#### CA windows (no switch) by SNR of the speed change: CNN accuracy\n")
    print("| SNR | CA windows | CNN |")
    print("|---|---|---|")
    for lo, hi in ((0, 1), (1, 2), (2, 3), (3, 5), (5, np.inf)):
        sel = ca & (snr >= lo) & (snr < hi)
        acc = float(np.mean(ok[sel])) if sel.any() else float("nan")
        rows.append({"lo": lo, "hi": hi, "windows": int(sel.sum()), "cnn": acc})
        print(f"| {lo}–{hi} | {sel.sum()} | {100 * acc:.1f} % |")
    return rows


class _NoiseAwareCnn(torch.nn.Module):
    """The shipped CNN's shape with ``extra`` more input channels per fix (ablation only)."""

    def __init__(self, window: int, extra: int, c: int = 32):
        super().__init__()
        conv = torch.nn.Conv1d
        self.conv = torch.nn.Sequential(
            conv(4 + extra, c, 3, padding=1), torch.nn.ReLU(), conv(c, c, 3, padding=1),
            torch.nn.ReLU(), conv(c, c, 3, padding=1), torch.nn.ReLU())
        self.head = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(c * window, 64),
                                        torch.nn.ReLU(), torch.nn.Linear(64, 3))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.conv(x.transpose(1, 2)))


def _ablation_feats(d: TrajectoryBatch, noise: bool, drop: np.ndarray | None) -> torch.Tensor:
    u, _, _, scale = normalise_windows(d.fixes_m)
    f = window_features(u)
    if not noise:
        return f
    sd = np.sqrt(np.maximum(np.trace(d.cov_m2, axis1=-2, axis2=-1) / 2.0, 1e-6))
    ch, has = np.log(sd / scale[:, None]), np.ones(sd.shape)
    if drop is not None:
        ch, has = np.where(drop[:, None], 0.0, ch), np.where(drop[:, None], 0.0, has)
    extra = torch.from_numpy(np.stack([ch, has], -1).astype(np.float32))
    return torch.cat([f, extra], -1)


def _ablation(args) -> dict:
    """Mode accuracy of a noise-aware CNN vs the same CNN without the noise channels."""
    from gcs_loc.prediction.training import SIZES, _draw

    rng = np.random.default_rng(args.seed + 2)
    size = replace(SIZES["default"][0], mission_frac=0.3)  # W = 6, 30 % mission noise
    train = _draw(100_000, rng, size)
    sets = {"realistic": generate_windows(args.windows, rng, horizon=1),
            "mission": generate_windows(args.windows, rng, horizon=1, noise="mission")}
    lab = torch.from_numpy(train.mode)
    drop = rng.random(len(train)) < 0.3
    out: dict = {}
    print("\n### ablation: mode CNN told the fix noise or not (100 000 windows, 4 epochs)\n")
    print("| CNN input | realistic | mission | realistic, no cov given | mission, no cov given |")
    print("|---|---|---|---|---|")
    for noise in (False, True):
        with torch.random.fork_rng():
            torch.manual_seed(args.seed)
            net = _NoiseAwareCnn(6, 2 if noise else 0)
        x = _ablation_feats(train, noise, drop)
        opt = torch.optim.Adam(net.parameters(), 3e-3)
        nb = (len(train) + 255) // 256
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, 4 * nb)
        for _ in range(4):
            perm = torch.from_numpy(rng.permutation(len(train)))
            for i in range(nb):
                idx = perm[i * 256: (i + 1) * 256]
                loss = torch.nn.functional.cross_entropy(net(x[idx]), lab[idx])
                opt.zero_grad()
                loss.backward()
                opt.step()
                sched.step()
        row = {}
        with torch.inference_mode():
            for name, d in sets.items():
                row[name] = float(np.mean(net(_ablation_feats(d, noise, None)).argmax(-1).numpy()
                                          == d.mode))
                if noise:
                    none = np.ones(len(d), dtype=bool)
                    row[name + "_no_cov"] = float(np.mean(
                        net(_ablation_feats(d, True, none)).argmax(-1).numpy() == d.mode))
        key = "fixes + noise channels" if noise else "fixes only (shipped input)"
        out[key] = row
        cells = [row.get(k) for k in ("realistic", "mission", "realistic_no_cov", "mission_no_cov")]
        print(f"| {key} | " + " | ".join("—" if c is None else f"{100 * c:.1f} %" for c in cells)
              + " |")
    out["gru"] = _gru_ablation(train, drop, sets, args, rng)
    return out


def _gru_ablation(train: TrajectoryBatch, drop: np.ndarray, sets: dict, args, rng) -> dict:
    """The same for one mode-blind GRU (the single RNN's shape): NLL, RMSE, coverage at H = 5."""
    from gcs_loc.prediction.networks import decode_horizon, gaussian_nll

    h = 5

    class Gru(torch.nn.Module):
        def __init__(self, extra: int):
            super().__init__()
            self.gru = torch.nn.GRU(4 + extra, 64, batch_first=True)
            self.head = torch.nn.Sequential(torch.nn.Linear(64, 64), torch.nn.ReLU(),
                                            torch.nn.Linear(64, h * 5))

        def forward(self, f: torch.Tensor):
            o, _ = self.gru(f)
            return decode_horizon(self.head(o[:, -1]).view(-1, h, 5), f)

    def target(d: TrajectoryBatch) -> tuple[torch.Tensor, np.ndarray]:
        _, origin, rot, scale = normalise_windows(d.fixes_m)
        fut = np.einsum("bji,bhj->bhi", rot, d.future_m[:, :h] - origin[:, None])
        return torch.from_numpy((fut / scale[:, None, None]).astype(np.float32)), scale

    y, _ = target(train)
    out: dict = {}
    print("\n| GRU input | set | NLL | RMSE m h=1 / h=5 | 90 % coverage |")
    print("|---|---|---|---|---|")
    for noise in (False, True):
        with torch.random.fork_rng():
            torch.manual_seed(args.seed)
            net = Gru(2 if noise else 0)
        x = _ablation_feats(train, noise, drop)
        opt = torch.optim.Adam(net.parameters(), 3e-3)
        nb = (len(train) + 255) // 256
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, 4 * nb)
        for _ in range(4):
            perm = torch.from_numpy(rng.permutation(len(train)))
            for i in range(nb):
                idx = perm[i * 256: (i + 1) * 256]
                mu, ch = net(x[idx])
                loss = gaussian_nll(mu, ch, y[idx])
                opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(net.parameters(), 5.0)
                opt.step()
                sched.step()
        key = "fixes + noise channels" if noise else "fixes only (shipped input)"
        out[key] = {}
        with torch.inference_mode():
            for name, d in sets.items():
                if d.future_m.shape[1] < h:
                    d = generate_windows(len(d), rng, horizon=h,
                                         noise="mission" if name == "mission" else "default")
                    sets[name] = d
                yy, scale = target(d)
                mu, ch = net(_ablation_feats(d, noise, None))
                nll = float(gaussian_nll(mu, ch, yy))
                rmse = np.sqrt(np.mean(np.sum(((mu - yy).numpy() * scale[:, None, None]) ** 2,
                                              -1), 0))
                z = torch.from_numpy(rng.standard_normal((len(d), h, args.k, 2)).astype(np.float32))
                samp = (mu[:, :, None] + torch.einsum("bhij,bhkj->bhki", ch, z)).numpy()
                cov = float(ellipse_coverage(samp, yy.numpy()).mean())
                out[key][name] = {"nll": nll, "rmse_m": rmse.tolist(), "coverage90": cov}
                print(f"| {key} | {name} | {nll:.3f} | {rmse[0]:.1f} / {rmse[-1]:.1f} | "
                      f"{cov:.3f} |")
    return out


class _WithoutCov(MotionPredictor):
    """A predictor given no fix covariance (the row "no covariance given")."""

    def __init__(self, inner: MotionPredictor):
        self.inner = inner
        self.method = inner.method

    def predict_batch(self, fixes_m, dt_s, horizon, cov_m2=None):
        return self.inner.predict_batch(fixes_m, dt_s, horizon, None)

    def modes_batch(self, fixes_m, dt_s, cov_m2=None):
        return self.inner.modes_batch(fixes_m, dt_s, None)


def _latency_ms(pred, fixes, cov, k: int, repeats: int) -> float:
    rng = np.random.default_rng(0)
    times = time_repeats(lambda: pred.predict_samples(fixes, 60.0, 5, k, rng, cov_m2=cov), repeats)
    return 1e3 * float(np.median(times))


def _score_set(set_name: str, data: TrajectoryBatch, methods: dict, args, rng) -> tuple:
    """Evaluate every method on one set; print its table; return (json rows, scores)."""
    scores = {
        name: evaluate_predictor(name, p, data, args.horizon, args.k, rng)
        for name, p in methods.items()
    }
    rows = {
        name: {
            "mode_accuracy": s.mode_accuracy,
            "confusion": None if s.confusion is None else s.confusion.tolist(),
            "rmse_m": s.rmse_m.tolist(),
            "coverage90": s.coverage90.tolist(),
        }
        for name, s in scores.items()
    }
    w = data.fixes_m.shape[1]
    hs = " | ".join(f"h={h + 1}" for h in range(args.horizon))
    print(f"\n### {set_name} ({len(data)} held-out windows of {w} fixes)\n")
    print("| method | mode acc. | RMSE m: " + hs + " | 90 % ellipse coverage (mean) |")
    print("|---|---|" + "---|" * args.horizon + "---|")
    for name, s in scores.items():
        acc = "—" if s.mode_accuracy is None else f"{100 * s.mode_accuracy:.1f} %"
        rm = " | ".join(f"{v:.1f}" for v in s.rmse_m)
        print(f"| {name} | {acc} | {rm} | {s.coverage90.mean():.3f} |")
    return rows, scores


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=3600)
    ap.add_argument("--horizon", type=int, default=5)
    ap.add_argument("--k", type=int, default=64)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--tracks", type=Path, nargs="*", default=[],
                    help="track.csv files of service runs to cut real windows from")
    ap.add_argument("--ablation", action="store_true",
                    help="also train the noise-channel ablation CNNs (about a minute)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)

    weights = args.weights or default_weights_path()
    nn = NnPredictor.from_file(weights)
    methods = {
        "CNN+RNN (nn)": nn,
        "single RNN": NnPredictor.from_file(weights, single=True),
        "IMM": ImmPredictor(),
        "CV Kalman": CvKalmanPredictor(),
    }
    if nn.member_for(nn.net_window).cov_cnn is not None:  # its covariance-blind CNN decides
        methods = {"CNN+RNN (nn)": nn, "CNN+RNN, no covariance given": _WithoutCov(nn),
                   **{k: v for k, v in methods.items() if k != "CNN+RNN (nn)"}}
    rng = np.random.default_rng(args.seed)
    sets = {
        "realistic": generate_windows(args.windows, rng, horizon=args.horizon),
        "paper": _paper_set(args.windows, rng, args.horizon),
        # own stream, so the other sets' numbers are those of earlier runs
        "mission": generate_windows(args.windows, np.random.default_rng(args.seed + 1),
                                    horizon=args.horizon, noise="mission"),
    }
    bands = {"realistic": [0.0, 0.05, 0.1, 0.2, 0.4, np.inf],
             "mission": [MISSION_RATIO_RANGE[0], 1.0, 2.0, MISSION_RATIO_RANGE[1]]}
    result: dict = {"windows": args.windows, "k": args.k, "horizon": args.horizon,
                    "seed": args.seed, "weights": str(weights),
                    "weights_windows": list(nn.windows), "sets": {}}
    for set_name, data in sets.items():
        result["sets"][set_name], scores = _score_set(set_name, data, methods, args, rng)
        if set_name in bands:
            key = "accuracy_by_noise" + ("" if set_name == "realistic" else f"_{set_name}")
            result[key] = _by_noise(data, scores, bands[set_name])
        if set_name == "realistic":
            result["ca_by_snr"] = _ca_detectability(data, scores)
            result["accuracy_by_switch"] = _by_switch(data, scores)
    long_w = max(nn.windows)
    if long_w > nn.net_window:
        short = NnPredictor(WindowBundles([nn.member_for(nn.net_window)]))
        long_member = nn.member_for(long_w)
        methods_long = {"CNN+RNN (nn)": nn}
        if long_member.cov_cnn is not None:  # the covariance-blind CNN of the same member
            methods_long["CNN+RNN, no covariance given"] = _WithoutCov(nn)
        methods_long[f"CNN+RNN, {short.net_window}-fix member"] = short
        methods_long.update({k: v for k, v in methods.items()
                             if k not in ("CNN+RNN (nn)", "CNN+RNN, no covariance given")})
        if len(long_member.cnns) > 1:  # the ensemble's first CNN alone, same GRUs and spread
            first = copy.copy(long_member)
            first.cnn = long_member.cnns[0]
            methods_long = {
                "CNN+RNN (nn)": nn,
                f"CNN+RNN, first of the {len(long_member.cnns)} CNNs only": NnPredictor(
                    WindowBundles([nn.member_for(nn.net_window), first])),
                **{k: v for k, v in methods_long.items() if k != "CNN+RNN (nn)"}}
        long_sets = {
            f"realistic_w{long_w}": generate_windows(
                args.windows, np.random.default_rng(args.seed), window=long_w,
                horizon=args.horizon),
            f"mission_w{long_w}": generate_windows(
                args.windows, np.random.default_rng(args.seed + 1), window=long_w,
                horizon=args.horizon, noise="mission"),
        }
        for set_name, data in long_sets.items():
            result["sets"][set_name], scores = _score_set(set_name, data, methods_long, args,
                                                          rng)
            edges = bands["mission" if set_name.startswith("mission") else "realistic"]
            result["accuracy_by_noise_" + set_name] = _by_noise(data, scores, edges)
            if set_name.startswith("realistic"):
                result["accuracy_by_switch_" + set_name] = _by_switch(data, scores)
    lat = {}
    for w in sorted({nn.net_window, long_w}):
        data = sets["realistic"] if w == nn.net_window else long_sets[f"realistic_w{long_w}"]
        fixes, cov = data.fixes_m[0], data.cov_m2[0]
        for name, p in methods.items():
            lat[f"{name}, W={w}"] = _latency_ms(p, fixes, cov, args.k, args.repeats)
    base = lat[f"CV Kalman, W={nn.net_window}"]
    print(f"\n### predict_samples latency, K = {args.k}, H = 5 (median of {args.repeats})\n")
    print("| method | ms per call | × CV (W = 6) |")
    print("|---|---|---|")
    for name, v in lat.items():
        print(f"| {name} | {v:.3f} | {v / base:.2f} |")
    result["latency_ms"] = lat
    if args.tracks:
        result["service_tracks"] = _tracks(args.tracks, methods, args, rng)
    if args.ablation:
        result["ablation_noise_channel"] = _ablation(args)
    path = write_result("prediction", result)
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
