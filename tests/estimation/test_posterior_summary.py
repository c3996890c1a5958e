"""The posterior summaries' kernels against plain numpy (the definitions they replace).

``mode_labels`` bins the weights on a grid (numba :func:`grid_bin`) and ``cep50_m`` takes a
weighted median by quickselect (:func:`weighted_lower_median`); both must give what the
straightforward numpy formulation gives: the same cells, labels and weights, and the same
quantile (ties and zero weights included).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from gcs_loc.estimation.particle_kernels import grid_bin, weighted_lower_median
from gcs_loc.estimation.posterior import cep50_m, find_modes, mode_labels


def _bin_reference(pts, wt, cell_m, max_cells):
    lo = pts.min(axis=0)
    span = pts.max(axis=0) - lo
    cell = max(float(cell_m), float(span.max()) / max_cells, 1e-6)
    idx = np.minimum((((pts - lo) / cell).astype(np.int64)), (span / cell).astype(np.int64))
    nx, ny = (int(s) + 1 for s in idx.max(axis=0))
    flat = idx[:, 0] * ny + idx[:, 1]
    return flat, np.bincount(flat, weights=wt, minlength=nx * ny).reshape(nx, ny)


def _quantile_reference(r, w, frac):
    order = np.argsort(r, kind="stable")
    cw = np.cumsum(w[order])
    k = int(np.searchsorted(cw, frac * cw[-1]))
    return float(r[order][min(k, r.size - 1)])


@pytest.mark.parametrize("spread_m, cell_m, max_cells", [(30.0, 25.0, 512), (300.0, 50.0, 512),
                                                         (3000.0, 25.0, 64), (0.0, 50.0, 512)])
def test_grid_bin_gives_numpys_cells_and_weights(spread_m, cell_m, max_cells) -> None:
    rng = np.random.default_rng(3)
    pts = rng.normal([2000.0, -1500.0], [spread_m, 0.5 * spread_m], (5000, 2))
    pts[:7] = pts[7]  # repeated points, and (spread 0) a single cell
    wt = rng.random(5000)
    wt /= wt.sum()
    flat, hist = grid_bin(pts, wt, cell_m, max_cells)
    flat_ref, hist_ref = _bin_reference(pts, wt, cell_m, max_cells)
    assert hist.shape == hist_ref.shape and max(hist.shape) <= max_cells + 1
    np.testing.assert_array_equal(flat, flat_ref)
    np.testing.assert_allclose(hist, hist_ref, rtol=1e-12, atol=1e-15)


def test_mode_labels_match_a_numpy_labelling_of_two_blobs() -> None:
    rng = np.random.default_rng(4)
    pts = np.vstack([rng.normal([0.0, 0.0], 40.0, (3000, 2)),
                     rng.normal([2000.0, 500.0], 60.0, (2000, 2))])
    wt = rng.random(5000)
    labels, lab_w = mode_labels(pts, wt, 50.0)
    flat, hist = _bin_reference(pts, wt / wt.sum(), 50.0, 512)
    ref, n_lab = ndimage.label(hist >= 1e-4, structure=np.ones((3, 3), bool))
    np.testing.assert_array_equal(labels, ref.ravel()[flat])
    assert lab_w.shape == (n_lab + 1,) and abs(lab_w.sum() - 1.0) < 1e-12
    modes = find_modes(pts, wt, 50.0)
    assert len(modes) == 2
    assert np.linalg.norm(modes[0].mean_m - [0.0, 0.0]) < 10.0
    assert np.linalg.norm(modes[1].mean_m - [2000.0, 500.0]) < 10.0


@pytest.mark.parametrize("case", ["continuous", "ties", "zero-weights", "one", "heavy-point"])
@pytest.mark.parametrize("frac", [0.5, 0.05, 0.95, 1.0])
def test_weighted_quantile_is_the_sorted_cumulative_sums(case, frac) -> None:
    rng = np.random.default_rng(5)
    n = 1 if case == "one" else 4001
    r = rng.exponential(300.0, n)
    w = rng.random(n)
    if case == "ties":
        r = np.round(r / 50.0) * 50.0  # ~30 distinct values
    elif case == "zero-weights":
        w[rng.random(n) < 0.7] = 0.0
    elif case == "heavy-point":
        w[17] = 10.0 * w.sum()
    got = weighted_lower_median(r, w, frac)
    assert got == _quantile_reference(r, w, frac)
    r0, w0 = r.copy(), w.copy()
    weighted_lower_median(r, w, frac)
    np.testing.assert_array_equal(r, r0)
    np.testing.assert_array_equal(w, w0)


def test_cep50_is_the_weighted_median_distance() -> None:
    rng = np.random.default_rng(6)
    pts = rng.normal([100.0, 200.0], 80.0, (20000, 2))
    w = np.ones(20000)
    # an isotropic Gaussian: CEP50 = σ sqrt(2 ln 2) = 1.1774 σ
    assert cep50_m(pts, w, [100.0, 200.0]) == pytest.approx(1.1774 * 80.0, rel=0.02)
    w = rng.random(20000)
    r = np.hypot(pts[:, 0] - 100.0, pts[:, 1] - 200.0)
    assert cep50_m(pts, w, [100.0, 200.0]) == _quantile_reference(r, w, 0.5)
    assert weighted_lower_median(r, np.zeros_like(r), 0.5) == r.min()
