"""``--cot URL`` (docs/contracts.md §4.6): Cursor-on-Target events, valid against the CoT
event schema, one per drone and one for the emitter every tick; received by a UDP listener
from a real ``gcs-loc sim`` and ``gcs-loc replay``."""

from __future__ import annotations

import csv
import json
import math
import socket
import threading
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest
from lxml import etree

from gcs_loc.cli import main
from gcs_loc.errors import InputError
from gcs_loc.geo import LocalFrame
from gcs_loc.link.cot import parse_cot_url
from gcs_loc.service.cot import DRONE_TYPE, EMITTER_TYPE, CotView, emitter_event
from gcs_loc.service.exports import error_ellipse
from gcs_loc.service.live import NullView

from .test_sim_integration import short_mission

SCHEMA = etree.XMLSchema(etree.parse(str(Path(__file__).parent / "data" / "cot_event.xsd")))
FRAME = LocalFrame(47.397742, 8.545594, 488.0)
COV = np.array([[900.0, 300.0], [300.0, 400.0]])


def _parse(payload: bytes) -> etree._Element:
    ev = etree.fromstring(payload)
    SCHEMA.assertValid(ev)  # raises with the reason when invalid
    return ev


def _time(text: str) -> datetime:
    return datetime.strptime(text, "%Y-%m-%dT%H:%M:%S.%fZ").replace(tzinfo=UTC)


class _Collect:
    def __init__(self, fail: bool = False) -> None:
        self.sent: list[bytes] = []
        self.fail = fail
        self.closed = False

    def send(self, payload: bytes) -> None:
        if self.fail:
            raise OSError("network is unreachable")
        self.sent.append(payload)

    def close(self) -> None:
        self.closed = True


class _State:  # what CotView reads of a gcs_loc.link.base.VehicleState
    def __init__(self, lat, lon, alt, ve=1.0, vn=0.0, armed=True, lost=False) -> None:
        self.lat_deg, self.lon_deg, self.alt_amsl_m = lat, lon, alt
        self.ve_mps, self.vn_mps, self.armed, self.lost = ve, vn, armed, lost


def _info(t_s: float, est=(1000.0, 800.0), drones=(), uav=None):
    return {"tick": 1, "ticks": 3, "t_s": t_s, "est_m": np.asarray(est, float),
            "est_vel_mps": np.array([0.0, 2.0]), "est_cov_m2": COV, "err_m": math.nan,
            "plan_ms": 5.0, "mode": "cv", "crlb_rmse_m": 20.0, "drones": list(drones),
            "uav_m": np.zeros((2, 2)) if uav is None else np.asarray(uav, float)}


def test_the_emitter_event_carries_the_ellipse_and_a_valid_point() -> None:
    now = datetime(2026, 5, 1, 12, 0, 0, 250000, tzinfo=UTC)
    ev = _parse(emitter_event("u.emitter", "emitter", [1000.0, 800.0], [0.0, 2.0], COV, FRAME,
                              60.0, now, 45.0))
    assert ev.get("type") == EMITTER_TYPE and ev.get("uid") == "u.emitter"
    assert ev.get("time") == ev.get("start") == "2026-05-01T12:00:00.250Z"
    assert _time(ev.get("stale")) - _time(ev.get("time")) == timedelta(seconds=45)
    p = ev.find("point")
    lat, lon, _ = FRAME.to_geodetic(1000.0, 800.0, 0.0)
    assert float(p.get("lat")) == pytest.approx(float(lat), abs=1e-7)
    assert float(p.get("lon")) == pytest.approx(float(lon), abs=1e-7)
    assert float(p.get("ce")) == pytest.approx(math.sqrt(np.linalg.eigvalsh(COV)[1]), abs=0.01)
    ell = error_ellipse(COV)
    e = ev.find("detail/shape/ellipse")
    assert float(e.get("major")) == pytest.approx(ell.semi_major_m, abs=0.05)
    assert float(e.get("minor")) == pytest.approx(ell.semi_minor_m, abs=0.05)
    # bearing of the major axis (clockwise from north) from its orientation (CCW from east)
    assert float(e.get("angle")) == pytest.approx((90.0 - ell.orientation_deg) % 180, abs=0.05)
    assert float(ev.find("detail/track").get("course")) == pytest.approx(0.0)  # moving north
    assert emitter_event("u", "e", [np.nan, np.nan], [0, 0], COV, FRAME, 0.0, now, 30) is None
    # an unknown covariance: no ellipse, ce "unknown"
    ev = _parse(emitter_event("u", "e", [1.0, 2.0], [0, 0], np.full((2, 2), np.nan), FRAME,
                              0.0, now, 30.0))
    assert ev.find("detail/shape") is None and float(ev.find("point").get("ce")) == 9999999.0


