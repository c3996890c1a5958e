"""The swarm world and its real-time runner: one thread, one selector, all vehicles.

:class:`SwarmWorld` owns the simulation (fixed-step physics of every vehicle, the emitter, the RSS
sensor, the stream schedule, the fault layer). :class:`RealtimeSwarmRunner` advances it so that sim
time = ``speedup`` × wall time, and between steps services every vehicle's UDP socket through a
single :mod:`selectors` loop (no mavutil, no polling sleeps: it blocks in ``select`` until the next
step is due or a datagram arrives).

If the machine cannot keep up (more than ``MAX_LAG_SIM_S`` = 1 s of sim time or 0.5 s of wall time
behind, whichever comes first), the clock is re-based rather than bursting to catch up;
``Swarm.stats["clock_slips"]`` counts that. The bound is in sim time because the autopilot's
timeouts are: a burst of several sim seconds with the station's setpoints still arriving at wall
pace would trip ``GUID_TIMEOUT`` (3 s) and brake every drone (at speedup 60, 3 s is a 50 ms stall;
on a loaded 2-core machine the drones of a 300 s mission flew a tenth of their path). A real SITL
under load runs slower than asked, not in bursts.
"""

from __future__ import annotations

import heapq
import itertools
import selectors
import socket
import threading
import time
from dataclasses import dataclass

import numpy as np

from gcs_loc.rss import LogDistanceRssModel
from sitl_sim.autopilot import CopterAutopilot
from sitl_sim.channel import Channel
from sitl_sim.config import SwarmConfig
from sitl_sim.endpoint import MavlinkVehicleEndpoint
from sitl_sim.errors import SitlRuntimeError
from sitl_sim.geo import EnuFrame
from sitl_sim.params import ParamStore
from sitl_sim.physics import PointMassSwarmModel
from sitl_sim.services.streams import DEFAULT_INTERVALS_S, SIM_TIME_STREAMS
from sitl_sim.services.telemetry import HEARTBEAT
from sitl_sim.truth import TruthCsvWriter

__all__ = ["SwarmWorld", "RealtimeSwarmRunner", "VehicleSnapshot"]

MAX_STEPS_PER_PASS = 200
MAX_LAG_WALL_S = 0.5
MAX_LAG_SIM_S = 1.0
MAX_READS_PER_SOCKET = 256


@dataclass(frozen=True)
class VehicleSnapshot:
    """A vehicle's true state (tests and tools): local ENU metres, m/s, mode, armed."""

    sysid: int
    pos_m: tuple[float, float, float]
    vel_mps: tuple[float, float, float]
    custom_mode: int
    armed: bool
    landed_state: int
    battery_remaining_pct: float


