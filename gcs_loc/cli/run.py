"""Command handlers of ``gcs-loc fly``, ``gcs-loc sim`` and ``gcs-loc replay``.

Each returns the exit code (0 completed, 130 aborted by the operator) or raises a
:mod:`gcs_loc.errors` exception, which the command line prints as one sentence.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gcs_loc.errors import InputError
from gcs_loc.mission import CheckScope, ConnectionOverrides, Mission, load_mission
from gcs_loc.service.live import NullView, PrintView, RichLiveView
from gcs_loc.service.outputs import claim_out_dir
from gcs_loc.service.preflight import PreflightSettings
from gcs_loc.service.runner import RunnerSettings, RunResult
from gcs_loc.service.session import EXIT_ABORTED, fly_mission, sim_mission

__all__ = ["cmd_fly", "cmd_sim", "cmd_replay"]


def _view(quiet: bool, title: str) -> Any:
    if quiet:
        return NullView()
    if sys.stderr.isatty():
        return RichLiveView(title)
    return PrintView()


class StopSignal(KeyboardInterrupt):
    """SIGTERM or SIGHUP (what systemd, docker, ``timeout`` and a closed terminal send): ends
    a flight as Ctrl-C does — every drone is sent home, the summary says ``aborted`` — and the
    command exits 128 + the signal's number (143, 129)."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"stopped by {signal.Signals(signum).name}")
        self.signum = int(signum)


def _raise_stop(signum: int, _frame: object) -> None:
    # the first stop signal ends the flight; later ones (systemd and docker repeat theirs, an
    # impatient operator presses Ctrl-C) must not cut short the drones' return
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    raise StopSignal(signum)


def _stop_on_signals() -> None:
    """SIGTERM and SIGHUP end the flight like Ctrl-C (main thread only, where handlers run)."""
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, _raise_stop)


def _exit_code(result: RunResult) -> int:
    if result.status == "failed" and result.error is not None:
        raise result.error
    if result.status == "aborted" and isinstance(result.error, StopSignal):
        return 128 + result.error.signum
    return EXIT_ABORTED if result.status == "aborted" else 0


def _cot_sender(url: str | None) -> Any:
    """The ``--cot`` sender (None without the option); a bad URL is bad input (exit 2)."""
    if url is None:
        return None
    from gcs_loc.link.cot import CotUdpSender, parse_cot_url

    return CotUdpSender(parse_cot_url(url))


def _with_cot(view: Any, sender: Any, mission: Mission) -> Any:
    """``view``, wrapped to also send every tick as CoT events when ``--cot`` is given."""
    if sender is None:
        return view
    from gcs_loc.geo import LocalFrame
    from gcs_loc.service.cot import CotView

    o = mission.origin
    return CotView(view, sender, LocalFrame(o.lat_deg, o.lon_deg, o.alt_m), mission.name,
                   [(v.id, v.sysid, v.altitude_m) for v in mission.vehicles],
                   mission.planner.tick_s)


def _forwarder(args: argparse.Namespace, mission: Mission) -> Any:
    """The ``--forward`` endpoints, opened (None without the option); bad input (exit 2) when
    one cannot be opened, or ``--forward-commands`` comes without ``--forward``."""
    conns = list(getattr(args, "forward", None) or [])
    if not conns:
        if getattr(args, "forward_commands", False):
            raise InputError("--forward-commands needs --forward CONN")
        return None
    from gcs_loc.link.forward import Forwarder
    from gcs_loc.mission import signing_key_bytes

    return Forwarder(conns, commands=bool(getattr(args, "forward_commands", False)),
                     estimate_sysids=[v.sysid for v in mission.vehicles],
                     signing_key=signing_key_bytes(mission.signing_key))


