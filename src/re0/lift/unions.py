"""Union proposals: touching instance pairs as second guesses for split objects.

A 2D model that cuts an object the same way in every view (SAM: a chair's seat and its
back) leaves two instances that no view-consensus rule can join without also joining
objects that merely touch (a monitor and its desk): the mask evidence is identical. The
ScanNet protocol ranks *overlapping* predictions by score (as 3D proposal networks
output them), so instead of deciding, re0 keeps the disjoint instances and adds, for
every pair that touches in 3D and together is object-sized, their union as a further
prediction with a low score. Where the pair is one object the union is the match;
where it is two, the union is a false positive ranked below the instances. Colour is
the one cue the masks do not carry: a pair of one hue (the parts of one material) ranks
its union higher and its instances a little lower. The disjoint labelling
(``point_instance``) is untouched.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TypeGuard

import numpy as np

from re0.arrays import PointGrid, label_sums, point_grid, unique_counts
from re0.checks import check_ranges
from re0.lift.filter import instance_groups

# The mixed-cell test below holds one int64 per grid cell: up to 256 MB for the
# largest grid it is used on; a larger scan (a building at 4 cm) sorts every point.
_MAX_DENSE_CELLS = 1 << 25


@dataclass
class UnionConfig:
    """Which touching instance pairs become union proposals."""

    enabled: bool = True
    """Add union proposals to the submission: a low-scored second guess for objects the
    2D masks split (the paper outputs the disjoint instances only). Off, the candidate
    pairs are still found when ``neighbour_penalty``, ``part_penalty`` or
    ``colour_penalty`` needs them."""

    voxel: float = 0.04
    """Contact grid in metres: two instances touch where points of both fall into
    one cell of this size. Range: > 0."""

    min_contact: int = 2
    """Touching needs at least this many shared cells (a chair's back meets its seat
    along a few centimetres in SAM's split; a low bar costs little, see
    ``score_factor``). Range: >= 0."""

    max_extent: float = 2.0
    """Object-sized: the union's length along its principal axis (``sqrt(12 x`` its
    largest variance), exact for a uniform segment) is at most this many metres, so a
    chair's seat and back qualify, a sofa's cushions too, but a chair and the floor or
    two desks in a row do not. Range: >= 0."""

    score_factor: float = 0.1
    """A union's score is this times the lower of its two instances' scores, so it
    ranks below the instances it joins (a second guess), unless ``colour_boost`` lifts
    it. Range: >= 0."""

    max_unions: int = 500
    """At most this many proposals per scene (highest scores kept). Range: >= 0."""

    view_weight: bool = True
    """Also scale a union's score by the share of the views showing both instances that
    show them on one mask, ``(together + 0.5) / (together + apart + 1)``: SAM splits a
    chair into seat and back in most views but not all, while a monitor and its desk are
    almost never one mask. It only orders the unions among themselves (the factor is at
    most 1; docs/quality.md, "Union proposals")."""

    colour_boost: float = 30.0
    """Also scale a union's score by ``1 + colour_boost x exp(-d / colour_scale)``, d = the
    L1 distance between its two instances' mean chromaticities ``(r, g, b) / (r + g + b)``:
    the parts of one object are mostly of one material, lit differently (a chair's back
    and seat, a lamp's shade and pole), while the things that touch (a monitor and its
    desk, a box on a table) mostly differ in hue. Brightness is left out, so a part in
    shadow still matches; so are greys among themselves. A union of one colour can then
    rank above its parts. Off for a cloud without colours (one colour throughout).
    0 = off. Range: >= 0."""

    colour_penalty: float = 0.3
    """Also scale each instance's own score by ``1 - colour_penalty x`` the highest
    colour agreement (``colour_boost``'s ``exp(-d / colour_scale)``) over the candidate
    unions it belongs to: an instance touching an object-sized neighbour of its own hue
    is likely a part of one object, and ranks a little lower. Off for a cloud without
    colours. 0 = off. Range: in [0, 1]."""

    colour_scale: float = 0.05
    """The chromaticity distance at which ``colour_boost``'s factor falls by ``e`` (0.05:
    about the spread of one painted surface under a room's lights). Range: > 0."""

    part_penalty: float = 0.0
    """With ``view_weight``: scale each instance's own score by ``1 - part_penalty x`` the
    highest view weight over the candidate unions it belongs to (how often the views see
    it joined to a neighbour: how likely it is a part of a larger object). Off: beside
    ``neighbour_penalty`` and ``FilterConfig.visibility_weight`` it adds nothing
    (docs/quality.md, "Scores"). 0 = off. Range: in [0, 1]."""

    neighbour_penalty: float = 0.5
    """Also scale each instance's score by ``(1 + d) ** -neighbour_penalty``, d = the
    number of candidate unions it belongs to (touching, object-sized neighbours): a
    fragment among fragments has many, a whole object few. Chosen together with
    ``FilterConfig.visibility_weight`` (docs/quality.md, "Scores"). 0 = off. Range: >= 0."""

    def __post_init__(self) -> None:
        check_ranges(
            self,
            {
                "voxel": "> 0",
                "min_contact": ">= 0",
                "max_extent": ">= 0",
                "score_factor": ">= 0",
                "max_unions": ">= 0",
                "colour_boost": ">= 0",
                "colour_penalty": "in [0, 1]",
                "colour_scale": "> 0",
                "part_penalty": "in [0, 1]",
                "neighbour_penalty": ">= 0",
            },
        )

    @property
    def needs_pairs(self) -> bool:
        """Whether any use of the touching pairs is on: the proposals themselves, or a
        rescoring of the instances by them."""
        return (
            self.enabled
            or self.neighbour_penalty > 0
            or self.part_penalty > 0
            or self.colour_penalty > 0
        )


def touching_pairs(
    points: np.ndarray, point_instance: np.ndarray, voxel: float, grid: PointGrid | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Instance pairs sharing contact cells, and how many cells each pair shares.

    ``grid``: the cloud's cells of ``voxel`` (:func:`re0.arrays.point_grid`), when built
    beforehand (the same pairs; the cells of the labelled points are then looked up).

    Returns
    -------
    pairs : (M, 2) int64
        ``a < b``, 1-based instance ids.
    cells : (M,) int64
        Shared cells per pair.
    """
    lab = np.asarray(point_instance, np.int64)
    on = lab > 0
    if not on.any():
        return np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    lab = lab[on]
    if grid is None or grid.size != voxel:
        grid = point_grid(np.asarray(points)[on], voxel)
        flat = grid.flat
    else:
        flat = grid.flat[on]
    dims = grid.dims
    n_lab = int(lab.max()) + 1
    if int(np.prod(dims)) <= _MAX_DENSE_CELLS:
        # Only cells holding two instances or more can make a pair (a few per cent of
        # the cloud): a cell is mixed when some point's label differs from the one
        # label written into it, whichever that is. The sort below then runs on those.
        some = np.zeros(int(np.prod(dims)), np.int64)
        some[flat] = lab
        mixed = np.zeros(some.size, bool)
        mixed[flat[lab != some[flat]]] = True
        keep = mixed[flat]
        flat, lab = flat[keep], lab[keep]
    # One row per (cell, instance), sorted by cell (a single int64 key: 1-D unique is
    # several times faster than unique over rows): a cell holding several instances
    # shows up as a run; pairs up to three apart cover any cell of <= 4 instances.
    both = np.unique(flat * n_lab + lab)
    key, inst = np.divmod(both, n_lab)
    found = []
    for gap in (1, 2, 3):
        same = key[gap:] == key[:-gap]
        found.append(inst[:-gap][same] * n_lab + inst[gap:][same])
    codes, cells = unique_counts(np.concatenate(found))
    if codes.size == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    # Within a cell instances are sorted ascending, so every code is (a < b).
    pairs = np.stack(np.divmod(codes, n_lab), axis=1)
    return pairs, cells.astype(np.int64)


def contact_grid(points: np.ndarray, config: UnionConfig) -> PointGrid | None:
    """The cloud's contact cells for :func:`touching_pairs` (None when no stage needs
    them). They depend on the cloud alone, so the pipeline builds them beside the frame
    loop."""
    return point_grid(points, config.voxel) if config.needs_pairs else None


def instance_moments(
    points: np.ndarray, point_instance: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Point count, mean and scatter matrix (sum of centred outer products) per
    instance 0..k, from one ``bincount`` per coordinate and coordinate product."""
    lab = np.asarray(point_instance, np.int64)
    p = np.asarray(points, np.float64)
    n = np.bincount(lab, minlength=k + 1).astype(np.float64)
    sums = label_sums(lab, p, k + 1)
    mean = sums / np.maximum(n, 1.0)[:, None]
    outer = np.empty((k + 1, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            outer[:, i, j] = outer[:, j, i] = np.bincount(lab, p[:, i] * p[:, j], k + 1)
    scatter = outer - n[:, None, None] * mean[:, :, None] * mean[:, None, :]
    return n, mean, scatter


def uniform_extent(var: np.ndarray) -> np.ndarray:
    """``sqrt(12 var)``: the length of a uniform segment with variance ``var`` (negative
    round-off read as 0), the extent that moments give an instance or a union."""
    return np.sqrt(12.0 * np.maximum(var, 0.0))


def pair_spans(
    pairs: np.ndarray, n: np.ndarray, mean: np.ndarray, scatter: np.ndarray
) -> np.ndarray:
    """Length along the principal axis of each pair's union, as ``sqrt(12 lambda_max)``
    (the exact length of a uniform segment; for a plate or an L of two plates within a
    few per cent of it), from the instances' moments alone: no point is gathered, so a
    thousand pairs cost one batched 3x3 eigen solve."""
    a, b = pairs[:, 0], pairs[:, 1]
    na, nb = n[a], n[b]
    tot = na + nb
    d = mean[a] - mean[b]
    # Parallel-axis rule: the union's scatter is both scatters plus the spread of the means.
    s = scatter[a] + scatter[b] + (na * nb / tot)[:, None, None] * d[:, :, None] * d[:, None, :]
    lam = np.linalg.eigvalsh(s / tot[:, None, None])[:, -1]
    return uniform_extent(lam)


#: ``views(pairs) -> (together, apart)``: per pair of instances (1-based ids), the frames
#: that show both on one mask and on different masks.
PairViews = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def view_share(together: np.ndarray, apart: np.ndarray) -> np.ndarray:
    """Smoothed share of the views that show a pair on one mask (0.5 with no view)."""
    t = np.asarray(together, np.float64)
    return (t + 0.5) / (t + np.asarray(apart, np.float64) + 1.0)


def colour_agreement(
    pairs: np.ndarray, point_instance: np.ndarray, colors: np.ndarray, k: int, scale: float
) -> np.ndarray:
    """``exp(-d / scale)`` per pair, d = the L1 distance between the two instances' mean
    chromaticities (1 for two instances of one hue, whatever their brightness).

    ``pairs``: (M, 2) 1-based ids up to ``k``; ``colors``: (N, 3) of the points (any
    scale: chromaticity is a ratio)."""
    lab = np.asarray(point_instance, np.int64)
    c = np.asarray(colors, np.float64)
    sums = label_sums(lab, c, k + 1)
    # A black instance (no light to measure) reads as grey rather than as 0 / 0.
    eps = 1e-6 * max(float(c.max(initial=0.0)), 1.0)
    chroma = (sums + eps) / (sums.sum(axis=1, keepdims=True) + 3 * eps)
    p = np.asarray(pairs, np.int64).reshape(-1, 2)
    d = np.abs(chroma[p[:, 0]] - chroma[p[:, 1]]).sum(axis=1)
    return np.exp(-d / scale)


def has_colour(colors: np.ndarray | None) -> TypeGuard[np.ndarray]:
    """Whether a cloud's colours say anything: some point differs from the others (a
    cloud read without colours is one grey throughout)."""
    if colors is None or len(colors) == 0:
        return False
    c = np.asarray(colors)
    return bool((c.min(axis=0) != c.max(axis=0)).any())


def union_proposals(
    points: np.ndarray,
    point_instance: np.ndarray,
    scores: np.ndarray,
    config: UnionConfig | None = None,
    views: PairViews | None = None,
    grid: PointGrid | None = None,
    colors: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Touching, object-sized instance pairs and their union scores.

    Parameters
    ----------
    points : (N, 3) float
    point_instance : (N,) int
        1..K, 0 = none (not every id need be present).
    scores : (K,) float
        Score of instance k at row k-1.
    config : UnionConfig
    views : PairViews, optional
        The frames' evidence per pair, for ``view_weight`` (without it every weight is 1).
    grid : PointGrid, optional
        The cloud's contact cells (:func:`contact_grid`), built beforehand.
    colors : (N, 3), optional
        The points' colours, for ``colour_boost`` (without them, or all one colour, no
        boost).

    Returns
    -------
    pairs : (M, 2) int32
        1-based instance ids ``a < b``; the union of their points is proposal m.
    union_scores : (M,) float64
        Sorted descending.
    weights : (M,) float64
        The view weight times the colour boost in each score (see :func:`union_scores`).
    instance_scores : (K,) float64
        ``scores`` after ``part_penalty``, ``neighbour_penalty`` and ``colour_penalty``
        (the union scores are taken from these).
    """
    cfg = config or UnionConfig()
    scores = np.asarray(scores, np.float64)
    empty = np.zeros((0, 2), np.int32), np.zeros(0), np.zeros(0), scores
    if not cfg.needs_pairs:
        return empty
    pairs, cells = touching_pairs(points, point_instance, cfg.voxel, grid)
    pairs = pairs[cells >= cfg.min_contact]
    if pairs.shape[0] == 0:
        return empty
    n, mean, scatter = instance_moments(points, point_instance, int(scores.shape[0]))
    pairs = pairs[pair_spans(pairs, n, mean, scatter) <= cfg.max_extent]
    if pairs.shape[0] == 0:
        return empty
    weights = np.ones(pairs.shape[0])
    if cfg.view_weight and views is not None:
        weights = view_share(*views(pairs))
        scores = part_scores(pairs, scores, weights, cfg.part_penalty)
    if cfg.neighbour_penalty > 0:
        degree = np.bincount(pairs.ravel() - 1, minlength=scores.shape[0])
        scores = scores * (1.0 + degree) ** -cfg.neighbour_penalty
    if (cfg.colour_boost > 0 or cfg.colour_penalty > 0) and has_colour(colors):
        same = colour_agreement(pairs, point_instance, colors, scores.shape[0], cfg.colour_scale)
        scores = part_scores(pairs, scores, same, cfg.colour_penalty)
        weights = weights * (1.0 + cfg.colour_boost * same)
    if not cfg.enabled:
        # No proposals submitted; the candidates still rescored the instances.
        return empty[:3] + (scores,)
    u_scores = union_scores(pairs, scores, cfg.score_factor, weights)
    top = np.argsort(-u_scores, kind="stable")[: cfg.max_unions]
    return pairs[top].astype(np.int32), u_scores[top], weights[top], scores


def part_scores(
    pairs: np.ndarray, scores: np.ndarray, weights: np.ndarray, penalty: float
) -> np.ndarray:
    """``scores x (1 - penalty x`` the highest weight of a pair holding the instance)``
    (row k-1 for instance k; instances in no pair keep their score)."""
    s = np.asarray(scores, np.float64)
    if penalty <= 0 or len(pairs) == 0:
        return s
    top = np.zeros(s.shape[0])
    p = np.asarray(pairs, np.int64).reshape(-1, 2) - 1
    np.maximum.at(top, p[:, 0], weights)
    np.maximum.at(top, p[:, 1], weights)
    return s * (1.0 - penalty * top)


def union_scores(
    pairs: np.ndarray, scores: np.ndarray, factor: float, weights: np.ndarray | None = None
) -> np.ndarray:
    """``factor`` x the lower score of each pair's instances (row k-1 for instance k),
    x the pair's weight (view share and colour boost): applied to the 3D scores here and
    to the submission's confidences on export."""
    s = np.asarray(scores, np.float64)
    p = np.asarray(pairs, np.int64).reshape(-1, 2)
    w = 1.0 if weights is None else np.asarray(weights, np.float64)
    return factor * np.minimum(s[p[:, 0] - 1], s[p[:, 1] - 1]) * w


def union_masks(point_instance: np.ndarray, pairs: np.ndarray) -> Iterator[np.ndarray]:
    """The (N,) bool point mask of each union proposal, one at a time (500 masks of a
    377k-point scan would hold 190 MB): points grouped by instance in one sort, so a
    mask costs its two instances' points, not two comparisons over the whole cloud."""
    lab = np.asarray(point_instance)
    order, bounds = instance_groups(lab, int(lab.max(initial=0)))
    for a, b in np.asarray(pairs, np.int64).reshape(-1, 2):
        mask = np.zeros(lab.shape[0], bool)
        mask[order[bounds[a - 1] : bounds[a]]] = True
        mask[order[bounds[b - 1] : bounds[b]]] = True
        yield mask
