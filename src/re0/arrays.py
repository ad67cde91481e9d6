"""Array idioms the 3D stages run on every point, done the fast way with the same result.

``np.unique`` for small non-negative integer ids, by counting instead of sorting:

Instance and mask ids in the 3D stages are small integers (a few hundred instances, a
few dozen masks per frame) over hundreds of thousands of points. ``np.unique`` sorts
them, O(N log N); a ``bincount`` over the id range is one linear pass and returns the
same arrays, in the same order. Where the ids are large or sparse (hashed cell keys,
pair codes) the range would outgrow the array, and the sort is used as before.
"""

from __future__ import annotations

import tokenize
import zipfile
import zlib
from typing import NamedTuple

import numpy as np

#: What ``np.load`` raises on a damaged ``.npy``/``.npz`` file besides OSError: a bad
#: header fails in its literal parse (ValueError, SyntaxError, TokenError), a damaged
#: zip member in zipfile or zlib (a flipped byte can name a compression method zipfile
#: does not have: NotImplementedError), a short file with EOFError. Readers turn these into
#: one-line SceneErrors naming the file.
NPY_ERRORS: tuple[type[Exception], ...] = (
    OSError,
    ValueError,
    EOFError,
    SyntaxError,
    tokenize.TokenError,
    zipfile.BadZipFile,
    zlib.error,
    NotImplementedError,
)

# The counting pass allocates one slot per possible id: allow a range of a few times
# the array's length (so it stays linear in N), and any range up to this floor.
_MIN_RANGE = 1 << 16
_RANGE_PER_ITEM = 4


def _dense(x: np.ndarray) -> bool:
    if x.size == 0 or x.dtype.kind not in "iu":
        return False
    lo, hi = int(x.min()), int(x.max())
    return lo >= 0 and hi < max(_MIN_RANGE, _RANGE_PER_ITEM * x.size)


def unique_ids(x: np.ndarray) -> np.ndarray:
    """``np.unique(x)`` for an integer array (counted when the ids are small)."""
    return unique_counts(x)[0]


