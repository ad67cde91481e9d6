"""Alg. 1: align one frame's mask ids with the running 3D labels.

Vectorised with a sparse contingency table of (mask id, running label) pairs, so the
cost is one sort of the frame's visible points, independent of the number of masks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from re0.arrays import unique_inverse, unique_inverse_counts
from re0.checks import check_ranges


@dataclass
class AlignConfig:
    """Alg. 1's adoption rule."""

    k_align: float = 0.5
    """A mask adopts the most frequent running label among its points when that label
    covers more than this share of the mask's points (the paper leaves it unnamed;
    its code uses 0.5). Otherwise the mask becomes a new instance. Range: in [0, 1]."""

    min_labelled: float = 0.2
    """re0: the majority is taken over the mask's *labelled* points only, provided they
    are at least this share of the mask, so a surface seen with more new area than old
    (a floor from a new viewpoint) extends its instance instead of starting a fragment.
    Negative = Alg. 1 as written: unlabelled points count in the denominator. Range: <= 1."""

    k_cover: float = 0.0
    """re0: a mask adopts a label only when it also holds at least this share of that
    label's points seen on masks in this frame (an IoU-like, two-sided test). A mask
    holding a small part of a large label is a separate object that an earlier,
    under-segmented mask joined to it: it starts a new instance. 0 = off (the paper, and
    re0: it lost AP50 on noisy masks, docs/quality.md). Range: in [0, 1]."""

    passes: int = 1
    """Alignment passes over the frames; passes after the first reuse the stored sparse
    projections and start from the previous pass's labels. On noisy oracle masks it helped
    some noise draws and hurt others (docs/quality.md), so the default is 1, as the paper.
    Range: >= 1."""

    exclusive: bool = True
    """One label per frame: when several masks of a frame would adopt the same label,
    only the one holding most of its points does; the others start new instances. Masks
    of one frame are distinct objects, so a label two of them claim is an earlier
    under-segmentation that Alg. 1 alone would never undo (re0; the paper: False)."""

    def __post_init__(self) -> None:
        check_ranges(
            self,
            {
                "k_align": "in [0, 1]",
                "min_labelled": "<= 1",
                "k_cover": "in [0, 1]",
                "passes": ">= 1",
            },
        )


def align(
    running: np.ndarray,
    masks: np.ndarray,
    next_id: int,
    config: AlignConfig | None = None,
    weight: np.ndarray | None = None,
) -> tuple[np.ndarray, int]:
    """Map one frame's mask ids onto the running labels (Alg. 1).

    Parameters
    ----------
    running : (V,) int32
        Current label S_final of each visible point (0 = none yet).
    masks : (V,) int32
        Mask id of each visible point in this frame (0 = background).
    next_id : int
        The first unused instance id (``max(S_final) + 1``).
    weight : (V,) float, optional
        Votes each point holds for its running label; with ``exclusive`` the claimant
        holding the most votes keeps a contested label (default: point counts).

    Returns
    -------
    aligned : (V,) int32
        The instance id each point receives from this frame (0 where the mask is 0).
    next_id : int
        Updated first unused id.

    Notes
    -----
    Following the text (and DESIGN.md), running label 0 never counts as a candidate, but
    it does count in the denominator: a mask whose points are mostly unlabelled starts
    a new instance. New ids are handed out in ascending mask-id order, as Alg. 1's loop.
    """
    cfg = config or AlignConfig()
    aligned = np.zeros(masks.shape, dtype=np.int32)
    fg = masks > 0
    if not fg.any():
        return aligned, next_id
    uniq, m = unique_inverse(masks[fg])  # compact mask ids 0..K-1
    k = len(uniq)
    size = np.bincount(m, minlength=k)
    prev = running[fg].astype(np.int64)
    has = prev > 0
    best_label = np.zeros(k, dtype=np.int64)
    best_count = np.zeros(k, dtype=np.int64)
    if has.any():
        span = int(prev.max()) + 1
        keys, inv, counts = unique_inverse_counts(m[has].astype(np.int64) * span + prev[has])
        km = keys // span
        # For each mask the pair with the highest count; ties go to the smaller label
        # (lexsort is stable, so the last entry per mask is max count, min label).
        order = np.lexsort((-(keys % span), counts, km))
        last = np.r_[km[order][1:] != km[order][:-1], True]
        win = order[last]
        best_label[km[win]] = keys[win] % span
        best_count[km[win]] = counts[win]
        if weight is not None:
            wsum = np.bincount(inv, weights=weight[fg][has], minlength=len(keys))
            best_weight = np.zeros(k)
            best_weight[km[win]] = wsum[win]
    if weight is None or not has.any():
        best_weight = best_count.astype(np.float64)
    ambiguous = np.zeros(k, dtype=bool)
    if cfg.min_labelled >= 0:
        labelled = np.bincount(m[has], minlength=k)
        known = (labelled >= cfg.min_labelled * size) & (labelled > 0)
        adopt = known & (best_count > cfg.k_align * labelled)
        if cfg.k_cover > 0:
            seen = np.bincount(prev[has], minlength=int(prev.max()) + 1)
            adopt &= best_count >= cfg.k_cover * seen[best_label]
        # A mask over several existing instances with none dominant: this frame cannot
        # tell a merge (left to the merge module, which sees the mask) from an
        # under-segmentation, so its labelled points cast no vote and only its new
        # surface starts an instance -- never one fresh id across two objects.
        ambiguous = known & ~adopt
    else:
        adopt = best_count > cfg.k_align * size
    if cfg.exclusive and adopt.sum() > 1:
        cand = np.flatnonzero(adopt)
        # Per claimed label, the claimant whose points carry the most votes for it wins
        # (the label's long-time holder, not the object an under-segmented mask joined
        # to it once); then the larger count, then the lower mask.
        order = cand[np.lexsort((cand, -best_count[cand], -best_weight[cand], best_label[cand]))]
        lab = best_label[order]
        first = np.r_[True, lab[1:] != lab[:-1]]
        adopt[order[~first]] = False
    new = ~adopt
    label = best_label.copy()
    label[new] = next_id + np.arange(int(new.sum()))
    out = label[m]
    if ambiguous.any():
        out[ambiguous[m] & has] = 0
    aligned[fg] = out.astype(np.int32)
    return aligned, next_id + int(new.sum())
