"""One tick of the particle estimator against Stone Soup 1.9's particle filter, side by side.

Identical synthetic ticks (run r of every filter gets the same data, drawn for r): M=5 drones
on a 1 km circle around a static emitter, 60 RSS samples per drone per 60 s tick (1 Hz), the
paper mission's channel (p0 = 30 dBm, γ = 2.5, α = 1, σ0 = 0.13 dB: σ = 4.1 dB at 1 km), the
paper geofence as the prior region, N = 20,000.

(a) ``RaoBlackwellParticleEstimator.estimate(batch)`` per tick (the whole tick: propagate,
    grouped + annealed update, resample-move, posterior summary);
(b) Stone Soup's ``ParticlePredictor`` (``ConstantVelocity`` x 2) + ``ParticleUpdater`` with an
    ``ESSResampler`` (N/2) around a ``SystematicResampler``, and a ``MeasurementModel`` whose
    ``logpdf`` is the same log-distance Gaussian likelihood (σ² = σ0² d^α) over the tick's 300
    samples (vectorised numpy over particles x samples);
(c) both filters' posterior quality: error of the posterior mean vs the truth after each tick,
    posterior sd, ESS.

Times are process CPU time (the main figure: the machine is shared) and wall, per tick; medians
over every tick of every repeated run. One core: see :func:`one_core` (affinity to one CPU,
BLAS/OpenMP pools at 1 thread with threadpoolctl, numba at 1 thread; all restored afterwards, so
the benchmarks run after this one in ``python -m benchmarks`` are not pinned). Stone Soup and
threadpoolctl are optional (``pip install -e '.[bench]'``); without Stone Soup only (a) runs.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import time
from dataclasses import dataclass
from datetime import datetime, timedelta

import numpy as np
from numpy.typing import NDArray

from benchmarks.common import write_result
from gcs_loc.estimation.base import TickBatch
from gcs_loc.estimation.particle import (
    ChannelPrior,
    ParticleSettings,
    RaoBlackwellParticleEstimator,
    Region,
)

TICK_S = 60.0
RATE_HZ = 1.0
M_DRONES = 5
RADIUS_M = 1000.0
ALT_M = 100.0
SPEED_MPS = 3.3333
EMITTER_M = np.array([2000.0, 1500.0])
GEOFENCE_M = ((-4000.0, -4000.0), (6000.0, 6000.0))
CHANNEL = ChannelPrior(p0_dbm=30.0, gamma=2.5, alpha=1.0, sigma0_db=0.13)
ACCEL_SD_MPS2 = ParticleSettings().accel_sd_mps2
SPEED_PRIOR_SD_MPS = ParticleSettings().speed_prior_sd_mps
EPOCH = datetime(2026, 1, 1)
_LOG10E = 1.0 / np.log(10.0)


@contextlib.contextmanager
def one_core():
    """Run the block on one CPU with one thread per pool, then restore the process as it was.

    The process's affinity is set to one CPU (``os.sched_setaffinity``: every thread, BLAS's
    and numba's included, runs there), BLAS/OpenMP pools are limited to 1 thread with
    threadpoolctl when it is installed, numba to 1 thread. Yields what was done.
    """
    import numba

    cpus = os.sched_getaffinity(0)
    cpu = min(cpus)
    threads = numba.get_num_threads()
    with contextlib.ExitStack() as stack:
        try:
            from threadpoolctl import threadpool_limits
        except ImportError:
            blas = "threadpoolctl not installed: pools keep their threads, on the one CPU"
        else:
            stack.enter_context(threadpool_limits(limits=1))
            blas = "1 thread (threadpoolctl)"
        os.sched_setaffinity(0, {cpu})
        numba.set_num_threads(1)
        try:
            yield {"affinity_cpu": cpu, "numba_threads": numba.get_num_threads(), "blas": blas}
        finally:
            numba.set_num_threads(threads)
            os.sched_setaffinity(0, cpus)


def make_ticks(k_ticks: int, rng: np.random.Generator) -> list[TickBatch]:
    """``k_ticks`` ticks of M drones circling the emitter at RADIUS_M, 60 samples each per tick.

    Drone j starts at angle 2πj/M and flies the circle at SPEED_MPS; sample k of drone j in tick
    i is at t = i·TICK_S + (k + 0.2 j)/RATE_HZ. RSS from the channel, σ = σ0 d^(α/2).
    """
    per = int(TICK_S * RATE_HZ)
    omega = SPEED_MPS / RADIUS_M
    ticks = []
    for i in range(k_ticks):
        j = np.repeat(np.arange(M_DRONES), per)
        t_s = i * TICK_S + (np.tile(np.arange(per), M_DRONES) + 0.2 * j) / RATE_HZ
        ang = 2.0 * np.pi * j / M_DRONES + omega * t_s
        uav_m = np.column_stack([EMITTER_M[0] + RADIUS_M * np.cos(ang),
                                 EMITTER_M[1] + RADIUS_M * np.sin(ang),
                                 np.full(t_s.shape, ALT_M)])
        d_m = np.sqrt(np.sum((uav_m[:, :2] - EMITTER_M) ** 2, axis=1) + uav_m[:, 2] ** 2)
        sd_db = CHANNEL.sigma0_db * d_m ** (0.5 * CHANNEL.alpha)
        rss_dbm = (CHANNEL.p0_dbm - 10.0 * CHANNEL.gamma * np.log10(d_m)
                   + rng.normal(0.0, 1.0, t_s.shape) * sd_db)
        ticks.append(TickBatch(i * TICK_S, (i + 1) * TICK_S, (j + 1).astype(np.int64), t_s,
                               rss_dbm, uav_m))
    return ticks


@dataclass
class TickRecord:
    """Per tick of one run: CPU and wall time (s), error of the posterior mean (m), posterior
    position sd sqrt(trace cov) (m), ESS, distinct particles."""

    cpu_s: list[float]
    wall_s: list[float]
    err_m: list[float]
    sd_m: list[float]
    ess: list[float]
    distinct: list[int]

    @classmethod
    def empty(cls) -> TickRecord:
        return cls([], [], [], [], [], [])


def run_ours(ticks: list[TickBatch], n: int, seed: int) -> TickRecord:
    """(a): a fresh estimator over the ticks."""
    est = RaoBlackwellParticleEstimator(Region.box(*GEOFENCE_M), CHANNEL,
                                        ParticleSettings(n_particles=n),
                                        np.random.default_rng(seed))
    rec = TickRecord.empty()
    for batch in ticks:
        c0, w0 = time.process_time(), time.perf_counter()
        out = est.estimate(batch)
        rec.cpu_s.append(time.process_time() - c0)
        rec.wall_s.append(time.perf_counter() - w0)
        post = out.posterior
        rec.err_m.append(float(np.hypot(*(post.mean_m - EMITTER_M))))
        rec.sd_m.append(float(np.sqrt(np.trace(post.cov_m2))))
        rec.ess.append(float(post.ess))
        rec.distinct.append(int(np.unique(est.state[:, 0]).size))
    return rec


def stonesoup_filter(n: int, seed: int, regularise: bool = False):
    """(b): Stone Soup's parts, or None when Stone Soup is not installed; ``regularise`` adds
    its ``MCMCRegulariser`` (a Metropolis-Hastings move after each resampling)."""
    try:
        from stonesoup.models.measurement.base import MeasurementModel
        from stonesoup.models.transition.linear import (
            CombinedLinearGaussianTransitionModel,
            ConstantVelocity,
        )
        from stonesoup.predictor.particle import ParticlePredictor
        from stonesoup.regulariser.particle import MCMCRegulariser
        from stonesoup.resampler.particle import ESSResampler, SystematicResampler
        from stonesoup.types.array import StateVector, StateVectors
        from stonesoup.types.detection import Detection
        from stonesoup.types.hypothesis import SingleHypothesis
        from stonesoup.types.state import ParticleState
        from stonesoup.updater.particle import ParticleUpdater
    except ImportError:
        return None
    from stonesoup.base import Property

    class RssMeasurementModel(MeasurementModel):
        """The tick's RSS samples as one measurement: r_k = p0 − 10 γ log10 d_k + e_k,
        e_k ~ N(0, σ0² d_k^α), d_k the slant range from the particle (moved by its velocity to
        the sample's time) to the drone; state (x, vx, y, vy)."""

        uav_m: np.ndarray = Property(doc="drone position of each sample (S, 3), m")
        dt_s: np.ndarray = Property(doc="sample time minus the detection's timestamp (S,), s")
        p0_dbm: float = Property(default=30.0)
        gamma: float = Property(default=2.5)
        alpha: float = Property(default=1.0)
        sigma0_db: float = Property(default=0.13)

        @property
        def ndim_meas(self) -> int:
            return int(self.dt_s.shape[0])

        def _log_range(self, state) -> NDArray:
            """ln d (N, S) of every particle to every sample's drone."""
            sv = np.asarray(state.state_vector, dtype=np.float64)  # (4, N)
            dx = sv[0][:, None] + sv[1][:, None] * self.dt_s[None, :]
            dx -= self.uav_m[:, 0]
            dy = sv[2][:, None] + sv[3][:, None] * self.dt_s[None, :]
            dy -= self.uav_m[:, 1]
            dx *= dx
            dy *= dy
            dx += dy
            dx += self.uav_m[:, 2] ** 2
            np.maximum(dx, 1.0, out=dx)
            np.log(dx, out=dx)
            dx *= 0.5
            return dx

        def function(self, state, noise=False, **kwargs):
            mean = self.p0_dbm - 10.0 * self.gamma * _LOG10E * self._log_range(state)
            return StateVectors(mean.T) if mean.shape[0] > 1 else StateVector(mean[0])

        def rvs(self, num_samples=1, **kwargs):
            raise NotImplementedError("the benchmark draws RSS itself")

        def pdf(self, state1, state2, **kwargs):
            return np.exp(self.logpdf(state1, state2, **kwargs))

        def logpdf(self, state1, state2, **kwargs):
            """Σ_k log N(r_k; p0 − 10 γ log10 d_k, σ0² d_k^α) for each particle (N,)."""
            r = np.asarray(state1.state_vector, dtype=np.float64).ravel()  # (S,)
            lnd = self._log_range(state2)
            res = lnd * (10.0 * self.gamma * _LOG10E)
            res += r - self.p0_dbm
            res *= res
            res *= np.exp(-self.alpha * lnd)  # / d^α
            quad = res.sum(axis=1) / self.sigma0_db ** 2
            const = r.size * np.log(2.0 * np.pi * self.sigma0_db ** 2)
            return -0.5 * (quad + const + self.alpha * lnd.sum(axis=1))

    class RecordingESSResampler(ESSResampler):
        """ESSResampler that keeps the ESS it saw before deciding (for the quality table)."""

        last_ess: float = Property(default=float("nan"))

        def resample(self, particles, nparts=None):
            self.last_ess = float(1.0 / np.sum(np.exp(2.0 * particles.log_weight)))
            return super().resample(particles, nparts)

    q = ACCEL_SD_MPS2 ** 2 * TICK_S  # CV velocity variance q·dt = (σ_a dt)² over one tick
    transition = CombinedLinearGaussianTransitionModel(
        [ConstantVelocity(q), ConstantVelocity(q)], seed=seed)
    resampler = RecordingESSResampler(threshold=n / 2, resampler=SystematicResampler())
    return {
        "model": RssMeasurementModel, "ParticleState": ParticleState,
        "StateVectors": StateVectors, "StateVector": StateVector, "Detection": Detection,
        "SingleHypothesis": SingleHypothesis, "resampler": resampler,
        "predictor": ParticlePredictor(transition),
        "updater": ParticleUpdater(
            measurement_model=None, resampler=resampler,
            regulariser=MCMCRegulariser(transition_model=transition) if regularise else None),
    }


def run_stonesoup(ticks: list[TickBatch], n: int, seed: int, parts: dict) -> TickRecord:
    """(b): prior as in (a) (uniform over the geofence, velocity N(0, 2²) per axis), then per
    tick predict to the samples' mean time and update with the tick's 300 samples."""
    rng = np.random.default_rng(seed)
    xy = Region.box(*GEOFENCE_M).sample(n, rng)
    v = rng.normal(0.0, SPEED_PRIOR_SD_MPS, (n, 2))
    sv = parts["StateVectors"](np.vstack([xy[:, 0], v[:, 0], xy[:, 1], v[:, 1]]))
    t0 = ticks[0].t_start_s
    state = parts["ParticleState"](sv, log_weight=np.full(n, -np.log(n)),
                                   timestamp=EPOCH + timedelta(seconds=t0))
    rec = TickRecord.empty()
    predictor, updater = parts["predictor"], parts["updater"]
    for batch in ticks:
        c0, w0 = time.process_time(), time.perf_counter()
        t_ref = batch.t_mean_s
        stamp = EPOCH + timedelta(seconds=t_ref)
        model = parts["model"](ndim_state=4, mapping=(0, 2), uav_m=batch.uav_m,
                               dt_s=batch.t_s - t_ref, p0_dbm=CHANNEL.p0_dbm,
                               gamma=CHANNEL.gamma, alpha=CHANNEL.alpha,
                               sigma0_db=CHANNEL.sigma0_db)
        det = parts["Detection"](parts["StateVector"](batch.rss_dbm), timestamp=stamp,
                                 measurement_model=model)
        pred = predictor.predict(state, timestamp=stamp)
        state = updater.update(parts["SingleHypothesis"](pred, det))
        mean = np.asarray(state.mean, dtype=np.float64).ravel()  # (x, vx, y, vy)
        rec.cpu_s.append(time.process_time() - c0)
        rec.wall_s.append(time.perf_counter() - w0)
        dt_end = batch.t_end_s - t_ref
        pos = np.array([mean[0] + mean[1] * dt_end, mean[2] + mean[3] * dt_end])
        cov = np.asarray(state.covar, dtype=np.float64)
        rec.err_m.append(float(np.hypot(*(pos - EMITTER_M))))
        rec.sd_m.append(float(np.sqrt(cov[0, 0] + cov[2, 2])))
        rec.ess.append(parts["resampler"].last_ess)
        rec.distinct.append(int(np.unique(np.asarray(state.state_vector)[0]).size))
    return rec


def summarise(recs: list[TickRecord], skip: int) -> dict:
    """Medians over ticks (after the first ``skip``) of every run, and quality at the end."""
    cpu = np.array([r.cpu_s for r in recs])
    wall = np.array([r.wall_s for r in recs])
    err = np.array([r.err_m for r in recs])
    sd = np.array([r.sd_m for r in recs])
    ess = np.array([r.ess for r in recs])
    distinct = np.array([r.distinct for r in recs])
    return {
        "cpu_ms_median": float(np.median(cpu[:, skip:]) * 1e3),
        "wall_ms_median": float(np.median(wall[:, skip:]) * 1e3),
        "cpu_ms_median_first_tick": float(np.median(cpu[:, 0]) * 1e3),
        "cpu_ms_median_of_run_medians": float(np.median(np.median(cpu[:, skip:], axis=1)) * 1e3),
        "final_err_m_median": float(np.median(err[:, -1])),
        "final_err_m_max": float(np.max(err[:, -1])),
        "final_sd_m_median": float(np.median(sd[:, -1])),
        "final_z_median": float(np.median(err[:, -1] / sd[:, -1])),
        "rmse_m_median": float(np.median(np.sqrt(np.mean(err[:, skip:] ** 2, axis=1)))),
        "ess_median": float(np.median(ess[:, skip:])),
        "ess_first_tick_median": float(np.median(ess[:, 0])),
        "distinct_final_median": float(np.median(distinct[:, -1])),
        "err_m_median_per_tick": np.median(err, axis=0).tolist(),
        "cpu_ms_per_run_tick": (cpu * 1e3).tolist(),
        "err_m_per_run_tick": err.tolist(),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_estimator")
    ap.add_argument("--repeats", type=int, default=5, help="runs of each filter (>= 5 for the "
                    "report)")
    ap.add_argument("--ticks", type=int, default=8, help="K ticks per run")
    ap.add_argument("--particles", type=int, default=20000)
    ap.add_argument("--skip", type=int, default=1,
                    help="first ticks left out of the time medians (the first sees a flat "
                         "prior: more annealing stages); reported separately")
    ap.add_argument("--seed", type=int, default=14)
    ap.add_argument("--ss-particles", type=int, nargs="*", default=[60000],
                    help="more Stone Soup rows with these N (how many particles its plain "
                         "filter needs for our quality; none: no such row)")
    ap.add_argument("--no-mcmc", action="store_true",
                    help="leave out the Stone Soup row with its MCMCRegulariser")
    args = ap.parse_args(argv)
    with one_core() as pin:
        rows = measure(args)
    report(args, pin, rows)
    return 0


def measure(args: argparse.Namespace) -> dict[str, dict]:
    """Rows of the table: (a), then (b) with and without its regulariser when installed."""
    data = [make_ticks(args.ticks, np.random.default_rng([args.seed, r]))
            for r in range(args.repeats)]  # run r of every filter flies data[r]
    n = args.particles
    run_ours(data[0][:1], 2000, 0)  # numba compile / cache load outside the timings
    ours = [run_ours(data[r], n, args.seed * 1000 + r) for r in range(args.repeats)]
    rows = {"gcs_loc RaoBlackwellParticleEstimator": {**summarise(ours, args.skip),
                                                      "runs_ok": len(ours), "runs_failed": []}}
    parts = stonesoup_filter(n, args.seed)
    if parts is None:
        print("Stone Soup is not installed (pip install -e .[bench]): only our estimator was "
              "measured, no ratio.")
    else:
        import stonesoup

        variants = [("ParticleUpdater", n, parts)]
        if not args.no_mcmc:
            variants.append(("ParticleUpdater + MCMCRegulariser", n,
                             stonesoup_filter(n, args.seed, regularise=True)))
        variants += [(f"ParticleUpdater, N={m}", m, stonesoup_filter(m, args.seed))
                     for m in args.ss_particles if m != n]
        for label, n_ss, filt in variants:
            done, failed = [], []
            for r in range(args.repeats):
                try:
                    done.append(run_stonesoup(data[r], n_ss, args.seed * 1000 + r, filt))
                except np.linalg.LinAlgError as exc:  # its regulariser on a collapsed cloud
                    failed.append(f"run {r}: {type(exc).__name__}: {exc}")
            row = summarise(done, args.skip) if done else {}
            rows[f"Stone Soup {stonesoup.__version__} {label}"] = {
                **row, "runs_ok": len(done), "runs_failed": failed}
    return rows


def report(args: argparse.Namespace, pin: dict, rows: dict[str, dict]) -> None:
    """Print the markdown table and write ``results/estimator.json``."""
    n = args.particles
    base = next(iter(rows.values()))
    for r in rows.values():
        if r["runs_ok"]:
            r["cpu_ratio_vs_ours"] = r["cpu_ms_median"] / base["cpu_ms_median"]
            r["wall_ratio_vs_ours"] = r["wall_ms_median"] / base["wall_ms_median"]
    print(f"M={M_DRONES} drones x {int(TICK_S * RATE_HZ)} samples per tick, N={n}, "
          f"K={args.ticks} ticks, {args.repeats} runs, one core (cpu {pin['affinity_cpu']}); "
          f"times: median over ticks {args.skip + 1}..{args.ticks} of every run\n")
    print("| filter | runs ok | CPU ms/tick | wall ms/tick | CPU ms 1st tick | x ours (CPU) | "
          f"RMSE ticks {args.skip + 1}..K, m | error after K, m (median / max) | posterior sd, m | error / sd | ESS | distinct |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, r in rows.items():
        if not r["runs_ok"]:
            print(f"| {name} | 0 of {args.repeats} | failed: {r['runs_failed'][0]} |")
            continue
        print(f"| {name} | {r['runs_ok']} of {args.repeats} | {r['cpu_ms_median']:.1f} | "
              f"{r['wall_ms_median']:.1f} | {r['cpu_ms_median_first_tick']:.1f} | "
              f"{r['cpu_ratio_vs_ours']:.1f} | {r['rmse_m_median']:.1f} | "
              f"{r['final_err_m_median']:.1f} / {r['final_err_m_max']:.1f} | "
              f"{r['final_sd_m_median']:.1f} | {r['final_z_median']:.1f} | "
              f"{r['ess_median']:,.0f} | {r['distinct_final_median']:,.0f} |")
    print("\nESS: ours as its posterior summary reports it (after the tick, after its "
          "resample-move when one ran); Stone Soup's as its ESSResampler saw it (after the "
          "update, before resampling). distinct: distinct particle positions after tick K "
          "(ours are jittered by the regularisation kernel, so all distinct).")
    for name, r in rows.items():
        for f in r["runs_failed"]:
            print(f"{name}: {f}")
    path = write_result("estimator", {
        "M": M_DRONES, "samples_per_drone": int(TICK_S * RATE_HZ), "N": n, "K": args.ticks,
        "repeats": args.repeats, "skip": args.skip, "seed": args.seed, "pin": pin,
        "emitter_m": EMITTER_M.tolist(), "radius_m": RADIUS_M,
        "channel": {"p0_dbm": CHANNEL.p0_dbm, "gamma": CHANNEL.gamma, "alpha": CHANNEL.alpha,
                    "sigma0_db": CHANNEL.sigma0_db},
        "rows": [{"filter": k, **v} for k, v in rows.items()],
    })
    print(f"\nwrote {path}")


if __name__ == "__main__":
    raise SystemExit(main())
