"""The checks of a mission beyond its schema, shared by ``validate``, ``fly`` and ``sim``.

``docs/contracts.md`` §6.1: every problem is reported with its key path, all in one pass. The
schema (:mod:`gcs_loc.mission.models`) checks each value; this module checks what needs several
values or the machine: connection strings (§3.2), serial devices, the signing key (§3.1), the
weights file, and the geometry (a simple geofence polygon holding the starts and the emitter's
start, starts outside the obstacles, obstacles that leave room to fly).
"""

from __future__ import annotations

import ipaddress
import os
import re
import stat
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from gcs_loc.errors import InputError, MissionError
from gcs_loc.mission.models import Constraints, Predictor, Scenario, Vehicle, identity_problem

__all__ = [
    "CheckScope",
    "connection_problem",
    "signing_key_bytes",
    "signing_key_problem",
    "weights_problem",
    "geometry_problems",
    "identity_problems",
]

Problem = tuple[str, str]
_HOST = re.compile(r"^[A-Za-z0-9]([A-Za-z0-9-]{0,62})(\.[A-Za-z0-9]([A-Za-z0-9-]{0,62}))*\.?$")
_NET_KINDS = ("udpin", "udp", "udpout", "tcp")
_UNSUPPORTED_KINDS = ("tcpin", "udpbcast", "mcast", "ws", "wsserver", "uds")
# Baud rates POSIX termios knows (the serial port refuses any other).
_BAUDS = (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000,
          921600, 1000000, 1152000, 1500000, 2000000, 2500000, 3000000, 3500000, 4000000)
# Cells per side of the grid on which the obstacles' cover of the geofence is tested.
COVER_GRID = 100
MAX_KEY_FILE_BYTES = 4096


@dataclass(frozen=True)
class CheckScope:
    """Which of the machine-dependent checks run.

    Attributes
    ----------
    links : bool
        Connection strings parsed and range-checked, serial devices present (``fly`` and
        ``validate``; ``sim`` replaces the connections by its own swarm's).
    files : bool
        The signing-key file and the weights file read.
    """

    links: bool = True
    files: bool = True


def connection_problem(connection: str) -> str | None:
    """What is wrong with a pymavlink-style connection string (§3.2), or ``None``."""
    kind, sep, rest = connection.partition(":")
    kind = kind.lower()
    if sep and kind in _UNSUPPORTED_KINDS:
        return f"connection kind {kind!r} of {connection!r} is not supported"
    if sep and kind in _NET_KINDS:
        host, sep2, port = rest.rpartition(":")
        if not sep2 or not port.isdigit():
            return f"{connection!r} must be of the form {kind}:HOST:PORT"
        if not 1 <= int(port) <= 65535:
            return f"port {port} of {connection!r} is not in 1..65535"
        if not host and kind in ("udpout", "tcp"):
            return f"{connection!r} names no host to send to"
        if host and not _valid_host(host):
            return f"host {host!r} of {connection!r} is neither an IPv4 address nor a host name"
        return None
    device, _, baud = connection.partition(",")
    if baud and not (baud.isdigit() and int(baud) in _BAUDS):
        return f"baud rate {baud!r} of {connection!r} is not one of {', '.join(map(str, _BAUDS))}"
    try:
        st = os.stat(device)
    except (OSError, ValueError):
        return (f"{connection!r} is neither udpin:/udpout:/tcp:HOST:PORT nor an existing serial "
                "device")
    if not stat.S_ISCHR(st.st_mode):
        return f"{device} is not a serial device (not a character device)"
    # Linux says which class a character device is in without opening it (opening a serial
    # port can reset an autopilot); pseudo-terminals have no entry and pass
    cls = Path(f"/sys/dev/char/{os.major(st.st_rdev)}:{os.minor(st.st_rdev)}/subsystem")
    if cls.exists() and cls.resolve().name != "tty":
        return f"{device} is not a serial device (a {cls.resolve().name} device)"
    return None


def _valid_host(host: str) -> bool:
    """An IPv4 address or a host name (the link opens IPv4 sockets only)."""
    try:
        ipaddress.IPv4Address(host)
        return True
    except ValueError:
        return (bool(_HOST.match(host)) and len(host) <= 253
                and not host.replace(".", "").isdigit())  # 300.1.2.3 is no name either


def signing_key_bytes(value: str | None) -> bytes | None:
    """The 32-byte MAVLink 2 signing key of ``signing_key`` (§3.1, §6.2).

    ``value`` is 64 hex digits, or the path of a file holding them or the 32 raw bytes.

    Raises
    ------
    InputError
        A file that cannot be read, or no 32-byte key.
    """
    if value is None:
        return None
    text = value.strip()
    raw: bytes | None = None
    if len(text) != 64:
        path = Path(text).expanduser()
        if path.is_file():
            from gcs_loc.mission.reading import read_bounded

            try:
                data = read_bounded(path, MAX_KEY_FILE_BYTES)
            except MissionError as exc:
                raise InputError(f"cannot read the signing key file {path}: "
                                 f"{exc.problems[0][1]}") from None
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


