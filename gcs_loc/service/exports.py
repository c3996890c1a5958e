"""Map exports of a run (``docs/contracts.md`` §5.7): ``emitter.geojson`` (RFC 7946) and
``emitter.kml`` (KML 2.2), with the same features.

The features are built once (:func:`export_features`) from the ``track.csv`` rows, the
mission's constraints and its local frame, and then written in either format:

- the estimated emitter track (LineString), and the true one when it is known (``sim``);
- the final estimate (Point) and its 95 % confidence ellipse (Polygon), from the covariance of
  the last tick with an estimate (chi-square, 2 degrees of freedom: 5.991);
- each drone's path, its reported position at each tick's end (LineString);
- the obstacles (circles as Polygons) and the geofence (Polygon).

Coordinates are WGS-84 ``[lon, lat]`` (GeoJSON's order and KML's), in degrees rounded to 1e-7.
Polygon rings are closed and counter-clockwise (RFC 7946's right-hand rule).
"""

from __future__ import annotations

import json
import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_loc.errors import OutputError
from gcs_loc.estimation import posterior
from gcs_loc.estimation.posterior import CHI2_2DOF_95, ellipse_of
from gcs_loc.geo import LocalFrame
from gcs_loc.mission import Constraints

__all__ = [
    "CHI2_95_2DOF",
    "Ellipse",
    "ExportFeature",
    "error_ellipse",
    "ellipse_ring_m",
    "circle_ring_m",
    "export_features",
    "features_geojson",
    "features_kml",
    "write_geojson",
    "write_kml",
    "json_safe",
]

CHI2_95_2DOF = CHI2_2DOF_95  # chi-square quantile 0.95, 2 degrees of freedom
KML_NS = "http://www.opengis.net/kml/2.2"
RING_VERTICES = 72
COORD_DIGITS = 7


@dataclass(frozen=True)
class Ellipse(posterior.Ellipse):
    """A confidence ellipse in the local frame (:class:`gcs_loc.estimation.posterior.Ellipse`,
    its orientation here in [0, 180)) and the probability mass it holds.

    Attributes
    ----------
    confidence : float
        Probability mass inside (0.95 for the chi-square 2-dof quantile 5.991).
    """

    confidence: float = 0.95

    def properties(self) -> dict[str, float]:
        return {**self.as_dict(), "confidence": self.confidence}


def error_ellipse(cov_m2: ArrayLike, chi2: float = CHI2_95_2DOF,
                  confidence: float = 0.95) -> Ellipse | None:
    """The ellipse ``{d : dᵀ C⁻¹ d <= chi2}`` of a 2×2 position covariance.

    Parameters
    ----------
    cov_m2 : array_like, shape (2, 2)
        Position covariance, m² (east, north).
    chi2 : float
        The quantile (default 5.991: 95 % with 2 degrees of freedom).
    confidence : float
        Recorded in the result.

    Returns
    -------
    Ellipse or None
        None when the covariance is not finite, or not positive definite.
    """
    c = np.asarray(cov_m2, dtype=np.float64).reshape(2, 2)
    if not np.all(np.isfinite(c)) or not np.linalg.eigvalsh(0.5 * (c + c.T))[0] > 0.0:
        return None
    e = ellipse_of(c, chi2)  # the estimator's ellipse; its orientation here in [0, 180)
    return Ellipse(e.semi_major_m, e.semi_minor_m, float(e.orientation_deg % 180.0),
                   float(confidence))


def ellipse_ring_m(center_m: ArrayLike, ellipse: Ellipse,
                   n: int = RING_VERTICES) -> NDArray[np.float64]:
    """A closed counter-clockwise ring (n + 1, 2) of the ellipse around ``center_m`` (2,), m."""
    t = np.linspace(0.0, 2.0 * np.pi, n + 1)
    t[-1] = 0.0  # closed exactly
    th = math.radians(ellipse.orientation_deg)
    rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    local = np.stack([ellipse.semi_major_m * np.cos(t), ellipse.semi_minor_m * np.sin(t)], -1)
    return np.asarray(center_m, dtype=np.float64).reshape(1, 2) + local @ rot.T


def circle_ring_m(center_m: ArrayLike, radius_m: float,
                  n: int = RING_VERTICES) -> NDArray[np.float64]:
    """A closed counter-clockwise ring (n + 1, 2) of a circle, m."""
    return ellipse_ring_m(center_m, Ellipse(float(radius_m), float(radius_m), 0.0, 1.0), n)


def _signed_area(ring: NDArray[np.float64]) -> float:
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]))


def _ccw_closed(ring: NDArray[np.float64]) -> NDArray[np.float64]:
    """The ring closed (first vertex repeated) and counter-clockwise."""
    r = np.asarray(ring, dtype=np.float64)
    if not np.array_equal(r[0], r[-1]):
        r = np.vstack([r, r[:1]])
    return r[::-1].copy() if _signed_area(r) < 0.0 else r


