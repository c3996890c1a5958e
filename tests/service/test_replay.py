"""``gcs-loc replay`` on real ground-station logs (no RSS) and on a synthetic one-drone log."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from gcs_loc.cli import main
from gcs_loc.geo import LocalFrame
from gcs_loc.link.tlog import TlogWriter
from gcs_loc.rss import LogDistanceRssModel

REAL = Path("/work/shared/data/real-tlogs")
if not REAL.exists():  # the repository's copy, when the shared folder is not mounted
    REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real-tlogs"


@pytest.mark.parametrize("name", ["dronekit_flight.tlog", "ardusub_qgc_small.tlog"])
def test_real_logs_without_rss_are_read_to_the_end_and_refused(name, tmp_path, capsys) -> None:
    path = REAL / name
    if not path.exists():
        pytest.skip(f"{path} is not available")
    code = main(["replay", str(path), "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1
    assert "carries no RSS" in err
    # it was read to the end: the sentence gives the number of records (tens of thousands)
    n_records = int(err.split("none of its ")[1].split(" records")[0])
    assert n_records > 30_000


FRAME = LocalFrame(46.5, 7.2, 600.0)
EMITTER = np.array([500.0, 300.0])


def _one_drone_log(path: Path, rng: np.random.Generator) -> None:
    """A drone (sysid 7) circling 400 m around the origin at 80 m; the emitter 580 m from its centre;
    plus what real logs carry: a radio, another NAMED_VALUE_FLOAT, a GCS, garbage."""
    model = LogDistanceRssModel(33.0, 2.5, 1.0, 0.13)
    enc = mav2.MAVLink(None, srcSystem=7, srcComponent=1)
    radio = mav2.MAVLink(None, srcSystem=51, srcComponent=68)
    gcs = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
    w = TlogWriter(path)
    t_wall = 1.7e9
    for k in range(0, 1800):  # 900 s at 2 Hz
        t_s = 20.0 + 0.5 * k
        ang = 2 * math.pi * t_s / 300.0
        x, y = 400 * math.cos(ang), 400 * math.sin(ang)
        ve, vn = -400 * math.sin(ang) * 2 * math.pi / 300, 400 * math.cos(ang) * 2 * math.pi / 300
        lat, lon, _ = FRAME.to_geodetic(x, y, 0.0)
        m = enc.global_position_int_encode(int(t_s * 1000), int(round(float(lat) * 1e7)),
                                           int(round(float(lon) * 1e7)), int((600 + 80) * 1000),
                                           80_000, int(vn * 100), int(ve * 100), 0, 0)
        w.write(m.pack(enc), t_wall + 0.5 * k)
        if k % 2 == 0:
            rss = float(model.simulate(np.array([[x, y, 80.0]]), EMITTER, rng)[0])
            m = enc.named_value_float_encode(int(t_s * 1000 + 250), b"RSS", rss)
            w.write(m.pack(enc), t_wall + 0.5 * k + 0.1)
            m = enc.named_value_float_encode(int(t_s * 1000 + 250), b"CamTilt", 12.0)
            w.write(m.pack(enc), t_wall + 0.5 * k + 0.1)
        if k % 10 == 0:
            m = radio.radio_status_encode(200, 190, 100, 20, 30, 0, 0)
            w.write(m.pack(radio), t_wall + 0.5 * k + 0.2)
            m = gcs.heartbeat_encode(6, 8, 0, 0, 4)
            w.write(m.pack(gcs), t_wall + 0.5 * k + 0.3)
        if k == 600:
            w.write(b"\xfd\x09garbage-bytes-not-a-frame", t_wall + 0.5 * k + 0.4)
    w.close()


def test_one_drone_synthetic_aperture_without_mission(tmp_path, capsys) -> None:
    log = tmp_path / "one.tlog"
    _one_drone_log(log, np.random.default_rng(11))
    out = tmp_path / "out"
    code = main(["replay", str(log), "--out", str(out), "--tick-s", "300", "--quiet"])
    assert code == 0, capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed"
    assert s["vehicles"] == 1
    assert s["messages_bad"] >= 1 and s["messages_foreign"] > 0
    # origin: the first drone fix (home altitude = AMSL minus relative altitude)
    ang0 = 2 * math.pi * 20.0 / 300.0
    lat0, lon0, _ = FRAME.to_geodetic(400 * math.cos(ang0), 400 * math.sin(ang0), 0.0)
    assert s["origin"]["lat_deg"] == pytest.approx(float(lat0), abs=1e-6)
    assert s["origin"]["lon_deg"] == pytest.approx(float(lon0), abs=1e-6)
    assert s["origin"]["alt_m"] == pytest.approx(600.0, abs=0.01)
    # the final estimate, in the origin's frame, is near the emitter (p0 estimated jointly)
    origin = LocalFrame(s["origin"]["lat_deg"], s["origin"]["lon_deg"], s["origin"]["alt_m"])
    lat_e, lon_e, _ = FRAME.to_geodetic(*EMITTER, 0.0)
    truth_local = origin.to_local(float(lat_e), float(lon_e))[:2]
    est = np.array([s["final_estimate"]["x_m"], s["final_estimate"]["y_m"]])
    assert np.hypot(*(est - truth_local)) < 150.0
    assert s["final_estimate"]["lat_deg"] == pytest.approx(float(lat_e), abs=2e-3)
    lines = (out / "track.csv").read_text().splitlines()
    assert ",uav1_x_m,uav1_y_m,cov_xx_m2," in lines[0]
    assert lines[0].endswith("sigma0_db,uav1_offset_db")
    assert len(lines) - 1 == s["ticks"] >= 3


def test_replay_plan_logs_what_it_would_have_commanded(tmp_path) -> None:
    log = tmp_path / "one.tlog"
    _one_drone_log(log, np.random.default_rng(12))
    out = tmp_path / "out"
    assert main(["replay", str(log), "--out", str(out), "--tick-s", "300", "--plan",
                 "--quiet"]) == 0
    plan = (out / "plan.csv").read_text().splitlines()
    assert plan[0].split(",")[:3] == ["t_s", "uav1_cmd_x_m", "uav1_cmd_y_m"]
    assert len(plan) >= 2
    x, y = (float(v) for v in plan[-1].split(",")[1:3])
    assert math.isfinite(x) and math.isfinite(y)


def test_replay_plan_shows_the_plan_and_predicted_path_on_the_map(tmp_path) -> None:
    """``replay --plan --ui``: each tick the planner planned has its plan and the emitter's
    predicted path (H points) on the map; the others have neither."""
    from gcs_loc.assembly import build_planner
    from gcs_loc.prediction import build_predictor
    from gcs_loc.service.live import NullView
    from gcs_loc.service.replay import default_mission, read_log, replay_log
    from gcs_loc.service.ui import UiState, UiView, static_of_mission

    log = tmp_path / "one.tlog"
    _one_drone_log(log, np.random.default_rng(12))
    mission = default_mission(read_log(log), log, 300.0)
    state = UiState(static_of_mission(mission, replay=True))
    out = tmp_path / "out"
    replay_log(log, mission, out, 300.0, True, UiView(NullView(), state, mission),
               (build_predictor(mission.predictor), build_planner(mission)))
    h = mission.planner.horizon
    planned = len((out / "plan.csv").read_text().splitlines()) - 1
    ticks = [state.tick_at(n) for n in range(1, len(state.ticks) + 1)]
    shown = [t for t in ticks if t["predicted"] is not None]
    assert planned >= 1 and len(shown) == planned
    for t in shown:
        assert len(t["predicted"]) == h and len(t["predicted_ring"]) > 3
        assert len(t["plan"]) == 1 and len(t["plan"][0]) == h
        assert all(v is not None for p in t["predicted"] for v in p)
    assert all(t["plan"] is None for t in ticks if t["predicted"] is None)


def test_replay_of_a_missing_or_foreign_file_is_bad_input(tmp_path, capsys) -> None:
    assert main(["replay", str(tmp_path / "nope.tlog"), "--quiet"]) == 2
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(b"hello world, this is not a telemetry log" * 10)
    assert main(["replay", str(junk), "--quiet", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2
