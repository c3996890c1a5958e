"""The operator's live map and its HTTP API (``fly|sim --ui [HOST:]PORT``, docs/contracts.md
§4.7).

Three parts, on two threads:

- :class:`UiView` wraps the operator's live view. On the runner's thread, every ``tick`` turns
  the tick's figures into a small snapshot in WGS-84 (the drones, the estimate and its 95 %
  ellipse, the plan and the emitter's predicted path over the horizon, the truth in ``sim``,
  the comm links) and hands it to
  :class:`UiState` — a lock-protected store that never waits on a client.
- :class:`UiServer` runs a FastAPI app under uvicorn on a thread of its own: the page (a
  vendored Leaflet 1.9.4, no CDN), JSON read-outs, a Server-Sent-Events stream of the ticks,
  and ``POST /api/commands``, which only queues the command
  (:class:`gcs_loc.service.commands.CommandQueue`) for the runner's thread to carry out.
- Tokens: a POST always needs the token; a server bound to anything but loopback needs it on
  every ``/api`` call. It is ``$GCS_LOC_UI_TOKEN`` or a random one printed at the start, given as
  ``Authorization: Bearer TOKEN`` or ``?token=TOKEN`` (the page passes on its own ``?token=``).
"""

from __future__ import annotations

import asyncio
import ipaddress
import json
import math
import os
import secrets
import threading
from collections import deque
from datetime import UTC, datetime
from importlib import resources
from typing import Any, Literal

import numpy as np
from fastapi import Depends, FastAPI, HTTPException, Request
from fastapi.responses import FileResponse, StreamingResponse
from numpy.typing import NDArray
from pydantic import BaseModel, Field

from gcs_loc.errors import GcsLocError, InputError
from gcs_loc.geo import LocalFrame
from gcs_loc.link.base import copter_mode_name
from gcs_loc.link.listen import tcp_listen_socket
from gcs_loc.service.commands import COMMANDS, CommandQueue
from gcs_loc.service.exports import circle_ring_m, ellipse_ring_m, error_ellipse, json_safe

__all__ = ["TOKEN_ENV", "parse_ui_address", "is_loopback", "UiState", "UiView", "UiServer",
           "static_of_mission"]

TOKEN_ENV = "GCS_LOC_UI_TOKEN"
DEFAULT_HOST = "127.0.0.1"
MESSAGES_KEPT = 500
TRAIL_TICKS_KEPT = 2000
SSE_QUEUE = 64  # a client this many updates behind loses the oldest
SSE_KEEPALIVE_S = 15.0
RING_VERTICES = 48


