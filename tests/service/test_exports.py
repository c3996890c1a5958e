"""Map exports and the report (docs/contracts.md §5.5, §5.7): ``emitter.geojson`` read back by
the ``geojson`` and ``shapely`` libraries (RFC 7946: lon/lat order, closed counter-clockwise
rings), ``emitter.kml`` read back by an XML parser and by ``fastkml`` and checked against the
GeoJSON, and the report's figure (ellipse, final fix, lat/lon scale, labelled obstacles; a
sentence when a run has nothing to plot)."""

from __future__ import annotations

import csv
import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import geojson
import numpy as np
import pytest
import shapely
from shapely.geometry import Point, shape

from gcs_loc.geo import LocalFrame
from gcs_loc.mission import Mission
from gcs_loc.service.exports import CHI2_95_2DOF, KML_NS, error_ellipse
from gcs_loc.service.outputs import (
    RunOutputs,
    TrackRow,
    build_report_figure,
    nothing_to_plot_sentence,
)

ORIGIN = {"lat_deg": -35.363261, "lon_deg": 149.165230, "alt_m": 584.0}
FRAME = LocalFrame(ORIGIN["lat_deg"], ORIGIN["lon_deg"], ORIGIN["alt_m"])
COV = np.array([[900.0, 300.0], [300.0, 400.0]])
# a clockwise geofence in the mission: the export must turn it counter-clockwise
FENCE_CW = [[-3000.0, -3000.0], [-3000.0, 4000.0], [4000.0, 4000.0], [4000.0, -3000.0]]
OBSTACLES = [{"x_m": 400.0, "y_m": 500.0, "radius_m": 80.0},
             {"x_m": -600.0, "y_m": 900.0, "radius_m": 40.0}]


def _mission(n: int = 3) -> Mission:
    return Mission(
        name="exports", origin=ORIGIN, duration_s=600.0,
        vehicles=[{"id": f"drone-{i}", "sysid": i, "connection": f"udpout:127.0.0.1:{14550 + i}",
                   "start_x_m": 0.0, "start_y_m": 0.0} for i in range(1, n + 1)],
        constraints={"obstacles": OBSTACLES, "geofence": FENCE_CW},
    )


def _rows(k: int = 8) -> list[TrackRow]:
    """k ticks: no fix on the first; then an estimate moving east with a shrinking
    covariance; drone 3's position unknown on tick 2."""
    rows = []
    for i in range(k):
        est = np.array([1000.0 + 25 * i, 800.0 + 5 * i]) if i else np.full(2, np.nan)
        cov = COV / max(i, 1) if i else np.full((2, 2), np.nan)
        uav = np.array([[60.0 * i, 30.0 * i], [55.0 * i, -25.0 * i], [-20.0 * i, 70.0 * i]])
        if i == 2:
            uav[2] = np.nan
        rows.append(TrackRow(60.0 * i, est, np.array([0.4, 0.1]),
                             np.array([1010.0 + 25 * i, 790.0 + 5 * i]), 35.0, "cv", 8.0, uav,
                             est_cov_m2=cov))
    return rows


def _write(tmp_path: Path, rows: list[TrackRow], note: str | None = None) -> Path:
    out = RunOutputs(tmp_path, 3)
    for r in rows:
        out.write_row(r)
    written = out.write_final(_mission(), "exports (completed)", note)
    out.close()
    assert sorted(p.name for p in written) == ["emitter.geojson", "emitter.kml", "report.png"]
    return tmp_path


def _by_kind(fc: dict) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for f in fc["features"]:
        out.setdefault(f["properties"]["kind"], []).append(f)
    return out


def test_ellipse_of_a_covariance_is_the_chi_square_95_contour() -> None:
    ell = error_ellipse(COV)
    lam = np.linalg.eigvalsh(COV)
    assert ell.semi_major_m == pytest.approx(math.sqrt(CHI2_95_2DOF * lam[1]))
    assert ell.semi_minor_m == pytest.approx(math.sqrt(CHI2_95_2DOF * lam[0]))
    # the major axis leans north-east (positive correlation): between 0 and 90 deg from east
    v = np.linalg.eigh(COV)[1][:, 1]
    assert ell.orientation_deg == pytest.approx(math.degrees(math.atan2(abs(v[1]), abs(v[0]))))
    assert 0.0 < ell.orientation_deg < 90.0
    assert error_ellipse(np.full((2, 2), np.nan)) is None
    assert error_ellipse(np.array([[1.0, 0.0], [0.0, 0.0]])) is None  # singular
    assert error_ellipse(np.diag([np.inf, 1.0])) is None