class SwarmWorld:
    """All simulated state of a swarm, advanced by :meth:`step`.

    Parameters
    ----------
    cfg : SwarmConfig
    sockets : list of socket.socket
        One bound non-blocking UDP socket per vehicle.
    wall_now : callable
        The wall clock (``time.monotonic``).
    """

    def __init__(self, cfg: SwarmConfig, sockets: list[socket.socket], wall_now=time.monotonic):
        self.cfg = cfg
        self.sockets = sockets
        self.wall_now = wall_now
        self.dt_s = cfg.physics_dt_s
        self.step_count = 0
        self.t_s = 0.0
        self.frame = EnuFrame(cfg.origin_lat_deg, cfg.origin_lon_deg, cfg.origin_alt_m)
        self.scenario = cfg.effective_scenario
        rf = cfg.rf
        self.rss_model = LogDistanceRssModel(rf.p0_dbm, rf.gamma, rf.alpha, rf.sigma0_db)
        self.rss_name = rf.rss_name.encode()
        ss = np.random.SeedSequence(cfg.seed)
        # a third child for the channel: the first two (and so the RSS noise and the faults'
        # draws) are what they were before the channel existed
        rss_ss, fault_ss, chan_ss = ss.spawn(3)
        self.rng = np.random.Generator(np.random.PCG64(rss_ss))
        self.fault_rngs = [np.random.Generator(np.random.PCG64(s))
                           for s in fault_ss.spawn(len(cfg.vehicles))]
        vs = cfg.vehicles
        chan = self.scenario.channel
        self.channel = Channel(chan, len(vs), chan_ss) if chan.enabled else None
        self.faults = [v.faults for v in vs]
        self.model = PointMassSwarmModel(
            np.array([[v.start_x_m, v.start_y_m] for v in vs]),
            vmax_mps=[v.max_speed_mps for v in vs], amax_mps2=[v.max_accel_mps2 for v in vs],
            climb_mps=[v.climb_rate_mps for v in vs], descent_mps=[v.descent_rate_mps for v in vs],
            battery_mah=[v.battery_mah for v in vs], hover_current_a=[v.hover_current_a for v in vs])
        self.autopilots: list[CopterAutopilot] = []
        self.endpoints: list[MavlinkVehicleEndpoint] = []
        for i, v in enumerate(vs):
            params = ParamStore({"SYSID_THISMAV": v.sysid, "WPNAV_SPEED": v.max_speed_mps * 100,
                                 "WPNAV_ACCEL": v.max_accel_mps2 * 100,
                                 "WPNAV_SPEED_UP": v.climb_rate_mps * 100,
                                 "WPNAV_SPEED_DN": v.descent_rate_mps * 100,
                                 "BATT_CAPACITY": round(v.battery_mah),
                                 "BATT_LOW_MAH": v.battery_low_mah})
            self.model.consumed_mah[i] = v.battery_mah * (1.0 - v.battery_start_pct / 100.0)
            ap = CopterAutopilot(i, self.model, self.frame, params, v.max_speed_mps,
                                 v.max_accel_mps2)
            ap.nav_ok = v.faults.nav_ok
            ep = MavlinkVehicleEndpoint(i, v.sysid, self, ap, params, cfg.key_for(v),
                                        lambda buf, i=i: self.transmit(i, buf))
            ap.events = ep                      # the endpoint reports the autopilot's events
            self.autopilots.append(ap)
            self.endpoints.append(ep)
        out = cfg.udp_out_addr
        if out is not None:
            for ep in self.endpoints:
                ep.gcs_addr = out
        self._events: list = []
        self._seq = itertools.count()
        self._delayed: list = []
        self.transfers: set[int] = set()
        self._geo_step = -1
        self._geo = None
        self._list_step = -1
        self._lists: tuple = ()
        self._any_glitch = any(f.gps_glitch_at_s is not None for f in self.faults)
        self.stats = dict(steps=0, clock_slips=0, tx_dropped=0, rx_dropped=0, tx_errors=0,
                          rss_epochs=0)
        self.truth = (TruthCsvWriter(cfg.truth_csv, [v.sysid for v in vs])
                      if cfg.truth_csv is not None else None)
        # Status messages (not time-stamped data) go out at most status_rate_cap_hz per wall
        # second: at speedup 60 a 1 Hz SYS_STATUS would otherwise be 60 Hz on the wire.
        self.status_min_interval_s = cfg.speedup / cfg.status_rate_cap_hz
        hb_iv = max(min(1.0, cfg.speedup), self.status_min_interval_s)
        self.heartbeat_interval_s = hb_iv
        # Streams of all vehicles are phase-aligned (due at multiples of their interval) so that
        # the geodetic conversion of the swarm is done once for all of them.
        for i in range(len(vs)):
            self._push(hb_iv, "hb", i, HEARTBEAT, 0)
            for mid, iv in DEFAULT_INTERVALS_S.items():
                if iv is not None:
                    self._push(self.effective_interval_s(mid, iv), "stream", i, mid, 0)
        self._push(1.0 / cfg.rf.rate_hz, "rss", -1, 0, 0)

    # -- clock ----------------------------------------------------------------------------------
    @property
    def time_boot_ms(self) -> int:
        return int(round(self.t_s * 1000.0))

    def _push(self, due: float, kind: str, i: int, mid: int, gen: int) -> None:
        heapq.heappush(self._events, (due, next(self._seq), kind, i, mid, gen))

    def effective_interval_s(self, mid: int, iv: float) -> float:
        """Sim-time interval of stream ``mid``: as set for time-stamped data (positions, target
        echo), at least ``speedup / status_rate_cap_hz`` for status messages."""
        return iv if mid in SIM_TIME_STREAMS else max(iv, self.status_min_interval_s)

    def schedule_stream(self, i: int, mid: int) -> None:
        """(Re)start stream ``mid`` of vehicle ``i`` after an interval change."""
        st = self.endpoints[i].streams
        iv = st.intervals_s.get(mid)
        if iv is not None:
            iv = self.effective_interval_s(mid, iv)
            self._push(self.t_s + iv, "stream", i, mid, st.stream_gen[mid])

    def transfer_started(self, i: int) -> None:
        self.transfers.add(i)

    def step(self) -> None:
        """One physics step, then every sim-time event that has come due."""
        self.model.step(self.dt_s)
        self.step_count += 1
        self.t_s = self.step_count * self.dt_s
        t = self.t_s
        for ap in self.autopilots:
            if ap.phase is not None or ap.mode == 3 or ap.vel_target:
                ap.supervise(t)
        ev = self._events
        eps = 1e-9
        while ev and ev[0][0] <= t + eps:
            due, _, kind, i, mid, gen = heapq.heappop(ev)
            if kind == "stream":
                ep = self.endpoints[i]
                st = ep.streams
                if gen != st.stream_gen[mid]:
                    continue
                iv = st.intervals_s.get(mid)
                if iv is None:
                    continue
                ep.emit(mid)
                iv = self.effective_interval_s(mid, iv)
                nxt = due + iv
                self._push(nxt if nxt > t else t + iv, kind, i, mid, gen)
            elif kind == "hb":
                self._heartbeat(i)
                self._push(due + self.heartbeat_interval_s, kind, i, mid, gen)
            else:
                self._rss_epoch()
                self._push(due + 1.0 / self.cfg.rf.rate_hz, kind, i, mid, gen)
        self.stats["steps"] += 1

    def _heartbeat(self, i: int) -> None:
        ep, ap = self.endpoints[i], self.autopilots[i]
        last = ep.telemetry.gcs_last_heartbeat_wall
        ap.t_s = self.t_s
        ap.check_failsafes(None if last is None else self.wall_now() - last)
        ep.emit(HEARTBEAT)

    def _rss_epoch(self) -> None:
        pos = self.model.pos_m
        tgt, vel, mode_i = self.scenario.state(self.t_s)
        rss = self.rss_model.simulate(pos, tgt, self.rng)
        if self.channel is not None:
            m = self.model
            rss = self.channel.apply(rss, self.t_s, pos, m.vel_mps, m.acc_mps2, m.yaw_rad, tgt)
        for i, f in enumerate(self.faults):
            if f.rss_outlier_fraction > 0 and self.fault_rngs[i].random() < f.rss_outlier_fraction:
                rss[i] += f.rss_outlier_db
        ms = self.time_boot_ms
        received = ~np.isnan(rss)                 # NaN: the channel's receiver got nothing
        for i, ep in enumerate(self.endpoints):
            if received[i]:
                ep.telemetry.send_rss(ms, self.rss_name, float(rss[i]))
        self.stats["rss_epochs"] += 1
        if self.truth is not None:
            segs = self.scenario.segments
            mode = segs[int(mode_i)].mode if int(mode_i) < len(segs) else "cv"
            self.truth.write(self.t_s, ms, tgt, vel, mode, pos, rss)

    # -- positions --------------------------------------------------------------------------------
    def reported_local(self, i: int) -> np.ndarray:
        """The position vehicle ``i`` reports (true, plus any active GPS glitch), (3,) ENU m."""
        p = self.model.pos_m[i].copy()
        f = self.faults[i]
        if f.glitch_at(self.t_s):
            p[0] += f.gps_glitch_offset_m[0]
            p[1] += f.gps_glitch_offset_m[1]
        return p

    def state_lists(self) -> tuple[list, list, list]:
        """(pos, vel, yaw) of every vehicle as Python lists, converted once per step."""
        if self._list_step != self.step_count:
            m = self.model
            self._lists = (m.pos_m.tolist(), m.vel_mps.tolist(), m.yaw_rad.tolist())
            self._list_step = self.step_count
        return self._lists

    def reported_geodetic(self, i: int) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m AMSL) vehicle ``i`` reports; one vectorised conversion per step."""
        if self._geo_step != self.step_count:
            pos = self.model.pos_m.copy()
            if self._any_glitch:
                for k in range(len(pos)):
                    pos[k] = self.reported_local(k)
            lat, lon, alt = self.frame.to_geodetic(pos[:, 0], pos[:, 1], pos[:, 2])
            self._geo = (lat.tolist(), lon.tolist(), alt.tolist())
            self._geo_step = self.step_count
        lat, lon, alt = self._geo
        return lat[i], lon[i], alt[i]

    # -- fault layer and I/O ----------------------------------------------------------------------
    def transmit(self, i: int, buf: bytes) -> None:
        """Send one datagram of vehicle ``i`` through its faults."""
        f = self.faults[i]
        addr = self.endpoints[i].link.gcs_addr
        if addr is None or f.silent_at(self.t_s):
            self.stats["tx_dropped"] += 1
            return
        if f.loss_pct > 0 and self.fault_rngs[i].random() * 100.0 < f.loss_pct:
            self.stats["tx_dropped"] += 1
            return
        if f.latency_s > 0:
            heapq.heappush(self._delayed, (self.wall_now() + f.latency_s, next(self._seq), "tx", i,
                                           buf, addr))
            return
        self._sendto(i, buf, addr)

    def _sendto(self, i: int, buf: bytes, addr) -> None:
        try:
            self.sockets[i].sendto(buf, addr)
        except OSError:
            self.stats["tx_errors"] += 1

    def receive(self, i: int, data: bytes, addr) -> None:
        """A datagram arrived on vehicle ``i``'s socket."""
        f = self.faults[i]
        if f.silent_at(self.t_s):
            self.stats["rx_dropped"] += 1
            return
        if f.loss_pct > 0 and self.fault_rngs[i].random() * 100.0 < f.loss_pct:
            self.stats["rx_dropped"] += 1
            return
        if f.latency_s > 0:
            heapq.heappush(self._delayed, (self.wall_now() + f.latency_s, next(self._seq), "rx", i,
                                           data, addr))
            return
        self._deliver(i, data, addr)

    def _deliver(self, i: int, data: bytes, addr) -> None:
        ap = self.autopilots[i]
        ap.t_s = self.t_s
        self.endpoints[i].handle_datagram(data, addr)

    def next_delayed_wall(self) -> float | None:
        return self._delayed[0][0] if self._delayed else None

    def flush_delayed(self, now: float) -> None:
        d = self._delayed
        while d and d[0][0] <= now:
            _, _, kind, i, data, addr = heapq.heappop(d)
            if kind == "tx":
                self._sendto(i, data, addr)
            else:
                self._deliver(i, data, addr)

    def tick_transfers(self, now: float) -> None:
        for i in list(self.transfers):
            if not self.endpoints[i].transfer_tick(now):
                self.transfers.discard(i)

    def snapshot(self, i: int) -> VehicleSnapshot:
        ap, m = self.autopilots[i], self.model
        rem = 100.0 * max(0.0, 1.0 - m.consumed_mah[i] / m.battery_mah[i])
        return VehicleSnapshot(self.endpoints[i].sysid, tuple(float(v) for v in m.pos_m[i]),
                               tuple(float(v) for v in m.vel_mps[i]), ap.mode, ap.armed,
                               ap.landed_state, float(rem))

    def close(self) -> None:
        if self.truth is not None:
            self.truth.close()
            self.truth = None


