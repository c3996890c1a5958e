"""The channel sweep (issue 15, item 2): the estimators against ever rougher simulated RF.

Two cases, each flown in lockstep through ``sitl_sim``'s channel models
(``scenario.channel``, docs/contracts.md §6.5):

* ``paper``: ``missions/paper.yaml`` (five drones, the paper's moving emitter, 60 ticks);
* ``single``: ``missions/single-static.yaml`` (one drone, a static emitter 1.5 km away, p0, γ
  and σ unknown, 15 min).

Channel configurations (the method's last part): ``iid`` (the channel off: independent
Gaussian samples from the model the estimators invert), and ``sh{σ}-dc{d}`` for the shadowing
sd σ ∈ {3, 6, 8} dB × decorrelation distance d ∈ {20, 100, 300} m; each also with ``-rx``: a
dipole receiving antenna in the drone's body frame and per-drone receiver offsets uniform in
±3 dB. Estimators (the middle part):

* ``particle``: the particle filter told the channel's statistics (its shadowing-aware
  tempering, ``estimator.shadowing_sd_db`` / ``shadowing_decorrelation_m``, and a 3 dB receiver
  offset prior under ``-rx``);
* ``particle-iid``: the same filter assuming independent samples (no shadowing term): what
  the correlation-aware likelihood is worth (not run on ``iid``, where the two are one);
* ``ml-kalman``: the ML fix + Kalman baseline;
* ``particle-post``: ``particle``, with the planner on the posterior objective (the information
  gathered so far plus the plan's, every sample independent);
* ``particle-np``: ``particle``, with the planner on the new-places objective (the posterior
  objective under the filter's correlated shadowing: a place near where samples were taken is
  worth only what the shared shadowing leaves of it) — what valuing new places is worth
  (issue 15, item 3). These two, like ``particle-iid``, run only where there is shadowing.

A method is ``CASE/ESTIMATOR/CONFIG`` (``paper/particle/sh6-dc100-rx``); ``gcs-loc experiment
channel --methods 'single/*'`` runs a subset. Common random numbers: run i of every method
has the same seeds (emitter path, noise streams, start), so methods compare run by run.

Each run also reports where the planner took the swarm (:func:`swarm_geometry`): the drones'
mean distance to the true emitter at the end, and the median over ticks after the fifth of
their mean pairwise distance.

Besides the errors, each run reports how far its error sits above the CRLB of the tick's
flown geometry (``crlb_rmse_m``, independent samples) and above an *effective-samples* CRLB:
under shadowing with covariance σ_sh² exp(−Δ/d) between samples Δ apart, the tick's samples
tell about a common level only ``f = 1ᵀΣ⁻¹1 / Σ 1/σᵢ²`` of what as many independent samples
would (:func:`effective_sample_fraction`, over the tick's sample positions reconstructed from
the drones' tick-end positions at the mission's RSS rate), and the effective CRLB is
``crlb / sqrt(f)`` — the CRLB with f·N samples.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_loc.experiments.base import Experiment, ExperimentOptions, RunTask, repo_root
from gcs_loc.experiments.records import column, finished_runs, paired_comparison
from gcs_loc.experiments.report import ci_text, plot_bands, write_csv, write_markdown
from gcs_loc.experiments.stats import median_ci

__all__ = ["ChannelSweep", "effective_sample_fraction", "channel_configs", "swarm_geometry",
           "LOST_M"]

#: a run whose final error exceeds this (m) has lost the emitter
LOST_M = 500.0
SIGMAS_DB = (3.0, 6.0, 8.0)
DECORRELATIONS_M = (20.0, 100.0, 300.0)
OFFSET_DB = 3.0
CASES = {"paper": "paper.yaml", "single": "single-static.yaml"}
ESTIMATORS = ("particle", "particle-iid", "ml-kalman", "particle-post", "particle-np")
#: the estimators run only where there is shadowing
SHADOWING_ONLY = ("particle-iid", "particle-post", "particle-np")
#: the planner's objective of each estimator (the mission's, a-criterion, for the others)
OBJECTIVES = {"particle-post": "posterior", "particle-np": "new-places"}


def _finite_stat(fn: Any, x: NDArray[np.float64]) -> float:
    """``fn`` of the finite values of ``x``; NaN when there is none."""
    x = x[np.isfinite(x)]
    return float(fn(x)) if x.size else math.nan


def channel_configs() -> list[tuple[str, float, float, bool]]:
    """Every configuration: (name, shadowing sd dB, decorrelation m, antenna + offsets)."""
    out = [("iid", 0.0, math.nan, False), ("iid-rx", 0.0, math.nan, True)]
    for s in SIGMAS_DB:
        for d in DECORRELATIONS_M:
            for rx in (False, True):
                out.append((f"sh{s:g}-dc{d:g}" + ("-rx" if rx else ""), s, d, rx))
    return out


def _methods() -> tuple[str, ...]:
    out = []
    for case in CASES:
        for name, sd, _, _ in channel_configs():
            for est in ESTIMATORS:
                if est in SHADOWING_ONLY and sd == 0.0:
                    continue
                out.append(f"{case}/{est}/{name}")
    return tuple(out)


def _parse(method: str) -> tuple[str, str, tuple[str, float, float, bool]]:
    case, est, cfg = method.split("/")
    conf = {c[0]: c for c in channel_configs()}
    if (case not in CASES or est not in ESTIMATORS or cfg not in conf
            or (est in SHADOWING_ONLY and conf[cfg][1] == 0.0)):
        raise ValueError(f"unknown channel-sweep method {method!r}")
    return case, est, conf[cfg]


def mission_for(options: ExperimentOptions, method: str):
    """The mission of ``method``: the case's file with the configuration's channel and the
    estimator's settings (``options.mission`` is not used: the cases name their files)."""
    from gcs_loc.mission import load_mission
    from gcs_loc.mission.channel import Antenna, Channel, Receiver, Shadowing

    case, est, (_, sd, dc, rx) = _parse(method)
    mission = load_mission(repo_root() / "missions" / CASES[case])
    ch: dict[str, Any] = {}
    if sd > 0:
        ch["shadowing"] = Shadowing(sigma_db=sd, decorrelation_m=dc)
    if rx:
        ch["antenna"] = Antenna(pattern="dipole")
        ch["receiver"] = Receiver(offset_db=OFFSET_DB)
    scen = mission.scenario.model_copy(update={"channel": Channel(**ch)})
    e_upd: dict[str, Any] = {"method": "ml-kalman" if est == "ml-kalman" else "particle",
                             "receiver_offset_sd_db": OFFSET_DB if rx else 0.0,
                             "shadowing_sd_db": 0.0 if est in ("particle-iid", "ml-kalman")
                             else sd}
    if e_upd["shadowing_sd_db"] > 0:
        e_upd["shadowing_decorrelation_m"] = dc
    if est == "ml-kalman":  # the baseline knows no unknown γ or σ: the mission's values
        e_upd.update(gamma="known", sigma="known")
    upd: dict[str, Any] = {"scenario": scen,
                           "estimator": mission.estimator.model_copy(update=e_upd)}
    p = mission.planner
    p_upd: dict[str, Any] = {}
    if est in OBJECTIVES:
        p_upd["objective"] = OBJECTIVES[est]
    if options.particles is not None:
        p_upd.update(particles=int(options.particles), groups=min(p.groups,
                                                                   int(options.particles)))
    if options.iterations is not None:
        p_upd["iterations"] = int(options.iterations)
    if p_upd:
        upd["planner"] = p.model_copy(update=p_upd)
    return mission.model_copy(update=upd)


