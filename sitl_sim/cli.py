"""``sitl-sim``: run the SITL swarm alone, for MAVProxy, QGroundControl, MAVSDK or your scripts.

Vehicle i (0-based) listens on UDP ``127.0.0.1:(P + 10 i)`` with system id ``i + 1``; connect a
client with ``udpout:127.0.0.1:PORT`` (pymavlink / MAVProxy ``--master``) or
``udpout://127.0.0.1:PORT`` (MAVSDK). Exit codes: 0 normal end (``--duration-s`` reached, Ctrl-C,
SIGTERM), 2 bad arguments, 1 anything else. Errors are one line on stderr.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

from sitl_sim.config import FaultConfig, RfConfig, SwarmConfig, VehicleConfig, parse_signing_key
from sitl_sim.errors import SitlConfigError, SitlError
from sitl_sim.scenario import Scenario
from sitl_sim.swarm import Swarm

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise SitlConfigError(f"{self.prog}: {message}")


def _floats(text: str, n_min: int, n_max: int, what: str) -> list[float]:
    try:
        vals = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what}: not numbers: {text!r}") from None
    if not n_min <= len(vals) <= n_max or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"{what}: expected {n_min}..{n_max} finite numbers, got {text!r}")
    return vals


def _pos_float(text: str) -> float:
    v = _floats(text, 1, 1, "value")[0]
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return v


def _nonneg_float(text: str) -> float:
    v = _floats(text, 1, 1, "value")[0]
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return v


def _int_range(lo: int, hi: int):
    def conv(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be in {lo}..{hi}, got {v}")
        return v
    return conv


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="sitl-sim", description=__doc__.splitlines()[0])
    p.add_argument("--vehicles", type=_int_range(1, 250), default=1, help="number of vehicles M")
    p.add_argument("--base-port", type=_int_range(0, 65535), default=14550,
                   help="vehicle i listens on P + 10 i (0: free ports, printed)")
    p.add_argument("--speedup", type=_pos_float, default=1.0, help="sim seconds per wall second")
    p.add_argument("--scenario", type=Path, default=None,
                   help="YAML scenario (or a mission file with a scenario: section)")
    p.add_argument("--mission", type=Path, default=None,
                   help="take origin, vehicle starts/sysids, emitter model and scenario from a "
                        "gcs-loc mission file")
    p.add_argument("--signing-key", default=None, metavar="HEX", help="32-byte key, 64 hex digits")
    p.add_argument("--seed", type=_int_range(0, 2**32 - 1), default=0)
    p.add_argument("--origin", default=None, metavar="LAT,LON,ALT",
                   help="local frame origin (default 47.397742,8.545594,488)")
    p.add_argument("--spacing-m", type=_nonneg_float, default=10.0,
                   help="vehicles start on a line east of the origin, this far apart")
    p.add_argument("--truth-csv", type=Path, default=None, help="write the truth CSV here")
    p.add_argument("--duration-s", type=_pos_float, default=None,
                   help="stop when sim time reaches this (s); default: run until Ctrl-C")
    p.add_argument("--physics-dt-s", type=_pos_float, default=0.1)
    p.add_argument("--out-udp", default=None, metavar="HOST:PORT",
                   help="also stream to this address from the start (QGroundControl on 14550; "
                        "then use another --base-port)")
    rf = p.add_argument_group("emitter / RSS")
    rf.add_argument("--p0-dbm", type=float, default=None)
    rf.add_argument("--gamma", type=float, default=None)
    rf.add_argument("--alpha", type=float, default=None)
    rf.add_argument("--sigma0-db", type=float, default=None)
    rf.add_argument("--rss-rate-hz", type=_pos_float, default=None)
    rf.add_argument("--rss-name", default=None)
    f = p.add_argument_group("fault injection (per vehicle; all vehicles unless --fault-sysids)")
    f.add_argument("--fault-sysids", default=None, metavar="1,3", help="vehicles the faults apply to")
    f.add_argument("--loss-pct", type=_nonneg_float, default=0.0, help="datagram loss, %% each way")
    f.add_argument("--latency-s", type=_nonneg_float, default=0.0, help="added delay, each way")
    f.add_argument("--silent", default=None, metavar="T1,T2", help="radio silent in sim time [T1, T2)")
    f.add_argument("--gps-glitch", default=None, metavar="T,DX,DY,DUR",
                   help="reported position jumps by (DX east, DY north) m at T for DUR s")
    f.add_argument("--rss-outliers", default=None, metavar="FRACTION,DB",
                   help="add DB dB to this fraction of RSS samples")
    f.add_argument("--gps-fix-type", type=_int_range(0, 6), default=3,
                   help="GPS_RAW_INT fix_type reported (below 3: no home, arming denied)")
    f.add_argument("--ekf-bad", action="store_true", help="EKF unhealthy (arming denied)")
    b = p.add_argument_group("battery (every vehicle)")
    b.add_argument("--battery-mah", type=_pos_float, default=20000.0, help="capacity, mAh")
    b.add_argument("--battery-start-pct", type=_nonneg_float, default=100.0,
                   help="charge at the start, %%")
    b.add_argument("--battery-low-mah", type=_nonneg_float, default=0.0,
                   help="BATT_LOW_MAH: low-battery failsafe (RTL) below this remaining; 0 off")
    p.add_argument("--quiet", action="store_true", help="print only errors")
    return p


def _mission_overrides(path: Path) -> dict:
    """Origin, vehicles, emitter and scenario from a gcs-loc mission YAML (read as plain data)."""
    import yaml

    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise SitlConfigError(f"{path}: cannot read mission file ({e.strerror})") from None
    except yaml.YAMLError:
        raise SitlConfigError(f"{path}: not valid YAML") from None
    if not isinstance(data, dict) or "vehicles" not in data or "origin" not in data:
        raise SitlConfigError(f"{path}: not a mission file (needs origin and vehicles)")
    try:
        o = data["origin"]
        out = dict(origin=(float(o["lat_deg"]), float(o["lon_deg"]), float(o.get("alt_m", 0.0))),
                   vehicles=[(int(v["sysid"]), float(v["start_x_m"]), float(v["start_y_m"]))
                             for v in data["vehicles"]])
    except (KeyError, TypeError, ValueError) as e:
        raise SitlConfigError(f"{path}: bad origin or vehicles ({e})") from None
    em = data.get("emitter") or {}
    rf = {}
    for k in ("gamma", "alpha", "sigma0_db", "rss_name"):
        if k in em:
            rf[k] = em[k]
    if "p0_dbm" in em:
        rf["p0_dbm"] = em["p0_guess_dbm"] if em["p0_dbm"] == "unknown" else em["p0_dbm"]
    sim = data.get("sim") or {}
    if "rss_rate_hz" in sim:
        rf["rate_hz"] = sim["rss_rate_hz"]
    out["rf"] = rf
    if data.get("scenario") is not None:
        out["scenario"] = Scenario.from_dict(data["scenario"])
    return out


def config_from_args(a: argparse.Namespace) -> SwarmConfig:
    """Build the :class:`SwarmConfig` the parsed arguments describe."""
    origin = (47.397742, 8.545594, 488.0)
    rf_kw: dict = {}
    scenario = None
    starts = [(i + 1, a.spacing_m * i, 0.0) for i in range(a.vehicles)]
    if a.mission is not None:
        mo = _mission_overrides(a.mission)
        origin, starts, rf_kw = mo["origin"], mo["vehicles"], mo["rf"]
        scenario = mo.get("scenario")
    if a.origin is not None:
        try:
            origin = tuple(_floats(a.origin, 2, 3, "--origin")) + ((0.0,) if a.origin.count(",") == 1 else ())
        except argparse.ArgumentTypeError as e:
            raise SitlConfigError(f"sitl-sim: {e}") from None
    if a.scenario is not None:
        scenario = Scenario.from_yaml(a.scenario)
    for k in ("p0_dbm", "gamma", "alpha", "sigma0_db", "rss_name"):
        if getattr(a, k) is not None:
            rf_kw[k] = getattr(a, k)
    if a.rss_rate_hz is not None:
        rf_kw["rate_hz"] = a.rss_rate_hz
    faults = _faults_from_args(a)
    fault_ids = None
    if a.fault_sysids:
        try:
            fault_ids = {int(x) for x in a.fault_sysids.split(",")}
        except ValueError:
            raise SitlConfigError(f"sitl-sim: --fault-sysids: not integers: {a.fault_sysids!r}") from None
    vehicles = [VehicleConfig(sysid=s, start_x_m=x, start_y_m=y, battery_mah=a.battery_mah,
                              battery_start_pct=a.battery_start_pct,
                              battery_low_mah=a.battery_low_mah,
                              faults=faults if fault_ids is None or s in fault_ids else FaultConfig())
                for s, x, y in starts]
    return SwarmConfig(origin_lat_deg=origin[0], origin_lon_deg=origin[1], origin_alt_m=origin[2],
                       vehicles=vehicles, scenario=scenario, rf=RfConfig(**rf_kw),
                       speedup=a.speedup, seed=a.seed, base_port=a.base_port,
                       physics_dt_s=a.physics_dt_s, signing_key=parse_signing_key(a.signing_key),
                       truth_csv=a.truth_csv, udp_out=a.out_udp)


def _faults_from_args(a: argparse.Namespace) -> FaultConfig:
    kw: dict = dict(loss_pct=a.loss_pct, latency_s=a.latency_s, gps_fix_type=a.gps_fix_type,
                    ekf_unhealthy=a.ekf_bad)
    try:
        if a.silent:
            t1, t2 = _floats(a.silent, 2, 2, "--silent")
            kw.update(silent_from_s=t1, silent_to_s=t2)
        if a.gps_glitch:
            g = _floats(a.gps_glitch, 1, 4, "--gps-glitch")
            kw["gps_glitch_at_s"] = g[0]
            if len(g) >= 3:
                kw["gps_glitch_offset_m"] = (g[1], g[2])
            if len(g) == 4:
                kw["gps_glitch_duration_s"] = g[3]
        if a.rss_outliers:
            fr, db = _floats(a.rss_outliers, 2, 2, "--rss-outliers")
            kw.update(rss_outlier_fraction=fr, rss_outlier_db=db)
    except argparse.ArgumentTypeError as e:
        raise SitlConfigError(f"sitl-sim: {e}") from None
    return FaultConfig(**kw)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``sitl-sim``; returns the exit code."""
    try:
        args = build_parser().parse_args(argv)
        cfg = config_from_args(args)
    except SitlConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        swarm = Swarm(cfg)
    except SitlConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except SitlError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    def _on_signal(signum, frame):  # noqa: ARG001
        swarm.request_stop()

    old = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, _on_signal)
    try:
        swarm.start()
        if not args.quiet:
            for v, port in zip(cfg.vehicles, swarm.ports, strict=True):
                print(f"vehicle sysid {v.sysid}: udp {cfg.host}:{port}  "
                      f"(mavproxy.py --master=udpout:{cfg.host}:{port})", flush=True)
            print(f"sitl-sim: {len(cfg.vehicles)} vehicles, speedup {cfg.speedup:g}; "
                  "Ctrl-C to stop", flush=True)
        if args.duration_s is not None:
            swarm.stop_at(args.duration_s)
        swarm.wait()
        swarm.stop()
        if not args.quiet:
            print(f"sitl-sim: stopped at sim time {swarm.sim_time_s:.1f} s", flush=True)
        return 0
    except SitlError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        try:
            swarm.stop()
        except SitlError:
            pass


if __name__ == "__main__":
    sys.exit(main())
