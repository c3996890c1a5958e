"""Replay check: the simulated channel's statistics beside two measured RSS data sets.

Data (read from the data folder, ``--data``; both are public measurements with the transmitters'
true positions):

* POWDER FRS (University of Utah POWDER testbed; M. H. Rafi's packaging, MIT licence): 462.7 MHz
  handheld transmitters, 13 stationary recordings, 10–25 receivers over ~2 km of campus, some on
  moving buses. RSS in dB relative to each device (uncalibrated).
* BLE calib2021 (M. Kolakowski, Sensors 21, 6270, 2021; CC BY 4.0): 2.4 GHz BLE, a robot's
  tag moving through a furnished flat, six fixed nodes.

For each set the same statistics are computed on the measurements and on a replay of the
simulated channel at the very same positions (``sitl_sim.channel`` with the ``realistic`` preset
on the log-distance model of the missions, its mean fitted to the recording): a log-distance
fit ``a − 10 γ log10 d`` per recording (or node); the residual σ; for fixed receivers the
temporal σ (within a receiver over time), the spatial σ of the per-receiver time means and the σ
of each receiver's mean across recordings (its offset, plus its site); and the residuals'
correlation against the distance between the two positions, binned, with an exponential
``A exp(−r / d_c) + B`` fitted to it.

Writes ``docs/channel.md`` (the table) and ``docs/img/channel-replay.png`` (the correlation
curves). Run: ``.venv/bin/python benchmarks/replay_channel.py`` (about 10 s).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl_sim.channel import (  # noqa: E402
    AntennaPattern,
    ChannelConfig,
    Receiver,
    ShadowingField,
    body_frame_angles,
)

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "real-rss"
EARTH_R_M = 6_371_008.8
# the missions' RSS noise (missions/paper.yaml): sigma = 0.13 sqrt(d) dB, independent per sample
SIGMA0_DB, ALPHA = 0.13, 1.0
FIXED_BINS_M = (0.0, 300.0, 600.0, 900.0, 1300.0, 2500.0)
PATH_BINS_M = (0.0, 25.0, 50.0, 100.0, 200.0, 400.0, 800.0)
BLE_BINS_M = (0.0, 0.25, 0.5, 1.0, 2.0, 4.0)
# POWDER's receivers pile up at a noise floor near -99 dB (relative): readings within 2 dB of it
# are noise, not path loss, and are left out of every statistic (the replay drops them as the
# channel's sensitivity floor does); so are readings of -inf (nothing received) and receivers
# without a position (a bus at lat/lon 0)
POWDER_FLOOR_DB = -97.0
POWDER_MAX_RANGE_M = 5000.0


@dataclass
class Recording:
    """RSS samples of one transmitter: receiver id, position (m, transmitter at 0), time index."""

    name: str
    rx: NDArray            # (N,) int receiver ids
    xy_m: NDArray          # (N, 2)
    t: NDArray             # (N,) int snapshot index
    rss_db: NDArray        # (N,)
    moving: NDArray        # (N,) bool: the receiver moves (a bus, the robot)


# -- loading -------------------------------------------------------------------------------------
def load_powder(folder: Path) -> tuple[list[Recording], list[str]]:
    """The stationary recordings; receiver ids index the returned names."""
    names: dict[str, int] = {}
    recs = []
    for f in sorted((folder / "stationary").glob("stationary*.json"),
                    key=lambda p: int(p.stem.removeprefix("stationary"))):
        d = json.loads(f.read_text())
        rows = []
        for k, stamp in enumerate(sorted(d)):
            snap = d[stamp]
            lat0, lon0 = snap["tx_coords"][0]
            c = math.cos(math.radians(lat0))
            for rss, lat, lon, rname in snap["rx_data"]:
                i = names.setdefault(rname, len(names))
                x = EARTH_R_M * c * math.radians(lon - lon0)
                y = EARTH_R_M * math.radians(lat - lat0)
                rows.append((i, x, y, k, rss, rname.startswith("bus")))
        a = np.array(rows, dtype=np.float64)
        keep = (np.isfinite(a[:, 4]) & (a[:, 4] >= POWDER_FLOOR_DB)
                & (np.hypot(a[:, 1], a[:, 2]) < POWDER_MAX_RANGE_M))
        a = a[keep]
        recs.append(Recording(f.stem, a[:, 0].astype(int), a[:, 1:3], a[:, 3].astype(int),
                              a[:, 4], a[:, 5].astype(bool)))
    return recs, list(names)


def load_ble(folder: Path) -> list[Recording]:
    """One recording per fixed node (by reciprocity the node is the 'emitter', the robot receives)."""
    with open(folder / "anchors.csv", newline="") as fh:
        anchors = {int(r["id"]): (float(r["x"]), float(r["y"])) for r in csv.DictReader(fh)}
    with open(folder / "calibration_df.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    xy = np.array([(float(r["x"]), float(r["y"])) for r in rows])
    recs = []
    for node, (ax, ay) in sorted(anchors.items()):
        v = np.array([float(r[f"rssi_{node}"]) if r[f"rssi_{node}"] not in ("", "nan") else np.nan
                      for r in rows])
        ok = np.isfinite(v)
        n = int(ok.sum())
        recs.append(Recording(f"node {node}", np.zeros(n, dtype=int), xy[ok] - [ax, ay],
                              np.nonzero(ok)[0], v[ok], np.ones(n, dtype=bool)))
    return recs


# -- statistics (the same for measured and simulated) --------------------------------------------
def fit_log_distance(rec: Recording, d_min_m: float) -> tuple[float, float, NDArray]:
    """Least-squares ``a − 10 γ log10 d``; returns (a, γ, residuals)."""
    d = np.maximum(np.hypot(rec.xy_m[:, 0], rec.xy_m[:, 1]), d_min_m)
    x = np.column_stack([np.ones_like(d), -10.0 * np.log10(d)])
    coef, *_ = np.linalg.lstsq(x, rec.rss_db, rcond=None)
    return float(coef[0]), float(coef[1]), rec.rss_db - x @ coef


def _pair_corr(xy: NDArray, r: NDArray, groups: NDArray, bins: tuple[float, ...],
               rng: np.random.Generator, max_n: int = 1500) -> tuple[NDArray, NDArray]:
    """Residual correlation of pairs within the same group, binned by separation."""
    num, den_a, den_b, cnt = (np.zeros(len(bins) - 1) for _ in range(4))
    for g in np.unique(groups):
        idx = np.nonzero(groups == g)[0]
        if len(idx) > max_n:
            idx = rng.choice(idx, max_n, replace=False)
        if len(idx) < 2:
            continue
        i, j = np.triu_indices(len(idx), 1)
        a, b = idx[i], idx[j]
        sep = np.hypot(*(xy[a] - xy[b]).T)
        k = np.digitize(sep, bins) - 1
        ok = (k >= 0) & (k < len(bins) - 1)
        np.add.at(num, k[ok], r[a[ok]] * r[b[ok]])
        np.add.at(den_a, k[ok], r[a[ok]] ** 2)
        np.add.at(den_b, k[ok], r[b[ok]] ** 2)
        np.add.at(cnt, k[ok], 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return num / np.sqrt(den_a * den_b), cnt


def fit_decorrelation(bins: tuple[float, ...], corr: NDArray, cnt: NDArray) -> float:
    """d_c (m) of ``A exp(−r/d_c) + B`` fitted to the binned correlation (bin centres)."""
    from scipy.optimize import curve_fit

    c = 0.5 * (np.array(bins[:-1]) + np.array(bins[1:]))
    ok = np.isfinite(corr) & (cnt >= 20)
    if ok.sum() < 3:
        return math.nan
    try:
        p, _ = curve_fit(lambda r, a, dc, b: a * np.exp(-r / dc) + b, c[ok], corr[ok],
                         p0=(corr[ok][0], c[ok][len(c[ok]) // 2], 0.0),
                         bounds=([0, bins[1] / 20, -0.5], [1.5, 20 * bins[-1], 0.5]),
                         sigma=1.0 / np.sqrt(cnt[ok]))
    except RuntimeError:
        return math.nan
    return float(p[1])


def powder_stats(recs: list[Recording], rng: np.random.Generator) -> dict:
    """The table's statistics and the correlation curves of a set of POWDER-shaped records.

    Each receiver's offset is estimated as the mean of its per-recording mean residuals (it is
    the same device in every recording; for one seen in a single recording this also takes its
    site's shadowing); the ``corrected`` figures are about the residuals less that offset.
    """
    fits = [fit_log_distance(rec, 10.0) for rec in recs]
    means: dict[int, list[float]] = {}
    for rec, (_, _, res) in zip(recs, fits, strict=True):
        for i in np.unique(rec.rx):
            means.setdefault(int(i), []).append(float(res[rec.rx == i].mean()))
    n_rx = max(means) + 1
    offset = np.zeros(n_rx)
    for i, v in means.items():
        offset[i] = np.mean(v)
    multi = [np.mean(v) for v in means.values() if len(v) >= 3]
    res_all, cor_all, temporal, spatial = [], [], [], []
    fxy, fr, fg, pxy, pr, pg = [], [], [], [], [], []
    for n, (rec, (_, _, res)) in enumerate(zip(recs, fits, strict=True)):
        cor = res - offset[rec.rx]
        res_all.append(res)
        cor_all.append(cor)
        for i in np.unique(rec.rx[~rec.moving]):
            k = (rec.rx == i) & ~rec.moving
            if k.sum() >= 5:
                temporal.append(res[k].var(ddof=1))
                spatial.append(cor[k].mean())
                fxy.append(rec.xy_m[k][0])
                fr.append(cor[k].mean())
                fg.append(n)
        mv = rec.moving
        if mv.any():
            pxy.append(rec.xy_m[mv])
            pr.append(cor[mv])
            pg.append(rec.rx[mv] + 1000 * n)
    res_all, cor_all = np.concatenate(res_all), np.concatenate(cor_all)
    fixed_c, fixed_n = _pair_corr(np.array(fxy), np.array(fr), np.array(fg), FIXED_BINS_M, rng)
    path_c, path_n = _pair_corr(np.concatenate(pxy), np.concatenate(pr), np.concatenate(pg),
                                PATH_BINS_M, rng)
    return {"gamma_median": float(np.median([f[1] for f in fits])),
            "sigma_db": float(res_all.std()), "corrected_sigma_db": float(cor_all.std()),
            "temporal_sigma_db": float(np.sqrt(np.mean(temporal))),
            "spatial_sigma_db": float(np.std(spatial)), "offset_sigma_db": float(np.std(multi)),
            "fixed_corr": fixed_c, "fixed_n": fixed_n, "path_corr": path_c, "path_n": path_n,
            "path_dc_m": fit_decorrelation(PATH_BINS_M, path_c, path_n)}


def ble_stats(recs: list[Recording], rng: np.random.Generator) -> dict:
    res, xy, g, gam = [], [], [], []
    for n, rec in enumerate(recs):
        _, gamma, r = fit_log_distance(rec, 0.3)
        gam.append(gamma)
        res.append(r)
        xy.append(rec.xy_m)
        g.append(np.full(len(r), n))
    r = np.concatenate(res)
    c, cnt = _pair_corr(np.concatenate(xy), r, np.concatenate(g), BLE_BINS_M, rng)
    return {"gamma_median": float(np.median(gam)), "sigma_db": float(r.std()), "corr": c,
            "n": cnt, "dc_m": fit_decorrelation(BLE_BINS_M, c, cnt)}


# -- the simulated replay ------------------------------------------------------------------------
def simulate_like(recs: list[Recording], cfg: ChannelConfig, n_rx: int, d_min_m: float,
                  seed: int) -> list[Recording]:
    """The same positions and times, RSS drawn by the channel over each recording's fit.

    Per recording a fresh shadowing field (another transmitter site); one receiver offset per
    receiver for all recordings (the same devices); each fixed receiver a random heading (the
    dipole at the transmitter's height sees it broadside, the airframe loss depends on it).
    """
    ss = np.random.SeedSequence(seed)
    s_rx, s_noise, s_field = ss.spawn(3)
    rx = Receiver(cfg.receiver, n_rx, np.random.Generator(np.random.PCG64(s_rx)))
    noise = np.random.Generator(np.random.PCG64(s_noise))
    ant = AntennaPattern(cfg.antenna)
    yaw = noise.uniform(-np.pi, np.pi, n_rx)
    out = []
    for rec, fs in zip(recs, s_field.spawn(len(recs)), strict=True):
        a, gamma, _ = fit_log_distance(rec, d_min_m)
        field = ShadowingField(cfg.shadowing, np.random.Generator(np.random.PCG64(fs)))
        d = np.maximum(np.hypot(rec.xy_m[:, 0], rec.xy_m[:, 1]), d_min_m)
        p = a - 10.0 * gamma * np.log10(d) + SIGMA0_DB * d ** (ALPHA / 2) * noise.standard_normal(len(d))
        p += field.at(rec.xy_m)
        los = np.column_stack([-rec.xy_m, np.zeros(len(d))])
        z = np.zeros(len(d))
        p += ant.gain_db(body_frame_angles(los, z, z, yaw[rec.rx]))
        x = p + rx.offset_db[rec.rx]
        q = cfg.receiver.quantisation_db
        x = np.floor(x / q + 0.5) * q if q > 0 else x
        k = x >= POWDER_FLOOR_DB          # the floor, in the recording's own (relative) dB
        out.append(Recording(rec.name, rec.rx[k], rec.xy_m[k], rec.t[k], x[k], rec.moving[k]))
    return out


# -- outputs ---------------------------------------------------------------------------------------
def _fmt(v: float, nd: int = 1) -> str:
    return "–" if not np.isfinite(v) else f"{v:.{nd}f}"


def write_outputs(real: dict, sims: list[dict], ble: dict, cfg: ChannelConfig,
                  sweep: list[tuple[float, float, dict]], out_md: Path, out_png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def sim_mean(k: str) -> float:
        return float(np.nanmean([s[k] for s in sims]))

    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for ax, key, nkey, bins, title in (
            (axes[0], "path_corr", "path_n", PATH_BINS_M, "POWDER: along a bus's path"),
            (axes[1], "fixed_corr", "fixed_n", FIXED_BINS_M, "POWDER: between fixed receivers")):
        c = 0.5 * (np.array(bins[:-1]) + np.array(bins[1:]))
        ok = real[nkey] >= 20
        ax.plot(c[ok], real[key][ok], "o-", color="k", label="measured")
        sc = np.array([s[key] for s in sims])
        ax.fill_between(c, np.nanpercentile(sc, 5, axis=0), np.nanpercentile(sc, 95, axis=0),
                        color="tab:blue", alpha=0.25, label="simulated, 5–95 % of replays")
        ax.plot(c, np.nanmedian(sc, axis=0), "s--", color="tab:blue", label="simulated, median")
        ax.axhline(0.0, color="0.7", lw=0.8)
        ax.set_xlabel("separation (m)")
        ax.set_ylabel("residual correlation")
        ax.set_title(title)
        ax.legend(fontsize=8)
    c = 0.5 * (np.array(BLE_BINS_M[:-1]) + np.array(BLE_BINS_M[1:]))
    axes[2].plot(c, ble["corr"], "o-", color="k", label="measured")
    axes[2].set_title("BLE indoor: along the robot's path")
    axes[2].set_xlabel("separation (m)")
    axes[2].axhline(0.0, color="0.7", lw=0.8)
    axes[2].legend(fontsize=8)
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)

    sh, rc = cfg.shadowing, cfg.receiver
    lines = [
        "# The simulated RF channel against measured RSS",
        "",
        "Written by `benchmarks/replay_channel.py` (rerun it to refresh; the model is",
        "`sitl_sim/channel.py`, its mission keys are in docs/contracts.md §6.5). Two public",
        "measured data sets with the transmitters' true positions: POWDER FRS (462.7 MHz handheld",
        "transmitters, 13 stationary recordings, 10–25 receivers over ~2 km of the University of",
        "Utah campus, two of them on buses; uncalibrated dB) and BLE calib2021 (2.4 GHz, a robot",
        "moving through a furnished flat, six fixed nodes; Kolakowski, Sensors 21, 6270, 2021).",
        "",
        f"The simulated column replays the `realistic` preset (shadowing σ {sh.sigma_db:g} dB,",
        f"d_c {sh.decorrelation_m:g} m; dipole, {cfg.antenna.rear_loss_db:g} dB airframe loss;",
        f"offsets ±{rc.offset_db:g} dB; {rc.quantisation_db:g} dB steps) plus the missions' own",
        "noise σ = 0.13 √d dB at exactly the measured positions, over each recording's own",
        f"log-distance fit: {len(sims)} replays with different seeds, the mean of each figure.",
        "The same code computes both columns.",
        "",
        "| POWDER FRS (outdoor, 462.7 MHz) | measured | simulated (realistic) |",
        "|---|---:|---:|",
        f"| path-loss exponent γ, median of the per-recording fits | {_fmt(real['gamma_median'], 2)} | {_fmt(sim_mean('gamma_median'), 2)} |",
        f"| residual σ about the fit (dB) | {_fmt(real['sigma_db'])} | {_fmt(sim_mean('sigma_db'))} |",
        f"| residual σ less each receiver's offset (dB) | {_fmt(real['corrected_sigma_db'])} | {_fmt(sim_mean('corrected_sigma_db'))} |",
        f"| temporal σ of a fixed receiver (dB) | {_fmt(real['temporal_sigma_db'])} | {_fmt(sim_mean('temporal_sigma_db'))} |",
        f"| spatial σ of fixed receivers' time means, less offsets (dB) | {_fmt(real['spatial_sigma_db'])} | {_fmt(sim_mean('spatial_sigma_db'))} |",
        f"| σ of a receiver's mean residual over ≥ 3 recordings (offset + site, dB) | {_fmt(real['offset_sigma_db'])} | {_fmt(sim_mean('offset_sigma_db'))} |",
        f"| fitted decorrelation distance along a bus's path (m) | {_fmt(real['path_dc_m'], 0)} | {_fmt(float(np.nanmedian([s['path_dc_m'] for s in sims])), 0)} (median) |",
        "",
        "Correlation of the residuals less each receiver's offset against separation (pairs of",
        "samples; n pairs in brackets):",
        "",
        "| along a bus's path | " + " | ".join(
            f"{a:g}–{b:g} m" for a, b in zip(PATH_BINS_M[:-1], PATH_BINS_M[1:], strict=True)) + " |",
        "|---|" + "---:|" * (len(PATH_BINS_M) - 1),
        "| measured | " + " | ".join(f"{c:.2f} ({int(n)})" for c, n in zip(
            real["path_corr"], real["path_n"], strict=True)) + " |",
        "| simulated | " + " | ".join(f"{c:.2f}" for c in np.nanmean(
            [s["path_corr"] for s in sims], axis=0)) + " |",
        "",
        "| between fixed receivers | " + " | ".join(
            f"{a:g}–{b:g} m" for a, b in zip(FIXED_BINS_M[:-1], FIXED_BINS_M[1:], strict=True)) + " |",
        "|---|" + "---:|" * (len(FIXED_BINS_M) - 1),
        "| measured | " + " | ".join(f"{c:.2f} ({int(n)})" for c, n in zip(
            real["fixed_corr"], real["fixed_n"], strict=True)) + " |",
        "| simulated | " + " | ".join(f"{c:.2f}" for c in np.nanmean(
            [s["fixed_corr"] for s in sims], axis=0)) + " |",
        "",
        "The same figures for other shadowing settings (the preset otherwise; median of the",
        "replays' fitted along-path d_c; the measured row first):",
        "",
        "| shadowing σ, d_c | residual σ less offsets (dB) | spatial σ less offsets (dB) | "
        "path corr. 0–25 / 50–100 / 100–200 m | fitted along-path d_c (m) |",
        "|---|---:|---:|---:|---:|",
        f"| measured | {_fmt(real['corrected_sigma_db'])} | {_fmt(real['spatial_sigma_db'])} | "
        + " / ".join(f"{real['path_corr'][j]:.2f}" for j in (0, 2, 3))
        + f" | {_fmt(real['path_dc_m'], 0)} |",
        *[f"| {sg:g} dB, {dc:g} m | {_fmt(st['corrected_sigma_db'])} | "
          f"{_fmt(st['spatial_sigma_db'])} | "
          + " / ".join(f"{st['path_corr'][j]:.2f}" for j in (0, 2, 3))
          + f" | {_fmt(st['path_dc_m'], 0)} |" for sg, dc, st in sweep],
        "",
        "| BLE calib2021 (indoor, 2.4 GHz) | measured |",
        "|---|---:|",
        f"| path-loss exponent γ, median over the six nodes | {_fmt(ble['gamma_median'], 2)} |",
        f"| residual σ about the fit (dB) | {_fmt(ble['sigma_db'])} |",
        f"| fitted decorrelation distance along the robot's path (m) | {_fmt(ble['dc_m'], 2)} |",
        "| residual correlation by separation | " + ", ".join(
            f"{a:g}–{b:g} m: {c:.2f}" for a, b, c in zip(
                BLE_BINS_M[:-1], BLE_BINS_M[1:], ble["corr"], strict=True)) + " |",
        "",
        "![residual correlation against separation](img/channel-replay.png)",
        "",
    ]
    out_md.write_text("\n".join(lines) + "\n" + NOTES, encoding="utf-8")


NOTES = """## Reading it, and the preset's defaults

Chosen from these figures (the measured and simulated columns of a run on 2026-12-20):

- **Shadowing σ 6 dB, decorrelation 100 m.** Once each receiver's offset is taken off, the
  outdoor residual is 6.7 dB (spatial part 5.6 dB, temporal 3.6 dB); the preset replays 6.1
  (5.0, 3.4): 6 dB sits between the 4 and 8 dB rows and nearer the measurement than either.
  The fitted along-path decorrelation distance is 84 m measured and 103 m simulated (median of
  the replays; 50 m gives 67 m, 200 m gives 154 m). It rests on the two buses only, so it is
  coarse: the measured correlation falls from 0.6 at 50–100 m to 0.1 at 100–200 m, between the
  50 m and 200 m rows, and 100 m is the round figure in between.
- **The temporal noise** the missions already draw (σ = 0.13 √d dB, independent per sample)
  replays at 3.4 dB against 3.6 dB measured, so fading is left off in the preset (at 1 Hz and a
  few m/s the coherence time at 462.7 MHz is a tenth of a second: independent samples, which
  that noise already is). `fading: {}` turns it on.
- **Receiver offsets ±3 dB** (σ 1.7 dB) are milder than POWDER's 10 dB spread of a receiver's
  mean residual: those receivers are different radios (B210 SDRs, rooftop and street-level
  sites), and the figure holds each site's own shadowing too. A swarm flies one radio model, so
  the preset keeps ±3 dB; `receiver: {offset_db: 10}` replays the measured spread.
- **1 dB quantisation** is what RSSI registers report (the BLE receivers report whole dBm);
  **the floor** is a sensitivity: POWDER's receivers pile up at a noise floor near −99 dB
  (relative), and readings within 2 dB of it were left out of the statistics above, as the
  channel drops what falls below its floor. The preset's −110 dBm is a handheld FM receiver's
  sensitivity; the paper missions stay above it.
- **The carrier**, 462.7 MHz, is the outdoor set's.
- The indoor set (metres, walls, furniture) decorrelates within 2–3 m and has its own γ: a
  second real case of the exponential shape, not used for the outdoor preset.
"""


def _median_stats(runs: list[dict]) -> dict:
    keys = ("corrected_sigma_db", "spatial_sigma_db", "path_dc_m")
    out = {k: float(np.nanmedian([r[k] for r in runs])) for k in keys}
    out["path_corr"] = np.nanmean([r["path_corr"] for r in runs], axis=0)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA, help="folder of the two data sets")
    ap.add_argument("--replays", type=int, default=20)
    ap.add_argument("--out-md", type=Path, default=ROOT / "docs" / "channel.md")
    ap.add_argument("--out-png", type=Path, default=ROOT / "docs" / "img" / "channel-replay.png")
    a = ap.parse_args(argv)
    if not (a.data / "powder-frs").is_dir():
        print(f"error: {a.data}: no powder-frs folder (give --data)", file=sys.stderr)
        return 2
    rng = np.random.Generator(np.random.PCG64(0))
    recs, names = load_powder(a.data / "powder-frs")
    real = powder_stats(recs, rng)
    cfg = ChannelConfig.from_dict({"preset": "realistic"})
    sims = [powder_stats(simulate_like(recs, cfg, len(names), 10.0, seed), rng)
            for seed in range(a.replays)]
    ble = ble_stats(load_ble(a.data / "ble-calib2021"), rng)
    sweep = []
    for sg, dc in ((6.0, 50.0), (6.0, 200.0), (6.0, 300.0), (8.0, 100.0), (4.0, 100.0)):
        c = ChannelConfig.from_dict({"preset": "realistic",
                                     "shadowing": {"sigma_db": sg, "decorrelation_m": dc}})
        runs = [powder_stats(simulate_like(recs, c, len(names), 10.0, seed), rng)
                for seed in range(max(3, a.replays // 2))]
        sweep.append((sg, dc, _median_stats(runs)))
    write_outputs(real, sims, ble, cfg, sweep, a.out_md, a.out_png)
    print(a.out_md.read_text(encoding="utf-8"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
