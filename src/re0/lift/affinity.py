"""Superpoint affinity clustering: instances grown from superpoints by how often the
views' masks cover them together (after SAI3D, Yin et al. 2024, and MaskClustering,
Yan et al. 2024).

Every frame's alignment decides on that frame's masks alone; here no frame decides.
For two neighbouring regions (superpoints at first) and every view that sees both, the
affinity is the dot product of their mask distributions in that view (the share of
each region's visible points on each mask): 1 where one mask covers both, 0 where
different masks do, fractions where a view splits a region. Averaged over the views
that see both, a chair split in one view and whole in three scores 0.75 and stays one
object; a chair and the table it touches, joined by one mask in one view of four,
score 0.25 and stay apart.

Regions grow by progressive thresholds: at each threshold, from the highest, regions
that are each other's best neighbour above it merge, and their affinities are counted
again from the merged regions' points (not averaged from the superpoints'), until no
pair passes; then the next, lower threshold. Recounting is what keeps a chain of
pairwise-similar neighbours (a row of chairs, a couch and its pillows) from collapsing
into one: once two parts are one region, a view that shows that region under one mask
and the next part under another counts against the merge.

Two starts (``AffinityConfig.start``):

- ``merged`` (re0's default): the alignment and the mask-based merge run first, and each
  superpoint starts in the region of its majority instance (a superpoint mostly
  unlabelled starts alone). So every instance's border is a superpoint border: a
  mask's edge a few pixels off, which the per-point votes keep, no longer decides
  where an object stops (the gain measured, ``docs/quality.md``). The clustering then
  merges regions further where the views agree. Where an instance lies mostly inside
  one superpoint (objects on one uniform surface), its part stays its own.
- ``superpoints``: every superpoint starts alone, as SAI3D does; the alignment's labels
  are not used. It needs superpoints of object-part size (mesh segments): on the point
  graph's (most points their own) it leaves objects in pieces.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse

from re0.arrays import PointGrid
from re0.checks import check_ranges
from re0.lift.merge import FrameObservation, group_max
from re0.lift.unions import touching_pairs


@dataclass
class AffinityConfig:
    """Superpoint affinity clustering (``lift/affinity.py``): after the mask-based merge
    (``start = merged``), or instead of the alignment's labels, the superpoint smoothing
    and the merge (``start = superpoints``)."""

    enabled: bool = True
    """Cluster superpoints by multi-view mask affinity (re0; off in ``--method paper``).
    Needs superpoints from one of ``sources``; elsewhere the merge's instances stand."""

    thresholds: tuple[float, ...] = (0.9, 0.8, 0.7, 0.6, 0.5)
    """The progressive affinity thresholds, highest first: at each, mutually best
    neighbours above it merge until none is left. The last is the stopping rule.
    Range: in [0, 1]."""

    k_seen: float = 0.1
    """A region counts as seen in a view when more than this share of its points is
    visible there (or ``min_seen_points``). Range: in [0, 1]."""

    min_seen_points: int = 200
    """...or at least this many of its points (a large wall is rarely 10 % in view).
    Range: >= 1."""

    min_views: int = 2
    """Two regions merge only when at least this many views see both. Range: >= 1."""

    contact_voxel: float = 0.04
    """Superpoints are neighbours when their points share a cell of this size (metres).
    Range: > 0."""

    min_masked: float = 0.15
    """A final region is an instance only when at least this share of its visible
    points (over all views) lies on a mask; the rest stay unassigned. Range: in [0, 1]."""

    max_rounds: int = 500
    """Merge-and-recount rounds per threshold at most. Range: >= 1."""

    sources: tuple[str, ...] = ("segs.json", "mesh segments", "point graph")
    """The superpoint sources it runs on (``re0.pipeline.SUPERPOINT_SOURCES``): TSDF
    segments of a noisy fused cloud cross object boundaries, so a scan with those runs
    the alignment and merge alone."""

    own_share: float = 0.5
    """``merged``: each superpoint starts in its majority instance, except the part of
    an instance holding at least this share of that instance's points, which stays that
    instance's (a uniform surface under whole objects keeps them). Range: in [0, 1]."""

    start: str = "merged"
    """What the regions start from: ``merged`` (the superpoints grouped by the majority
    instance of the alignment and merge, which run first; the clustering only merges
    further) or ``superpoints`` (each its own region; SAI3D)."""

    def __post_init__(self) -> None:
        self.thresholds = tuple(float(t) for t in self.thresholds)
        self.sources = tuple(str(v) for v in self.sources)
        if self.start not in ("superpoints", "merged"):
            raise ValueError(f"affinity.start {self.start!r}: choose superpoints or merged")
        check_ranges(
            self,
            {
                "thresholds": "in [0, 1]",
                "k_seen": "in [0, 1]",
                "min_seen_points": ">= 1",
                "min_views": ">= 1",
                "contact_voxel": "> 0",
                "min_masked": "in [0, 1]",
                "own_share": "in [0, 1]",
                "max_rounds": ">= 1",
            },
        )


