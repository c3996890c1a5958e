"""Command handlers of ``gcs-loc fly``, ``gcs-loc sim`` and ``gcs-loc replay``.

Each returns the exit code (0 completed, 130 aborted by the operator) or raises a
:mod:`gcs_loc.errors` exception, which the command line prints as one sentence.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from gcs_loc.errors import InputError
from gcs_loc.estimation import ConstantVelocityKalmanTracker, MaximumLikelihoodLocaliser
from gcs_loc.mission import Mission, load_mission
from gcs_loc.service.clock import HubVehicleClock
from gcs_loc.service.live import NullView, PrintView, RichLiveView
from gcs_loc.service.outputs import RunOutputs, default_out_dir
from gcs_loc.service.runner import MissionRunner, RunnerSettings, RunResult, model_of, warm_up

__all__ = ["cmd_fly", "cmd_sim", "cmd_replay", "fly_mission", "sim_mission", "EXIT_ABORTED"]

EXIT_ABORTED = 130
# Sends of one COMMAND_LONG before it is given up (0.5 s apart). With 30 % loss each way a round
# trip succeeds with p = 0.49: the link's default of 4 sends loses a pre-flight of 15 commands
# about half the time; 12 sends (6 s at most) lose one in ~200 missions.
COMMAND_TRIES = 12


def _signing_key(mission: Mission) -> bytes | None:
    """The mission's 32-byte signing key: 64 hex digits, or the path of a key file holding
    64 hex digits or the 32 raw bytes."""
    if mission.signing_key is None:
        return None
    text = mission.signing_key.strip()
    raw: bytes | None = None
    if len(text) != 64:
        path = Path(text).expanduser()
        try:
            data = path.read_bytes() if path.is_file() else None
        except OSError as exc:
            raise InputError(f"cannot read the signing key file {path}: {exc}") from exc
        if data is not None:
            raw = data if len(data) == 32 else None
            text = data.decode("ascii", errors="replace").strip() if raw is None else ""
    try:
        key = raw if raw is not None else bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise InputError("signing_key must be 64 hex digits (a 32-byte MAVLink 2 key) or a file "
                         "holding them")
    return key


def _view(quiet: bool, title: str) -> Any:
    if quiet:
        return NullView()
    if sys.stderr.isatty():
        return RichLiveView(title)
    return PrintView()


def fly_mission(
    mission: Mission,
    out_dir: Path,
    view: Any = None,
    truth: Callable[[float], tuple[float, float]] | None = None,
    settings: RunnerSettings = RunnerSettings(),
    stages: tuple[Any, Any] | None = None,
) -> RunResult:
    """Connect to the mission's drones and fly it; the outputs go to ``out_dir``.

    ``stages`` is an already built and warmed ``(predictor, planner)`` pair (see
    :func:`build_stages`); without it they are built here and warmed during the pre-flight.
    """
    from gcs_loc.link import LinkHub, VehicleSpec
    from gcs_loc.planning import SwarmState, check_positions

    key = _signing_key(mission)
    predictor, planner = stages if stages is not None else build_stages(mission, warm=False)
    model = model_of(mission)
    outputs = RunOutputs(out_dir, len(mission.vehicles))
    specs = [VehicleSpec(sysid=v.sysid, connection=v.connection) for v in mission.vehicles]
    hub = LinkHub(specs, tlog_path=outputs.tlog_path, signing_key=key,
                  rss_name=mission.emitter.rss_name, command_tries=COMMAND_TRIES)
    try:
        with hub:
            runner = MissionRunner(
                mission, hub,
                MaximumLikelihoodLocaliser(model, mission.emitter.unknown_p0),
                ConstantVelocityKalmanTracker(),
                predictor, planner, outputs,
                HubVehicleClock(hub, [v.sysid for v in mission.vehicles],
                                settings.stall_timeout_s),
                check_positions, SwarmState,
                view=view, truth=truth, rng=np.random.default_rng(mission.planner.seed),
                settings=settings, warmed=stages is not None,
            )
            return runner.run()
    finally:
        outputs.close()


def build_stages(mission: Mission, warm: bool = True) -> tuple[Any, Any]:
    """The mission's predictor and planner, run once on a made-up tick when ``warm``."""
    from gcs_loc.planning import SwarmState, build_planner
    from gcs_loc.prediction import build_predictor

    predictor = build_predictor(mission.predictor)
    planner = build_planner(mission)
    if warm:
        warm_up(mission, predictor, planner, SwarmState)
    return predictor, planner


def _exit_code(result: RunResult) -> int:
    if result.status == "failed" and result.error is not None:
        raise result.error
    return EXIT_ABORTED if result.status == "aborted" else 0


def cmd_fly(args: argparse.Namespace) -> int:
    """``gcs-loc fly MISSION.yaml [--out DIR] [--quiet]``."""
    mission = load_mission(args.mission)
    out = args.out if args.out is not None else default_out_dir(mission.name)
    result = fly_mission(mission, out, _view(args.quiet, f"gcs-loc fly {mission.name}"))
    _report(result, out, args.quiet)
    return _exit_code(result)


