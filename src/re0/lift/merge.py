"""Eq. 3-5: the mask-based merge module, by grouping instead of a pairwise loop.

For every frame t and instance i: ``V_t^i`` visible points, ``alpha = V_t^i / N^i``,
``c_i^j`` points on mask j, ``beta = max_j c_i^j / V_t^i`` and the mask label
``argmax_j c_i^j``. Instances that are valid on t (``alpha > k_proj``) and clean
(``beta > k_mask``) are grouped by (t, mask label); two instances are merged when
they share a group in enough frames. With ``min_support_ratio = 0`` one shared frame
is enough: exactly the paper's rule. The re0 default asks that the frames showing
both on one mask outnumber those showing both cleanly on different masks (view
consensus), so a single frame whose mask joins two neighbours cannot merge them.

Counts are aggregated once per (frame, instance, mask) from the sparse per-frame
observations; a merge iteration then only re-sums that table under the new roots,
so iterating until stable costs milliseconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components

from re0.arrays import unique_counts, unique_inverse
from re0.checks import check_ranges


@dataclass
class MergeConfig:
    """Merge rule (Eq. 3-5) and the view-consensus extension."""

    k_proj: float = 0.4
    """An instance is valid on a frame when more than this share of its points is
    visible there (Eq. 3, paper: 0.4). Range: in [0, 1]."""

    k_mask: float = 0.6
    """...and clean when more than this share of its visible points lie on one mask
    (Eq. 4-5, paper: 0.6). Range: in [0, 1]."""

    min_support_ratio: float = 0.5
    """Merge two instances only when the frames showing them on one mask (both valid and
    clean) are more than this share of those frames plus the frames showing them apart
    (see ``k_seen``). 0 = any single frame is enough (the paper). Range: >= 0."""

    min_support: int = 1
    """...and at least this many such frames. Range: >= 0."""

    k_seen: float = 0.1
    """With view consensus, an instance counts as seen on a frame when more than this
    share of its points is visible there (or ``min_seen_points``); seen and clean on
    one mask is evidence for a merge, seen on different masks evidence against. Range: in [0, 1]."""

    min_seen_points: int = 200
    """...or when at least this many of its points are visible: two large fragments of
    a floor are rarely both 10 % visible in one frame, yet 200 points on one mask in
    both is plenty of evidence. Range: >= 0."""

    mutual_best: bool = True
    """Merge per iteration only pairs that are each other's best partner, then recount:
    statistics of the growing unions decide the next merges, instead of a transitive
    closure over many weak pairwise links (re0; the paper merges every qualifying pair)."""

    max_iters: int = 200
    """Iterations of merge-and-recount; stops earlier when nothing merges. Range: >= 0."""

    enabled: bool = True
    """Switch the merge module off (for ablations)."""

    def __post_init__(self) -> None:
        check_ranges(
            self,
            {
                "k_proj": "in [0, 1]",
                "k_mask": "in [0, 1]",
                "min_support_ratio": ">= 0",
                "min_support": ">= 0",
                "k_seen": "in [0, 1]",
                "min_seen_points": ">= 0",
                "max_iters": ">= 0",
            },
        )


@dataclass
class FrameObservation:
    """One frame's sparse projection with the mask ids under each visible point.

    Attributes
    ----------
    frame : int
        Position of the frame in the scene's frame list.
    index : (V,) int32
        Visible points (ascending).
    mask : (V,) int32
        Mask id of each visible point in this frame (0 = background).
    pixel : (V, 2) int16
        (row, col) of each point at the processing resolution.
    camera : (3,) float64 or None
        The camera centre in world coordinates.
    up : (3,) float64 or None
        The camera's up direction in world coordinates (minus its OpenCV y axis), for
        naming floors and walls (:mod:`re0.semantics.structure`).
    """

    frame: int
    index: np.ndarray
    mask: np.ndarray
    pixel: np.ndarray
    camera: np.ndarray | None = None
    up: np.ndarray | None = None


@dataclass
class InstanceFrameTable:
    """Per (frame, instance) statistics of Eq. 3-4.

    Instances are compact ids ``0..I-1`` (``instance_ids[k]`` is the original label).

    Attributes
    ----------
    frame, inst : (R,) int64
        One row per (frame, instance) with at least one visible point.
    visible : (R,) int64
        ``V_t^i``.
    best_mask : (R,) int64
        ``argmax_j c_i^j`` (0 if all visible points are on background).
    best_count : (R,) int64
        ``max_j c_i^j``.
    n_points : (I,) int64
        ``N^i``.
    """

    frame: np.ndarray
    inst: np.ndarray
    visible: np.ndarray
    best_mask: np.ndarray
    best_count: np.ndarray
    n_points: np.ndarray
    instance_ids: np.ndarray

    @property
    def alpha(self) -> np.ndarray:
        return self.visible / np.maximum(self.n_points[self.inst], 1)

    @property
    def beta(self) -> np.ndarray:
        return self.best_count / np.maximum(self.visible, 1)


def group_max(
    key: np.ndarray, value: np.ndarray, count: np.ndarray, presorted: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per unique ``key``, in key order: (key, value of the largest count, that count);
    ties: smaller value.

    ``presorted``: ``key`` is already sorted and ``value`` ascending within a key (the
    output of ``np.unique`` on ``key * span + value``, as the merge's frame table has it),
    so no sort is needed and the pass is linear.
    """
    if key.size == 0:  # no instance in any frame (everything filtered away)
        return key, value, count
    if not presorted:
        order = np.lexsort((value, key))
        key, value, count = key[order], value[order], count[order]
    start = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    seg = np.repeat(np.arange(start.size), np.diff(np.r_[start, key.size]))
    top = np.maximum.reduceat(count, start)
    hit = np.flatnonzero(count == top[seg])
    first = hit[np.r_[True, seg[hit][1:] != seg[hit][:-1]]]  # smallest value on ties
    return key[first], value[first], count[first]