def unique_counts(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(x, return_counts=True)`` (counts as int64)."""
    x = np.asarray(x).ravel()
    if not _dense(x):
        u, c = np.unique(x, return_counts=True)
        return u, c.astype(np.int64)
    counts = np.bincount(x)
    u = np.flatnonzero(counts)
    return u.astype(x.dtype), counts[u].astype(np.int64)


def unique_inverse(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(x, return_inverse=True)`` with the inverse as a flat int64 array."""
    u, inv, _ = unique_inverse_counts(x)
    return u, inv


def unique_inverse_counts(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``np.unique(x, return_inverse=True, return_counts=True)`` (int64 inverse, counts)."""
    x = np.asarray(x).ravel()
    if not _dense(x):
        u, inv, c = np.unique(x, return_inverse=True, return_counts=True)
        return u, inv.ravel().astype(np.int64), c.astype(np.int64)
    counts = np.bincount(x)
    present = counts > 0
    u = np.flatnonzero(present)
    lut = np.cumsum(present) - 1  # id -> its rank among the present ids
    return u.astype(x.dtype), lut[x].astype(np.int64), counts[u].astype(np.int64)


def col_bounds(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-column minimum and maximum of an (N, D) array: ``x.min(axis=0)``, ``x.max(axis=0)``.

    A reduction over axis 0 of an (N, 3) array walks it with a stride of 3 and runs
    several times slower than three contiguous 1-D reductions (7.6 against 0.9 ms on
    377k points).
    """
    x = np.asarray(x)
    cols = [x[:, i] for i in range(x.shape[1])]
    return np.array([c.min() for c in cols]), np.array([c.max() for c in cols])


class PointGrid(NamedTuple):
    """Each point's cell in a dense grid of cubes (:func:`point_grid`)."""

    flat: np.ndarray
    """(N,) int64 flat (C-order) index of each point's cell."""
    dims: np.ndarray
    """(3,) int64 shape of the grid."""
    size: float
    """Edge of a cell (m)."""
    pad: int
    """Empty cells on every side of the points' bounding box."""
    origin: np.ndarray
    """(3,) float64 world position of the corner of cell (0, 0, 0)."""


def point_grid(points: np.ndarray, size: float, pad: int = 0) -> PointGrid:
    """The cells of ``size``-sized cubes over the points' bounding box, ``pad`` empty cells
    added on every side. Cells are ``floor(x / size)`` (an origin at 0), so two points
    share a cell exactly when their grid coordinates agree, whatever box the grid spans.
    Depends on the cloud alone: built once per scene, beside the frame loop."""
    cell = np.floor(np.asarray(points, np.float64) / size).astype(np.int64)
    lo, hi = col_bounds(cell)
    cell -= lo - pad
    dims = hi - lo + 1 + 2 * pad
    flat = np.asarray(np.ravel_multi_index(cell.T, dims), np.int64)
    return PointGrid(flat, dims, float(size), int(pad), (lo - pad) * float(size))


def dilate_cells(grid: np.ndarray) -> np.ndarray:
    """3 x 3 x 3 binary dilation of a bool grid: each cell or one of its 26 neighbours
    set. Three separable passes of shifted ORs (``scipy.ndimage.binary_dilation`` walks
    the 27-cell structure per cell: several times slower)."""
    out = grid
    for axis in range(3):
        src, out = out, out.copy()
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis], hi[axis] = slice(None, -1), slice(1, None)
        out[tuple(hi)] |= src[tuple(lo)]
        out[tuple(lo)] |= src[tuple(hi)]
    return out


def near_cells(grid: PointGrid, flat: np.ndarray, steps: int = 1) -> np.ndarray:
    """(cells,) bool over ``grid``'s flat indices: the cells ``flat`` and those within
    ``steps`` steps (26-neighbourhood) of one. The grid needs at least ``steps`` cells of
    padding for the neighbourhood of every point's cell to lie inside it."""
    occupied = np.zeros(int(np.prod(grid.dims)), bool)
    occupied[flat] = True
    occupied = occupied.reshape(tuple(grid.dims))
    for _ in range(steps):
        occupied = dilate_cells(occupied)
    return occupied.reshape(-1)


def col_mean(x: np.ndarray) -> np.ndarray:
    """``x.mean(axis=0)`` of an (N, D) float array as one BLAS product (same strided-walk
    reason as ``col_bounds``: 0.19 against 0.013 ms on 15k points)."""
    x = np.asarray(x)
    return np.ones(len(x), x.dtype) @ x / max(len(x), 1)


def label_sums(labels: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Per label ``0..n-1`` (at least), the sum of each column of ``values`` (N, D) over
    the rows of that label: ``(n, D)`` float64, one ``bincount`` per column."""
    v = np.asarray(values)
    return np.stack([np.bincount(labels, v[:, i], n) for i in range(v.shape[1])], axis=1)


def stable_order(ids: np.ndarray) -> np.ndarray:
    """``np.argsort(ids, kind="stable")`` for non-negative integer ids: below 65536 they
    are sorted as uint16, which numpy radix-sorts (5x faster on 377k points)."""
    ids = np.asarray(ids)
    if ids.size and ids.dtype.kind in "iu" and int(ids.min()) >= 0 and int(ids.max()) < 1 << 16:
        return np.argsort(ids.astype(np.uint16), kind="stable")
    return np.argsort(ids, kind="stable")


def l2_normalise(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Rows scaled to unit length; all-zero rows stay zero (no NaN).

    Parameters
    ----------
    x : (..., D) array

    Returns
    -------
    (..., D) float32
    """
    x = np.asarray(x, dtype=np.float32)
    n = np.linalg.norm(x, axis=axis, keepdims=True)
    return np.divide(x, n, out=np.zeros_like(x), where=n > 0)
