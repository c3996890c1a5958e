"""Planner benchmarks (issue 4): tick time, scaling, pyswarms side by side, optimiser quality.

``python -m benchmarks.bench_planner [--full] [--sweep] [--threads N]``

- kernel: cost-kernel evaluations/s, P=60 H=5 K=64 M=5 (float32 / float64, parallel / serial),
  against the float64 reference measured in the same run;
- (a) tick wall time (median, p95) of the paper mission's planner, M=5 H=5 K=64 N=60 T=100,
  closed loop over T ticks of a moving emitter;
- (b) scaling M = 5, 10, 20, 50 at H=3 K=32 (N=60 T=100), ratio tick(M=20)/tick(M=5);
- (c) our global-best PSO vs pyswarms ``GlobalBestPSO`` (``bh_strategy='nearest'``) on the same
  objective and budget: wall-time ratio and final objective;
- (d) quality: the four optimisers on seeded planner instances (warm and cold start) and on
  Rastrigin / Ackley 20-D at equal budget: mean, std, Wilcoxon signed-rank vs PSO, gap to the
  best known objective (a long run, N=200 T=1500);
- ``--sweep``: the small HPSO tuning sweep of ``docs/planner.md``.

The default run is short (< ~2 min); ``--full`` uses 30 instances / 100 ticks. Timings are medians
of the run; the machine's 1-minute load average is recorded with them (shared 2-core machine).
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("NUMBA_NUM_THREADS", "2")

import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from scipy import stats  # noqa: E402

from benchmarks.common import RESULTS, time_repeats, write_result  # noqa: E402
from gcs_loc.assembly import build_planner  # noqa: E402
from gcs_loc.mission import load_mission  # noqa: E402
from gcs_loc.mission.models import Vehicle  # noqa: E402
from gcs_loc.planning import SwarmState  # noqa: E402
from gcs_loc.planning.cost import CrlbNumbaCost, CrlbReferenceCost  # noqa: E402
from gcs_loc.planning.optimizers import OPTIMIZERS, build_optimizer  # noqa: E402
from gcs_loc.planning.optimizers.hpso import TimePeriodHpsoOptimizer  # noqa: E402

MISSION = "missions/paper.yaml"


def _mission(m=5, horizon=5, samples=64, optimizer="hpso", particles=60, iterations=100, **pl):
    base = load_mission(MISSION)
    vehicles = [
        Vehicle(id=f"uav{i + 1}", sysid=i + 1, connection="udpout:127.0.0.1:14550",
                start_x_m=40.0 * (i % 10), start_y_m=40.0 * (i // 10), altitude_m=100.0)
        for i in range(m)
    ]  # fmt: skip
    planner = base.planner.model_copy(update=dict(
        horizon=horizon, samples=samples, optimizer=optimizer, particles=particles,
        iterations=iterations, **pl))  # fmt: skip
    return base.model_copy(update={"vehicles": vehicles, "planner": planner})


def _samples(rng, tgt, vel, h, k, dt):
    steps = np.arange(1, h + 1)[:, None, None]
    return tgt + vel * dt * steps + rng.normal(0.0, 1.0, (h, k, 2)) * (30.0 * steps)


def _closed_loop(mission, ticks, rng, collect=None, parallel=None, cpu=None):
    """Fly the planner against a CV emitter; return per-tick plan times (s).

    ``cpu``: a list that receives each tick's process CPU time (s): on a loaded machine the
    wall time includes waiting for a core, the CPU time (serial kernel) does not.
    """
    planner = build_planner(mission, parallel=parallel)
    m = len(mission.vehicles)
    p = mission.planner
    pos = np.array([[v.start_x_m, v.start_y_m] for v in mission.vehicles])
    vel = np.zeros((m, 2))
    tgt = np.array([2000.0, 1500.0])
    tvel = 1.5 * np.array([np.cos(np.pi / 3), np.sin(np.pi / 3)])
    times = []
    for t in range(ticks):
        samples = _samples(rng, tgt, tvel, p.horizon, p.samples, p.tick_s)
        state = SwarmState(pos, vel, np.ones(m, bool), np.full(m, 100.0))
        if collect is not None:  # before planning: the planner still holds the previous plan
            collect(t, planner, state, samples)
        c0 = time.process_time()
        t0 = time.perf_counter()
        res = planner.plan(state, samples, rng)
        times.append(time.perf_counter() - t0)
        if cpu is not None:
            cpu.append(time.process_time() - c0)
        pos, vel = res.next_pos_m, res.next_vel_mps
        tgt = tgt + tvel * p.tick_s
    return np.array(times), planner


def bench_kernel(repeats):
    mission = _mission()
    planner = build_planner(mission)
    rng = np.random.default_rng(0)
    state = SwarmState(rng.uniform(-100, 100, (5, 2)), rng.uniform(-2, 2, (5, 2)),
                       np.ones(5, bool), np.full(5, 100.0))  # fmt: skip
    s = _samples(rng, np.array([2000.0, 1500.0]), np.array([1.0, 1.0]), 5, 64, 60.0)
    u = rng.uniform(-1, 1, (60, 5, 5, 2))
    args = (planner.spec, state.pos_m, state.vel_mps, state.altitude_m)
    ref = CrlbReferenceCost(*args)
    t_ref = float(np.median(time_repeats(lambda: ref(u, s), max(3, repeats // 10))))
    rows = [{"path": "reference float64 (loops)", "median_ms": t_ref * 1e3}]
    want = ref(u, s)
    for dtype in (np.float32, np.float64):
        for parallel in (True, False):
            fast = CrlbNumbaCost(*args, dtype=dtype, parallel=parallel)
            err = float(np.max(np.abs(fast(u, s) - want) / np.abs(want)))
            t = float(np.median(time_repeats(lambda f=fast: f(u, s), repeats, inner=20)))
            rows.append({"path": f"numba {np.dtype(dtype).name} {'parallel' if parallel else 'serial'}",
                         "median_ms": t * 1e3, "max_rel_err": err})  # fmt: skip
    for r in rows:
        t = r["median_ms"] / 1e3
        r["evals_per_s"] = 60 / t
        r["ns_per_drone_sample"] = t / (60 * 5 * 5 * 64) * 1e9
        r["speedup_vs_reference"] = t_ref / t
    print("### cost kernel: P=60 H=5 K=64 M=5\n")
    print("| path | median ms | evaluations/s | ns / drone-sample | x reference | max rel err |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['path']} | {r['median_ms']:.3f} | {r['evals_per_s']:,.0f} | "
              f"{r['ns_per_drone_sample']:.2f} | {r['speedup_vs_reference']:.0f} | "
              f"{r.get('max_rel_err', 0.0):.1e} |")  # fmt: skip
    return rows


def bench_tick(ticks, cases=(("hpso", None), ("pso", None), ("hpso", True))):
    out = {}
    print("\n### (a) tick wall time: M=5 H=5 K=64 N=60 T=100 (goal <= 30 ms)\n")
    print("| optimizer | kernel threads | ticks | median ms | p95 ms | median CPU ms | "
          "evaluations/tick |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for name, parallel in cases:
        mission = _mission(optimizer=name)
        _closed_loop(mission, 2, np.random.default_rng(1), parallel=parallel)  # JIT and caches
        cpu = []
        times, planner = _closed_loop(
            mission, ticks, np.random.default_rng(2), parallel=parallel, cpu=cpu
        )
        mode = {None: "serial (default)", True: "parallel", False: "serial"}[parallel]
        row = {"ticks": ticks, "median_ms": float(np.median(times) * 1e3),
               "p95_ms": float(np.percentile(times, 95) * 1e3), "evaluations": 60 * 101,
               "cpu_median_ms": float(np.median(cpu) * 1e3),
               "loadavg": os.getloadavg()[0]}  # fmt: skip
        out[f"{name}/{mode}"] = row
        print(f"| {name} | {mode} | {ticks} | {row['median_ms']:.1f} | {row['p95_ms']:.1f} | "
              f"{row['cpu_median_ms']:.1f} | 6060 |")  # fmt: skip
    return out


def bench_objectives(ticks, rounds=3):
    """The tick's cost by objective: the paper's A-criterion, the posterior objective, and the
    new-places objective (posterior under the estimator's 6 dB / 100 m correlated shadowing),
    each over ``ticks`` closed-loop ticks (the gathered places grow tick by tick), alternated
    ``rounds`` times in this process; medians of the ticks' CPU times over every round."""
    objectives = ("a-criterion", "posterior", "new-places")
    cpu = {o: [] for o in objectives}
    for r in range(rounds + 1):  # round 0 compiles and warms the caches
        for obj in objectives:
            mission = _mission(objective=obj)
            mission = mission.model_copy(update={"estimator": mission.estimator.model_copy(
                update={"shadowing_sd_db": 6.0, "shadowing_decorrelation_m": 100.0})})
            got = []
            _closed_loop(mission, ticks if r else 2, np.random.default_rng(3 + r), cpu=got)
            if r:
                cpu[obj] += got
    base = float(np.median(cpu["a-criterion"]))
    post = float(np.median(cpu["posterior"]))
    out = {}
    print(f"\n### (c) objectives: M=5 H=5 K=64 N=60 T=100, {ticks} ticks x {rounds} rounds "
          "alternated (CPU ms per tick)\n")
    print("| objective | median CPU ms | p95 | x a-criterion | x posterior |")
    print("|---|---|---|---|---|")
    for obj in objectives:
        c = np.asarray(cpu[obj]) * 1e3
        row = {"ticks": int(c.size), "cpu_median_ms": float(np.median(c)),
               "cpu_p95_ms": float(np.percentile(c, 95)),
               "x_a_criterion": float(np.median(c)) / (base * 1e3),
               "x_posterior": float(np.median(c)) / (post * 1e3)}
        out[obj] = row
        print(f"| {obj} | {row['cpu_median_ms']:.1f} | {row['cpu_p95_ms']:.1f} | "
              f"{row['x_a_criterion']:.2f} | {row['x_posterior']:.2f} |")
    return out


def bench_scaling(ticks):
    out = {}
    print("\n### (b) scaling: H=3 K=32 N=60 T=100 (goals: M=20 <= 120 ms, M=50 <= 150 ms)\n")
    print("| M | median ms | p95 ms | x M=5 | median CPU ms |")
    print("|---|---|---|---|---|")
    for m in (5, 10, 20, 50):
        mission = _mission(m=m, horizon=3, samples=32)
        _closed_loop(mission, 1, np.random.default_rng(1))
        cpu = []
        times, _ = _closed_loop(mission, ticks, np.random.default_rng(3), cpu=cpu)
        out[m] = {"median_ms": float(np.median(times) * 1e3),
                  "p95_ms": float(np.percentile(times, 95) * 1e3),
                  "cpu_median_ms": float(np.median(cpu) * 1e3), "loadavg": os.getloadavg()[0]}  # fmt: skip
    for m, row in out.items():
        row["ratio_vs_m5"] = row["median_ms"] / out[5]["median_ms"]
        print(f"| {m} | {row['median_ms']:.1f} | {row['p95_ms']:.1f} | {row['ratio_vs_m5']:.2f} | "
              f"{row['cpu_median_ms']:.1f} |")  # fmt: skip
    return out


def _instances(n, seed=11):
    """Seeded mid-mission planner instances: (cost, shape, warm start) from a closed loop."""
    found = []
    rng = np.random.default_rng(seed)
    for i in range(n):
        mission = _mission(optimizer="pso")
        start = 3 + i % 7

        def grab(t, planner, state, samples, start=start):
            if t == start:
                x0 = planner.warm_start_for(state)
                found.append((planner.make_cost(state), samples, x0))

        r = np.random.default_rng(rng.integers(2**32))
        _closed_loop(mission.model_copy(update={"planner": mission.planner.model_copy(
            update={"particles": 30, "iterations": 30})}), start + 1, r, collect=None)  # warm JIT
        _closed_loop(mission, start + 1, r, collect=grab)
    return found


def _pyswarms_pair(f, d, seed):
    """(our seconds, pyswarms seconds, our best, pyswarms best) on objective f over [-1, 1]^d."""
    import pyswarms as ps

    ours = build_optimizer("pso", 60, 100)
    t0 = time.perf_counter()
    r1 = ours.minimize(f, (d,), np.random.default_rng(seed))
    t_ours = time.perf_counter() - t0
    np.random.seed(seed)  # noqa: NPY002 (pyswarms draws from numpy's global generator)
    opt = ps.single.GlobalBestPSO(
        n_particles=60, dimensions=d, options={"c1": 1.49445, "c2": 1.49445, "w": 0.729},
        bounds=(-np.ones(d), np.ones(d)), bh_strategy="nearest")  # fmt: skip
    t0 = time.perf_counter()
    f_ps, _ = opt.optimize(f, iters=101, verbose=False)
    return t_ours, time.perf_counter() - t0, r1.f, float(f_ps)


def bench_pyswarms(instances, repeats):
    """Same objective, same budget; each pair timed 3 times alternately, the fastest kept."""
    rows = []
    shape = (5, 5, 2)
    d = int(np.prod(shape))
    for cost, s, _ in instances[:repeats]:

        bound = cost.bind(s)  # the same bound objective for both optimisers

        def f(x, bound=bound):
            return bound(x.reshape((-1,) + shape))

        runs = np.array([_pyswarms_pair(f, d, seed) for seed in range(3)])
        rows.append((runs[:, 0].min(), runs[:, 1].min(), runs[0, 2], runs[0, 3]))
    a = np.array(rows)
    cheap = np.array([_pyswarms_pair(_rastrigin, d, seed) for seed in range(5)])
    out = {"instances": len(rows), "ours_median_ms": float(np.median(a[:, 0]) * 1e3),
           "pyswarms_median_ms": float(np.median(a[:, 1]) * 1e3),
           "speed_ratio_pyswarms_over_ours": float(np.median(a[:, 1] / a[:, 0])),
           "ours_objective_mean": float(a[:, 2].mean()),
           "pyswarms_objective_mean": float(a[:, 3].mean()),
           "ours_better_fraction": float(np.mean(a[:, 2] < a[:, 3])),
           "overhead_only_ours_ms": float(np.min(cheap[:, 0]) * 1e3),
           "overhead_only_pyswarms_ms": float(np.min(cheap[:, 1]) * 1e3)}  # fmt: skip
    print("\n### (c) vs pyswarms GlobalBestPSO (same objective, N=60, ~6060 evaluations)\n")
    print("| optimiser | median ms (planner objective) | mean final objective | "
          "ms with a cheap objective (Rastrigin 50-D) |")  # fmt: skip
    print("|---|---|---|---|")
    print(f"| ours (pso) | {out['ours_median_ms']:.1f} | {out['ours_objective_mean']:.4g} | "
          f"{out['overhead_only_ours_ms']:.1f} |")  # fmt: skip
    print(f"| pyswarms GlobalBestPSO nearest | {out['pyswarms_median_ms']:.1f} | "
          f"{out['pyswarms_objective_mean']:.4g} | {out['overhead_only_pyswarms_ms']:.1f} |")
    print(f"\nwall-time ratio pyswarms/ours: {out['speed_ratio_pyswarms_over_ours']:.2f} "
          f"(optimiser overhead alone: "
          f"{out['overhead_only_pyswarms_ms'] / out['overhead_only_ours_ms']:.2f}); "
          f"ours better on {out['ours_better_fraction']:.0%} of {len(rows)} instances")
    return out


def _rastrigin(x):
    z = 5.12 * x.reshape(x.shape[0], -1)
    return 10.0 * z.shape[1] + np.sum(z * z - 10.0 * np.cos(2 * np.pi * z), axis=1)


def _ackley(x):
    z = 32.768 * x.reshape(x.shape[0], -1)
    d = z.shape[1]
    return (-20.0 * np.exp(-0.2 * np.sqrt(np.sum(z * z, 1) / d))
            - np.exp(np.sum(np.cos(2 * np.pi * z), 1) / d) + 20.0 + np.e)  # fmt: skip


def _make_opt(name, n=60, t=100, **kw):
    if name.startswith("hpso:"):
        g, tm, th, tg, sc = (float(v) for v in name[5:].split(","))
        return TimePeriodHpsoOptimizer(n, t, int(g), int(tm), int(th), int(tg), social_scale=sc)
    return build_optimizer(name, n, t, **kw)


def _wilcoxon(a, b):
    diff = np.asarray(a) - np.asarray(b)
    if np.allclose(diff, 0):
        return 1.0
    return float(stats.wilcoxon(a, b).pvalue)


def bench_quality(instances, seeds, long_run, names=OPTIMIZERS):
    out = {"planner": {}, "functions": {}}
    best_known = []
    for idx, (cost, s, x0) in enumerate(instances):
        long_opt = build_optimizer("pso", *long_run)
        r = long_opt.minimize(lambda u, c=cost, s=s: c(u, s), x0.shape, np.random.default_rng(idx), x0=x0)
        best_known.append(r.f)
    best_known = np.array(best_known)
    results = {}
    for name in names:
        for start in ("seed", "candidate", "cold"):
            vals = []
            for idx, (cost, s, x0) in enumerate(instances):
                opt = _make_opt(name)
                opt.warm_mode = "seed" if start == "cold" else start
                r = opt.minimize(lambda u, c=cost, s=s: c(u, s), x0.shape,
                                 np.random.default_rng(1000 + idx),
                                 x0=None if start == "cold" else x0)  # fmt: skip
                vals.append(r.f)
            results[(name, start)] = np.array(vals)
    f_warm = np.array([c(x0[None], s)[0] for c, s, x0 in instances])
    best_known = np.minimum(best_known, np.min(np.stack(list(results.values())), axis=0))
    print(f"\n### (d) quality on {len(instances)} planner instances, N=60 T=100 "
          f"(best known: long PSO N={long_run[0]} T={long_run[1]} and every run)\n")  # fmt: skip
    print("| optimizer | start | mean objective | std | mean gap to best % | median gap % | "
          "max gap % | Wilcoxon p vs pso (same start) |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    results[("(warm start itself)", "-")] = f_warm
    for (name, start), vals in results.items():
        gap = (vals / best_known - 1.0) * 100.0
        ref = results.get(("pso", start))
        p = _wilcoxon(vals, ref) if ref is not None and name != "pso" else float("nan")
        row = {"mean": float(vals.mean()), "std": float(vals.std()), "gap_mean_pct": float(gap.mean()),
               "gap_median_pct": float(np.median(gap)), "gap_max_pct": float(gap.max()),
               "wilcoxon_p_vs_pso": p}  # fmt: skip
        out["planner"][f"{name}/{start}"] = row
        print(f"| {name} | {start} | {row['mean']:.5g} | {row['std']:.3g} | "
              f"{row['gap_mean_pct']:.2f} | {row['gap_median_pct']:.2f} | {row['gap_max_pct']:.2f} | "
              f"{p:.3g} |")  # fmt: skip
    print(f"\n### (d) Rastrigin / Ackley 20-D, N=60 T=100, {seeds} seeds (optimum 0)\n")
    print("| function | optimizer | mean | std | Wilcoxon p vs pso |")
    print("|---|---|---|---|---|")
    for fname, fn in (("rastrigin", _rastrigin), ("ackley", _ackley)):
        res = {n: np.array([_make_opt(n).minimize(fn, (20,), np.random.default_rng(sd)).f
                            for sd in range(seeds)]) for n in names}  # fmt: skip
        for n, vals in res.items():
            p = _wilcoxon(vals, res["pso"]) if n != "pso" else float("nan")
            out["functions"][f"{fname}/{n}"] = {"mean": float(vals.mean()), "std": float(vals.std()),
                                                "wilcoxon_p_vs_pso": p}  # fmt: skip
            print(f"| {fname} | {n} | {vals.mean():.4g} | {vals.std():.3g} | {p:.3g} |")
    return out


def bench_sweep(instances, start="seed"):
    """HPSO grid (G, tM, tH, social scale; tG = 30) against plain PSO, same seeds and start."""
    grid = []
    for g in (3, 6, 10):
        for tm, th in ((2, 6), (3, 9), (5, 15)):
            for sc in (1.0, 1.49445, 2.0):
                grid.append(f"hpso:{g},{tm},{th},30,{sc}")

    def run(name, idx, cost, s, x0):
        return _make_opt(name).minimize(lambda u: cost(u, s), x0.shape,
                                        np.random.default_rng(1000 + idx),
                                        x0=None if start == "cold" else x0).f  # fmt: skip

    pso = np.array([run("pso", i, *inst) for i, inst in enumerate(instances)])
    rows = []
    for name in grid:
        vals = np.array([run(name, i, *inst) for i, inst in enumerate(instances)])
        rel = vals / pso - 1.0
        rows.append({"config": name[5:], "mean_rel_vs_pso_pct": float(rel.mean() * 100),
                     "median_rel_vs_pso_pct": float(np.median(rel) * 100),
                     "wins": int(np.sum(vals < pso)), "losses": int(np.sum(vals > pso)),
                     "p": _wilcoxon(vals, pso)})  # fmt: skip
    rows.sort(key=lambda r: r["median_rel_vs_pso_pct"])
    print(f"\n### HPSO sweep ({start} start, {len(instances)} instances; G,tM,tH,tG,social_scale)\n")
    print("| config | mean vs pso % | median vs pso % | wins / losses | Wilcoxon p |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['config']} | {r['mean_rel_vs_pso_pct']:+.2f} | {r['median_rel_vs_pso_pct']:+.3f} | "
              f"{r['wins']}/{r['losses']} | {r['p']:.3g} |")  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_planner")
    ap.add_argument("--full", action="store_true", help="30 instances, 100 ticks, long runs")
    ap.add_argument("--sweep", action="store_true", help="run the HPSO tuning sweep")
    ap.add_argument("--only", default="kernel,tick,scaling,objectives,pyswarms,quality",
                    help="comma-separated parts to run")  # fmt: skip
    ap.add_argument("--json", default=None,
                    help="write the results here instead of benchmarks/results/planner.json")
    args = ap.parse_args(argv)
    import numba

    parts = set(args.only.split(","))
    ticks = 100 if args.full else 30
    n_inst = 30 if args.full else 8
    long_run = (200, 1500) if args.full else (200, 400)
    load0 = os.getloadavg()[0]
    print(f"NUMBA_NUM_THREADS={numba.config.NUMBA_NUM_THREADS}, load average at start {load0:.2f}\n")
    data = {"full": args.full, "numba_threads": numba.config.NUMBA_NUM_THREADS,
            "loadavg_start": load0}  # fmt: skip
    if "kernel" in parts:
        data["kernel"] = bench_kernel(30 if args.full else 10)
    if "tick" in parts:
        data["tick"] = bench_tick(ticks)
    if "scaling" in parts:
        data["scaling"] = bench_scaling(ticks // 3 if not args.full else 30)
    if "objectives" in parts:
        data["objectives"] = bench_objectives(ticks)
    instances = _instances(n_inst) if parts & {"pyswarms", "quality"} or args.sweep else []
    if "pyswarms" in parts:
        data["pyswarms"] = bench_pyswarms(instances, min(len(instances), 8))
    if "quality" in parts:
        data["quality"] = bench_quality(instances, 30 if args.full else 10, long_run)
        data["quality"]["long_run"] = list(long_run)
    if args.sweep:
        data["sweep"] = {"seed": bench_sweep(instances, "seed"),
                         "cold": bench_sweep(instances, "cold")}  # fmt: skip
    data["loadavg_end"] = os.getloadavg()[0]
    previous = RESULTS / "planner.json"
    if previous.exists() and args.only != "kernel,tick,scaling,objectives,pyswarms,quality":
        # a partial run (--only) updates the parts it ran and keeps the others
        old = json.loads(previous.read_text())
        old.pop("machine", None)
        data = {**old, **data}
    print(f"\nload average at end {data['loadavg_end']:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(data, indent=2) + "\n")
        path = args.json
    else:
        path = write_result("planner", data)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
