"""``gcs-loc`` command line (``docs/contracts.md`` §4, contract).

Exit codes: 0 success, 2 bad input, 3 a drone could not be reached or refused, 1 anything else.
Errors are printed as one sentence on stderr; ``--debug`` shows the traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from gcs_loc.errors import GcsLocError, InputError, MissionError, exit_code_for

__all__ = ["main", "build_parser"]


class _ArgumentParser(argparse.ArgumentParser):
    """argparse that raises :class:`InputError` (exit 2, one line) instead of printing usage."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise InputError(f"{self.prog}: {message}")


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return v


def _non_negative_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return v


def _non_negative_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (v >= 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return v


def _positive_int(text: str) -> int:
    v = _non_negative_int(text)
    if v == 0:
        raise argparse.ArgumentTypeError("must be > 0")
    return v


def _port(text: str) -> int:
    v = _positive_int(text)
    if v > 65535:
        raise argparse.ArgumentTypeError(f"must be a UDP port in 1..65535, got {text!r}")
    return v


def _ui_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` of ``--ui`` (host default 127.0.0.1)."""
    from gcs_loc.service.ui import parse_ui_address

    try:
        return parse_ui_address(text)
    except InputError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--ui: ")) from None


def _forward_connection(text: str) -> str:
    """``--forward CONN``: a UDP endpoint in pymavlink syntax."""
    from gcs_loc.link.forward import check_forward_connection

    try:
        return check_forward_connection(text)
    except InputError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--forward ")) from None


def _sysid_connection(text: str) -> tuple[int, str]:
    """``SYSID=CONNECTION`` of ``fly --connection`` (as MAVProxy's ``--master``, per drone)."""
    sysid, sep, conn = text.partition("=")
    if not sep or not sysid.strip().isdigit() or not conn.strip():
        raise argparse.ArgumentTypeError(f"expected SYSID=CONNECTION (e.g. "
                                         f"2=udpout:127.0.0.1:14560), got {text!r}")
    if not 1 <= int(sysid) <= 254:
        raise argparse.ArgumentTypeError(f"sysid must be in 1..254, got {sysid.strip()!r}")
    return int(sysid), conn.strip()


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("gcs-loc")
    except PackageNotFoundError:  # run from a source tree that is not installed
        return "unknown (not installed)"


def _experiment_names() -> str:
    from gcs_loc.experiments.definitions import EXPERIMENTS

    return ", ".join(EXPERIMENTS)


def build_parser() -> argparse.ArgumentParser:
    p = _ArgumentParser(prog="gcs-loc", description=__doc__.splitlines()[0])
    p.add_argument("--debug", action="store_true", help="show tracebacks on error")
    p.add_argument("--version", action="version", version=f"gcs-loc {_version()}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_ArgumentParser)

    v = sub.add_parser("validate", help="check mission files; print every problem; exit 2 if any")
    v.add_argument("missions", nargs="*", type=Path, metavar="MISSION.yaml")
    v.add_argument("--schema", action="store_true", help="print the mission JSON Schema")
    v.add_argument("--crlb", action="store_true", help="also print the CRLB of the start geometry")
    v.add_argument("--connection", type=_sysid_connection, action="append", default=[],
                   metavar="SYSID=CONN", help="check the mission as fly --connection flies it")
    v.add_argument("--base-port", type=_port, default=None, metavar="P",
                   help="check the mission as fly --base-port flies it")

    for name, help_ in (
        ("fly", "fly the mission against real (or externally started SITL) drones"),
        ("sim", "start the built-in SITL swarm on loopback and fly the mission against it"),
    ):
        c = sub.add_parser(name, help=help_)
        c.add_argument("mission", type=Path, metavar="MISSION.yaml")
        c.add_argument("--out", type=Path, default=None, help="output folder")
        c.add_argument("--overwrite", action="store_true",
                       help="replace the files of a run already in --out")
        c.add_argument("--quiet", action="store_true",
                       help="no live view; still print the output folder and the final answer")
        c.add_argument("--connect-timeout", type=_positive_float, default=None, metavar="S",
                       help="wall seconds to hear every drone before giving up (default 30)")
        if name == "fly":
            c.add_argument("--connection", type=_sysid_connection, action="append", default=[],
                           metavar="SYSID=CONN",
                           help="connection of the drone with that sysid, instead of the "
                                "mission's (repeatable)")
            c.add_argument("--base-port", type=_port, default=None, metavar="P",
                           help="drone i (in mission order, from 0) at udpout:127.0.0.1:P+10*i, "
                                "the ports of sitl-sim --base-port P")
        c.add_argument("--cot", default=None, metavar="URL",
                       help="send Cursor-on-Target events every tick to udp://HOST:PORT")
        c.add_argument("--ui", type=_ui_address, default=None, metavar="[HOST:]PORT",
                       help="serve the operator's live map and HTTP API there (host default "
                            "127.0.0.1; POSTs, and any call off loopback, need the token it "
                            "prints or $GCS_LOC_UI_TOKEN; docs/contracts.md §4.7)")
        c.add_argument("--ui-tiles", default=None, metavar="URL",
                       help="map tiles for --ui, a URL template such as "
                            "https://tiles.example/{z}/{x}/{y}.png (default: an offline "
                            "metric grid)")
        c.add_argument("--forward", type=_forward_connection, action="append", default=[],
                       metavar="CONN",
                       help="pass every drone's MAVLink traffic on to another ground station "
                            "(QGroundControl, MAVProxy), byte for byte, plus the emitter "
                            "estimate each tick as ADSB_VEHICLE callsign EMITTER; CONN is "
                            "udpout:HOST:PORT or udpin:HOST:PORT (repeatable; docs/contracts.md "
                            "§4.8)")
        c.add_argument("--forward-commands", action="store_true",
                       help="also relay what the --forward stations send to the drones "
                            "(default: dropped and counted, one commander)")
        if name == "sim":
            c.add_argument("--speedup", type=_positive_float, default=None)
            c.add_argument("--seed", type=_non_negative_int, default=None)
        if name == "fly":
            c.add_argument("--yes", action="store_true",
                           help="arm without asking the operator to confirm the plan (needed "
                                "when stdin is not a terminal; docs/contracts.md §4.1)")

    r = sub.add_parser("replay", help="rerun estimation on a recorded tlog")
    r.add_argument("log", type=Path, metavar="LOG.tlog")
    r.add_argument("--mission", type=Path, default=None)
    r.add_argument("--out", type=Path, default=None)
    r.add_argument("--overwrite", action="store_true",
                   help="replace the files of a run already in --out")
    r.add_argument("--tick-s", type=_positive_float, default=None)
    r.add_argument("--plan", action="store_true", help="also run the planner offline")
    r.add_argument("--truth", type=Path, default=None, metavar="TRUTH.json",
                   help="the static emitter's true position ({\"emitter\": {\"lat_deg\", "
                        "\"lon_deg\"}}, as convert-rss writes): errors go to track.csv and "
                        "summary.json")
    r.add_argument("--calibration", type=Path, default=None, metavar="CAL.json",
                   help="receiver calibration (offsets by system id, gamma; as convert-rss "
                        "--calibrate writes): offsets subtracted, gamma and the offsets' "
                        "remaining sd taken as priors (docs/realdata.md)")
    r.add_argument("--quiet", action="store_true")
    r.add_argument("--cot", default=None, metavar="URL",
                   help="send Cursor-on-Target events every tick to udp://HOST:PORT")
    r.add_argument("--ui", type=_ui_address, default=None, metavar="[HOST:]PORT",
                   help="serve the live map with a time slider over the replay's ticks (and "
                        "its HTTP API) there, until Ctrl-C (docs/contracts.md §4.7)")
    r.add_argument("--ui-tiles", default=None, metavar="URL",
                   help="map tiles for --ui, a URL template (default: an offline metric grid)")

    t = sub.add_parser("train", help="train the motion-mode CNN and per-mode RNNs")
    t.add_argument("--out", type=Path, default=None, help="weights file to write")
    t.add_argument("--seed", type=_non_negative_int, default=0)
    t.add_argument("--size", choices=("tiny", "default", "long", "ensemble2"), default="default")
    t.add_argument("--jobs", type=_positive_int, default=None,
                   help="members trained at once, one process each (default: one per member, "
                        "at most the CPUs); the result does not depend on it")
    t.add_argument("--quiet", action="store_true")

    c = sub.add_parser("convert-rss", help="convert real RSS recordings into tlogs for replay")
    c.add_argument("source", type=Path, metavar="SOURCE",
                   help="a POWDER recording (.json), a folder of them, or the BLE folder "
                        "(holding calibration_df.csv); see docs/realdata.md")
    c.add_argument("--out", type=Path, required=True, help="folder for the tlogs and sidecars")
    c.add_argument("--tag-height-m", type=_non_negative_float, default=0.5,
                   help="BLE: the robot's tag height above the floor, m (not in the data set)")
    c.add_argument("--calibrate", action="store_true",
                   help="also write <name>.calibration.json per recording: its receivers' "
                        "offsets and gamma fitted on the other recordings of SOURCE (leave one "
                        "out; needs at least 3 recordings), for replay --calibration")
    c.add_argument("--quiet", action="store_true")

    names = _experiment_names()
    e = sub.add_parser("experiment", help="Monte Carlo comparisons (paper Figs. 10-14)",
                       description=f"Monte Carlo comparisons of the paper. NAME is one of: "
                                   f"{names}.")
    e.add_argument("name", metavar="NAME", help=f"the experiment: {names}")
    e.add_argument("--runs", type=_positive_int, default=None)
    e.add_argument("--out", type=Path, default=None)
    e.add_argument("--engine", choices=("local", "ray"), default="local")
    e.add_argument("--workers", type=_positive_int, default=None)
    e.add_argument("--address", default=None)
    e.add_argument("--seeds", choices=("dev", "heldout"), default="dev",
                   help="seed split: dev (development and tuning, default) or heldout (the "
                        "published tables only; docs/RESULTS.md 'Seeds')")
    e.add_argument("--mission", type=Path, default=None, metavar="FILE",
                   help="the mission of the mission-based experiments (fig13, fig14, tables, "
                        "estimators, baselines; default missions/paper.yaml)")
    e.add_argument("--methods", default=None, metavar="PATTERNS",
                   help="run only the methods matching one of these comma-separated shell "
                        "patterns (e.g. 'single/*' of the channel sweep); the outputs cover "
                        "those")
    return p


def _cmd_validate(args: argparse.Namespace) -> int:
    from gcs_loc.mission import CheckScope, ConnectionOverrides, load_mission, mission_schema

    if args.schema:
        print(mission_schema())
        return 0
    if not args.missions:
        raise InputError("gcs-loc validate: give at least one MISSION.yaml (or --schema)")
    bad = 0
    overrides = None
    if args.connection or args.base_port is not None:
        overrides = ConnectionOverrides(args.base_port, dict(args.connection))
    for path in args.missions:
        try:
            mission = load_mission(path, CheckScope(), overrides)
        except MissionError as exc:
            bad += 1
            for line in exc.lines():
                print(line, file=sys.stderr)
            continue
        print(f"{path}: ok ({mission.name}: {len(mission.vehicles)} vehicles, {mission.ticks} ticks)")
        if args.crlb:
            print(f"  {_start_crlb_line(mission)}")
    return 2 if bad else 0


def _start_crlb_line(mission) -> str:  # type: ignore[no-untyped-def]
    """sqrt(trace CRLB) of the start geometry at the scenario's emitter start (or 1 km east)."""
    import numpy as np

    from gcs_loc.assembly import rss_model_of

    em = mission.emitter
    model = rss_model_of(mission)
    uav = np.array([[v.start_x_m, v.start_y_m, v.altitude_m] for v in mission.vehicles])
    if mission.scenario is not None:
        tgt = np.array([mission.scenario.emitter_start.x_m, mission.scenario.emitter_start.y_m])
    else:
        tgt = uav[:, :2].mean(axis=0) + np.array([1000.0, 0.0])
    tr = float(model.a_criterion(uav, tgt, unknown_p0=em.unknown_p0))
    bound = f"{np.sqrt(tr):.1f} m" if np.isfinite(tr) else "inf (degenerate geometry)"
    return (
        f"start geometry: emitter at ({tgt[0]:.0f}, {tgt[1]:.0f}) m, "
        f"sqrt(trace CRLB) = {bound} for one epoch of {len(uav)} drones"
    )


def _lazy(module: str, func: str) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        import importlib

        return int(getattr(importlib.import_module(module), func)(args))

    return run


HANDLERS: dict[str, Callable[[argparse.Namespace], int]] = {
    "validate": _cmd_validate,
    "fly": _lazy("gcs_loc.cli.run", "cmd_fly"),
    "sim": _lazy("gcs_loc.cli.run", "cmd_sim"),
    "replay": _lazy("gcs_loc.cli.run", "cmd_replay"),
    "train": _lazy("gcs_loc.cli.train", "cmd_train"),
    "experiment": _lazy("gcs_loc.cli.experiment", "cmd_experiment"),
    "convert-rss": _lazy("gcs_loc.tools.rss2tlog", "run"),
}


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    try:
        args = build_parser().parse_args(argv)
        return HANDLERS[args.command](args)
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM/SIGHUP (gcs_loc.cli.run.StopSignal)
        print(f"gcs-loc: {exc or 'interrupted'}", file=sys.stderr)
        return 128 + int(getattr(exc, "signum", 2))
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    except Exception as exc:  # noqa: BLE001 - the one place errors become exit codes
        if debug:
            raise
        msg = str(exc) if isinstance(exc, GcsLocError) else f"{type(exc).__name__}: {exc}"
        print(f"gcs-loc: error: {msg}", file=sys.stderr)
        return exit_code_for(exc)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