def _sum_by(key: np.ndarray, weight: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique keys and the sum of ``weight`` per key."""
    uniq, inv = unique_inverse(key)
    return uniq, np.bincount(inv, weights=weight, minlength=len(uniq)).astype(np.int64)


@dataclass
class _Triples:
    """(frame, instance, mask, count) rows for mask > 0, and (frame, instance, visible)."""

    f: np.ndarray
    i: np.ndarray
    j: np.ndarray
    c: np.ndarray
    vf: np.ndarray
    vi: np.ndarray
    vc: np.ndarray


def _triples(compact: np.ndarray, n_inst: int, obs: list[FrameObservation]) -> _Triples:
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("f", "i", "j", "c", "vf", "vi", "vc")}
    for o in obs:
        inst = compact[o.index]
        on = inst >= 0
        inst = inst[on].astype(np.int64)
        mask = o.mask[on].astype(np.int64)
        if inst.size == 0:
            continue
        vis = np.bincount(inst, minlength=n_inst)
        nz = np.flatnonzero(vis)
        parts["vf"].append(np.full(nz.size, o.frame, np.int64))
        parts["vi"].append(nz)
        parts["vc"].append(vis[nz])
        fg = mask > 0
        span = int(mask.max(initial=0)) + 1
        keys, cnt = unique_counts(inst[fg] * span + mask[fg])
        parts["f"].append(np.full(keys.size, o.frame, np.int64))
        parts["i"].append(keys // span)
        parts["j"].append(keys % span)
        parts["c"].append(cnt.astype(np.int64))
    cat = {k: (np.concatenate(v) if v else np.zeros(0, np.int64)) for k, v in parts.items()}
    return _Triples(**cat)


def _table(
    t: _Triples, root: np.ndarray, n_points: np.ndarray, ids: np.ndarray
) -> InstanceFrameTable:
    """Re-sum the triples under ``root`` (instance -> merged instance)."""
    n_r = len(n_points)
    span_j = int(t.j.max(initial=0)) + 1
    # (frame, root) visible counts.
    vkey, vis = _sum_by(t.vf * n_r + root[t.vi], t.vc)
    # (frame, root, mask) counts, then the best mask per (frame, root).
    fr = t.f * n_r + root[t.i]
    ckey, cnt = _sum_by(fr * span_j + t.j, t.c)
    gkey, gmask, gcount = group_max(ckey // span_j, ckey % span_j, cnt, presorted=True)
    best_mask = np.zeros(len(vkey), np.int64)
    best_count = np.zeros(len(vkey), np.int64)
    pos = np.searchsorted(vkey, gkey)
    best_mask[pos] = gmask
    best_count[pos] = gcount
    return InstanceFrameTable(
        frame=vkey // n_r,
        inst=vkey % n_r,
        visible=vis,
        best_mask=best_mask,
        best_count=best_count,
        n_points=n_points,
        instance_ids=ids,
    )


def frame_table(labels: np.ndarray, obs: list[FrameObservation]) -> InstanceFrameTable:
    """Eq. 3-4 statistics for every (frame, instance) of a labelling.

    Parameters
    ----------
    labels : (N,) int
        Instance label per point, 0 = none.
    obs : list of FrameObservation
    """
    ids, inv = unique_inverse(labels)
    compact = inv.astype(np.int64)
    if ids.size and ids[0] == 0:
        ids = ids[1:]
        compact -= 1  # label 0 -> -1 (ignored)
    n_points = np.bincount(compact[compact >= 0], minlength=len(ids)).astype(np.int64)
    t = _triples(compact, len(ids), obs)
    return _table(t, np.arange(len(ids)), n_points, ids)


def _seen(tab: InstanceFrameTable, cfg: MergeConfig) -> np.ndarray:
    return (tab.alpha > min(cfg.k_proj, cfg.k_seen)) | (tab.visible >= cfg.min_seen_points)


def _pair_counts(
    rows: np.ndarray, cols: np.ndarray, n_rows: int, n_cols: int, a: np.ndarray, b: np.ndarray
) -> np.ndarray:
    """For the 0/1 matrix with ones at (rows, cols): the dot products of columns a[k] and
    b[k]. Only the candidate pairs are computed, not the whole (n_cols x n_cols) product,
    which dominated the merge with thousands of instances."""
    m = sparse.csc_matrix((np.ones(rows.size, np.int32), (rows, cols)), shape=(n_rows, n_cols))
    return np.asarray(m[:, a].multiply(m[:, b]).sum(axis=0)).ravel().astype(np.int64)


def _mask_groups(tab: InstanceFrameTable, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For the selected table rows: a compact id per (frame, best mask) and the row's
    instance. Two rows with one id show their instances on one mask of one frame."""
    f, r, j = tab.frame[rows], tab.inst[rows], tab.best_mask[rows]
    _, group = unique_inverse(f * (int(j.max(initial=0)) + 1) + j)
    return group, r


def _frames_apart(
    tab: InstanceFrameTable, seen: np.ndarray, a: np.ndarray, b: np.ndarray
) -> np.ndarray:
    """For pairs (a, b): frames where both are seen (``seen``: the rows of :func:`_seen`)
    and their best masks differ: the views that show them apart. Small fragments are
    rarely *valid* together, so counting only valid frames would leave one noisy frame as
    the whole evidence."""
    n_r = len(tab.n_points)
    seen = seen & (tab.best_mask > 0)
    f = tab.frame[seen]
    group, r = _mask_groups(tab, seen)
    both = _pair_counts(f, r, int(f.max(initial=0)) + 1, n_r, a, b)
    same = _pair_counts(group, r, int(group.max(initial=0)) + 1, n_r, a, b)
    return both - same


def pair_views(
    tab: InstanceFrameTable, cfg: MergeConfig, a: np.ndarray, b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """For pairs of table rows (a, b): the frames that show both on one mask (both seen
    and clean there, the view-consensus merge's evidence for) and the frames that show
    both on different masks (its evidence against). (M,) int64 each."""
    a = np.asarray(a, np.int64)
    b = np.asarray(b, np.int64)
    if a.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    seen = _seen(tab, cfg)
    clean = seen & (tab.beta > cfg.k_mask) & (tab.best_mask > 0)
    group, r = _mask_groups(tab, clean)
    n_groups = int(group.max(initial=-1)) + 1
    together = _pair_counts(group, r, n_groups, len(tab.n_points), a, b)
    return together, _frames_apart(tab, seen, a, b)


def _merge_edges(tab: InstanceFrameTable, cfg: MergeConfig) -> tuple[np.ndarray, np.ndarray]:
    """Pairs of merged-instance ids that the rule says to merge."""
    n_r = len(tab.n_points)
    # With view consensus the evidence against a merge is counted too, so a smaller
    # visible share may count as evidence for it: fragments of a floor or a wall are
    # rarely 40 % visible in the same frame.
    valid = tab.alpha > cfg.k_proj if cfg.min_support_ratio <= 0 else _seen(tab, cfg)
    clean = valid & (tab.beta > cfg.k_mask) & (tab.best_mask > 0)
    if not clean.any():
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    group, r = _mask_groups(tab, clean)
    ones = np.ones(r.size, np.int32)
    g = sparse.csr_matrix((ones, (group, r)), shape=(int(group.max()) + 1, n_r))
    support = (g.T @ g).tocoo()
    off = support.row < support.col
    a, b, s = support.row[off], support.col[off], support.data[off]
    if a.size == 0:
        return a.astype(np.int64), b.astype(np.int64)
    keep = s >= cfg.min_support
    if cfg.min_support_ratio > 0:
        apart = _frames_apart(tab, valid, a, b)  # valid is _seen here
        keep &= s > cfg.min_support_ratio * (s + apart)
        if cfg.mutual_best:
            a, b, s, apart = a[keep], b[keep], s[keep], apart[keep]
            keep = _mutual_best(a, b, s / (s + apart), s)
    return a[keep].astype(np.int64), b[keep].astype(np.int64)


def _mutual_best(a: np.ndarray, b: np.ndarray, score: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Pairs where each instance is the other's best-scoring partner (ties: more support,
    then the lower id): a matching, so one iteration never chains A-B-C."""
    if a.size == 0:
        return np.zeros(0, dtype=bool)
    node = np.concatenate([a, b])
    other = np.concatenate([b, a])
    sc = np.concatenate([score, score])
    sup = np.concatenate([s, s])
    order = np.lexsort((other, -sup, -sc, node))
    first = np.r_[True, node[order][1:] != node[order][:-1]]
    best_arr = np.full(int(max(a.max(initial=0), b.max(initial=0))) + 1, -1, np.int64)
    best_arr[node[order][first]] = other[order][first]
    return (best_arr[a] == b) & (best_arr[b] == a)


def merge_instances(
    labels: np.ndarray, obs: list[FrameObservation], config: MergeConfig | None = None
) -> tuple[np.ndarray, int]:
    """Merge instances that the frames show on one mask, until stable.

    Parameters
    ----------
    labels : (N,) int32
        Instance label per point (0 = none), e.g. the vote winners of Eq. 2.
    obs : list of FrameObservation

    Returns
    -------
    labels : (N,) int32
        Merged labels; each merged instance takes the smallest original label of its parts.
    iterations : int
        Merge iterations run.
    """
    cfg = config or MergeConfig()
    ids, inv = unique_inverse(labels)
    compact = inv.astype(np.int64)
    if ids.size and ids[0] == 0:
        ids = ids[1:]
        compact -= 1
    n = len(ids)
    if not cfg.enabled or n < 2:
        return labels.astype(np.int32), 0
    base_points = np.bincount(compact[compact >= 0], minlength=n).astype(np.int64)
    t = _triples(compact, n, obs)
    root = np.arange(n)
    it = 0
    for it in range(1, cfg.max_iters + 1):
        # Relabel roots compactly so the table has one row per merged instance.
        uniq_root, rc = unique_inverse(root)
        n_points = np.bincount(rc, weights=base_points, minlength=len(uniq_root)).astype(np.int64)
        tab = _table(t, rc, n_points, uniq_root)
        a, b = _merge_edges(tab, cfg)
        if a.size == 0:
            it -= 1
            break
        root = union_min(uniq_root, a, b)[rc]
    out = np.zeros_like(labels, dtype=np.int32)
    has = compact >= 0
    out[has] = ids[root[compact[has]]]
    return out, it


def union_min(ids: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Join ``ids[a[k]]`` with ``ids[b[k]]`` for every k; each connected group takes its
    smallest id (deterministic, independent of edge order). Returns (len(ids),) ids."""
    m = len(ids)
    graph = sparse.coo_matrix((np.ones(a.size, np.int8), (a, b)), shape=(m, m))
    _, comp = connected_components(graph, directed=False)
    comp_min = np.full(int(comp.max()) + 1, np.iinfo(np.int64).max, np.int64)
    np.minimum.at(comp_min, comp, ids)
    return comp_min[comp]


def mean_visibility(tab: InstanceFrameTable) -> np.ndarray:
    """Per instance the mean of alpha (the share of its points visible in a frame) over
    the frames seeing any of its points, each frame weighted by its own alpha:
    ``sum(alpha^2) / sum(alpha)``. The weights keep frames that catch a sliver of an
    object at the image border from dragging the mean down, which with few views made
    the plain mean noisy, on the real scan worse than no factor at all (docs/quality.md,
    "Scores"). Shape (I,), float64 in [0, 1]."""
    n = len(tab.n_points)
    a = tab.alpha
    total = np.bincount(tab.inst, weights=a, minlength=n)
    return np.bincount(tab.inst, weights=a * a, minlength=n) / np.maximum(total, 1e-12)


def instance_scores(tab: InstanceFrameTable, k_proj: float) -> np.ndarray:
    """Multi-view confidence per instance: the mean mask score beta over the frames where
    the instance is valid (alpha > k_proj), shrunk towards 0 for instances seen in few
    frames (``n / (n + 1)``), so a fragment seen once does not outrank a whole object.
    Instances never valid fall back to frames where any of their points are visible, at
    half weight. Shape (I,), float64 in [0, 1]."""
    n = len(tab.n_points)
    valid = tab.alpha > k_proj
    beta = tab.beta
    nv = np.bincount(tab.inst[valid], minlength=n).astype(np.float64)
    sv = np.bincount(tab.inst[valid], weights=beta[valid], minlength=n)
    na = np.bincount(tab.inst, minlength=n).astype(np.float64)
    sa = np.bincount(tab.inst, weights=beta, minlength=n)
    score = np.where(nv > 0, sv / np.maximum(nv, 1) * nv / (nv + 1), 0.0)
    fallback = 0.5 * sa / np.maximum(na, 1) * na / (na + 1)
    return np.where(nv > 0, score, fallback)