def test_geojson_round_trips_through_geojson_and_shapely(tmp_path) -> None:
    run = _write(tmp_path, _rows())
    text = (run / "emitter.geojson").read_text()
    assert "NaN" not in text and "Infinity" not in text
    fc = json.loads(text)
    # the geojson library's own validation of every object
    obj = geojson.loads(text)
    assert obj.is_valid, obj.errors()
    assert all(geojson.GeoJSON.to_instance(f).is_valid for f in obj["features"])
    kinds = _by_kind(fc)
    assert sorted(kinds) == ["drone_path", "ellipse95", "emitter_track", "emitter_truth_track",
                             "final_estimate", "geofence", "obstacle"]
    geoms = {k: [shape(f["geometry"]) for f in fs] for k, fs in kinds.items()}
    for g in (g for gs in geoms.values() for g in gs):
        assert g.is_valid, g
        if g.geom_type == "Polygon":
            ring = g.exterior
            assert ring.coords[0] == ring.coords[-1]  # closed
            assert ring.is_ccw  # RFC 7946 right-hand rule
    # lon, lat order: east of the origin means a larger longitude, north a larger latitude
    point = geoms["final_estimate"][0]
    lat, lon, _ = FRAME.to_geodetic(1000.0 + 25 * 7, 800.0 + 5 * 7, 0.0)
    assert point.x == pytest.approx(float(lon), abs=2e-7)
    assert point.y == pytest.approx(float(lat), abs=2e-7)
    assert point.x > ORIGIN["lon_deg"] and point.y > ORIGIN["lat_deg"]
    # the track has the 7 ticks with a fix; the truth all 8
    assert len(geoms["emitter_track"][0].coords) == 7
    assert kinds["emitter_track"][0]["properties"]["t_s"] == [60.0 * i for i in range(1, 8)]
    assert len(geoms["emitter_truth_track"][0].coords) == 8
    # the drones by their mission ids; drone 3 skips the tick its position was unknown
    paths = {f["properties"]["name"]: shape(f["geometry"]) for f in kinds["drone_path"]}
    assert sorted(paths) == ["drone-1", "drone-2", "drone-3"]
    assert len(paths["drone-1"].coords) == 8 and len(paths["drone-3"].coords) == 7
    # the mission's clockwise fence, reversed, still covers the same area; obstacles labelled
    fence = geoms["geofence"][0]
    assert fence.contains(point) and len(fence.exterior.coords) == 5
    assert [f["properties"]["name"] for f in kinds["obstacle"]] == ["obstacle 1", "obstacle 2"]
    assert kinds["obstacle"][0]["properties"]["radius_m"] == 80.0


def test_the_ellipse_polygon_is_the_last_covariance_contour(tmp_path) -> None:
    fc = json.loads((_write(tmp_path, _rows()) / "emitter.geojson").read_text())
    kinds = _by_kind(fc)
    fin = kinds["final_estimate"][0]["properties"]
    cov = COV / 7
    assert np.allclose(fin["cov_m2"], cov)
    ell = error_ellipse(cov)
    assert fin["semi_major_m"] == pytest.approx(ell.semi_major_m)
    assert fin["semi_minor_m"] == pytest.approx(ell.semi_minor_m)
    assert fin["orientation_deg"] == pytest.approx(ell.orientation_deg)
    # every ring vertex, back in the local frame, lies on d' C^-1 d = 5.991 (to the 1e-7 deg
    # rounding: ~1 cm); the polygon contains the fix and has the ellipse's area
    ring = np.array(shape(kinds["ellipse95"][0]["geometry"]).exterior.coords)
    xy = FRAME.to_local(ring[:, 1], ring[:, 0])[:, :2] - np.array([1175.0, 835.0])
    d2 = np.einsum("ni,ij,nj->n", xy, np.linalg.inv(cov), xy)
    np.testing.assert_allclose(d2, CHI2_95_2DOF, rtol=2e-3)
    poly_m = shapely.Polygon(xy)
    assert poly_m.area == pytest.approx(math.pi * ell.semi_major_m * ell.semi_minor_m, rel=0.01)
    assert shape(kinds["ellipse95"][0]["geometry"]).contains(
        shape(kinds["final_estimate"][0]["geometry"]))