def effective_sample_fraction(pos_m: ArrayLike, sigma_db: ArrayLike, shadowing_sd_db: float,
                              decorrelation_m: float) -> float:
    """What n correlated samples tell about a common level, as a fraction of n independent ones.

    Parameters
    ----------
    pos_m : array_like, shape (n, 2)
        Where the samples were taken (m, local east/north).
    sigma_db : array_like, shape (n,)
        Each sample's measurement noise sd (dB).
    shadowing_sd_db, decorrelation_m : float
        The shadowing's sd (dB) and decorrelation distance (m): covariance
        ``σ_sh² exp(−|pᵢ − pⱼ| / d)``.

    Returns
    -------
    float
        ``f = 1ᵀ Σ⁻¹ 1 / Σᵢ σᵢ⁻²`` with ``Σ = diag(σᵢ²) + σ_sh² R``, in (0, 1]; 1 without
        shadowing. With n samples at one place it is ``1 / (1 + n σ_sh²/σ²)`` for equal σ.
    """
    p = np.asarray(pos_m, dtype=np.float64).reshape(-1, 2)
    s2 = np.asarray(sigma_db, dtype=np.float64).reshape(-1) ** 2
    if p.shape[0] == 0:
        return math.nan
    if shadowing_sd_db <= 0:
        return 1.0
    dist = np.hypot(p[:, None, 0] - p[None, :, 0], p[:, None, 1] - p[None, :, 1])
    cov = shadowing_sd_db ** 2 * np.exp(-dist / decorrelation_m) + np.diag(s2)
    from scipy.linalg import cho_factor, cho_solve

    ones = np.ones(p.shape[0])
    info = float(ones @ cho_solve(cho_factor(cov), ones))
    return info / float(np.sum(1.0 / s2))