def parse_ui_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` of ``--ui`` (``8080``, ``0.0.0.0:8080``, ``[::1]:8080``).

    Raises
    ------
    InputError
        Not a port in 0..65535 (0: a free one), or an empty host.
    """
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = DEFAULT_HOST, text
    host = host.strip()
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if sep and not host:
        raise InputError(f"--ui: expected [HOST:]PORT, got {text!r} (empty host)")
    if not port.strip().isdigit() or not 0 <= int(port) <= 65535:
        raise InputError(f"--ui: expected [HOST:]PORT with a port in 0..65535, got {text!r}")
    return host, int(port)


def is_loopback(host: str) -> bool:
    """Whether ``host`` is a loopback name or address (then GETs need no token)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _latlon(frame: LocalFrame, xy_m: Any) -> list[Any]:
    """``[lat, lon]`` (Leaflet's order) of local (..., 2) points, rounded to 1e-7 deg; None
    for a point that is not finite."""
    xy = np.asarray(xy_m, dtype=np.float64)
    lat, lon, _ = frame.to_geodetic(xy[..., 0], xy[..., 1], 0.0)
    ll = np.round(np.stack(np.broadcast_arrays(lat, lon), axis=-1), 7)
    out = ll.astype(object)  # Python floats, and None where not finite (strict JSON)
    out[~np.isfinite(ll)] = None
    return out.tolist()


def static_of_mission(mission: Any, tiles: str | None = None,
                      replay: bool = False) -> dict[str, Any]:
    """What the page draws once: the mission, its drones, obstacles, geofence and frame.

    Parameters
    ----------
    mission : Mission
    tiles : str, optional
        A tile URL template (``https://tile.example/{z}/{x}/{y}.png``) for operators who have
        tiles; None: the offline metric grid only.
    replay : bool
        ``replay --ui``: the page gets a time slider over the ticks, and no controls.
    """
    o = mission.origin
    frame = LocalFrame(o.lat_deg, o.lon_deg, o.alt_m)
    c = mission.constraints
    lat1, lon1, _ = frame.to_geodetic(1000.0, 1000.0, 0.0)
    return {
        "mission": mission.name,
        "ticks": None if replay else int(mission.ticks),
        "tick_s": float(mission.planner.tick_s),
        "origin": {"lat_deg": o.lat_deg, "lon_deg": o.lon_deg, "alt_m": o.alt_m},
        # local metres per degree at the origin: the page's grid and x/y read-out
        "m_per_deg_lat": 1000.0 / (float(lat1) - o.lat_deg),
        "m_per_deg_lon": 1000.0 / (float(lon1) - o.lon_deg),
        "vehicles": [{"id": v.id, "sysid": v.sysid} for v in mission.vehicles],
        "obstacles": [{"label": f"obstacle {k + 1}", "radius_m": ob.radius_m,
                       "ring": _latlon(frame, circle_ring_m((ob.x_m, ob.y_m), ob.radius_m,
                                                            RING_VERTICES))}
                      for k, ob in enumerate(c.obstacles)],
        "geofence": _latlon(frame, np.asarray(c.geofence, dtype=np.float64))
        if c.geofence else None,
        "comm_range_m": float(c.comm_range_m),
        "tiles": tiles,
        "replay": bool(replay),
    }


def _vehicle(st: Any, name: str, retired: bool) -> dict[str, Any]:
    """One drone's read-out from the hub's state."""
    speed = math.hypot(st.vn_mps, st.ve_mps)
    heading = math.degrees(math.atan2(st.ve_mps, st.vn_mps)) % 360.0 if speed > 0.2 else None
    return json_safe({
        "sysid": st.sysid, "id": name,
        "lat_deg": st.lat_deg, "lon_deg": st.lon_deg,
        "relative_alt_m": st.relative_alt_m, "speed_mps": speed, "heading_deg": heading,
        "mode": copter_mode_name(st.custom_mode), "armed": bool(st.armed),
        "battery_pct": st.battery_remaining_pct if st.battery_remaining_pct >= 0 else None,
        "battery_v": st.battery_voltage_v,
        "link_age_s": st.last_heartbeat_age_s, "lost": bool(st.lost),
        "in_plan": not retired,
    })


def _replayed(sysid: int, name: str, at: list[Any]) -> dict[str, Any]:
    """A drone of a replay: where the log had it at the tick's end."""
    return {"sysid": sysid, "id": name, "lat_deg": at[0], "lon_deg": at[1],
            "relative_alt_m": None, "speed_mps": None, "heading_deg": None,
            "mode": "replay", "armed": None, "battery_pct": None, "battery_v": None,
            "link_age_s": None, "lost": False, "in_plan": True}


def _comm_links(xy_m: NDArray[np.float64], range_m: float) -> list[list[int]]:
    """Index pairs ``[i, j]`` (i < j) of drones within comm range of each other."""
    d = np.linalg.norm(xy_m[:, None, :] - xy_m[None, :, :], axis=-1)
    i, j = np.nonzero(np.triu(d <= range_m, k=1))
    return [[int(a), int(b)] for a, b in zip(i, j, strict=True)]


def _predicted_m(info: dict[str, Any]) -> tuple[NDArray[np.float64] | None,
                                                NDArray[np.float64] | None]:
    """The tick's predicted emitter path and the 95 % ellipse ring of its spread at the
    horizon's end, both local, m.

    Parameters
    ----------
    info : dict
        The tick's figures: ``predicted_m`` (H, 2) (the mean of the predictor's K samples per
        horizon step) and ``predicted_cov_m2`` (H, 2, 2) (their covariance), either absent or
        None when the tick made no prediction.

    Returns
    -------
    path_m : ndarray, shape (H, 2), or None
    ring_m : ndarray, shape (RING_VERTICES + 1, 2), or None
        None without a path, or when the last step's covariance is not a finite one.
    """
    pred = info.get("predicted_m")
    if pred is None:
        return None, None
    path = np.asarray(pred, dtype=np.float64).reshape(-1, 2)
    cov = info.get("predicted_cov_m2")
    ell = (error_ellipse(np.asarray(cov, dtype=np.float64).reshape(-1, 2, 2)[-1])
           if cov is not None and len(path) and np.all(np.isfinite(path[-1])) else None)
    return path, (ellipse_ring_m(path[-1], ell, RING_VERTICES) if ell is not None else None)


class UiState:
    """What the page and the API show, shared by the runner's thread (writes) and the
    server's (reads): the static part, the latest tick, the per-tick history and the messages.

    Writers never wait for a client: a snapshot is stored under a short lock and handed to the
    server's event loop with ``call_soon_threadsafe``.
    """

    def __init__(self, static: dict[str, Any]) -> None:
        self.static = static
        self._lock = threading.Lock()
        self.latest: dict[str, Any] | None = None
        self.history: deque[dict[str, Any]] = deque(maxlen=TRAIL_TICKS_KEPT)
        self.messages: deque[dict[str, Any]] = deque(maxlen=MESSAGES_KEPT)
        self.status = "pre-flight"
        self.final: dict[str, Any] | None = None
        self._seq = 0
        # replay --ui: every tick's full snapshot, for the page's time slider
        self.ticks: list[dict[str, Any]] | None = [] if static.get("replay") else None
        self._subs: list[tuple[asyncio.AbstractEventLoop, asyncio.Queue[str | None]]] = []

    # ------------------------------------------------------------------ writers (any thread)
    def add_tick(self, snap: dict[str, Any]) -> None:
        with self._lock:
            self.latest = snap
            self.status = "running"
            self.history.append({k: snap[k] for k in ("tick", "t_s", "est", "err_m",
                                                       "crlb_rmse_m", "true", "uav")})
            if self.ticks is not None:
                self.ticks.append(snap)
        self._publish("tick", snap)

    def add_message(self, text: str) -> None:
        msg = {"wall_utc": datetime.now(UTC).isoformat(timespec="seconds"), "text": text}
        with self._lock:
            self._seq += 1
            msg["n"] = self._seq
            self.messages.append(msg)
        self._publish("say", msg)

    def finish(self, summary: dict[str, Any]) -> None:
        """The run's end (its final ``summary.json``): said to every client, then the streams
        end."""
        keep = ("status", "ticks", "final_estimate", "final_error_m", "vehicles_landed",
                "operator_commands", "error")
        with self._lock:
            self.status = str(summary.get("status", "ended"))
            self.final = json_safe({k: summary[k] for k in keep if k in summary})
        self._publish("end", self.final)
        self._publish(None, None)

    def _publish(self, event: str | None, data: Any) -> None:
        with self._lock:
            subs = list(self._subs)
        if not subs:
            return
        for loop, q in subs:
            try:
                loop.call_soon_threadsafe(_offer, q, event, data)
            except RuntimeError:  # the loop has closed: the server is gone
                pass

    # ------------------------------------------------------------------ readers (server thread)
    def subscribe(self, loop: asyncio.AbstractEventLoop) -> asyncio.Queue[str | None]:
        q: asyncio.Queue[str | None] = asyncio.Queue(maxsize=SSE_QUEUE)
        with self._lock:
            self._subs.append((loop, q))
        return q

    def unsubscribe(self, q: asyncio.Queue[str | None]) -> None:
        with self._lock:
            self._subs = [(lo, s) for lo, s in self._subs if s is not q]

    def snapshot(self) -> dict[str, Any]:
        """Everything the page needs when it opens."""
        with self._lock:
            return {"static": self.static, "status": self.status, "latest": self.latest,
                    "history": list(self.history), "messages": list(self.messages),
                    "final": self.final}

    def tick_at(self, n: int) -> dict[str, Any] | None:
        """``replay --ui``: the full snapshot of tick ``n`` (from 1), None when there is none."""
        with self._lock:
            if self.ticks is None or not 1 <= n <= len(self.ticks):
                return None
            return self.ticks[n - 1]

    def status_doc(self, commands: CommandQueue) -> dict[str, Any]:
        with self._lock:
            latest = self.latest or {}
            return {"mission": self.static["mission"], "status": self.status,
                    "tick": latest.get("tick", 0), "ticks": self.static["ticks"],
                    "t_s": latest.get("t_s"), "held": bool(latest.get("held", False)),
                    "estimate": latest.get("est"), "err_m": latest.get("err_m"),
                    "crlb_rmse_m": latest.get("crlb_rmse_m"),
                    "operator_commands": commands.log(), "final": self.final}


def _offer(q: asyncio.Queue[str | None], event: str | None, data: Any) -> None:
    """On the server's loop: the event as one SSE frame to one client (None ends its stream);
    a client too far behind loses its oldest update."""
    frame = None if event is None else f"event: {event}\ndata: {json.dumps(data)}\n\n"
    if q.full():
        q.get_nowait()
    q.put_nowait(frame)


class UiView:
    """A live view that also feeds the live map (wraps the operator's view).

    Parameters
    ----------
    inner : LiveView
        Gets every ``say``, ``tick`` and ``close`` as before.
    state : UiState
    mission : Mission
        The drones' names and the local frame.
    """

    def __init__(self, inner: Any, state: UiState, mission: Any) -> None:
        self.inner = inner
        self.state = state
        o = mission.origin
        self.frame = LocalFrame(o.lat_deg, o.lon_deg, o.alt_m)
        self.names = {v.sysid: v.id for v in mission.vehicles}
        self.comm_range_m = float(mission.constraints.comm_range_m)

    def say(self, text: str) -> None:
        self.inner.say(text)
        self.state.add_message(text)

    def tick(self, info: dict[str, Any]) -> None:
        self.inner.tick(info)
        self.state.add_tick(self.snapshot(info))

    def snapshot(self, info: dict[str, Any]) -> dict[str, Any]:
        """The tick as the page draws it (WGS-84 ``[lat, lon]``, strict JSON values)."""
        f = self.frame
        nan2 = np.full(2, np.nan)
        est = np.asarray(info.get("est_m", nan2), dtype=np.float64).reshape(2)
        cov = np.asarray(info.get("est_cov_m2", np.full((2, 2), np.nan)), dtype=np.float64)
        ell = error_ellipse(cov) if np.all(np.isfinite(est)) else None
        uav = np.asarray(info.get("uav_m", np.zeros((0, 2))), dtype=np.float64).reshape(-1, 2)
        plan = info.get("plan_m")
        plan_m = (np.asarray(plan, dtype=np.float64).reshape(uav.shape[0], -1, 2)
                  if plan is not None else np.zeros((uav.shape[0], 0, 2)))
        modes = list(info.get("modes", ()))
        ring = (ellipse_ring_m(est, ell, RING_VERTICES) if ell is not None
                else np.zeros((0, 2)))
        pred, pred_ring = _predicted_m(info)
        # every local point of the tick in one conversion: est, truth, ring, uav, plan, modes,
        # the predicted path and the 95 % ellipse of its spread at the horizon's end
        parts = [est[None], np.asarray(info.get("true_m", nan2), np.float64).reshape(1, 2),
                 ring, uav, plan_m.reshape(-1, 2),
                 np.array([np.asarray(m.mean_m, np.float64).reshape(2) for m in modes])
                 .reshape(-1, 2),
                 pred if pred is not None else np.zeros((0, 2)),
                 pred_ring if pred_ring is not None else np.zeros((0, 2))]
        ll = _latlon(f, np.concatenate(parts))
        cut = np.concatenate([[0], np.cumsum([len(p) for p in parts])])
        est_ll, true_ll, ring_ll, uav_ll, plan_flat, modes_ll, pred_ll, pred_ring_ll = (
            ll[a:b] for a, b in zip(cut[:-1], cut[1:], strict=True))
        est_ll, true_ll = est_ll[0], true_ll[0]
        h = plan_m.shape[1]
        plan_ll = ([plan_flat[i * h: (i + 1) * h] for i in range(uav.shape[0])]
                   if plan is not None else None)
        left = set(info.get("left_plan", ()))
        drones = [_vehicle(st, self.names.get(s, str(s)), s in left)
                  for s, st in info.get("drones", [])]
        if not drones:  # a replay: the drones' positions at the tick's end, nothing more
            drones = [_replayed(sysid, name, at)
                      for (sysid, name), at in zip(self.names.items(), uav_ll, strict=False)]
        # the comm links between the drones' reported positions
        xy = np.asarray(f.to_local([d["lat_deg"] if d["lat_deg"] is not None else np.nan
                                    for d in drones],
                                   [d["lon_deg"] if d["lon_deg"] is not None else np.nan
                                    for d in drones]), dtype=np.float64).reshape(-1, 3)[:, :2]
        ok = np.flatnonzero(np.all(np.isfinite(xy), axis=1))
        links = [[int(ok[a]), int(ok[b])] for a, b in _comm_links(xy[ok], self.comm_range_m)]
        # the [lat, lon] lists and the drones are strict JSON already; the rest is made so
        return {
            "est": est_ll, "ellipse_ring": ring_ll if ell is not None else None,
            "true": true_ll, "uav": uav_ll, "plan": plan_ll,
            "predicted": pred_ll if pred is not None else None,
            "predicted_ring": pred_ring_ll if pred_ring is not None else None,
            "drones": drones,
            "modes": [{"weight": float(m.weight), "at": at}
                      for m, at in zip(modes, modes_ll, strict=True)],
            "links": links,
            **json_safe(self._figures(info, est, ell)),
        }

    @staticmethod
    def _figures(info: dict[str, Any], est: NDArray[np.float64], ell: Any) -> dict[str, Any]:
        """The tick's scalar figures and small records (not yet strict JSON)."""
        nan2 = np.full(2, np.nan)
        return {
            "tick": int(info["tick"]), "ticks": info.get("ticks"), "t_s": float(info["t_s"]),
            "est_m": est.tolist(),
            "est_vel_mps": np.asarray(info.get("est_vel_mps", nan2), float).tolist(),
            "ellipse95": ell.properties() if ell is not None else None,
            "err_m": float(info.get("err_m", math.nan)),
            "crlb_rmse_m": float(info.get("crlb_rmse_m", math.nan)),
            "mode": info.get("mode", ""), "plan_ms": float(info.get("plan_ms", math.nan)),
            "held": bool(info.get("held", False)),
            "safety_events": list(info.get("safety_events", [])),
        }

    def close(self) -> None:
        self.inner.close()


class CommandIn(BaseModel):
    """The body of ``POST /api/commands``."""

    command: Literal["abort", "hold", "resume", "return"] = Field(
        description="abort: every drone returns and lands; hold: the swarm holds until "
                    "resume; return: one drone (sysid) flies RTL and leaves the plan")
    sysid: int | None = Field(None, ge=1, le=254, description="the drone of `return`")


def _static_dir() -> Any:
    return resources.files("gcs_loc.service") / "ui_static"


def build_app(state: UiState, commands: CommandQueue, token: str, token_for_get: bool) -> Any:
    """The FastAPI app of the live map (OpenAPI at ``/api/openapi.json``).

    Parameters
    ----------
    state : UiState
    commands : CommandQueue
        Where ``POST /api/commands`` puts what the operator asks for.
    token : str
        Needed by every POST, and by every ``/api`` GET when ``token_for_get``.
    token_for_get : bool
        The server is bound to a non-loopback address.
    """
    app = FastAPI(title="gcs-loc live map", version="1", docs_url=None, redoc_url=None,
                  openapi_url="/api/openapi.json",
                  description="The operator's live map of a gcs-loc flight "
                              "(docs/contracts.md §4.7).")
    static = _static_dir()

    def _given(request: Request) -> str:
        auth = request.headers.get("authorization", "")
        if auth.lower().startswith("bearer "):
            return auth[7:].strip()
        return request.query_params.get("token", "")

    def _check(request: Request) -> None:
        if not secrets.compare_digest(_given(request).encode(), token.encode()):
            raise HTTPException(401, "a token is needed: Authorization: Bearer TOKEN or "
                                     "?token=TOKEN (printed at the start, or $" + TOKEN_ENV + ")",
                                headers={"WWW-Authenticate": "Bearer"})

    def read_access(request: Request) -> None:
        if token_for_get:
            _check(request)

    @app.get("/", include_in_schema=False)
    def index() -> Any:
        return FileResponse(str(static / "index.html"), media_type="text/html")

    @app.get("/static/{path:path}", include_in_schema=False)
    def asset(path: str) -> Any:
        parts = [p for p in path.split("/") if p]
        if not parts or any(p in (".", "..") or p.startswith(".") for p in parts):
            raise HTTPException(404, "no such file")
        f = static.joinpath(*parts)
        if not f.is_file():
            raise HTTPException(404, "no such file")
        return FileResponse(str(f))

    @app.get("/api/state", dependencies=[Depends(read_access)])
    def get_state() -> dict[str, Any]:
        """Everything the page needs when it opens: mission geometry, latest tick, history,
        messages."""
        return state.snapshot()

    @app.get("/api/status", dependencies=[Depends(read_access)])
    def get_status() -> dict[str, Any]:
        """Run status, tick, estimate, error and bound, the operator's commands so far."""
        return state.status_doc(commands)

    @app.get("/api/vehicles", dependencies=[Depends(read_access)])
    def get_vehicles() -> list[dict[str, Any]]:
        """Each drone as of the last tick (position, heading, mode, armed, battery, link)."""
        latest = state.snapshot()["latest"]
        return latest["drones"] if latest else []

    @app.get("/api/track", dependencies=[Depends(read_access)])
    def get_track() -> list[dict[str, Any]]:
        """One entry per tick: estimate ([lat, lon]), error, sqrt(tr CRLB), truth, drones."""
        return state.snapshot()["history"]

    @app.get("/api/events", dependencies=[Depends(read_access)])
    def get_events() -> dict[str, Any]:
        """The service's messages and the safety events (docs/contracts.md §3.7)."""
        snap = state.snapshot()
        latest = snap["latest"] or {}
        return {"messages": snap["messages"],
                "safety_events": latest.get("safety_events", [])}

    @app.get("/api/ticks/{n}", dependencies=[Depends(read_access)])
    def get_tick(n: int) -> dict[str, Any]:
        """``replay --ui``: tick ``n`` (from 1) as its ``tick`` event had it (the time slider)."""
        snap = state.tick_at(n)
        if snap is None:
            raise HTTPException(404, f"no tick {n} (replay --ui keeps every tick; a flight "
                                     "only streams them)")
        return snap

    @app.get("/api/stream", dependencies=[Depends(read_access)])
    async def stream(request: Request) -> Any:
        """Server-Sent Events: ``tick`` (the /api/state ``latest`` object), ``say`` (a
        message), ``end`` (the run's end, its final status)."""
        q = state.subscribe(asyncio.get_running_loop())

        async def frames() -> Any:
            try:
                yield "retry: 1000\n\n"
                while True:
                    try:
                        frame = await asyncio.wait_for(q.get(), SSE_KEEPALIVE_S)
                    except TimeoutError:
                        yield ": keep-alive\n\n"
                        continue
                    if frame is None:
                        return
                    yield frame
            finally:
                state.unsubscribe(q)

        return StreamingResponse(frames(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-cache"})

    @app.post("/api/commands", status_code=202, dependencies=[Depends(_check)])
    def post_command(body: CommandIn, request: Request) -> dict[str, Any]:
        """Queue an operator's command; the flight carries it out at its next link pump (well
        under a second) and logs it in ``summary.json`` ``operator_commands``."""
        if state.static.get("replay"):
            raise HTTPException(409, "a replay flies nothing: no commands")
        if state.final is not None:
            raise HTTPException(409, f"the run has ended ({state.status})")
        if body.command == "return" and body.sysid is None:
            raise HTTPException(422, "return needs the drone's sysid")
        if body.command != "return" and body.sysid is not None:
            raise HTTPException(422, f"{body.command} is for the whole swarm: no sysid")
        host = request.client.host if request.client else ""
        cmd = commands.put(body.command, body.sysid, source=host)
        return {"id": cmd.id, "command": cmd.command, "sysid": cmd.sysid,
                "wall_utc": cmd.wall_utc, "queued": True}

    assert set(CommandIn.model_fields["command"].annotation.__args__) == set(COMMANDS)
    return app


class UiServer:
    """The live map's HTTP server on a thread of its own (uvicorn).

    Parameters
    ----------
    host, port : str, int
        Where to listen (port 0: a free one; :attr:`port` is the one bound).
    state : UiState
    commands : CommandQueue
    token : str, optional
        Default ``$GCS_LOC_UI_TOKEN``, else a random one.
    """

    def __init__(self, host: str, port: int, state: UiState, commands: CommandQueue,
                 token: str | None = None) -> None:
        import uvicorn

        self.host = host
        self.state = state
        self.commands = commands
        self.token = token or os.environ.get(TOKEN_ENV) or secrets.token_urlsafe(18)
        self.loopback = is_loopback(host)
        app = build_app(state, commands, self.token, token_for_get=not self.loopback)
        self._config = uvicorn.Config(app, host=host, port=port, log_level="warning",
                                      access_log=False, lifespan="off",
                                      timeout_graceful_shutdown=2, ws="none")
        self._server = uvicorn.Server(self._config)
        self._server.install_signal_handlers = lambda: None  # type: ignore[method-assign]
        self._started = threading.Event()
        self._error: BaseException | None = None
        self._sock: Any = None
        self._thread = threading.Thread(target=self._serve, name="ui-server", daemon=True)
        self.port = port

    def _serve(self) -> None:
        try:
            self._server.run(sockets=[self._sock])
        except BaseException as exc:  # noqa: BLE001 - reported by start()
            self._error = exc
        finally:
            self._started.set()

    def start(self, timeout_s: float = 10.0) -> UiServer:
        """Start listening (waits until the socket is bound).

        Raises
        ------
        InputError
            The address cannot be bound (in use, not this machine's).
        """
        import time

        sock = tcp_listen_socket(self.host, self.port)
        self._sock = sock
        self.port = int(sock.getsockname()[1])
        self._thread.start()
        deadline = time.monotonic() + timeout_s
        while not self._server.started and self._thread.is_alive():
            if time.monotonic() > deadline:
                raise GcsLocError(f"--ui: the map's server did not start in {timeout_s:g} s")
            self._started.wait(0.02)
        if not self._server.started:
            raise GcsLocError(f"--ui {self.host}:{self.port}: the map's server stopped at "
                              f"once ({self._error!r})")
        return self

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def stop(self) -> None:
        """Stop serving (ends the clients' streams first)."""
        self._server.should_exit = True
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        if self._sock is not None:
            self._sock.close()
