"""Flying a mission: :func:`fly_mission` against the mission's drones, :func:`sim_mission`
against the built-in SITL swarm (the command handlers are in :mod:`gcs_loc.cli.run`)."""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gcs_loc.assembly import build_core, build_solver, start_of
from gcs_loc.errors import InputError
from gcs_loc.mission import Mission, signing_key_bytes
from gcs_loc.service.clock import HubVehicleClock
from gcs_loc.service.outputs import RunOutputs
from gcs_loc.service.runner import MissionRunner, RunnerSettings, RunResult
from gcs_loc.service.tick import TickSolver

__all__ = ["fly_mission", "sim_mission", "build_solver_for", "EXIT_ABORTED"]

EXIT_ABORTED = 130
# Sends of one COMMAND_LONG before it is given up (0.5 s apart). With 30 % loss each way a round
# trip succeeds with p = 0.49: the link's default of 4 sends loses a pre-flight of 15 commands
# about half the time; 12 sends (6 s at most) lose one in ~200 missions.
COMMAND_TRIES = 12


def _signing_key(mission: Mission) -> bytes | None:
    """The mission's 32-byte signing key (:func:`gcs_loc.mission.signing_key_bytes`)."""
    return signing_key_bytes(mission.signing_key)


def build_solver_for(mission: Mission, settings: RunnerSettings) -> Any:
    """The numeric tick of a flight: in a worker process (``settings.solver_process``, the
    default; warming up there at once) or in this one (cold; warmed on the runner's worker)."""
    if settings.solver_process:
        from gcs_loc.service.worker import ProcessTickSolver

        return ProcessTickSolver(mission, warm=True)
    return build_solver(mission)


def fly_mission(
    mission: Mission,
    out_dir: Path,
    view: Any = None,
    truth: Callable[[float], tuple[float, float]] | None = None,
    settings: RunnerSettings = RunnerSettings(),
    solver: Any = None,
    confirm: Callable[[str], bool] | None = None,
    commands: Any = None,
    forwarder: Any = None,
) -> RunResult:
    """Connect to the mission's drones and fly it; the outputs go to ``out_dir``.

    ``confirm(plan_text) -> bool`` is asked after the pre-flight checks, before anything is
    armed (``fly`` without ``--yes``); None does not ask. ``commands`` is the live map's
    :class:`gcs_loc.service.commands.CommandQueue` (``--ui``), None without one. ``forwarder``
    is the ``--forward`` endpoints (:class:`gcs_loc.link.forward.Forwarder`, owned by the
    caller), None without.

    ``solver`` is an already started (and warm) numeric tick (:func:`build_solver_for`), owned
    by the caller; without one it is built here and closed at the end (a worker process is
    waited for before anything is sent to a drone, so that a bad weights file or planner
    setting fails the run before arming; an in-process solver warms up during the pre-flight).
    """
    from gcs_loc.link import LinkHub, VehicleSpec

    key = _signing_key(mission)
    own = solver is None
    if own:
        solver = build_solver_for(mission, settings)
    try:
        if own and not isinstance(solver, TickSolver):
            solver.wait_ready()  # a bad weights file stops the run here, before the link opens
        warm = solver.warm_up if own and isinstance(solver, TickSolver) else None
        core = build_core(mission, solver, settings)
        outputs = RunOutputs(out_dir, len(mission.vehicles))
        specs = [VehicleSpec(sysid=v.sysid, connection=v.connection) for v in mission.vehicles]
        hub = LinkHub(specs, tlog_path=outputs.tlog_path, signing_key=key,
                      rss_name=mission.emitter.rss_name, command_tries=COMMAND_TRIES,
                      rss_range_dbm=(mission.emitter.rss_min_dbm, mission.emitter.rss_max_dbm),
                      forwarder=forwarder)
        try:
            with hub:
                clock = HubVehicleClock(hub, [v.sysid for v in mission.vehicles],
                                        settings.stall_timeout_s)
                runner = MissionRunner(
                    mission, hub, core, outputs, clock, view=view, truth=truth,
                    settings=settings,
                    warm_up=(lambda: warm(*start_of(mission))) if warm is not None else None,
                    confirm=confirm, commands=commands)
                return runner.run()
        finally:
            outputs.close()
    finally:
        if own and hasattr(solver, "close"):
            solver.close()


def sim_mission(
    mission: Mission,
    out_dir: Path,
    speedup: float | None = None,
    seed: int | None = None,
    view: Any = None,
    settings: RunnerSettings = RunnerSettings(),
    faults: dict[int, Any] | None = None,
    start_swarm: Callable[[Any], Any] | None = None,
    commands: Any = None,
    forwarder: Any = None,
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
    commands : CommandQueue, optional
        The live map's commands (``--ui``), as :func:`fly_mission`.
    forwarder : Forwarder, optional
        The ``--forward`` endpoints, as :func:`fly_mission`.
    """
    # the numeric tick built and warmed before the swarm's clock starts running
    solver = build_solver_for(mission, settings)
    try:
        if isinstance(solver, TickSolver):
            solver.warm_up(*start_of(mission))
        else:
            solver.wait_ready()
        return _fly_sim(mission, out_dir, speedup, seed, view, settings, faults, start_swarm,
                        solver, commands, forwarder)
    finally:
        if hasattr(solver, "close"):
            solver.close()


def _fly_sim(mission: Mission, out_dir: Path, speedup: float | None, seed: int | None,
             view: Any, settings: RunnerSettings, faults: dict[int, Any] | None,
             start_swarm: Callable[[Any], Any] | None, solver: Any,
             commands: Any = None, forwarder: Any = None) -> RunResult:
    from sitl_sim import (
        RfConfig,
        Scenario,
        SitlError,
        SwarmConfig,
        VehicleConfig,
        start_swarm_process,
    )

    em = mission.emitter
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
    default = functools.partial(start_swarm_process, nice=settings.sim_swarm_nice)
    with (start_swarm or default)(cfg) as swarm:
        vehicles = [
            v.model_copy(update={"connection": f"udpout:127.0.0.1:{port}"})
            for v, port in zip(mission.vehicles, swarm.ports, strict=True)
        ]
        flown = mission.model_copy(update={"vehicles": vehicles})
        return fly_mission(flown, out_dir, view=view, truth=swarm.emitter_truth,
                           settings=settings, solver=solver, commands=commands,
                           forwarder=forwarder)