def _kml_placemarks(path: Path) -> dict[str, tuple[str, np.ndarray, dict[str, str]]]:
    ns = {"k": KML_NS}
    root = ET.parse(path).getroot()
    assert root.tag == f"{{{KML_NS}}}kml"
    out = {}
    for pm in root.iterfind("k:Document/k:Placemark", ns):
        name = pm.findtext("k:name", namespaces=ns)
        data = {d.get("name"): d.findtext("k:value", namespaces=ns)
                for d in pm.iterfind("k:ExtendedData/k:Data", ns)}
        for geom, where in (("Point", "k:Point/k:coordinates"),
                            ("LineString", "k:LineString/k:coordinates"),
                            ("Polygon",
                             "k:Polygon/k:outerBoundaryIs/k:LinearRing/k:coordinates")):
            text = pm.findtext(where, namespaces=ns)
            if text is not None:
                pts = np.array([[float(v) for v in c.split(",")] for c in text.split()])
                out[name] = (geom, pts, data)
    return out


def test_kml_has_the_same_features_and_coordinates_as_the_geojson(tmp_path) -> None:
    run = _write(tmp_path, _rows())
    fc = json.loads((run / "emitter.geojson").read_text())
    kml = _kml_placemarks(run / "emitter.kml")
    assert len(kml) == len(fc["features"]) == 10
    for f in fc["features"]:
        name = f["properties"]["name"]
        geom, pts, data = kml[name]
        assert geom == f["geometry"]["type"]
        coords = f["geometry"]["coordinates"]
        want = np.array(coords[0] if geom == "Polygon" else coords).reshape(-1, 2)
        np.testing.assert_allclose(pts.reshape(-1, 2), want, atol=1e-9)
        assert data["kind"] == f["properties"]["kind"]
    _, _, fin = kml["emitter estimate"]
    assert float(fin["semi_major_m"]) == pytest.approx(error_ellipse(COV / 7).semi_major_m)


def test_kml_opens_in_a_standard_reader_with_the_geojson_geometries(tmp_path) -> None:
    """fastkml (a KML 2.2 library) reads the document; each placemark's geometry equals the
    GeoJSON feature's of the same name."""
    from fastkml import kml

    run = _write(tmp_path, _rows())
    doc = kml.KML.from_string((run / "emitter.kml").read_bytes()).features[0]
    assert doc.name == "exports (completed)"
    want = {f["properties"]["name"]: shape(f["geometry"])
            for f in json.loads((run / "emitter.geojson").read_text())["features"]}
    got = {pm.name: shape(pm.geometry.__geo_interface__) for pm in doc.features}
    assert sorted(got) == sorted(want)
    for name, g in got.items():
        assert g.geom_type == want[name].geom_type
        assert g.equals_exact(want[name], tolerance=1e-9), name


def test_report_figure_has_the_ellipse_fix_latlon_scale_and_labels() -> None:
    fig = build_report_figure(_rows(), _mission().constraints, "exports (completed)", FRAME)
    ax_map = fig.axes[0]
    labels = ax_map.get_legend_handles_labels()[1]
    assert any(lab.startswith("95 % ellipse") for lab in labels)
    assert any(lab.startswith("final fix") for lab in labels)
    assert "geofence" in labels
    texts = [t.get_text() for t in ax_map.texts]
    assert texts == ["obstacle 1", "obstacle 2"]
    # the secondary axes carry longitude and latitude
    children = [c for c in ax_map.child_axes]
    names = {c.get_xlabel() or c.get_ylabel() for c in children}
    assert names == {"longitude (deg)", "latitude (deg)"}
    # ... matching the local frame at the map's edges (to ~1 m)
    fig.canvas.draw()
    (x0, x1), (y0, y1) = ax_map.get_xlim(), ax_map.get_ylim()
    lat, lon, _ = FRAME.to_geodetic(np.array([x0, x1, 0.5 * (x0 + x1), 0.5 * (x0 + x1)]),
                                    np.array([0.5 * (y0 + y1)] * 2 + [y0, y1]), 0.0)
    top = next(c for c in children if c.get_xlabel())
    right = next(c for c in children if c.get_ylabel())
    np.testing.assert_allclose(top.get_xlim(), lon[:2], atol=1e-5)
    np.testing.assert_allclose(right.get_ylim(), lat[2:], atol=1e-5)


def test_a_run_without_any_fix_says_why_its_error_panel_is_empty() -> None:
    rows = [TrackRow(30.0 * k, np.full(2, np.nan), np.full(2, np.nan), np.full(2, np.nan),
                     math.nan, "", math.nan, np.array([[10.0 * k, 0.0]] * 3))
            for k in range(4)]
    fig = build_report_figure(rows, None, "no fix", FRAME)
    ax_map, ax_err = fig.axes[:2]
    assert [t.get_text() for t in ax_err.texts] == [
        "No error to plot: the truth is unknown and no bound was computed."]
    labels = ax_map.get_legend_handles_labels()[1]
    assert labels == ["uav1", "uav2", "uav3"]  # no estimate, no fix, no ellipse


