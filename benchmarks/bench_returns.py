"""Returns home around an obstacle, judged by the SITL's truth: the smallest true 3-D separation
between two airborne drones, each obstacle's smallest clearance and the time until every drone
is down, over seeded returns (issue 16, docs/contracts.md §3.4).

Each run (seed ``s``) is the five-drone quick mission, one 30 s tick, with the swarm's homes
(where the vehicles spawn) at the mission's starts shuffled among the drones (a seeded
permutation: the returns cross each other) and shifted by a random 350-500 m in a random
direction, and one obstacle (radius 40-80 m, margin 20 m) near the middle of that shift: the
drones fly out to their starts, fly the tick, and the return has the obstacle in the way of
some of them. The figures come from the truth CSV (5 Hz) from the end of the last tick on and
from the vehicles at the moment the service exits. ``--control N`` flies the first N seeds again
as the ending was before: the vehicles' RTL only (``EndingSettings(guided_paths=False)``:
straight lines home) at one altitude (``safety.return_stagger_m: 0``), in the same run.

Run: ``.venv/bin/python benchmarks/bench_returns.py --runs 30 --control 10`` (default 5 runs and
a control of 2). Writes benchmarks/results/returns.json.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.common import write_result  # noqa: E402
from gcs_loc.guidance.ending import EndingSettings  # noqa: E402
from gcs_loc.mission import load_mission  # noqa: E402
from gcs_loc.planning.homing import segment_clearance_m  # noqa: E402
from gcs_loc.service.live import NullView  # noqa: E402
from gcs_loc.service.runner import RunnerSettings  # noqa: E402
from gcs_loc.service.session import sim_mission  # noqa: E402

QUICK = ROOT / "missions" / "quick.yaml"
SPEEDUP = 30.0


class ShiftedHomes:
    """``start_swarm`` for :func:`sim_mission`: the swarm in this process with every vehicle
    spawned (its home) at ``homes_m[sysid]``, a truth CSV, and each vehicle's true state at the
    moment the service let go of it."""

    def __init__(self, homes_m: dict[int, tuple[float, float]], truth_csv: Path) -> None:
        self.homes_m, self.truth_csv = homes_m, truth_csv
        self.at_exit: list[Any] = []

    @contextlib.contextmanager
    def __call__(self, cfg: Any) -> Iterator[Any]:
        from sitl_sim import start_swarm

        vs = tuple(dataclasses.replace(v, start_x_m=self.homes_m[v.sysid][0],
                                       start_y_m=self.homes_m[v.sysid][1])
                   for v in cfg.vehicles)
        with start_swarm(dataclasses.replace(cfg, vehicles=vs,
                                             truth_csv=self.truth_csv)) as swarm:
            yield swarm
            self.at_exit = [swarm.vehicle(i) for i in range(len(cfg.vehicles))]


def return_case(seed: int, out_dir: Path, before: bool = False
                ) -> tuple[Path, dict[int, tuple[float, float]]]:
    """The mission file and the homes of run ``seed`` (see the module's docstring); ``before``:
    without the staggered return altitudes (``safety.return_stagger_m: 0``)."""
    rng = np.random.default_rng(seed)
    d = yaml.safe_load(QUICK.read_text())
    d["duration_s"] = 30.0
    d["planner"].update(particles=16, iterations=12, groups=2, samples=16)
    d["sim"]["rss_rate_hz"] = 5.0                      # truth rows at 5 Hz
    if before:
        d["safety"] = {"return_stagger_m": 0.0}
    starts = np.array([[v["start_x_m"], v["start_y_m"]] for v in d["vehicles"]], dtype=float)
    ang = rng.uniform(0, 2 * np.pi)
    shift = rng.uniform(350, 500) * np.array([np.cos(ang), np.sin(ang)])
    side = np.array([-np.sin(ang), np.cos(ang)])
    centre = starts.mean(axis=0) - shift / 2 + rng.uniform(-40, 40) * side
    d["constraints"]["obstacles"] = [{"x_m": float(centre[0]), "y_m": float(centre[1]),
                                      "radius_m": float(rng.uniform(40, 80))}]
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "mission.yaml"
    path.write_text(yaml.safe_dump(d))
    # each drone's home is another drone's start, shifted: the returns cross each other too
    perm = rng.permutation(len(starts))
    homes = {int(v["sysid"]): (float(x), float(y))
             for v, (x, y) in zip(d["vehicles"], starts[perm] - shift, strict=True)}
    return path, homes


def truth_rows(truth_csv: Path, sysids: list[int], t_from_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(T,) times and (T, M, 3) true positions (x, y, alt m) from ``t_from_s`` on."""
    with open(truth_csv, newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if float(r["t_s"]) >= t_from_s]
    t = np.array([float(r["t_s"]) for r in rows])
    p = np.array([[[float(r[f"uav{k}_{c}"]) for c in ("x_m", "y_m", "alt_m")] for k in sysids]
                  for r in rows]).reshape(len(rows), len(sysids), 3)
    return t, p


def return_figures(t: np.ndarray, p: np.ndarray, obstacles: np.ndarray, margin_m: float,
                   homes_m: np.ndarray) -> dict[str, Any]:
    """Separation, obstacle clearances and time to land of one return.

    Parameters
    ----------
    t : (T,) ndarray
        Truth times from the end of the last tick on, s.
    p : (T, M, 3) ndarray
        True positions, m.
    obstacles : (K, 3) ndarray
        ``x_m, y_m, radius_m``.
    margin_m : float
    homes_m : (M, 2) ndarray
    """
    m = p.shape[1]
    up = p[:, :, 2] > 1.0                                             # (T, M) airborne
    d = np.linalg.norm(p[:, :, None] - p[:, None, :], axis=-1)      # (T, M, M)
    d[~(up[:, :, None] & up[:, None, :])] = np.inf
    d[:, np.arange(m), np.arange(m)] = np.inf
    # horizontal distance to each obstacle's edge while airborne: (T, M, K)
    edge = np.hypot(p[:, :, None, 0] - obstacles[None, None, :, 0],
                    p[:, :, None, 1] - obstacles[None, None, :, 1]) - obstacles[None, None, :, 2]
    edge = np.where(up[:, :, None], edge, np.inf)
    down = np.flatnonzero(np.all(p[:, :, 2] < 0.2, axis=1))
    # would the straight line from where each drone started its return cross the margin?
    inflated = obstacles.copy()
    inflated[:, 2] += margin_m
    straight = segment_clearance_m(p[0, :, :2], homes_m, inflated).min(axis=1)   # (M,)
    return {
        "min_separation_m": float(d.min()) if np.isfinite(d.min()) else None,
        "min_clearance_m": [float(x) for x in edge.min(axis=(0, 1))],
        "entries_obstacle": int(np.sum(np.any(edge < 0.0, axis=2))),
        "entries_margin": int(np.sum(np.any(edge < margin_m, axis=2))),
        "time_to_land_s": float(t[down[0]] - t[0]) if down.size else None,
        "straight_lines_crossing_margin": int(np.sum(straight < 0.0)),
    }


def fly_return(seed: int, out_dir: Path, guided: bool = True) -> dict[str, Any]:
    """One seeded return (see the module's docstring); its truth figures."""
    mpath, homes = return_case(seed, out_dir, before=not guided)
    mission = load_mission(mpath)
    truth = ShiftedHomes(homes, out_dir / "truth.csv")
    settings = RunnerSettings(solver_process=False,
                              ending=EndingSettings(guided_paths=guided))
    t0 = time.perf_counter()
    result = sim_mission(mission, out_dir / "run", speedup=SPEEDUP, seed=seed, view=NullView(),
                         settings=settings, start_swarm=truth)
    wall_s = time.perf_counter() - t0
    sysids = [v.sysid for v in mission.vehicles]
    with open(out_dir / "run" / "track.csv", newline="") as fh:
        t_end = float(list(csv.DictReader(fh))[-1]["t_s"])
    t, p = truth_rows(truth.truth_csv, sysids, t_end)
    c = mission.constraints
    obstacles = np.array([[o.x_m, o.y_m, o.radius_m] for o in c.obstacles])
    figs = return_figures(t, p, obstacles, c.obstacle_margin_m,
                          np.array([homes[s] for s in sysids]))
    airborne = [v.sysid for v in truth.at_exit if v.armed or v.pos_m[2] > 0.2]
    ends = result.summary.get("vehicle_end_states", [])
    return {"seed": seed, "guided": guided, "status": result.status, "wall_s": wall_s,
            "airborne_at_exit": airborne, "vehicles_landed": result.summary.get("vehicles_landed"),
            "routes": [e.get("route") for e in ends],
            "min_separation_limit_m": float(c.min_separation_m),
            "obstacle_radius_m": float(obstacles[0, 2]), "margin_m": float(c.obstacle_margin_m),
            **figs}


def _table(rows: list[dict[str, Any]]) -> None:
    print("| seed | route | status | down at exit | straight lines crossing | min 3-D sep (m) | "
          "obstacle clearance (m) | entries (obstacle / margin) | time to land (s) | wall (s) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        sep = "–" if r["min_separation_m"] is None else f"{r['min_separation_m']:.1f}"
        land = "–" if r["time_to_land_s"] is None else f"{r['time_to_land_s']:.0f}"
        print(f"| {r['seed']} | {'guided' if r['guided'] else 'RTL'} | {r['status']} | "
              f"{5 - len(r['airborne_at_exit'])}/5 | {r['straight_lines_crossing_margin']} | "
              f"{sep} | {min(r['min_clearance_m']):.1f} | {r['entries_obstacle']} / "
              f"{r['entries_margin']} | {land} | {r['wall_s']:.0f} |")


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The figures over runs: worst separation and clearance, entries, times to land."""
    seps = [r["min_separation_m"] for r in rows if r["min_separation_m"] is not None]
    lands = [r["time_to_land_s"] for r in rows if r["time_to_land_s"] is not None]
    return {
        "runs": len(rows),
        "all_down_at_exit": sum(not r["airborne_at_exit"] for r in rows),
        "min_separation_m": min(seps) if seps else None,
        "runs_below_separation_limit": sum(
            s < r["min_separation_limit_m"] for r, s in
            ((r, r["min_separation_m"]) for r in rows) if s is not None),
        "min_clearance_m": min(min(r["min_clearance_m"]) for r in rows),
        "entries_obstacle": sum(r["entries_obstacle"] for r in rows),
        "entries_margin": sum(r["entries_margin"] for r in rows),
        "runs_with_a_crossing_straight_line": sum(r["straight_lines_crossing_margin"] > 0
                                                  for r in rows),
        "time_to_land_s_median": float(np.median(lands)) if lands else None,
        "time_to_land_s_max": max(lands) if lands else None,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="seeded returns (seeds 0..N-1)")
    ap.add_argument("--control", type=int, default=2,
                    help="the first N seeds again with the vehicles' RTL only")
    args = ap.parse_args(argv)
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for guided, n in ((True, args.runs), (False, args.control)):
            for seed in range(n):
                rows.append(fly_return(seed, Path(tmp) / f"{int(guided)}-{seed}", guided))
                print(rows[-1], flush=True)
    _table(rows)
    out = {"speedup": SPEEDUP,
           "guided": summarise([r for r in rows if r["guided"]]),
           "rtl_control": summarise([r for r in rows if not r["guided"]]) if args.control else None,
           "runs": rows}
    for k in ("guided", "rtl_control"):
        if out[k] is not None:
            print(f"{k}: {out[k]}")
    path = write_result("returns", out)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
