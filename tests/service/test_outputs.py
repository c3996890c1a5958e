"""Output folder contract (docs/contracts.md §5) and the summary's figures."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from gcs_loc.mission import Constraints
from gcs_loc.service.metrics import (
    SummaryAccumulator,
    connected_fraction,
    count_violations,
    inside_polygon,
    pairwise_min_separation_m,
)
from gcs_loc.service.outputs import (
    SUMMARY_KEYS,
    UNCERTAINTY_COLUMNS,
    RunOutputs,
    TrackRow,
    track_columns,
)

CONTRACT_HEAD = [
    "t_s", "est_x_m", "est_y_m", "est_vx_mps", "est_vy_mps", "true_x_m", "true_y_m", "err_m",
    "crlb_rmse_m", "mode", "plan_ms",
]


def _row(t: float, est, true, uav, plan_ms=12.5) -> TrackRow:
    return TrackRow(t, np.asarray(est, float), np.array([0.5, -0.25]), np.asarray(true, float),
                    40.0, "cv", plan_ms, np.asarray(uav, float))


def test_track_csv_has_the_contract_columns_in_order(tmp_path) -> None:
    out = RunOutputs(tmp_path / "run", 3)
    out.write_row(_row(30.0, [100.0, 200.0], [103.0, 196.0], [[0, 0], [60, 0], [np.nan, np.nan]]))
    out.write_row(_row(60.0, [np.nan, np.nan], [np.nan, np.nan], [[1, 1], [61, 1], [2, 2]],
                       plan_ms=np.nan))
    out.close()
    with open(tmp_path / "run" / "track.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    head = CONTRACT_HEAD + ["uav1_x_m", "uav1_y_m", "uav2_x_m", "uav2_y_m", "uav3_x_m", "uav3_y_m"]
    # the contracted columns come first; the uncertainty and channel columns after them (§5.3)
    assert rows[0][:len(head)] == head
    assert rows[0][len(head):] == [*UNCERTAINTY_COLUMNS, "uav1_offset_db", "uav2_offset_db",
                                   "uav3_offset_db"]
    assert rows[0] == track_columns(3)
    first = dict(zip(rows[0], rows[1], strict=True))
    assert float(first["err_m"]) == pytest.approx(5.0)
    assert first["mode"] == "cv" and float(first["plan_ms"]) == 12.5
    assert first["uav3_x_m"] == "" and float(first["uav2_x_m"]) == 60.0
    second = dict(zip(rows[0], rows[2], strict=True))
    assert second["est_x_m"] == "" and second["true_x_m"] == "" and second["err_m"] == ""
    assert second["plan_ms"] == ""
    assert first["cov_xx_m2"] == "" and first["uav1_offset_db"] == ""  # not given: empty


def test_uncertainty_cells_are_written(tmp_path) -> None:
    out = RunOutputs(tmp_path / "run", 2)
    row = TrackRow(30.0, np.array([1.0, 2.0]), np.zeros(2), np.array([1.0, 2.0]), 4.0, "cv", 1.0,
                   np.zeros((2, 2)), {"cov_xx_m2": 25.0, "n_modes": 2, "p0_dbm": 29.5},
                   np.array([1.25, np.nan]))
    out.write_row(row)
    out.close()
    with open(tmp_path / "run" / "track.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    cells = dict(zip(rows[0], rows[1], strict=True))
    assert cells["cov_xx_m2"] == "25.000" and cells["n_modes"] == "2"
    assert cells["p0_dbm"] == "29.500" and cells["gamma"] == ""
    assert cells["uav1_offset_db"] == "1.250" and cells["uav2_offset_db"] == ""


def test_row_with_wrong_drone_count_is_refused(tmp_path) -> None:
    from gcs_loc.errors import OutputError

    out = RunOutputs(tmp_path, 2)
    with pytest.raises(OutputError):
        out.write_row(_row(1.0, [0, 0], [0, 0], [[0, 0]]))
    out.close()


def test_summary_json_is_atomic_and_strict_json(tmp_path) -> None:
    out = RunOutputs(tmp_path, 1)
    summary = {k: 0 for k in SUMMARY_KEYS}
    summary["rmse_m"] = float("nan")
    summary["final_estimate"] = {"x_m": np.float64(1.5), "y_m": None}
    out.write_summary(summary)
    text = (tmp_path / "summary.json").read_text()
    loaded = json.loads(text)  # strict: NaN would not be valid JSON for other readers
    assert "NaN" not in text
    assert loaded["rmse_m"] is None and loaded["final_estimate"]["x_m"] == 1.5
    assert not list(tmp_path.glob("*.tmp"))
    out.close()


def test_report_png_is_rendered(tmp_path) -> None:
    out = RunOutputs(tmp_path, 2)
    for k in range(5):
        out.write_row(_row(30.0 * k, [100 + k, 200], [100, 200 + k], [[k, 0], [60, k]]))
    c = Constraints(obstacles=[{"x_m": 50, "y_m": 50, "radius_m": 10}],
                    geofence=[(-500, -500), (500, -500), (500, 500), (-500, 500)])
    path = out.write_report(c, "test")
    out.close()
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert path.stat().st_size > 10_000


def test_min_separation_over_time_and_pairs() -> None:
    pos = np.zeros((3, 4, 3))
    pos[1, :, 0] = [100, 50, 20, 80]
    pos[2, :, 1] = [300, 300, 300, 300]
    pos[2, 2] = np.nan  # unknown at one instant
    assert pairwise_min_separation_m(pos) == pytest.approx(20.0)
    assert pairwise_min_separation_m(pos[:1]) == math.inf


def test_connectivity_counts_instants_with_a_connected_graph() -> None:
    # a chain 0 - 1 - 2 with 100 m links: connected with 150 m range, not with 90 m
    pos = np.zeros((3, 2, 2))
    pos[1, :, 0] = 100.0
    pos[2, :, 0] = 200.0
    pos[2, 1, 0] = 400.0  # second instant: drone 2 is 300 m away from drone 1
    assert connected_fraction(pos, 150.0) == (1, 2)
    assert connected_fraction(pos, 90.0) == (0, 2)
    assert connected_fraction(pos, 1000.0) == (2, 2)


def test_polygon_and_violation_counts() -> None:
    square = [(0, 0), (10, 0), (10, 10), (0, 10)]
    inside = inside_polygon(np.array([[5, 5], [15, 5], [-1, -1], [9.9, 0.1]]), square)
    assert inside.tolist() == [True, False, False, True]
    c = Constraints(obstacles=[{"x_m": 5, "y_m": 5, "radius_m": 2}], geofence=square,
                    min_separation_m=0.0)
    pos = np.array([
        [[5, 5], [8, 8]],      # drone 0 inside the obstacle once
        [[1, 1], [20, 1]],     # drone 1 outside the fence once
        [[9, 1], [9, 2]],      # drone 2 fine
    ], dtype=float)
    assert count_violations(pos, c) == (1, 1)


def test_summary_figures_rmse_after_first_fix_and_final_error() -> None:
    acc = SummaryAccumulator(Constraints(), 2)
    acc.add_tick(float("nan"), float("nan"), False)  # before the first fix
    errs = [30.0, 40.0] + [10.0] * 12
    for e in errs:
        acc.add_tick(e, 20.0, True)
    for ms in (5.0, 7.0, 100.0):
        acc.add_plan_ms(ms)
    pos = np.zeros((2, 3, 2))
    pos[1, :, 0] = [50.0, 40.0, 45.0]
    acc.add_flight(pos, [1.0, 3.5, 2.0])
    f = acc.figures()
    assert f["rmse_m"] == pytest.approx(math.sqrt(np.mean(np.square(errs))))
    assert f["final_error_m"] == pytest.approx(10.0)
    assert f["crlb_rmse_m"] == pytest.approx(20.0)
    assert f["plan_ms_median"] == pytest.approx(7.0)
    assert f["plan_ms_p95"] == pytest.approx(np.percentile([5.0, 7.0, 100.0], 95))
    assert f["min_separation_m"] == pytest.approx(40.0)
    assert f["max_speed_mps"] == pytest.approx(3.5)
    assert f["comm_connected_fraction"] == pytest.approx(1.0)


def test_summary_without_truth_has_nulls() -> None:
    acc = SummaryAccumulator(Constraints(), 1)
    acc.add_tick(float("nan"), 15.0, True)
    f = acc.figures()
    assert f["rmse_m"] is None and f["final_error_m"] is None
    assert f["plan_ms_median"] is None