class RealtimeSwarmRunner:
    """Run a :class:`SwarmWorld` on its own thread at ``speedup`` × real time.

    Parameters
    ----------
    cfg : SwarmConfig
    """

    def __init__(self, cfg: SwarmConfig):
        self.cfg = cfg
        self.sockets: list[socket.socket] = []
        try:
            for i in range(len(cfg.vehicles)):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self.sockets.append(s)
                port = 0 if cfg.base_port == 0 else cfg.base_port + 10 * i
                try:
                    s.bind((cfg.host, port))
                except OSError as e:
                    raise SitlRuntimeError(
                        f"cannot listen on UDP {cfg.host}:{port} ({e.strerror})") from None
                s.setblocking(False)
                try:
                    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
                except OSError:
                    pass
            self.world = SwarmWorld(cfg, self.sockets)
        except BaseException:
            for s in self.sockets:
                s.close()
            raise
        self.ports = [s.getsockname()[1] for s in self.sockets]
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self.stop_at_sim_s: float | None = None
        self.wall0 = 0.0
        self.started_wall = 0.0
        self._thread = threading.Thread(target=self._run, name="sitl-swarm", daemon=True)

    def start(self) -> None:
        self.started_wall = time.monotonic()
        # sim time continues from wherever the world is (0 unless stepped before start)
        self.wall0 = self.started_wall - self.world.t_s / self.cfg.speedup
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        for s in self.sockets:
            s.close()
        self._wake_r.close()
        self._wake_w.close()
        self.world.close()

    def request_stop(self) -> None:
        """Ask the loop to end (safe from a signal handler); :meth:`stop` cleans up."""
        self._stop.set()
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until the runner stops (True) or ``timeout_s`` passes (False)."""
        return self._stop.wait(timeout_s)

    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as e:  # noqa: BLE001 - surfaced by Swarm.stop()
            self.error = e
            self._stop.set()

    def _loop(self) -> None:
        w = self.world
        sel = selectors.DefaultSelector()
        for i, s in enumerate(self.sockets):
            sel.register(s, selectors.EVENT_READ, i)
        sel.register(self._wake_r, selectors.EVENT_READ, -1)
        step_wall = self.cfg.physics_dt_s / self.cfg.speedup
        # the most steps behind before the clock re-bases, and so the longest burst of steps
        # between two reads of the sockets
        max_lag_steps = max(1, min(int(MAX_LAG_WALL_S / step_wall),
                                   int(MAX_LAG_SIM_S / self.cfg.physics_dt_s)))
        max_pass = min(MAX_STEPS_PER_PASS, max_lag_steps)
        mono = time.monotonic
        try:
            while not self._stop.is_set():
                now = mono()
                due = int((now - self.wall0) / step_wall)
                if self.stop_at_sim_s is not None:
                    due = min(due, int(round(self.stop_at_sim_s / w.dt_s)))
                n = 0
                while w.step_count < due and n < max_pass:
                    w.step()
                    n += 1
                if self.stop_at_sim_s is not None and w.t_s >= self.stop_at_sim_s - 1e-9:
                    self._stop.set()
                    break
                if due - w.step_count > max_lag_steps:
                    self.wall0 = now - w.step_count * step_wall
                    w.stats["clock_slips"] += 1
                now = mono()
                nxt = self.wall0 + (w.step_count + 1) * step_wall
                dl = w.next_delayed_wall()
                if dl is not None:
                    nxt = min(nxt, dl)
                timeout = 0.0 if n >= max_pass else max(0.0, nxt - now)
                if w.transfers:
                    timeout = min(timeout, 0.1)
                for key, _ in sel.select(timeout):
                    i = key.data
                    if i < 0:
                        try:
                            self._wake_r.recv(64)
                        except OSError:
                            pass
                        continue
                    s = self.sockets[i]
                    for _ in range(MAX_READS_PER_SOCKET):
                        try:
                            data, addr = s.recvfrom(65535)
                        except (BlockingIOError, InterruptedError):
                            break
                        except OSError:
                            break
                        w.receive(i, data, addr)
                now = mono()
                if dl is not None:
                    w.flush_delayed(now)
                if w.transfers:
                    w.tick_transfers(now)
        finally:
            sel.close()
