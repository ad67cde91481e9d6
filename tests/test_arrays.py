"""The counting shortcuts in re0.arrays give exactly what numpy's sorting calls give."""

from __future__ import annotations

import numpy as np
import pytest

from re0.arrays import (
    col_bounds,
    col_mean,
    stable_order,
    unique_counts,
    unique_ids,
    unique_inverse,
    unique_inverse_counts,
)

CASES = [
    ("small ids", lambda r: r.integers(0, 300, 5000).astype(np.int32)),
    ("small int64", lambda r: r.integers(0, 40, 777)),
    ("sparse large ids (sorted path)", lambda r: r.integers(0, 1 << 40, 3000)),
    ("negative ids (sorted path)", lambda r: r.integers(-5, 5, 1000)),
    ("one id", lambda r: np.full(50, 7, np.int32)),
    ("empty", lambda r: np.zeros(0, np.int64)),
]


@pytest.mark.parametrize("name,make", CASES, ids=[c[0] for c in CASES])
def test_unique_variants_match_numpy(name: str, make) -> None:
    x = make(np.random.default_rng(3))
    u, inv, c = np.unique(x, return_inverse=True, return_counts=True)
    got = unique_ids(x)
    assert got.dtype == u.dtype and np.array_equal(got, u)
    gu, gc = unique_counts(x)
    assert np.array_equal(gu, u) and np.array_equal(gc, c)
    gu, ginv = unique_inverse(x)
    assert np.array_equal(gu, u) and np.array_equal(ginv, inv.ravel())
    assert np.array_equal(gu[ginv], x)
    gu, ginv, gc = unique_inverse_counts(x)
    assert np.array_equal(gu, u) and np.array_equal(ginv, inv.ravel()) and np.array_equal(gc, c)


def test_stable_order_matches_argsort() -> None:
    r = np.random.default_rng(0)
    for x in (r.integers(0, 120, 20000).astype(np.int32), r.integers(0, 1 << 20, 5000)):
        assert np.array_equal(stable_order(x), np.argsort(x, kind="stable"))


def test_column_reductions_match_axis0() -> None:
    x = np.random.default_rng(1).normal(size=(1001, 3)).astype(np.float32)
    lo, hi = col_bounds(x)
    assert np.array_equal(lo, x.min(axis=0)) and np.array_equal(hi, x.max(axis=0))
    np.testing.assert_allclose(col_mean(x), x.mean(axis=0), rtol=1e-5, atol=1e-6)


def test_dilate_cells_matches_a_27_cell_dilation() -> None:
    from scipy import ndimage

    from re0.arrays import dilate_cells

    grid = np.random.default_rng(2).random((9, 7, 6)) > 0.93
    grid[0, 0, 0] = grid[-1, -1, -1] = True  # corners: nothing wraps round
    want = ndimage.binary_dilation(grid, structure=np.ones((3, 3, 3), bool))
    assert np.array_equal(dilate_cells(grid), want)
    assert not dilate_cells(np.zeros((3, 4, 5), bool)).any()


def test_point_grid_cells_hold_their_points() -> None:
    from re0.arrays import point_grid

    pts = np.random.default_rng(3).uniform(-2, 3, (500, 3))
    grid = point_grid(pts, 0.25, pad=1)
    cell = np.stack(np.unravel_index(grid.flat, tuple(grid.dims)), axis=1)
    # Cells are floor(x / size) shifted by one origin; the padding stays empty.
    shift = cell - np.floor(pts / 0.25)
    assert (shift == shift[0]).all()
    assert cell.min() == 1 and (cell.max(axis=0) == grid.dims - 2).all()