@dataclass(frozen=True)
class ExportFeature:
    """One feature of the exports, in lon/lat.

    Attributes
    ----------
    geometry : str
        ``"Point"``, ``"LineString"`` or ``"Polygon"`` (one exterior ring).
    lonlat_deg : ndarray
        (2,) for a Point, (N, 2) for a LineString (N >= 2) or a Polygon's closed,
        counter-clockwise ring (N >= 4).
    name : str
    properties : dict
        ``kind`` and figures with their units in their names.
    """

    geometry: str
    lonlat_deg: NDArray[np.float64]
    name: str
    properties: dict[str, Any] = field(default_factory=dict)


def _lonlat(frame: LocalFrame, xy_m: NDArray[np.float64]) -> NDArray[np.float64]:
    """(..., 2) lon, lat degrees of local (..., 2) points, rounded to 1e-7 deg."""
    xy = np.asarray(xy_m, dtype=np.float64)
    lat, lon, _ = frame.to_geodetic(xy[..., 0], xy[..., 1], 0.0)
    return np.round(np.stack(np.broadcast_arrays(lon, lat), axis=-1), COORD_DIGITS)


def _polygon(frame: LocalFrame, ring_m: NDArray[np.float64]) -> NDArray[np.float64]:
    # the orientation is settled after the conversion (and its rounding), on the written ring
    return _ccw_closed(_lonlat(frame, _ccw_closed(ring_m)))


def _finite_rows(xy: NDArray[np.float64]) -> NDArray[np.bool_]:
    return np.all(np.isfinite(xy), axis=-1)


def export_features(rows: Sequence[Any], frame: LocalFrame, constraints: Constraints | None,
                    vehicle_names: Sequence[str] | None = None) -> list[ExportFeature]:
    """The features of ``emitter.geojson`` and ``emitter.kml``.

    Parameters
    ----------
    rows : sequence of gcs_loc.service.outputs.TrackRow
        The run's ticks, in order (may be empty: a mission that failed before its first tick).
    frame : LocalFrame
        The mission's local frame.
    constraints : Constraints, optional
        Obstacles and geofence.
    vehicle_names : sequence of str, optional
        The drones' mission ids, in track order (default ``uav1`` … ``uavM``).

    Returns
    -------
    list of ExportFeature
    """
    feats: list[ExportFeature] = []
    if rows:
        t = np.array([r.t_s for r in rows], dtype=np.float64)
        est = np.array([r.est_m for r in rows], dtype=np.float64).reshape(-1, 2)
        tru = np.array([r.true_m for r in rows], dtype=np.float64).reshape(-1, 2)
        uav = np.stack([np.asarray(r.uav_m, np.float64).reshape(-1, 2) for r in rows], axis=1)
        ok = _finite_rows(est)
        if ok.sum() >= 2:
            feats.append(ExportFeature("LineString", _lonlat(frame, est[ok]), "emitter track",
                                       {"kind": "emitter_track", "t_s": t[ok].tolist(),
                                        "ticks": int(ok.sum())}))
        ok_t = _finite_rows(tru)
        if ok_t.sum() >= 2:
            feats.append(ExportFeature("LineString", _lonlat(frame, tru[ok_t]),
                                       "emitter truth", {"kind": "emitter_truth_track",
                                                         "t_s": t[ok_t].tolist()}))
        if ok.any():
            feats += _final_estimate(rows[int(np.flatnonzero(ok)[-1])], frame)
        names = list(vehicle_names) if vehicle_names is not None else []
        for i, path_m in enumerate(uav):
            fin = _finite_rows(path_m)
            if fin.sum() < 2:
                continue
            name = names[i] if i < len(names) else f"uav{i + 1}"
            feats.append(ExportFeature("LineString", _lonlat(frame, path_m[fin]), name,
                                       {"kind": "drone_path", "track_index": i + 1,
                                        "t_s": t[fin].tolist()}))
    if constraints is not None:
        for k, o in enumerate(constraints.obstacles, start=1):
            ring = circle_ring_m([o.x_m, o.y_m], o.radius_m)
            feats.append(ExportFeature("Polygon", _polygon(frame, ring), f"obstacle {k}",
                                       {"kind": "obstacle", "index": k, "x_m": o.x_m,
                                        "y_m": o.y_m, "radius_m": o.radius_m}))
        if constraints.geofence is not None:
            ring = np.asarray(constraints.geofence, dtype=np.float64)
            feats.append(ExportFeature("Polygon", _polygon(frame, ring), "geofence",
                                       {"kind": "geofence", "vertices": len(ring)}))
    return feats