def test_cot_view_sends_the_emitter_and_each_drone_every_tick_and_passes_the_view_on() -> None:
    inner, sender = NullView(), _Collect()
    clock = [datetime(2026, 5, 1, 12, 0, 0, tzinfo=UTC)]
    view = CotView(inner, sender, FRAME, "m", [("alpha", 1, 100.0), ("bravo", 2, 120.0)], 30.0,
                   now=lambda: clock[0])
    # tick 1: drone 1 from its live state, drone 2 from the tick's end position (replay)
    lat, lon, _ = FRAME.to_geodetic(50.0, -20.0, 0.0)
    view.tick(_info(30.0, drones=[(1, _State(47.4, 8.55, 590.0))],
                    uav=[[np.nan, np.nan], [50.0, -20.0]]))
    evs = [_parse(p) for p in sender.sent]
    assert [e.get("uid") for e in evs] == ["gcs-loc.m.emitter", "gcs-loc.m.alpha",
                                           "gcs-loc.m.bravo"]
    assert [e.get("type") for e in evs] == [EMITTER_TYPE, DRONE_TYPE, DRONE_TYPE]
    assert float(evs[1].find("point").get("hae")) == 590.0
    assert float(evs[1].find("detail/track").get("course")) == pytest.approx(90.0)  # east
    assert float(evs[2].find("point").get("lat")) == pytest.approx(float(lat), abs=1e-7)
    assert float(evs[2].find("point").get("hae")) == pytest.approx(488.0 + 120.0)
    assert evs[2].find("detail/contact").get("callsign") == "bravo"
    # the first stale: 3 ticks (90 s); then 3x the wall time between ticks, at least 30 s
    assert _time(evs[0].get("stale")) - _time(evs[0].get("time")) == timedelta(seconds=90)
    clock[0] += timedelta(seconds=20)
    view.tick(_info(60.0, est=(np.nan, np.nan), uav=[[1.0, 1.0], [np.nan, np.nan]]))
    evs = [_parse(p) for p in sender.sent[3:]]
    assert [e.get("uid") for e in evs] == ["gcs-loc.m.alpha"]  # no fix, one known drone
    assert _time(evs[0].get("stale")) - _time(evs[0].get("time")) == timedelta(seconds=60)
    assert len(inner.ticks) == 2  # the operator's view got both ticks
    view.close()
    assert sender.closed


def test_a_failing_cot_send_is_said_once_and_never_stops_the_run() -> None:
    inner = NullView()
    view = CotView(inner, _Collect(fail=True), FRAME, "m", [("a", 1, 100.0)], 30.0)
    for k in range(3):
        view.tick(_info(30.0 * k))
    assert len(inner.ticks) == 3 and view.failures == 6
    assert [m for m in inner.messages if m.startswith("CoT")] == [
        "CoT: cannot send an event (network is unreachable); the run goes on"]


@pytest.mark.parametrize("url", ["http://127.0.0.1:8087", "udp://127.0.0.1", "127.0.0.1:6969",
                                 "udp://:6969", "udp://127.0.0.1:99999", "udp://h:1/path"])