def signing_key_problem(value: str) -> str | None:
    """Why ``signing_key`` gives no key, or ``None``."""
    try:
        signing_key_bytes(value)
    except InputError as exc:
        return str(exc).removeprefix("signing_key ")
    return None


def weights_problem(predictor: Predictor) -> str | None:
    """Why ``predictor.weights`` cannot be loaded, or ``None`` (checked for ``nn`` only)."""
    if predictor.method != "nn" or predictor.weights is None:
        return None
    path = Path(predictor.weights)
    if not path.is_file():
        return f"weights file not found: {path}"
    from gcs_loc.errors import WeightsError
    from gcs_loc.prediction.store import load_weights

    try:
        load_weights(path)
    except WeightsError as exc:
        return str(exc)
    return None


def identity_problems(vehicles: Sequence[Vehicle]) -> list[Problem]:
    """Unique ids and sysids (the same sentence as the schema's, at the mission's top level)."""
    msg = identity_problem([v.id for v in vehicles], [v.sysid for v in vehicles])
    return [("", msg)] if msg is not None else []


def _fence_array(fence: Sequence[tuple[float, float]]) -> NDArray[np.float64]:
    """(V, 2) vertices without consecutive repeats (nor a closing copy of the first)."""
    pts = np.asarray(fence, dtype=np.float64).reshape(-1, 2)
    keep = np.any(pts != np.roll(pts, 1, axis=0), axis=1)
    keep[0] = True
    return pts[keep] if keep.sum() >= 1 else pts[:1]


