"""Instance filter and relabelling."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from re0.arrays import PointGrid, near_cells, point_grid, stable_order, unique_inverse
from re0.checks import check_ranges


@dataclass
class FilterConfig:
    """Which instances survive."""

    min_points: int = 50
    """Drop instances with fewer points (the evaluation ignores those under 100). Range: >= 0."""

    fill_radius: float = 0.05
    """re0: points no frame labelled (eroded mask borders, thin parts, dropped masks)
    take the label of the nearest labelled point within this many metres. 0 = off (the
    paper leaves them unassigned). Range: >= 0."""

    size_scale: float = 2000.0
    """re0: the instance score is multiplied by ``1 - exp(-points / size_scale)``, so
    fragments (a few hundred points) rank below whole objects in the AP's ordering
    (about 0.63 at this many points, 0.14 at 300). Points, so it depends on the cloud's
    density (ScanNet meshes: about 1 cm). 0 = off (the paper's score). Range: >= 0."""

    visibility_weight: bool = True
    """re0: the instance score is also multiplied by its visibility: the share of its
    points visible in a frame, averaged over the frames that see any of them, each
    weighted by that share (:func:`re0.lift.merge.mean_visibility`). A whole object shows
    a large part of itself whenever it is well in view; a fragment split off behind or
    under something, or an instance whose points straggle far, shows little of itself at
    a time. Chosen with ``UnionConfig.neighbour_penalty``, and it held up on rooms never
    used for tuning (docs/quality.md, "Scores"). ``False``: the paper's score."""

    def __post_init__(self) -> None:
        check_ranges(self, {"min_points": ">= 0", "fill_radius": ">= 0", "size_scale": ">= 0"})


def filter_small(labels: np.ndarray, min_points: int) -> np.ndarray:
    """Set labels of instances with fewer than ``min_points`` points to 0. (N,) int32."""
    counts = np.bincount(labels, minlength=1)
    small = counts < min_points
    small[0] = True
    out = labels.copy()
    out[small[labels]] = 0
    return out


def instance_groups(point_instance: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Point indices grouped by instance in one sort: instance ``i`` (1..k) owns
    ``order[bounds[i - 1]:bounds[i]]``."""
    order = stable_order(point_instance)
    bounds = np.searchsorted(point_instance[order], np.arange(1, k + 2))
    return order, bounds


def relabel(
    labels: np.ndarray, order_key: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Renumber nonzero labels 1..K.

    Parameters
    ----------
    labels : (N,) int
    order_key : (L,) float, optional
        A score per original label; new ids follow it in descending order (ties by
        size, then by original id). Default: by size.

    Returns
    -------
    new_labels : (N,) int32
    old_ids : (K,) int64
        ``old_ids[k - 1]`` is the original label of new instance k.
    """
    ids, inv = unique_inverse(labels)
    sizes = np.bincount(inv)
    fg = ids > 0
    cand = np.flatnonzero(fg)
    key = order_key[ids[cand]] if order_key is not None else np.zeros(cand.size)
    order = cand[np.lexsort((ids[cand], -sizes[cand], -key))]
    newid = np.zeros(len(ids), np.int32)
    newid[order] = np.arange(1, order.size + 1, dtype=np.int32)
    return newid[inv].astype(np.int32), ids[order].astype(np.int64)


#: Dense grids for the fill's pre-test hold one bool per cell, three copies at a time;
#: a larger scan (a building at 5 cm) queries every unlabelled point instead.
_MAX_FILL_CELLS = 1 << 26


def fill_unassigned(
    points: np.ndarray, labels: np.ndarray, radius: float, grid: PointGrid | None = None
) -> np.ndarray:
    """Give unlabelled points the label of their nearest labelled point within ``radius``.

    Parameters
    ----------
    points : (N, 3) float32
    labels : (N,) int32, 0 = none
    radius : float, metres
    grid : PointGrid, optional
        The points' cells, at least ``radius`` wide with one cell of padding
        (:func:`fill_grid`). With it only the points that can matter enter the k-d tree
        search (the same labels, in about two thirds of the time).

    Returns
    -------
    (N,) int32
    """
    from scipy.spatial import cKDTree

    out = labels.copy()
    has = labels > 0
    if radius <= 0 or has.all() or not has.any():
        return out
    src = np.flatnonzero(has)
    miss = np.flatnonzero(~has)
    if (
        grid is not None
        and grid.size >= radius
        and grid.pad >= 1
        and int(np.prod(grid.dims)) <= _MAX_FILL_CELLS
    ):
        # A labelled point within ``radius`` lies in the same cell or one of its 26
        # neighbours. So only unlabelled points next to a labelled cell can be filled
        # (a third of them on scene0378_00 at frame step 10: most were never seen), and
        # only labelled points next to those can be the nearest.
        miss = miss[near_cells(grid, grid.flat[src])[grid.flat[miss]]]
        src = src[near_cells(grid, grid.flat[miss])[grid.flat[src]]]
        if miss.size == 0:
            return out
    # An unbalanced, non-compact tree with 32-point leaves builds in half the time and
    # queries faster here (0.11 + 0.07 -> 0.085 s in all on scene0378_00); nearest
    # neighbours are the same.
    tree = cKDTree(points[src], leafsize=32, balanced_tree=False, compact_nodes=False)
    dist, idx = tree.query(points[miss], k=1, distance_upper_bound=radius, workers=-1)
    found = np.isfinite(dist)
    out[miss[found]] = labels[src[idx[found]]]
    return out


def fill_grid(points: np.ndarray, radius: float) -> PointGrid:
    """The cells :func:`fill_unassigned` pre-tests with: ``radius`` wide, one cell of
    padding (so the 26-neighbourhood of every occupied cell lies inside the grid)."""
    return point_grid(points, radius, pad=1)


def size_prior(scores: np.ndarray, n_points: np.ndarray, scale: float) -> np.ndarray:
    """``scores * (1 - exp(-n_points / scale))``; unchanged when ``scale <= 0``."""
    if scale <= 0:
        return np.asarray(scores, np.float64)
    return np.asarray(scores, np.float64) * -np.expm1(-np.asarray(n_points, np.float64) / scale)