def test_a_bad_cot_url_is_bad_input(url, capsys) -> None:
    with pytest.raises(InputError, match="--cot must be udp://HOST:PORT"):
        parse_cot_url(url)
    mission = Path(__file__).resolve().parents[2] / "missions" / "quick.yaml"
    assert main(["sim", str(mission), "--quiet", "--cot", url]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--cot" in err[0]


def test_good_cot_urls_parse() -> None:
    t = parse_cot_url("udp://239.2.3.1:6969")  # TAK's situational-awareness multicast group
    assert (t.host, t.port) == ("239.2.3.1", 6969)
    assert parse_cot_url("udp://[::1]:4242").host == "::1"


class _Listener:
    """A UDP socket on loopback collecting every datagram until stopped."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.got: list[bytes] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.got.append(self.sock.recv(65536))
            except TimeoutError:
                continue

    def stop(self) -> list[bytes]:
        self._stop.set()
        self._thread.join(timeout=5)
        self.sock.close()
        return self.got


def _by_tick(payloads: list[bytes]) -> list[list[etree._Element]]:
    """Events grouped by their ``time`` (one tick's events share it), in order."""
    groups: dict[str, list[etree._Element]] = {}
    for p in payloads:
        ev = _parse(p)
        groups.setdefault(ev.get("time"), []).append(ev)
    return list(groups.values())


@pytest.mark.integration
def test_sim_sends_one_event_per_drone_and_one_for_the_emitter_each_tick(tmp_path) -> None:
    mpath = short_mission(tmp_path, 120.0)
    out = tmp_path / "run"
    listener = _Listener()
    try:
        code = main(["sim", str(mpath), "--out", str(out), "--quiet", "--speedup", "60",
                     "--cot", f"udp://127.0.0.1:{listener.port}"])
    finally:
        got = listener.stop()
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    with open(out / "track.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    ids = sorted(f"gcs-loc.{s['mission']}.uav{i}" for i in range(1, 6))
    ticks = _by_tick(got)
    assert len(ticks) == s["ticks"] == len(rows) == 4
    for evs, row in zip(ticks, rows, strict=True):
        uids = [e.get("uid") for e in evs]
        assert uids.count(f"gcs-loc.{s['mission']}.emitter") == 1
        assert sorted(u for u in uids if not u.endswith(".emitter")) == ids
        em = next(e for e in evs if e.get("type") == EMITTER_TYPE)
        lat, lon, _ = FRAME.to_geodetic(float(row["est_x_m"]), float(row["est_y_m"]), 0.0)
        assert float(em.find("point").get("lat")) == pytest.approx(float(lat), abs=1e-6)
        assert float(em.find("point").get("lon")) == pytest.approx(float(lon), abs=1e-6)
        ell = em.find("detail/shape/ellipse")
        assert float(ell.get("major")) >= float(ell.get("minor")) > 0.0
        for e in evs:
            if e.get("type") != DRONE_TYPE:
                continue
            i = int(e.get("uid")[-1])
            x, y = (float(row[f"uav{i}_{c}_m"]) for c in "xy")
            p = e.find("point")
            here = FRAME.to_local(float(p.get("lat")), float(p.get("lon")))[:2]
            # the live state is a little newer than the tick's end (a few s of flight)
            assert np.hypot(here[0] - x, here[1] - y) < 100.0
            assert float(p.get("hae")) == pytest.approx(488.0 + 100.0, abs=15.0)
            assert _time(e.get("stale")) > _time(e.get("time"))
    # the run's map exports: the final estimate is the summary's, and the last CoT emitter's
    fc = json.loads((out / "emitter.geojson").read_text())
    fin = next(f for f in fc["features"] if f["properties"]["kind"] == "final_estimate")
    lon, lat = fin["geometry"]["coordinates"]
    assert lat == pytest.approx(s["final_estimate"]["lat_deg"], abs=2e-7)
    assert lon == pytest.approx(s["final_estimate"]["lon_deg"], abs=2e-7)
    last = next(e for e in ticks[-1] if e.get("type") == EMITTER_TYPE).find("point")
    assert float(last.get("lat")) == pytest.approx(lat, abs=2e-7)
    assert sum(f["properties"]["kind"] == "drone_path" for f in fc["features"]) == 5
    assert (out / "emitter.kml").stat().st_size > 1000


@pytest.mark.integration
def test_replay_sends_the_events_of_each_tick(tmp_path) -> None:
    from .test_replay import _one_drone_log

    log = tmp_path / "one.tlog"
    _one_drone_log(log, np.random.default_rng(11))
    listener = _Listener()
    try:
        code = main(["replay", str(log), "--out", str(tmp_path / "out"), "--tick-s", "300",
                     "--quiet", "--cot", f"udp://127.0.0.1:{listener.port}"])
    finally:
        got = listener.stop()
    assert code == 0
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    events = [_parse(p) for p in got]
    emitter = [e for e in events if e.get("type") == EMITTER_TYPE]
    drones = [e for e in events if e.get("type") == DRONE_TYPE]
    assert len(emitter) == s["ticks"]  # every tick of this log has an estimate
    assert {e.get("uid") for e in drones} == {"gcs-loc.one.uav7"}
    last = emitter[-1].find("point")
    assert float(last.get("lat")) == pytest.approx(s["final_estimate"]["lat_deg"], abs=1e-6)
    assert float(last.get("lon")) == pytest.approx(s["final_estimate"]["lon_deg"], abs=1e-6)