def _inside(pts_m: NDArray[np.float64], poly_m: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Even-odd test of (N, 2) points against a (V, 2) polygon; points on an edge are inside.

    Done in blocks of points so that no temporary exceeds ~1e6 elements.
    """
    block = max(1, 1_000_000 // max(len(poly_m), 1))
    return np.concatenate([_inside_block(pts_m[i:i + block], poly_m)
                           for i in range(0, len(pts_m), block)] or [np.zeros(0, dtype=bool)])


def _inside_block(pts_m: NDArray[np.float64], poly_m: NDArray[np.float64]) -> NDArray[np.bool_]:
    a = poly_m[None, :, :]
    b = np.roll(poly_m, -1, axis=0)[None, :, :]
    p = pts_m[:, None, :]
    ax, ay, bx, by = a[..., 0], a[..., 1], b[..., 0], b[..., 1]
    px, py = p[..., 0], p[..., 1]
    straddle = (ay > py) != (by > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = ax + (py - ay) * (bx - ax) / (by - ay)
    odd = (np.count_nonzero(straddle & (px < x_cross), axis=1) % 2) == 1
    ex, ey = bx - ax, by - ay
    length2 = ex * ex + ey * ey
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.clip(((px - ax) * ex + (py - ay) * ey) / length2, 0.0, 1.0)
    d2 = (ax + t * ex - px) ** 2 + (ay + t * ey - py) ** 2
    scale = float(np.max(np.abs(poly_m))) if poly_m.size else 1.0
    on_edge = np.any(d2 <= (1e-9 * max(scale, 1.0)) ** 2, axis=1)
    return odd | on_edge


def _cross(px: NDArray, py: NDArray, qx: NDArray, qy: NDArray, rx: NDArray,
           ry: NDArray) -> NDArray:
    """Sign of the turn p -> q -> r, broadcasting."""
    return np.sign((qx - px) * (ry - py) - (qy - py) * (rx - px))


def _in_box(px: NDArray, py: NDArray, qx: NDArray, qy: NDArray, rx: NDArray,
            ry: NDArray) -> NDArray:
    """r within the bounding box of p-q (the collinear case of a touch), broadcasting."""
    return ((np.minimum(px, qx) <= rx) & (rx <= np.maximum(px, qx))
            & (np.minimum(py, qy) <= ry) & (ry <= np.maximum(py, qy)))


def _self_intersection(poly_m: NDArray[np.float64]) -> tuple[int, int] | None:
    """The first pair of non-adjacent edges (i, j), i < j, that touch or cross, or ``None``.

    All pairs at once, in blocks of edges i so that no temporary exceeds ~1e6 pairs.
    """
    v = len(poly_m)
    ax, ay = poly_m[:, 0], poly_m[:, 1]                    # edge k runs a[k] -> b[k]
    bx, by = np.roll(ax, -1), np.roll(ay, -1)
    x2, y2, u2, w2 = ax[None, :], ay[None, :], bx[None, :], by[None, :]   # (1, V)
    jj = np.arange(v)[None, :]
    block = max(1, 1_000_000 // max(v, 1))
    for start in range(0, v, block):
        ii = np.arange(start, min(start + block, v))[:, None]             # (B, 1)
        x1, y1, u1, w1 = ax[ii], ay[ii], bx[ii], by[ii]
        o1, o2 = _cross(x1, y1, u1, w1, x2, y2), _cross(x1, y1, u1, w1, u2, w2)
        o3, o4 = _cross(x2, y2, u2, w2, x1, y1), _cross(x2, y2, u2, w2, u1, w1)
        hit = (o1 * o2 < 0) & (o3 * o4 < 0)
        hit |= (o1 == 0) & _in_box(x1, y1, u1, w1, x2, y2)
        hit |= (o2 == 0) & _in_box(x1, y1, u1, w1, u2, w2)
        hit |= (o3 == 0) & _in_box(x2, y2, u2, w2, x1, y1)
        hit |= (o4 == 0) & _in_box(x2, y2, u2, w2, u1, w1)
        # only pairs i < j that share no vertex: j >= i + 2, and not (0, V-1)
        hit &= (jj >= ii + 2) & ~((ii == 0) & (jj == v - 1))
        if hit.any():
            r, c = np.argwhere(hit)[0]
            return int(ii[r, 0]), int(c)
    return None


def _fence_problem(geofence: Sequence[tuple[float, float]]
                   ) -> tuple[NDArray[np.float64] | None, Problem | None]:
    """The usable fence polygon, or the reason it is not one."""
    poly = _fence_array(geofence)
    crossing = _self_intersection(poly) if len(poly) >= 4 else None
    if crossing is not None:
        i, j = crossing
        v = len(poly)
        return None, ("constraints.geofence",
                      f"is not a simple polygon: edge {i} (vertices [{i}]-[{(i + 1) % v}]) meets "
                      f"edge {j} (vertices [{j}]-[{(j + 1) % v}]) (indices after dropping "
                      "repeated vertices)")
    x, y = poly[:, 0], poly[:, 1]
    area_m2 = 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    if len(poly) < 3 or not abs(area_m2) > 0.0:
        return None, ("constraints.geofence",
                      "encloses no area (its vertices are collinear or repeated)")
    return poly, None


def geometry_problems(
    vehicles: Sequence[tuple[int, Vehicle]],
    constraints: Constraints | None,
    scenario: Scenario | None,
) -> list[Problem]:
    """Geofence, obstacle and start-position problems, each with its key path.

    Parameters
    ----------
    vehicles : sequence of (index, Vehicle)
        The vehicles that are valid on their own, with their index in ``vehicles``.
    constraints : Constraints or None
        Its ``geofence`` and ``obstacles`` are used; ``None`` when they are invalid (then
        nothing here is checked).
    scenario : Scenario or None
    """
    if constraints is None:
        return []
    out: list[Problem] = []
    fence = None
    if constraints.geofence is not None:
        fence, problem = _fence_problem(constraints.geofence)
        out += [problem] if problem is not None else []
    starts_m = np.array([[v.start_x_m, v.start_y_m] for _, v in vehicles],
                        dtype=np.float64).reshape(-1, 2)                       # (S, 2)
    obs = np.array([[o.x_m, o.y_m, o.radius_m] for o in constraints.obstacles],
                   dtype=np.float64).reshape(-1, 3)                            # (O, 3)
    in_fence = (_inside(starts_m, fence) if fence is not None
                else np.ones(len(starts_m), dtype=bool))                       # (S,)
    within = (np.hypot(starts_m[:, None, 0] - obs[None, :, 0],
                       starts_m[:, None, 1] - obs[None, :, 1]) < obs[None, :, 2])  # (S, O)
    for row, (idx, v) in enumerate(vehicles):
        where = f"start ({v.start_x_m:g}, {v.start_y_m:g}) m is"
        if not in_fence[row]:
            out.append((f"vehicles[{idx}]", f"{where} outside constraints.geofence"))
        if within[row].any():
            k = int(np.argmax(within[row]))
            out.append((f"vehicles[{idx}]", f"{where} inside constraints.obstacles[{k}] "
                                            f"(radius {obs[k, 2]:g} m)"))
    # a start inside the fence and clear of every obstacle is room to fly: no search needed
    room = bool(np.any(in_fence & ~within.any(axis=1)))
    if fence is not None and len(obs) and not room and _covered(fence, obs):
        out.append(("constraints.obstacles",
                    f"cover the whole geofence (every point of a {COVER_GRID} x {COVER_GRID} grid "
                    "over it): no room to fly"))
    if fence is not None and scenario is not None:
        es = scenario.emitter_start
        if not _inside(np.array([[es.x_m, es.y_m]]), fence)[0]:
            out.append(("scenario.emitter_start", f"({es.x_m:g}, {es.y_m:g}) m is outside "
                                                  "constraints.geofence"))
    return out


def _covered(fence_m: NDArray[np.float64], obs_m: NDArray[np.float64]) -> bool:
    """Whether every grid point inside the fence lies in some obstacle."""
    lo, hi = fence_m.min(axis=0), fence_m.max(axis=0)
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], COVER_GRID), np.linspace(lo[1], hi[1], COVER_GRID))
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    free = np.ones(len(pts), dtype=bool)
    for x, y, r in obs_m:  # one obstacle at a time: (N,) work each, no (N, O) array
        free &= np.hypot(pts[:, 0] - x, pts[:, 1] - y) >= r
        if not free.any():
            return True
    return not _inside(pts[free], fence_m).any()
