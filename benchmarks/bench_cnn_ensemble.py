"""Validation of one member's mode CNNs (the 12-fix member by default): each CNN alone, their
ensemble, and the covariance-reading CNN given the fixes' covariances.

``python -m benchmarks.bench_cnn_ensemble [--weights FILE] [--window 6|12]`` (default: the
shipped ``default.pt``, its 12-fix member). Validation sets only, never the evaluation
seeds 2026/2027 of ``bench_prediction``: V1 = 3,600 realistic windows of the member's length
from ``default_rng(999)``, V2 = 20,000 from ``default_rng(1999)``. Rows: every CNN of the member
alone, then (with two or more) the mean of their probabilities (what
``ModeCnnEnsemble`` computes), with the windows won / lost against the first CNN and a
one-sided McNemar (exact binomial) p; where the member has a covariance-reading CNN
(``NetConfig.cnn_cov``, the shipped file since 2026-12-15), its row "covariance CNN" scores it
given the windows' ``cov_m2``, against CNN 0 given none. This reproduces the "CNN ensembles" table of
``docs/prediction.md`` for its shipped CNN and candidate A:

    gcs-loc train --size ensemble2 --out /tmp/ens2.pt      # A = CNN 0 + CNN 1 (518 s measured
                                                           # one member after the other)
    python -m benchmarks.bench_cnn_ensemble --weights /tmp/ens2.pt

Writes ``benchmarks/results/cnn_ensemble.json`` (``cnn_ensemble_w6.json`` for ``--window 6``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import machine, write_result  # noqa: E402

SETS = (("V1", 3600, 999), ("V2", 20_000, 1999))


def main(argv: list[str] | None = None) -> int:
    import torch
    from scipy.stats import binomtest

    from gcs_loc.prediction import default_weights_path
    from gcs_loc.prediction.data import generate_windows
    from gcs_loc.prediction.networks import cov_features, normalise_windows, window_features
    from gcs_loc.prediction.store import load_weights

    ap = argparse.ArgumentParser(prog="bench_cnn_ensemble")
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--window", type=int, default=12, help="the member to validate (6 or 12)")
    args = ap.parse_args(argv)
    args.weights = args.weights or default_weights_path()
    member = load_weights(args.weights).for_fixes(args.window)
    if member is None or member.cfg.window != args.window:
        print(f"{args.weights} has no {args.window}-fix member", file=sys.stderr)
        return 2
    cnns = member.cnns
    n_out = len(cnns) + (member.cov_cnn is not None)  # log-prob arrays per set
    torch.set_num_threads(1)
    logp: dict[str, list[np.ndarray]] = {}
    labels: dict[str, np.ndarray] = {}
    for name, n, seed in SETS:
        d = generate_windows(n, np.random.default_rng(seed), window=args.window, horizon=5)
        u, _, rot, scale = normalise_windows(d.fixes_m)
        feats = window_features(u)
        with torch.inference_mode():
            logp[name] = [torch.log_softmax(c.eval()(feats), -1).double().numpy() for c in cnns]
            if member.cov_cnn is not None:
                x = torch.cat([feats, cov_features(d.cov_m2, rot, scale)], -1)
                logp[name].append(torch.log_softmax(member.cov_cnn(x), -1).double().numpy())
        labels[name] = d.mode
    logp["V1+V2"] = [np.concatenate([logp[s[0]][i] for s in SETS]) for i in range(n_out)]
    labels["V1+V2"] = np.concatenate([labels[s[0]] for s in SETS])
    rows = [(f"CNN {i} alone", [i]) for i in range(len(cnns))]
    if len(cnns) > 1:
        rows.append((f"mean of CNNs 0..{len(cnns) - 1} (probabilities)", list(range(len(cnns)))))
    if member.cov_cnn is not None:
        rows.append(("covariance CNN (given the fixes' covariances)", [len(cnns)]))
    out: dict[str, dict] = {}
    print(f"{args.window}-fix CNNs of {args.weights}\n")
    print("| CNNs | " + " | ".join(f"{k} accuracy" for k in logp) + " | won / lost vs CNN 0 "
          "(V1+V2) | McNemar p (one-sided) |")
    print("|---|" + "---|" * (len(logp) + 2))
    for label, idx in rows:
        cells, rec = [], {}
        for name, lps in logp.items():
            score = np.log(np.mean(np.exp(np.stack([lps[i] for i in idx])), axis=0))
            ok = score.argmax(1) == labels[name]
            ok0 = lps[0].argmax(1) == labels[name]
            won, lost = int(np.sum(ok & ~ok0)), int(np.sum(~ok & ok0))
            rec[name] = {"accuracy": float(ok.mean()), "right": int(ok.sum()), "won": won,
                         "lost": lost}
            cells.append(f"{100 * ok.mean():.2f} %")
        w, lo = rec["V1+V2"]["won"], rec["V1+V2"]["lost"]
        p = binomtest(w, w + lo, 0.5, alternative="greater").pvalue if w + lo else 1.0
        rec["mcnemar_p"] = float(p)
        out[label] = rec
        print(f"| {label} | " + " | ".join(cells) + f" | {w} / {lo} | {p:.3g} |")
    name = "cnn_ensemble" if args.window == 12 else f"cnn_ensemble_w{args.window}"
    path = write_result(name, {"weights": str(args.weights), "window": args.window,
                               "rows": out, "machine": machine()})
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