def _with_forward(view: Any, forwarder: Any, mission: Mission) -> Any:
    """``view``, wrapped to also send the estimate every tick when ``--forward`` is given."""
    if forwarder is None:
        return view
    from gcs_loc.geo import LocalFrame
    from gcs_loc.service.forward import ForwardView

    o = mission.origin
    return ForwardView(view, forwarder, LocalFrame(o.lat_deg, o.lon_deg, o.alt_m))


class LiveMap:
    """``--ui [HOST:]PORT``: the operator's live map and HTTP API (docs/contracts.md §4.7)
    beside the flight; without ``--ui`` it passes the view through and does nothing.

    ``view`` is the view to fly with, ``commands`` the queue the runner drains (None without
    ``--ui``); :meth:`finish` tells the page how the run ended, :meth:`close` stops the server.
    """

    def __init__(self, args: argparse.Namespace, mission: Mission, view: Any,
                 replay: bool = False) -> None:
        self.view, self.commands, self.state, self.server = view, None, None, None
        address = getattr(args, "ui", None)
        if address is None:
            return
        from gcs_loc.service.commands import CommandQueue
        from gcs_loc.service.ui import UiServer, UiState, UiView, static_of_mission

        self.state = UiState(static_of_mission(mission, getattr(args, "ui_tiles", None),
                                               replay))
        self.commands = CommandQueue()
        self.server = UiServer(address[0], address[1], self.state, self.commands).start()
        self.view = UiView(view, self.state, mission)
        gets = "" if self.server.loopback else "; every /api call needs the token too"
        if replay:
            gets = ("; the replay's ticks stay on it until Ctrl-C" if self.server.loopback
                    else "; every /api call needs the token; on it until Ctrl-C")
        # on stderr with --quiet too: the operator needs the address and the token
        print(f"gcs-loc: operator's map on {self.server.url}?token={self.server.token} "
              f"(commands need the token{gets})", file=sys.stderr, flush=True)

    @staticmethod
    def check(args: argparse.Namespace) -> None:
        """The options' combination, before anything is created."""
        if getattr(args, "ui_tiles", None) is not None and getattr(args, "ui", None) is None:
            raise InputError("--ui-tiles needs --ui [HOST:]PORT")

    def finish(self, result: RunResult) -> None:
        if self.state is not None:
            self.state.finish(result.summary)

    def close(self) -> None:
        if self.server is not None:
            self.server.stop()


def _settings(args: argparse.Namespace) -> RunnerSettings:
    """The runner's settings with ``--connect-timeout`` applied."""
    if getattr(args, "connect_timeout", None) is None:
        return RunnerSettings()
    return RunnerSettings(preflight=PreflightSettings(ready_timeout_s=args.connect_timeout))


def _stdin_is_terminal() -> bool:
    try:
        return sys.stdin is not None and sys.stdin.isatty()
    except (OSError, ValueError):
        return False


def _ask_operator(plan: str) -> bool:
    """The operator's yes to ``plan`` on the terminal (anything but y/yes is a no)."""
    # whole lines: the live view passes stderr through line by line
    sys.stderr.write(f"{plan}.\nArm and fly? Type y and Enter to arm, anything else stops [y/N]\n")
    sys.stderr.flush()
    try:
        answer = sys.stdin.readline()
    except (OSError, ValueError):
        return False
    return answer.strip().lower() in ("y", "yes")


def cmd_fly(args: argparse.Namespace) -> int:
    """``gcs-loc fly MISSION.yaml [--out DIR] [--overwrite] [--connection SYSID=CONN]...
    [--base-port P] [--connect-timeout S] [--quiet] [--yes] [--cot URL]
    [--ui [HOST:]PORT [--ui-tiles URL]] [--forward CONN]... [--forward-commands]``."""
    overrides = ConnectionOverrides(getattr(args, "base_port", None),
                                    dict(getattr(args, "connection", None) or []))
    LiveMap.check(args)
    mission = load_mission(args.mission, CheckScope(), overrides)
    if not args.yes and not _stdin_is_terminal():
        raise InputError("fly asks the operator to confirm before arming, and stdin is not a "
                         "terminal: pass --yes to fly without asking")
    out = claim_out_dir(args.out, mission.name, getattr(args, "overwrite", False))
    return _run_with_outputs(
        args, mission, out, f"gcs-loc fly {mission.name}",
        lambda view, commands, forwarder: fly_mission(
            mission, out, view, settings=_settings(args),
            confirm=None if args.yes else _ask_operator,
            commands=commands, forwarder=forwarder))