@dataclass
class SuperpointViews:
    """Per superpoint and view, as sparse matrices (superpoints are rows).

    Attributes
    ----------
    visible : (S, F) csr
        Visible points of each superpoint in each view.
    masked : (S, G) csr
        Its visible points on each mask; mask g of all views' masks lies in view
        ``mask_view[g]``.
    mask_view : (G,) int64
    size : (S,) int64
        Points per superpoint.
    """

    visible: sparse.csr_matrix
    masked: sparse.csr_matrix
    mask_view: np.ndarray
    size: np.ndarray


def superpoint_views(segments: np.ndarray, observations: list[FrameObservation]) -> SuperpointViews:
    """Count every view's visible and masked points per superpoint."""
    seg = np.asarray(segments, np.int64)
    n_seg = int(seg.max(initial=-1)) + 1
    n_view = len(observations)
    # Mask m of view k is column offsets[k] + m - 1 of all views' masks.
    tops = [int(o.mask.max(initial=0)) for o in observations]
    offsets = np.r_[0, np.cumsum(tops, dtype=np.int64)]
    v_rows, v_cols, m_rows, m_cols = [], [], [], []
    for k, o in enumerate(observations):
        s = seg[o.index]
        v_rows.append(s)
        v_cols.append(np.full(s.size, k, np.int64))
        on = o.mask > 0
        m_rows.append(s[on])
        m_cols.append(o.mask[on].astype(np.int64) - 1 + offsets[k])

    def counts(rows: list[np.ndarray], cols: list[np.ndarray], n_cols: int) -> sparse.csr_matrix:
        r = np.concatenate(rows) if rows else np.zeros(0, np.int64)
        c = np.concatenate(cols) if cols else np.zeros(0, np.int64)
        # coo -> csr sums duplicate (row, col) entries: the point counts.
        return sparse.csr_matrix((np.ones(r.size), (r, c)), shape=(n_seg, n_cols))

    mask_view = np.repeat(np.arange(n_view, dtype=np.int64), np.diff(offsets))
    return SuperpointViews(
        visible=counts(v_rows, v_cols, n_view),
        masked=counts(m_rows, m_cols, int(offsets[-1])),
        mask_view=mask_view,
        size=np.bincount(seg, minlength=n_seg).astype(np.int64),
    )


def superpoint_pairs(
    points: np.ndarray, segments: np.ndarray, voxel: float, grid: PointGrid | None = None
) -> np.ndarray:
    """(E, 2) neighbouring superpoints (0-based, a < b): those sharing a cell."""
    pairs, _ = touching_pairs(points, np.asarray(segments, np.int64) + 1, voxel, grid)
    return pairs - 1