def swarm_geometry(rec: dict[str, Any]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per tick (T,): the drones' mean distance to the true emitter (m) and their mean pairwise
    distance (m; NaN with one drone), from a lockstep record's ``uav_m`` (T, M, 2) and
    ``true_x_m`` / ``true_y_m`` (T,) — where the planner took the swarm."""
    uav = np.asarray(rec["uav_m"], dtype=np.float64)
    if uav.ndim != 3 or uav.shape[0] == 0:
        return np.zeros(0), np.zeros(0)
    truth = np.column_stack([rec["true_x_m"], rec["true_y_m"]]).astype(np.float64)
    to_truth = np.hypot(*(uav - truth[:, None]).transpose(2, 0, 1)).mean(axis=1)
    m = uav.shape[1]
    if m < 2:
        return to_truth, np.full(uav.shape[0], math.nan)
    pair = np.hypot(*(uav[:, :, None] - uav[:, None]).transpose(3, 0, 1, 2))  # (T, M, M)
    return to_truth, pair.sum(axis=(1, 2)) / (m * (m - 1))


def tick_sample_fractions(mission: Any, rec: dict[str, Any]) -> NDArray[np.float64]:
    """:func:`effective_sample_fraction` of every tick after the first (T − 1,): the samples'
    positions at the mission's RSS rate on straight lines between the drones' tick-end
    positions, their noise σ0 d^(α/2) at the slant range to the true emitter of the tick."""
    ch = mission.scenario.channel
    sd = float(ch.shadowing.sigma_db or 0.0) if ch.shadowing is not None else 0.0
    uav = np.asarray(rec["uav_m"], dtype=np.float64)  # (T, M, 2)
    t_n = uav.shape[0]
    if sd <= 0 or t_n < 2:
        return np.ones(max(t_n - 1, 0))
    dc = float(ch.shadowing.decorrelation_m or 100.0)
    n = max(2, int(round(mission.planner.tick_s * mission.sim.rss_rate_hz)))
    frac = np.linspace(0.0, 1.0, n, endpoint=False)[:, None, None]
    alt = np.array([v.altitude_m for v in mission.vehicles], dtype=np.float64)
    em = mission.emitter
    out = np.empty(t_n - 1)
    for t in range(1, t_n):
        pos = (uav[t - 1][None] + frac * (uav[t] - uav[t - 1])[None])  # (n, M, 2)
        true = np.array([rec["true_x_m"][t], rec["true_y_m"][t]], dtype=np.float64)
        d = np.sqrt(np.sum((pos - true) ** 2, axis=-1) + alt[None] ** 2)
        sig = em.sigma0_db * np.sqrt(np.maximum(d, 1.0) ** em.alpha)
        out[t - 1] = effective_sample_fraction(pos.reshape(-1, 2), sig.reshape(-1), sd, dc)
    return out


class ChannelSweep(Experiment):
    """The estimators over the channel sweep (module docstring)."""

    name = "channel"
    version = 2
    title = "Channel sweep: estimators against shadowing, antenna pattern and receiver offsets"
    methods = _methods()
    default_runs = 30
    common_random_numbers = True

    def preflight(self, options: ExperimentOptions) -> None:
        for case in CASES:
            mission_for(options, f"{case}/particle/sh6-dc100-rx")

    def run(self, task: RunTask) -> dict[str, Any]:
        from gcs_loc.experiments.lockstep import fly_or_fail

        mission = mission_for(task.options, task.method)
        rec = fly_or_fail(mission, task)
        if "failed" in rec:
            return rec
        err = np.asarray(rec["err_m"], dtype=np.float64)
        crlb = np.asarray(rec["crlb_rmse_m"], dtype=np.float64)
        f_eff = tick_sample_fractions(mission, rec)
        late = slice(5, None)  # after the fifth tick, as the ellipse cover
        e, c, f = err[1:][late], crlb[1:][late], f_eff[late]
        ok = np.isfinite(e) & np.isfinite(c) & (c > 0) & np.isfinite(f) & (f > 0)
        nees = np.asarray(rec["nees"], dtype=np.float64)[5:]
        nees = nees[~np.isnan(nees)]
        to_truth, spread = swarm_geometry(rec)
        return {
            "truth_distance_final_m": float(to_truth[-1]) if to_truth.size else math.nan,
            "spread_median_m": _finite_stat(np.median, spread[5:]),
            "method": task.method, "index": task.index,
            "rmse_m": rec["rmse_m"], "final_error_m": rec["final_error_m"],
            "cover95": float(np.mean(nees <= 5.991)) if nees.size else math.nan,
            "n_eff_fraction": float(np.median(f)) if f.size else math.nan,
            "err_over_crlb": float(np.median(e[ok] / c[ok])) if ok.any() else math.nan,
            "err_over_crlb_eff": (float(np.median(e[ok] / (c[ok] / np.sqrt(f[ok]))))
                                  if ok.any() else math.nan),
            "err_m": err.tolist(),
        }

    def aggregate(self, records: dict[str, list[dict[str, Any]]], out_dir: Path,
                  options: ExperimentOptions) -> dict[str, Any]:
        out_dir = Path(out_dir)
        rng = np.random.default_rng(20261221)
        ok = finished_runs(records)

        def col(m: str, key: str) -> NDArray[np.float64]:
            return column(ok.get(m, []), key)

        methods: dict[str, Any] = {}
        for m in self.methods:
            if not ok.get(m):
                continue
            fin = col(m, "final_error_m")
            methods[m] = {
                "n": len(ok[m]), "failed_runs": len(records.get(m, [])) - len(ok[m]),
                "rmse_median_m": median_ci(col(m, "rmse_m"), rng),
                "final_error_median_m": median_ci(fin, rng),
                # no estimate at the end (NaN) is lost too
                "lost": int(np.count_nonzero(~(fin <= LOST_M))),
                "no_estimate": int(np.count_nonzero(~np.isfinite(fin))),
                "cover95_mean": _finite_stat(np.mean, col(m, "cover95")),
                "n_eff_fraction_median": _finite_stat(np.median, col(m, "n_eff_fraction")),
                "err_over_crlb_median": _finite_stat(np.median, col(m, "err_over_crlb")),
                "err_over_crlb_eff_median": _finite_stat(np.median,
                                                         col(m, "err_over_crlb_eff")),
                "truth_distance_final_median_m": _finite_stat(
                    np.median, col(m, "truth_distance_final_m")),
                "spread_median_m": _finite_stat(np.median, col(m, "spread_median_m")),
            }

        def pair(a: str, b: str) -> dict[str, Any] | None:
            return paired_comparison(ok, a, b, "rmse_m", rng)

        paired: dict[str, Any] = {}
        rows = []
        for case in CASES:
            for cfg, *_ in channel_configs():
                key = {e: f"{case}/{e}/{cfg}" for e in ESTIMATORS}
                if not any(k in methods for k in key.values()):
                    continue
                vs_ml = pair(key["particle"], key["ml-kalman"])
                vs_iid = pair(key["particle"], key["particle-iid"])
                np_vs_a = pair(key["particle-np"], key["particle"])
                np_vs_post = pair(key["particle-np"], key["particle-post"])
                for name, p in (("particle/ml-kalman", vs_ml), ("particle/particle-iid", vs_iid),
                                ("particle-np/particle", np_vs_a),
                                ("particle-np/particle-post", np_vs_post)):
                    if p is not None:
                        paired[f"{case}/{cfg} {name} rmse_m"] = p

                def fe(m: str) -> str:
                    s = methods.get(m)
                    if s is None:
                        return "—"
                    f = s["final_error_median_m"]
                    lost = f"{s['lost']}/{s['n']} lost"
                    if s["no_estimate"]:
                        lost += f", {s['no_estimate']} without an estimate"
                    if not math.isfinite(f[0]):
                        return f"no estimate ({lost})"
                    return f"{f[0]:.0f} {ci_text(f[1], f[2], 0)} ({lost})"

                def ratio(p: dict[str, Any] | None) -> str:
                    if p is None or not math.isfinite(p["median_ratio"][0]):
                        return "—"
                    r = p["median_ratio"]
                    return f"{r[0]:.2f} {ci_text(r[1], r[2], 2)}"

                ps = methods.get(key["particle"], {})
                rows.append([case, cfg, fe(key["particle"]), fe(key["particle-iid"]),
                             fe(key["ml-kalman"]), fe(key["particle-post"]),
                             fe(key["particle-np"]), ratio(vs_ml), ratio(vs_iid),
                             ratio(np_vs_a), ratio(np_vs_post),
                             f"{ps.get('n_eff_fraction_median', math.nan):.3f}",
                             f"{ps.get('err_over_crlb_median', math.nan):.2f}",
                             f"{ps.get('err_over_crlb_eff_median', math.nan):.2f}"])
        notes = [
            "Final error: median over runs (m) with its 95 % percentile-bootstrap interval "
            f"(none below 5 runs) and the runs lost (final error > {LOST_M:.0f} m, or no "
            "estimate at the end). RMSE ratio: "
            "paired median ratio of the runs' RMSEs with its bootstrap interval (common random "
            "numbers). N_eff: median over ticks after the fifth of the fraction of its samples' "
            "information that correlated shadowing leaves (1: independent). err/CRLB: the "
            "particle filter's median over those ticks of its error over the tick's CRLB "
            "(independent samples), and over the effective-samples CRLB = CRLB / sqrt(N_eff).",
            "particle-post / particle-np: the particle filter with the planner on the "
            "posterior / new-places objective (the others plan on the paper's A-criterion).",
            "Configurations: iid = the channel off; shS-dcD = log-normal shadowing of S dB "
            "with decorrelation distance D m; -rx = a dipole antenna in the body frame and "
            f"receiver offsets uniform in ±{OFFSET_DB:g} dB.",
        ]
        write_markdown(out_dir / "table.md", self.title, [
            "case", "channel", "particle: final error (m)", "particle-iid", "ml-kalman",
            "particle-post", "particle-np", "RMSE particle / ml-kalman",
            "RMSE particle / particle-iid", "RMSE particle-np / particle",
            "RMSE particle-np / particle-post", "N_eff", "err / CRLB", "err / CRLB_eff"],
            rows, notes)
        write_csv(out_dir / "runs.csv", [
            "method", "run", "rmse_m", "final_error_m", "cover95", "n_eff_fraction",
            "err_over_crlb", "err_over_crlb_eff", "truth_distance_final_m", "spread_median_m"],
            [[m, r["index"], r["rmse_m"], r["final_error_m"], r["cover95"],
              r["n_eff_fraction"], r["err_over_crlb"], r["err_over_crlb_eff"],
              r["truth_distance_final_m"], r["spread_median_m"]]
             for m in ok for r in ok[m]])
        self._plot(methods, out_dir)
        return {"methods": methods, "paired": paired}

    @staticmethod
    def _plot(methods: dict[str, Any], out_dir: Path) -> None:
        """Per case and antenna setting: final error median vs the shadowing sd, one line per
        estimator and decorrelation distance, shaded by the bootstrap interval."""
        xs = np.array((0.0, *SIGMAS_DB))
        for case in CASES:
            for rx in (False, True):
                series: dict[str, tuple[NDArray, NDArray, NDArray]] = {}
                for est in ESTIMATORS:
                    for dc in DECORRELATIONS_M:
                        pts = []
                        for sd in xs:
                            cfg = ("iid" if sd == 0 else f"sh{sd:g}-dc{dc:g}") + \
                                ("-rx" if rx else "")
                            m = f"{case}/{est}/{cfg}"
                            if est in SHADOWING_ONLY and sd == 0:
                                m = f"{case}/particle/{cfg}"
                            s = methods.get(m)
                            pts.append(s["final_error_median_m"] if s else (math.nan,) * 3)
                        arr = np.array(pts, dtype=np.float64)
                        if np.isfinite(arr[:, 0]).sum() >= 2:
                            series[f"{est}, d = {dc:g} m"] = (arr[:, 0], arr[:, 1], arr[:, 2])
                if series:
                    plot_bands(out_dir / f"{case}{'-rx' if rx else ''}.png", xs, series,
                               "shadowing sd (dB)", "final error median (m)",
                               f"{case}: final error vs shadowing"
                               + (" (dipole antenna, ±3 dB offsets)" if rx else ""),
                               logy=True)