def _run_with_outputs(args: argparse.Namespace, mission: Mission, out: Path, title: str,
                      run: Callable[[Any, Any, Any], RunResult]) -> int:
    """Fly ``run(view, commands, forwarder)`` with the run's outputs around it: the terminal view,
    CoT, the live map and the forwarder, each closed whatever happens; then the report and the
    exit code."""
    sender = _cot_sender(getattr(args, "cot", None))
    forwarder = None
    _stop_on_signals()
    live: LiveMap | None = None
    try:
        forwarder = _forwarder(args, mission)
        view = _with_cot(_view(args.quiet, title), sender, mission)
        live = LiveMap(args, mission, _with_forward(view, forwarder, mission))
        result = run(live.view, live.commands, forwarder)
        live.finish(result)
    finally:
        if live is not None:
            live.close()
        if sender is not None:
            sender.close()
        if forwarder is not None:
            forwarder.close()
    _report(result, out, args.quiet)
    return _exit_code(result)


def cmd_sim(args: argparse.Namespace) -> int:
    """``gcs-loc sim MISSION.yaml [--out DIR] [--overwrite] [--speedup X] [--seed N]
    [--quiet] [--cot URL] [--ui [HOST:]PORT [--ui-tiles URL]] [--forward CONN]...
    [--forward-commands]``."""
    # the swarm gets its own loopback ports: the mission's connection strings are not used
    LiveMap.check(args)
    mission = load_mission(args.mission, CheckScope(links=False))
    out = claim_out_dir(args.out, mission.name, getattr(args, "overwrite", False))
    return _run_with_outputs(
        args, mission, out, f"gcs-loc sim {mission.name}",
        lambda view, commands, forwarder: sim_mission(
            mission, out, args.speedup, args.seed, view, settings=_settings(args),
            commands=commands, forwarder=forwarder))


def cmd_replay(args: argparse.Namespace) -> int:
    """``gcs-loc replay LOG.tlog [--mission M.yaml] [--out DIR] [--tick-s S] [--plan]
    [--truth T.json] [--calibration C.json]``."""
    from gcs_loc.service.replay import read_truth, replay_log

    truth = read_truth(args.truth) if getattr(args, "truth", None) is not None else None
    calibration = None
    if getattr(args, "calibration", None) is not None:
        from gcs_loc.tools.calibration import read_calibration

        calibration = read_calibration(args.calibration)

    mission = (load_mission(args.mission, CheckScope(links=False))
               if args.mission is not None else None)
    name = f"{mission.name if mission else Path(args.log).stem}-replay"
    planning = None
    if args.plan:
        from gcs_loc.assembly import build_planner
        from gcs_loc.prediction import build_predictor

        if mission is None:
            from gcs_loc.service.replay import default_mission, read_log

            # the planner needs a mission: the one a replay without a mission uses
            content = read_log(Path(args.log))
            if not content.rss_sysids:
                return cmd_replay(argparse.Namespace(**{**vars(args), "plan": False}))
            mission = default_mission(content, Path(args.log), args.tick_s)
        planning = (build_predictor(mission.predictor), build_planner(mission))
    view: Any = NullView() if args.quiet else PrintView()
    LiveMap.check(args)
    out = claim_out_dir(args.out, name, getattr(args, "overwrite", False))
    sender = _cot_sender(getattr(args, "cot", None))
    live: LiveMap | None = None
    try:
        if sender is not None or getattr(args, "ui", None) is not None:
            if mission is None:
                from gcs_loc.service.replay import default_mission, read_log

                # the events need the drones and the origin: the mission a replay without one
                # builds (a log without RSS is refused by replay_log below, as without --cot)
                content = read_log(Path(args.log))
                if content.rss_sysids:
                    mission = default_mission(content, Path(args.log), args.tick_s)
            if mission is not None:
                view = _with_cot(view, sender, mission)
                live = LiveMap(args, mission, view, replay=True)
                view = live.view
        summary = replay_log(Path(args.log), mission, out, args.tick_s, args.plan, view,
                             planning, truth_deg=truth, calibration=calibration)
        if live is not None and live.state is not None:
            live.state.finish(summary)
            _serve_until_interrupted(summary, out)
    finally:
        if live is not None:
            live.close()
        if sender is not None:
            sender.close()
    fin = summary["final_estimate"]  # printed with --quiet too: the answer and the folder
    where = (f"({fin['x_m']:.0f}, {fin['y_m']:.0f}) m" if fin["x_m"] is not None else "no fix")
    err = summary["final_error_m"]
    versus = f", final error {err:.1f} m from the truth" if err is not None else ""
    print(f"replayed {summary['ticks']} ticks of {args.log}: final estimate {where}"
          f"{versus}; outputs in {out}")
    return 0