def sim_mission(
    mission: Mission,
    out_dir: Path,
    speedup: float | None = None,
    seed: int | None = None,
    view: Any = None,
    settings: RunnerSettings = RunnerSettings(),
    faults: dict[int, Any] | None = None,
    start_swarm: Callable[[Any], Any] | None = None,
) -> RunResult:
    """Start the built-in SITL swarm on free loopback ports and fly ``mission`` against it.

    Parameters
    ----------
    faults : dict, optional
        ``sysid -> sitl_sim.FaultConfig`` injected into those vehicles (tests, experiments).
    start_swarm : callable, optional
        ``start_swarm(SwarmConfig)`` → context manager yielding an object with ``ports`` and
        ``emitter_truth(t_s)``. Default :func:`sitl_sim.start_swarm_process` (the swarm in its
        own process); a test that needs the swarm's internals passes
        :func:`sitl_sim.start_swarm` (same process).
    """
    from sitl_sim import (
        RfConfig,
        Scenario,
        SitlError,
        SwarmConfig,
        VehicleConfig,
        start_swarm_process,
    )

    em = mission.emitter
    stages = build_stages(mission)  # before the swarm's clock starts running
    try:
        cfg = SwarmConfig(
            origin_lat_deg=mission.origin.lat_deg, origin_lon_deg=mission.origin.lon_deg,
            origin_alt_m=mission.origin.alt_m,
            vehicles=[
                VehicleConfig(sysid=v.sysid, start_x_m=v.start_x_m, start_y_m=v.start_y_m,
                              **({"faults": faults[v.sysid]} if faults and v.sysid in faults
                                 else {}))
                for v in mission.vehicles
            ],
            scenario=(Scenario.from_dict(mission.scenario.model_dump(exclude_defaults=True))
                      if mission.scenario is not None else None),
            rf=RfConfig(p0_dbm=em.p0_for_model_dbm, gamma=em.gamma, alpha=em.alpha,
                        sigma0_db=em.sigma0_db, rss_name=em.rss_name,
                        rate_hz=mission.sim.rss_rate_hz),
            speedup=float(speedup if speedup is not None else mission.sim.speedup),
            seed=int(seed if seed is not None else mission.sim.seed),
            base_port=0,
            signing_key=key.hex() if (key := _signing_key(mission)) is not None else None,
        )
    except SitlError as exc:
        raise InputError(f"the mission cannot be simulated: {exc}") from exc
    # the swarm in its own process, as a real SITL: sharing this one's GIL, at high speedups it
    # and the station starve each other (docs/sitl.md, "In a child process")
    with (start_swarm or start_swarm_process)(cfg) as swarm:
        vehicles = [
            v.model_copy(update={"connection": f"udpout:127.0.0.1:{port}"})
            for v, port in zip(mission.vehicles, swarm.ports, strict=True)
        ]
        flown = mission.model_copy(update={"vehicles": vehicles})
        return fly_mission(flown, out_dir, view=view, truth=swarm.emitter_truth,
                           settings=settings, stages=stages)


def cmd_sim(args: argparse.Namespace) -> int:
    """``gcs-loc sim MISSION.yaml [--out DIR] [--speedup X] [--seed N] [--quiet]``."""
    mission = load_mission(args.mission)
    out = args.out if args.out is not None else default_out_dir(mission.name)
    result = sim_mission(mission, out, args.speedup, args.seed,
                         _view(args.quiet, f"gcs-loc sim {mission.name}"))
    _report(result, out, args.quiet)
    return _exit_code(result)


def cmd_replay(args: argparse.Namespace) -> int:
    """``gcs-loc replay LOG.tlog [--mission M.yaml] [--out DIR] [--tick-s S] [--plan]``."""
    from gcs_loc.service.replay import replay_log

    mission = load_mission(args.mission) if args.mission is not None else None
    out = args.out
    if out is None:
        out = default_out_dir(f"{mission.name if mission else Path(args.log).stem}-replay")
    planning = None
    if args.plan:
        from gcs_loc.planning import SwarmState, build_planner
        from gcs_loc.prediction import build_predictor

        if mission is None:
            from gcs_loc.service.replay import default_mission, read_log

            # the planner needs a mission: the one a replay without a mission uses
            content = read_log(Path(args.log))
            if not content.rss_sysids:
                return cmd_replay(argparse.Namespace(**{**vars(args), "plan": False}))
            mission = default_mission(content, Path(args.log), args.tick_s)
        planning = (build_predictor(mission.predictor), build_planner(mission), SwarmState)
    view = NullView() if args.quiet else PrintView()
    summary = replay_log(Path(args.log), mission, out, args.tick_s, args.plan, view, planning)
    if not args.quiet:
        fin = summary["final_estimate"]
        where = (f"({fin['x_m']:.0f}, {fin['y_m']:.0f}) m" if fin["x_m"] is not None
                 else "no fix")
        print(f"replayed {summary['ticks']} ticks of {args.log}: final estimate {where}; "
              f"outputs in {out}")
    return 0


def _report(result: RunResult, out: Path, quiet: bool) -> None:
    if quiet:
        return
    s = result.summary

    def f(v: Any, unit: str) -> str:
        return f"{v:.1f} {unit}" if isinstance(v, float | int) else "—"

    print(
        f"{s['mission']}: {s['status']} after {s['ticks']} ticks; rmse {f(s['rmse_m'], 'm')}, "
        f"final error {f(s['final_error_m'], 'm')}, bound {f(s['crlb_rmse_m'], 'm')}; "
        f"min separation {f(s['min_separation_m'], 'm')}, max speed "
        f"{f(s['max_speed_mps'], 'm/s')}; outputs in {out}"
    )


