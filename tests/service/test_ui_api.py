"""The live map's HTTP API (docs/contracts.md §4.7): real HTTP on loopback against a running
``gcs-loc sim --ui`` (token rules, JSON shapes, the SSE stream, Hold/Resume/return one drone
carried out and logged), a server bound off loopback (every call needs the token), and the
option's bad input."""

from __future__ import annotations

import http.client
import json
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from gcs_loc.cli import main
from gcs_loc.errors import InputError
from gcs_loc.mission import load_mission
from gcs_loc.service.commands import CommandQueue
from gcs_loc.service.ui import UiServer, UiState, is_loopback, parse_ui_address, static_of_mission

ROOT = Path(__file__).resolve().parents[2]
QUICK = ROOT / "missions" / "quick.yaml"


def _request(port: int, method: str, path: str, body: Any = None,
             token: str | None = None) -> tuple[int, Any]:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    headers = {"Content-Type": "application/json"}
    if token is not None:
        headers["Authorization"] = f"Bearer {token}"
    conn.request(method, path, None if body is None else json.dumps(body), headers)
    r = conn.getresponse()
    raw = r.read()
    conn.close()
    try:
        return r.status, json.loads(raw)
    except ValueError:
        return r.status, raw


def _first_sse(port: int, event: str, query: str = "", timeout_s: float = 60.0,
               then: Any = None) -> Any:
    """The data of the first ``event`` on /api/stream (``then()`` runs once it is open)."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=timeout_s)
    conn.request("GET", "/api/stream" + query)
    r = conn.getresponse()
    assert r.status == 200 and r.getheader("content-type", "").startswith("text/event-stream")
    assert r.readline() == b"retry: 1000\n"  # subscribed
    if then is not None:
        then()
    name = None
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = r.readline().decode().rstrip("\n")
        if line.startswith("event: "):
            name = line[7:]
        elif line.startswith("data: ") and name == event:
            conn.close()
            return json.loads(line[6:])
    raise AssertionError(f"no {event} event within {timeout_s} s")


def _mission(tmp_path: Path, duration_s: float) -> Path:
    d = yaml.safe_load(QUICK.read_text())
    d["duration_s"] = duration_s
    d["planner"].update(particles=12, iterations=10, groups=2, samples=16)
    path = tmp_path / "m.yaml"
    path.write_text(yaml.safe_dump(d))
    return path


def _start_sim(tmp_path: Path, speedup: float) -> tuple[subprocess.Popen, int, str]:
    argv = [sys.executable, "-c", "import sys; from gcs_loc.cli import main; sys.exit(main())",
            "sim", str(_mission(tmp_path, 600.0)), "--out", str(tmp_path / "out"), "--quiet",
            "--speedup", str(speedup), "--ui", "127.0.0.1:0"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=tmp_path)
    assert proc.stderr is not None
    line = proc.stderr.readline()
    m = re.match(r"gcs-loc: operator's map on http://127\.0\.0\.1:(\d+)/\?token=(\S+) ", line)
    assert m, line
    return proc, int(m.group(1)), m.group(2)


def _wait_for(pred: Any, timeout_s: float, what: str) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(0.25)
    raise AssertionError(what)


@pytest.mark.integration
def test_api_of_a_running_sim_tokens_shapes_stream_and_commands(tmp_path: Path) -> None:
    proc, port, token = _start_sim(tmp_path, 10.0)
    try:
        # GETs on loopback need no token; a POST always does
        assert _request(port, "GET", "/api/status")[0] == 200
        code, _ = _request(port, "POST", "/api/commands", {"command": "hold"})
        assert code == 401
        code, _ = _request(port, "POST", "/api/commands", {"command": "hold"}, token="wrong")
        assert code == 401
        code, _ = _request(port, "POST", "/api/commands?token=wrong", {"command": "hold"})
        assert code == 401
        # the stream delivers a tick (a live one: none has come yet, or one comes soon)
        tick = _first_sse(port, "tick")
        assert {"tick", "t_s", "est", "ellipse_ring", "drones", "links", "plan", "true",
                "err_m", "crlb_rmse_m", "held", "safety_events"} <= set(tick)
        assert len(tick["drones"]) == 5 and tick["tick"] >= 1
        d = tick["drones"][0]
        assert {"sysid", "id", "lat_deg", "lon_deg", "heading_deg", "mode", "armed",
                "battery_pct", "link_age_s", "lost", "in_plan"} <= set(d)
        assert d["mode"] == "GUIDED (4)" and d["armed"] is True
        # the JSON read-outs
        code, st = _request(port, "GET", "/api/status")
        assert code == 200 and st["mission"] == "quick" and st["status"] == "running"
        assert st["ticks"] == 20 and st["tick"] >= 1 and st["operator_commands"] == []
        code, veh = _request(port, "GET", "/api/vehicles")
        assert code == 200 and [v["sysid"] for v in veh] == [1, 2, 3, 4, 5]
        code, track = _request(port, "GET", "/api/track")
        assert code == 200 and len(track) >= 1
        assert set(track[0]) == {"tick", "t_s", "est", "err_m", "crlb_rmse_m", "true", "uav"}
        code, ev = _request(port, "GET", "/api/events")
        assert code == 200 and any("pre-flight checks passed" in m["text"]
                                   for m in ev["messages"])
        code, full = _request(port, "GET", "/api/state")
        assert code == 200 and full["static"]["obstacles"][0]["label"] == "obstacle 1"
        assert len(full["static"]["geofence"]) == 4
        code, spec = _request(port, "GET", "/api/openapi.json")
        assert code == 200 and "/api/commands" in spec["paths"]
        # bad commands are refused before they are queued
        assert _request(port, "POST", "/api/commands", {"command": "return"}, token)[0] == 422
        assert _request(port, "POST", "/api/commands", {"command": "fly"}, token)[0] == 422
        assert _request(port, "POST", "/api/commands", {"command": "hold", "sysid": 2},
                        token)[0] == 422
        # Hold: carried out at the next pump, and the ticks say so
        code, got = _request(port, "POST", "/api/commands", {"command": "hold"}, token)
        assert code == 202 and got["id"] == 1 and got["queued"] is True
        _wait_for(lambda: _request(port, "GET", "/api/status")[1]["held"], 60, "never held")
        code, _ = _request(port, "POST", "/api/commands", {"command": "resume"}, token)
        assert code == 202
        code, _ = _request(port, "POST", "/api/commands", {"command": "return", "sysid": 2},
                           token)
        assert code == 202

        def two_in_plan_left() -> bool:
            veh = _request(port, "GET", "/api/vehicles")[1]
            return [v["in_plan"] for v in veh] == [True, False, True, True, True]

        _wait_for(two_in_plan_left, 60, "sysid 2 never left the plan")
        st = _request(port, "GET", "/api/status")[1]
        assert st["held"] is False
        assert _request(port, "POST", "/api/commands", {"command": "abort"}, token)[0] == 202
        _, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["status"] == "aborted"
    log = s["operator_commands"]
    assert [(c["id"], c["command"], c["sysid"]) for c in log] == [
        (1, "hold", None), (2, "resume", None), (3, "return", 2), (4, "abort", None)]
    assert log[0]["result"] == "the swarm holds where it is until Resume"
    assert log[2]["result"] == "RTL sent: it leaves the plan, the other drones fly on"
    assert all(c["source"] == "127.0.0.1" and isinstance(c["t_s"], float) for c in log)
    assert [c["t_s"] for c in log] == sorted(c["t_s"] for c in log)
    assert s["vehicles_landed"] == 5, s["vehicle_end_states"]
    assert list(s)[-3:] == ["operator_commands", "vehicles_landed", "vehicle_end_states"]


@pytest.mark.integration
def test_off_loopback_every_api_call_needs_the_token(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("GCS_LOC_UI_TOKEN", "s3cret-token")
    mission = load_mission(_mission(tmp_path, 60.0))
    state = UiState(static_of_mission(mission))
    commands = CommandQueue()
    server = UiServer("0.0.0.0", 0, state, commands).start()
    try:
        assert server.token == "s3cret-token" and not server.loopback
        for path in ("/api/status", "/api/vehicles", "/api/track", "/api/events",
                     "/api/state", "/api/stream"):
            assert _request(server.port, "GET", path)[0] == 401, path
        assert _request(server.port, "GET", "/api/status", token="s3cret-token")[0] == 200
        assert _request(server.port, "GET", "/api/status?token=s3cret-token")[0] == 200
        # the page and its assets carry no data: they load without it (the page then asks)
        assert _request(server.port, "GET", "/")[0] == 200
        assert _request(server.port, "GET", "/static/leaflet/leaflet.js")[0] == 200
        assert _request(server.port, "GET", "/static/../ui.py")[0] == 404
        code, _ = _request(server.port, "POST", "/api/commands", {"command": "abort"},
                           token="s3cret-token")
        assert code == 202 and [c.command for c in commands.drain()] == ["abort"]
        # the end of the run goes out on the stream, and commands are then refused
        end = _first_sse(server.port, "end", "?token=s3cret-token", 10,
                         then=lambda: state.finish({"status": "completed", "ticks": 2}))
        assert end == {"status": "completed", "ticks": 2}
        code, body = _request(server.port, "POST", "/api/commands", {"command": "hold"},
                              token="s3cret-token")
        assert code == 409 and "ended" in body["detail"]
    finally:
        server.stop()


def test_ui_address_parsing_and_bad_input() -> None:
    assert parse_ui_address("8080") == ("127.0.0.1", 8080)
    assert parse_ui_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_ui_address("[::1]:9000") == ("::1", 9000)
    for bad in ("", "http", ":80", "1.2.3.4:99999", "host:-1"):
        with pytest.raises(InputError, match="--ui"):
            parse_ui_address(bad)
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.2")


def test_bad_ui_option_is_one_line_exit_2(tmp_path: Path, capsys) -> None:
    path = _mission(tmp_path, 60.0)
    assert main(["sim", str(path), "--ui", "host:port", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("gcs-loc: error: gcs-loc sim: argument --ui")
    assert main(["sim", str(path), "--ui-tiles", "https://t/{z}/{x}/{y}.png",
                 "--out", str(tmp_path / "o2")]) == 2
    assert capsys.readouterr().err.strip() == "gcs-loc: error: --ui-tiles needs --ui [HOST:]PORT"


@pytest.mark.integration
def test_replay_ui_keeps_every_tick_for_the_slider_until_ctrl_c(tmp_path: Path) -> None:
    import signal

    import numpy as np

    from service.test_replay import _one_drone_log

    log = tmp_path / "one.tlog"
    _one_drone_log(log, np.random.default_rng(11))
    argv = [sys.executable, "-c", "import sys; from gcs_loc.cli import main; sys.exit(main())",
            "replay", str(log), "--out", str(tmp_path / "out"), "--tick-s", "300", "--quiet",
            "--ui", "127.0.0.1:0"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=tmp_path)
    try:
        assert proc.stderr is not None
        m = re.match(r"gcs-loc: operator's map on http://127\.0\.0\.1:(\d+)/\?token=(\S+) ",
                     proc.stderr.readline())
        assert m
        port, token = int(m.group(1)), m.group(2)
        done = proc.stderr.readline()
        n = int(re.match(r"gcs-loc: replayed (\d+) ticks .*the map stays up until Ctrl-C",
                         done).group(1))
        assert n >= 3
        code, st = _request(port, "GET", "/api/status")
        assert code == 200 and st["status"] == "completed" and st["tick"] == n
        code, track = _request(port, "GET", "/api/track")
        assert code == 200 and [t["tick"] for t in track] == list(range(1, n + 1))
        for k in (1, n):
            code, snap = _request(port, "GET", f"/api/ticks/{k}")
            assert code == 200 and snap["tick"] == k and snap["t_s"] == track[k - 1]["t_s"]
            assert len(snap["drones"]) == 1 and snap["drones"][0]["mode"] == "replay"
        assert _request(port, "GET", f"/api/ticks/{n + 1}")[0] == 404
        state = _request(port, "GET", "/api/state")[1]
        assert state["static"]["replay"] is True
        code, body = _request(port, "POST", "/api/commands", {"command": "abort"}, token)
        assert code == 409 and "replay" in body["detail"]
        assert b'id="slider"' in _request(port, "GET", "/")[1]
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert out.startswith(f"replayed {n} ticks of {log}")


@pytest.mark.integration
def test_a_port_in_use_is_bad_input_naming_it(tmp_path: Path) -> None:
    import socket

    mission = load_mission(_mission(tmp_path, 60.0))
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        server = UiServer("127.0.0.1", port, UiState(static_of_mission(mission)), CommandQueue())
        with pytest.raises(InputError, match=rf"^--ui 127\.0\.0\.1:{port}: cannot listen there "
                                             r"\(Address already in use\)$"):
            server.start()


def test_snapshot_draws_the_predicted_path_as_the_samples_mean_in_wgs84() -> None:
    """The tick's predicted emitter path is the per-step mean of the predictor's (H, K, 2)
    samples, in [lat, lon] by an independent pymap3d conversion; its ring is the 95 % ellipse
    of the last step's samples; a tick without a prediction has neither (strict JSON)."""
    import numpy as np
    import pymap3d

    from gcs_loc.estimation.posterior import Mode
    from gcs_loc.service.live import NullView
    from gcs_loc.service.tick import sample_summary
    from gcs_loc.service.ui import UiView

    mission = load_mission(QUICK)
    o = mission.origin
    state = UiState(static_of_mission(mission))
    view = UiView(NullView(), state, mission)
    rng = np.random.default_rng(7)
    h, k, m = 5, 64, len(mission.vehicles)
    mean_m = np.array([400.0, -250.0]) + np.arange(1, h + 1)[:, None] * np.array([30.0, 12.0])
    spread = np.array([[40.0, 0.0], [25.0, 15.0]])
    samples = mean_m[:, None, :] + rng.standard_normal((h, k, 2)) @ spread.T
    pred_m, pred_cov = sample_summary(samples)
    uav = rng.uniform(-300.0, 300.0, (m, 2))
    plan = uav[:, None, :] + np.arange(1, h + 1)[None, :, None] * 20.0
    info = {"tick": 3, "ticks": 20, "t_s": 180.0, "est_m": np.array([390.0, -262.0]),
            "est_cov_m2": np.diag([900.0, 400.0]), "uav_m": uav, "plan_m": plan,
            "true_m": np.array([410.0, -240.0]),
            "modes": (Mode(1.0, np.array([395.0, -255.0]), np.eye(2)),),
            "predicted_m": pred_m, "predicted_cov_m2": pred_cov}

    def geodetic(xy: np.ndarray) -> np.ndarray:
        lat, lon, _ = pymap3d.enu2geodetic(xy[..., 0], xy[..., 1], 0.0, o.lat_deg, o.lon_deg,
                                           o.alt_m)
        return np.stack([lat, lon], axis=-1)

    view.tick(info)
    snap = json.loads(json.dumps(state.snapshot()["latest"], allow_nan=False))
    pred = np.array(snap["predicted"], dtype=np.float64)
    assert pred.shape == (h, 2)
    # the samples' mean per step, not any one sample, at the 1e-7 deg rounding
    np.testing.assert_allclose(pred, geodetic(samples.mean(axis=1)), rtol=0, atol=6e-8)
    # the ring: 95 % (chi-square 2 dof, 5.991) of the last step's samples' covariance
    ring = np.array(snap["predicted_ring"], dtype=np.float64)
    e, n, _ = pymap3d.geodetic2enu(ring[:, 0], ring[:, 1], o.alt_m, o.lat_deg, o.lon_deg,
                                   o.alt_m)
    d = np.stack([e, n], axis=-1) - samples[-1].mean(axis=0)
    maha = np.einsum("ni,ij,nj->n", d, np.linalg.inv(np.cov(samples[-1].T)), d)
    np.testing.assert_allclose(maha, 5.991, rtol=2e-3)
    # the other layers of the same conversion keep their points
    np.testing.assert_allclose(np.array(snap["plan"], dtype=np.float64), geodetic(plan),
                               rtol=0, atol=6e-8)
    np.testing.assert_allclose(snap["est"], geodetic(info["est_m"]), rtol=0, atol=6e-8)
    np.testing.assert_allclose(snap["modes"][0]["at"], geodetic(np.array([395.0, -255.0])),
                               rtol=0, atol=6e-8)
    np.testing.assert_allclose(snap["uav"], geodetic(uav), rtol=0, atol=6e-8)
    # a tick that made no prediction (not planned, held): no path, no ring
    for none in ({"predicted_m": None, "predicted_cov_m2": None}, {}):
        rest = {key: v for key, v in info.items() if not key.startswith("predicted")}
        view.tick({**rest, **none, "tick": 4, "plan_m": None})
        latest = state.snapshot()["latest"]
        assert latest["predicted"] is None and latest["predicted_ring"] is None
        assert latest["plan"] is None