def _final_estimate(row: Any, frame: LocalFrame) -> list[ExportFeature]:
    pos = np.asarray(row.est_m, dtype=np.float64).reshape(2)
    cov = np.asarray(row.est_cov_m2, dtype=np.float64).reshape(2, 2)
    ell = error_ellipse(cov)
    props: dict[str, Any] = {
        "kind": "final_estimate", "t_s": float(row.t_s), "x_m": float(pos[0]),
        "y_m": float(pos[1]), "vx_mps": float(row.est_vel_mps[0]),
        "vy_mps": float(row.est_vel_mps[1]),
        "cov_m2": cov.tolist() if np.all(np.isfinite(cov)) else None,
    }
    props.update(ell.properties() if ell is not None else
                 {"semi_major_m": None, "semi_minor_m": None, "orientation_deg": None,
                  "confidence": None})
    out = [ExportFeature("Point", _lonlat(frame, pos), "emitter estimate", props)]
    if ell is not None:
        out.append(ExportFeature("Polygon", _polygon(frame, ellipse_ring_m(pos, ell)),
                                 "emitter 95 % ellipse",
                                 {"kind": "ellipse95", "t_s": float(row.t_s),
                                  **ell.properties()}))
    return out


# ------------------------------------------------------------------------------ GeoJSON
def _clean(v: Any) -> Any:
    """``v`` with numpy scalars as Python values and non-finite floats as None (strict JSON),
    through dicts, lists and tuples."""
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


json_safe = _clean


def _geometry(f: ExportFeature) -> dict[str, Any]:
    c = f.lonlat_deg.tolist()
    return {"type": f.geometry, "coordinates": [c] if f.geometry == "Polygon" else c}


def features_geojson(features: Sequence[ExportFeature], name: str) -> dict[str, Any]:
    """An RFC 7946 FeatureCollection (``name`` as a foreign member)."""
    return {
        "type": "FeatureCollection",
        "name": name,
        "features": [
            {"type": "Feature", "geometry": _geometry(f),
             "properties": _clean({"name": f.name, **f.properties})}
            for f in features
        ],
    }


# ------------------------------------------------------------------------------ KML
STYLES = {  # kind -> (line colour aabbggrr, line width, polygon fill aabbggrr or None)
    "emitter_track": ("ff0000ff", 2.0, None),
    "emitter_truth_track": ("ff000000", 2.0, None),
    "final_estimate": ("ff0000ff", 1.0, None),
    "ellipse95": ("ff0000ff", 2.0, "400000ff"),
    "drone_path": ("ffff8000", 1.5, None),
    "obstacle": ("ff808080", 1.0, "80808080"),
    "geofence": ("ff808080", 2.0, None),
}


def _kml_coords(lonlat: NDArray[np.float64]) -> str:
    pts = np.asarray(lonlat).reshape(-1, 2)
    return " ".join(f"{lon:.{COORD_DIGITS}f},{lat:.{COORD_DIGITS}f}" for lon, lat in pts)


def _kml_value(v: Any) -> str:
    v = _clean(v)
    return json.dumps(v) if isinstance(v, list | dict) or v is None else str(v)


def features_kml(features: Sequence[ExportFeature], name: str) -> str:
    """A KML 2.2 document of the features (one Placemark each, its properties as
    ``ExtendedData``)."""

    def el(parent: ET.Element, tag: str, text: str | None = None, **attrs: str) -> ET.Element:
        e = ET.SubElement(parent, tag, attrs)
        if text is not None:
            e.text = text
        return e

    # the default namespace declared on the root (no prefix registered in ElementTree's
    # module-wide table): every element below is in it
    root = ET.Element("kml", {"xmlns": KML_NS})
    doc = el(root, "Document")
    el(doc, "name", name)
    for kind, (line, width, fill) in STYLES.items():
        st = el(doc, "Style", id=kind)
        ls = el(st, "LineStyle")
        el(ls, "color", line)
        el(ls, "width", f"{width:g}")
        ps = el(st, "PolyStyle")
        el(ps, "color", fill or "00ffffff")
        el(ps, "fill", "1" if fill else "0")
    for f in features:
        pm = el(doc, "Placemark")
        el(pm, "name", f.name)
        kind = str(f.properties.get("kind", ""))
        if kind in STYLES:
            el(pm, "styleUrl", f"#{kind}")
        ext = el(pm, "ExtendedData")
        for key, val in f.properties.items():
            d = el(ext, "Data", name=key)
            el(d, "value", _kml_value(val))
        if f.geometry == "Point":
            el(el(pm, "Point"), "coordinates", _kml_coords(f.lonlat_deg))
        elif f.geometry == "LineString":
            ls_ = el(pm, "LineString")
            el(ls_, "tessellate", "1")
            el(ls_, "coordinates", _kml_coords(f.lonlat_deg))
        else:
            ring = el(el(el(pm, "Polygon"), "outerBoundaryIs"), "LinearRing")
            el(ring, "coordinates", _kml_coords(f.lonlat_deg))
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


# ------------------------------------------------------------------------------ files
def _write_atomic(path: Path, text: str) -> Path:
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc}") from exc
    return path


def write_geojson(path: Path, features: Sequence[ExportFeature], name: str) -> Path:
    """Write ``emitter.geojson`` (strict JSON: no NaN)."""
    text = json.dumps(features_geojson(features, name), allow_nan=False)
    return _write_atomic(Path(path), text + "\n")


def write_kml(path: Path, features: Sequence[ExportFeature], name: str) -> Path:
    """Write ``emitter.kml``."""
    return _write_atomic(Path(path), features_kml(features, name))
