"""Alg. 1: align one frame's mask ids with the running 3D labels.

Vectorised with a sparse contingency table of (mask id, running label) pairs, so the
cost is one sort of the frame's visible points, independent of the number of masks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class AlignConfig:
    """Alg. 1's adoption rule."""

    k_align: float = 0.5
    """A mask adopts the most frequent running label among its points when that label
    covers more than this share of the mask's points (the paper leaves it unnamed;
    its code uses 0.5). Otherwise the mask becomes a new instance."""


def align(
    running: np.ndarray, masks: np.ndarray, next_id: int, config: AlignConfig | None = None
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
    uniq, m = np.unique(masks[fg], return_inverse=True)  # compact mask ids 0..K-1
    k = len(uniq)
    size = np.bincount(m, minlength=k)
    prev = running[fg].astype(np.int64)
    has = prev > 0
    best_label = np.zeros(k, dtype=np.int64)
    best_count = np.zeros(k, dtype=np.int64)
    if has.any():
        span = int(prev.max()) + 1
        keys, counts = np.unique(m[has].astype(np.int64) * span + prev[has], return_counts=True)
        km = keys // span
        # For each mask the pair with the highest count; ties go to the smaller label
        # (lexsort is stable, so the last entry per mask is max count, min label).
        order = np.lexsort((-(keys % span), counts, km))
        last = np.r_[km[order][1:] != km[order][:-1], True]
        win = order[last]
        best_label[km[win]] = keys[win] % span
        best_count[km[win]] = counts[win]
    adopt = best_count > cfg.k_align * size
    new = ~adopt
    label = best_label.copy()
    label[new] = next_id + np.arange(int(new.sum()))
    aligned[fg] = label[m].astype(np.int32)
    return aligned, next_id + int(new.sum())