def test_a_run_with_nothing_to_plot_says_so_instead_of_empty_axes(tmp_path) -> None:
    fig = build_report_figure([], _mission().constraints, "exports (failed)", FRAME,
                              "vehicle 2 refused GUIDED")
    assert fig.axes == []
    texts = [t.get_text() for t in fig.texts]
    assert nothing_to_plot_sentence("vehicle 2 refused GUIDED") in texts
    assert "vehicle 2 refused GUIDED" in texts[1]
    run = _write(tmp_path, [], "vehicle 2 refused GUIDED")
    assert (run / "report.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the exports still carry the mission's obstacles and fence, and no track
    kinds = _by_kind(json.loads((run / "emitter.geojson").read_text()))
    assert sorted(kinds) == ["geofence", "obstacle"]


def test_a_fake_flight_that_fails_before_its_first_tick_writes_the_sentence(tmp_path) -> None:
    """The runner's end-of-run files of a failed flight (a drone refuses GUIDED): report.png is
    the sentence with the failure, and the exports have no track."""
    from gcs_loc.assembly import build_core, build_solver
    from gcs_loc.experiments.lockstep import LockstepSettings, LockstepWorld
    from gcs_loc.link.fake import FakeLink
    from gcs_loc.mission import load_mission
    from gcs_loc.service.clock import HubVehicleClock
    from gcs_loc.service.runner import MissionRunner

    mission = load_mission(Path(__file__).resolve().parents[1] / "experiments" / "small.yaml")
    world = LockstepWorld(mission, np.random.default_rng(0))
    frame = LocalFrame(mission.origin.lat_deg, mission.origin.lon_deg, mission.origin.alt_m)
    sysids = [v.sysid for v in mission.vehicles]
    link = FakeLink(world, frame, sysids, refuse={sysids[1]: {"mode"}})
    core = build_core(mission, build_solver(mission, stages=(None, None)),
                      LockstepSettings().runner)
    outputs = RunOutputs(tmp_path, len(sysids))
    result = MissionRunner(mission, link, core, outputs, HubVehicleClock(link, sysids),
                           inline=True).run()
    outputs.close()
    assert result.status == "failed" and outputs.rows == []
    assert (tmp_path / "report.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    fig = build_report_figure(outputs.rows, mission.constraints, "x", frame,
                              result.summary["error"])
    assert any(str(sysids[1]) in t.get_text() and t.get_text().startswith("Nothing to plot")
               for t in fig.texts)
    fc = json.loads((tmp_path / "emitter.geojson").read_text())
    assert geojson.loads(json.dumps(fc)).is_valid
    assert not [f for f in fc["features"] if f["properties"]["kind"] == "emitter_track"]


def test_a_replayed_log_exports_its_final_estimate_and_ellipse(tmp_path, capsys) -> None:
    """A replay (real tracker covariance): the exported point is the summary's final estimate,
    and its 95 % ellipse, from the tracker's last covariance, contains it."""
    from gcs_loc.cli import main

    from .test_replay import _one_drone_log

    log = tmp_path / "one.tlog"
    _one_drone_log(log, np.random.default_rng(11))
    out = tmp_path / "out"
    assert main(["replay", str(log), "--out", str(out), "--tick-s", "300", "--quiet"]) == 0, \
        capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    kinds = _by_kind(json.loads((out / "emitter.geojson").read_text()))
    p = shape(kinds["final_estimate"][0]["geometry"])
    assert p.x == pytest.approx(s["final_estimate"]["lon_deg"], abs=2e-7)
    assert p.y == pytest.approx(s["final_estimate"]["lat_deg"], abs=2e-7)
    ell = shape(kinds["ellipse95"][0]["geometry"])
    assert ell.is_valid and ell.exterior.is_ccw and ell.contains(p)
    assert kinds["final_estimate"][0]["properties"]["semi_major_m"] > 0
    path = shape(kinds["drone_path"][0]["geometry"])
    # one vertex per tick whose track.csv row has the drone's position
    with open(out / "track.csv", newline="") as fh:
        known = [r for r in csv.DictReader(fh) if r["uav1_x_m"] != ""]
    assert len(path.coords) == len(known) >= 3
    kml = _kml_placemarks(out / "emitter.kml")
    np.testing.assert_allclose(kml["emitter estimate"][1][0], [p.x, p.y], atol=1e-9)
    assert Point(p.x, p.y).within(ell)