def _serve_until_interrupted(summary: dict[str, Any], out: Path) -> None:
    """``replay --ui``: the map stays up, with its time slider, until Ctrl-C or SIGTERM."""
    print(f"gcs-loc: replayed {summary['ticks']} ticks (outputs in {out}); the map stays up "
          "until Ctrl-C", file=sys.stderr, flush=True)
    _stop_on_signals()
    try:
        threading.Event().wait()
    except KeyboardInterrupt:
        pass


def _last_tick_error_m(out: Path) -> float | None:
    """``err_m`` of the last row of ``track.csv`` (None when unknown or absent)."""
    import csv

    try:
        with open(out / "track.csv", newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except OSError:
        return None
    cell = rows[-1].get("err_m", "") if rows else ""
    return float(cell) if cell else None


def _report(result: RunResult, out: Path, quiet: bool) -> None:
    """The end of a run: the emitter estimate in lat/lon and where the outputs are (also with
    ``--quiet``), then, without it, the figures of the run."""
    s = result.summary

    def f(v: Any, unit: str) -> str:
        return f"{v:.1f} {unit}" if isinstance(v, float | int) else "—"

    fin = s.get("final_estimate") or {}
    if fin.get("lat_deg") is not None:
        answer = (f"emitter at {fin['lat_deg']:.6f}, {fin['lon_deg']:.6f} "
                  f"(local {fin['x_m']:.0f}, {fin['y_m']:.0f} m)")
        ell = fin.get("ellipse95") or {}
        if all(isinstance(ell.get(k), float | int) for k in
               ("semi_major_m", "semi_minor_m", "orientation_deg")):
            answer += (f", 95 % ellipse {ell['semi_major_m']:.0f} × {ell['semi_minor_m']:.0f} m "
                       f"(major axis {ell['orientation_deg']:.0f}° from east)")
    else:
        answer = "no emitter fix"
    print(f"{s['mission']}: {s['status']} after {s['ticks']} ticks; {answer}; outputs in {out}")
    if quiet:
        return
    print(
        f"  error: rmse {f(s['rmse_m'], 'm')}, final {f(s['final_error_m'], 'm')} (mean of "
        f"the last 10 ticks), last tick {f(_last_tick_error_m(out), 'm')}; bound "
        f"{f(s['crlb_rmse_m'], 'm')}; min separation {f(s['min_separation_m'], 'm')}, "
        f"max speed {f(s['max_speed_mps'], 'm/s')}"
    )
    events = s.get("safety_events") or []
    if events:
        print(f"{len(events)} safety event(s), {s.get('separation_violations', 0)} separation "
              "violation(s): see safety_events in summary.json")