def merged_fragments(
    labels: np.ndarray, segments: np.ndarray, own_share: float
) -> tuple[np.ndarray, np.ndarray]:
    """The merge's instances on superpoints: the pieces the clustering starts from.

    Each superpoint goes to its most frequent label (0 counts like any label), except
    the part of an instance that holds at least ``own_share`` of that instance's
    points: that part stays a piece of its own. So a mask's border that bled onto the
    next superpoint is taken back, while a surface under whole objects (a uniform wall
    with a poster on it) keeps them.

    Returns
    -------
    pieces : (N,) int64 piece of each point, 0..P-1
    start : (P,) int64 the starting region of each piece: its label, or for an
        unlabelled piece an id of its own past the labels.
    """
    seg = np.asarray(segments, np.int64)
    lab = np.asarray(labels, np.int64)
    n_seg = int(seg.max(initial=-1)) + 1
    span = int(lab.max(initial=0)) + 1
    codes, inverse, counts = np.unique(seg * span + lab, return_inverse=True, return_counts=True)
    ids, best, _ = group_max(codes // span, codes % span, counts, presorted=True)
    major = np.zeros(n_seg, np.int64)
    major[ids] = best
    pair_label = codes % span
    size = np.bincount(lab, minlength=span)
    own = (pair_label > 0) & (counts >= own_share * size[pair_label])
    pair_piece = np.where(own, codes, (codes // span) * span + major[codes // span])
    uniq, pieces = np.unique(pair_piece[inverse.ravel()], return_inverse=True)
    start = uniq % span
    alone = start == 0
    start[alone] = span + np.arange(int(alone.sum()))
    return pieces.ravel().astype(np.int64), start


def _region_stats(
    region: np.ndarray, n_region: int, views: SuperpointViews, cfg: AffinityConfig
) -> tuple[sparse.csr_matrix, sparse.csr_matrix]:
    """Each region's mask distribution per seen view (R x G) and seen views (R x F)."""
    n_seg = region.size
    member = sparse.csr_matrix(
        (np.ones(n_seg), (region, np.arange(n_seg))), shape=(n_region, n_seg)
    )
    visible = (member @ views.visible).tocoo()
    masked = (member @ views.masked).tocoo()
    size = np.bincount(region, weights=views.size, minlength=n_region)
    n_view = visible.shape[1]
    seen_entry = (visible.data > cfg.k_seen * size[visible.row]) | (
        visible.data >= cfg.min_seen_points
    )
    seen = sparse.csr_matrix(
        (np.ones(int(seen_entry.sum())), (visible.row[seen_entry], visible.col[seen_entry])),
        shape=visible.shape,
    )
    # Distribution over a view's masks: masked points / visible points of that view
    # (unmasked points are the share missing from 1), kept where the region is seen.
    row, view = masked.row.astype(np.int64), views.mask_view[masked.col]
    key = row * n_view + view
    denom_key = visible.row.astype(np.int64) * n_view + visible.col
    order = np.argsort(denom_key)
    at = order[np.searchsorted(denom_key, key, sorter=order)]
    keep = seen_entry[at]
    dist = sparse.csr_matrix(
        (masked.data[keep] / visible.data[at[keep]], (row[keep], masked.col[keep])),
        shape=masked.shape,
    )
    return dist, seen


def _edge_affinity(
    edges: np.ndarray, dist: sparse.csr_matrix, seen: sparse.csr_matrix
) -> tuple[np.ndarray, np.ndarray]:
    """Mean per-view affinity of each edge over the views that see both, and that
    view count."""
    a, b = edges[:, 0], edges[:, 1]
    together = np.asarray(dist[a].multiply(dist[b]).sum(axis=1)).ravel()
    both = np.asarray(seen[a].multiply(seen[b]).sum(axis=1)).ravel()
    return together / np.maximum(both, 1), both


def _region_edges(edges: np.ndarray, n_region: int) -> np.ndarray:
    """(E, 2) region pairs as distinct ``a < b`` rows, self-pairs dropped."""
    lo, hi = np.minimum(edges[:, 0], edges[:, 1]), np.maximum(edges[:, 0], edges[:, 1])
    codes = np.unique((lo * n_region + hi)[lo != hi])
    return np.stack(np.divmod(codes, n_region), axis=1)


def _mutual_best(edges: np.ndarray, score: np.ndarray, n_region: int) -> np.ndarray:
    """The edges (rows) that are both their ends' best (ties: the lower edge index)."""
    rows = np.arange(score.size)
    rank = np.lexsort((-rows, score))  # ascending score, the lower index last on ties
    ends = np.concatenate([edges[rank, 0], edges[rank, 1]])
    idx = np.concatenate([rank, rank])
    pos = np.concatenate([rows, rows])
    by = np.lexsort((pos, ends))
    ends, idx = ends[by], idx[by]
    last = np.r_[ends[1:] != ends[:-1], True]  # each region's best: its last edge
    best = np.full(n_region, -1, np.int64)
    best[ends[last]] = idx[last]
    return rows[(best[edges[:, 0]] == rows) & (best[edges[:, 1]] == rows)]


def cluster_superpoints(
    segments: np.ndarray,
    observations: list[FrameObservation],
    pairs: np.ndarray,
    cfg: AffinityConfig,
    start: np.ndarray | None = None,
) -> tuple[np.ndarray, int]:
    """Grow instances from superpoints by multi-view mask affinity.

    Parameters
    ----------
    segments : (N,) int superpoint (or piece, :func:`merged_fragments`) of each point,
        0..S-1
    observations : the per-view sparse projections with their (cleaned) mask ids
    pairs : (E, 2) neighbouring superpoints (:func:`superpoint_pairs`)
    cfg : AffinityConfig
    start : (S,) int, optional
        A starting region per superpoint (any ids; default: each its own).

    Returns
    -------
    labels : (N,) int32
        Instance per point, 1..K, 0 = unassigned (never seen, or mostly off masks).
    rounds : int
        Merge rounds run.
    """
    seg = np.asarray(segments, np.int64)
    views = superpoint_views(seg, observations)
    n_seg = views.size.size
    if start is None:
        region = np.arange(n_seg, dtype=np.int64)
    else:
        region = np.unique(np.asarray(start), return_inverse=True)[1].astype(np.int64).ravel()
    n_region = int(region.max(initial=-1)) + 1
    edges = _region_edges(region[np.asarray(pairs, np.int64).reshape(-1, 2)], n_region)
    rounds = 0
    for threshold in cfg.thresholds:
        for _ in range(cfg.max_rounds):
            if edges.shape[0] == 0:
                break
            dist, seen = _region_stats(region, n_region, views, cfg)
            score, both = _edge_affinity(edges, dist, seen)
            ok = (score >= threshold) & (both >= cfg.min_views)
            if not ok.any():
                break
            cand = np.flatnonzero(ok)
            chosen = cand[_mutual_best(edges[cand], score[cand], n_region)]
            rounds += 1
            # Merge the chosen pairs (disjoint: each region is in one at most).
            target = np.arange(n_region, dtype=np.int64)
            target[edges[chosen, 1]] = edges[chosen, 0]
            _, target = np.unique(target, return_inverse=True)
            region = target[region]
            n_region = int(target.max()) + 1
            edges = _region_edges(target[edges], n_region)
    visible = np.bincount(region, weights=np.asarray(views.visible.sum(axis=1)).ravel(),
                          minlength=n_region)  # fmt: skip
    on_mask = np.bincount(region, weights=np.asarray(views.masked.sum(axis=1)).ravel(),
                          minlength=n_region)  # fmt: skip
    keep = (visible > 0) & (on_mask >= cfg.min_masked * np.maximum(visible, 1))
    ids = np.zeros(n_region, np.int32)
    ids[keep] = np.arange(1, int(keep.sum()) + 1, dtype=np.int32)
    labels = ids[region][seg]
    return labels, rounds
