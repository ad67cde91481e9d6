"""Mask hygiene: split 2D masks that straddle a depth discontinuity.

A "segment everything" model often draws one mask over an object and the surface behind
it (a chair and the floor around it, a box and the wall): in the image they touch, in
3D they are metres apart. The depth image shows the seam. Pixels at a depth jump are
cleared and each mask's pieces that only the jump held together become masks of their
own; pieces of one mask that were already apart in the image (a table seen on both
sides of a chair in front of it) keep one id, since occlusion, not the object, split
them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class HygieneConfig:
    """Mask clean-up before the masks are lifted (re0; the paper has none)."""

    split_depth_edges: bool = True
    """Split masks at depth discontinuities (see the module docstring)."""

    depth_jump: float = 0.10
    """Metres: neighbouring pixels whose depths differ by more than this plus
    ``depth_jump_rel`` x depth are a seam."""

    depth_jump_rel: float = 0.15
    """Share of the nearer depth added to ``depth_jump`` (depth noise grows with range)."""

    min_piece_frac: float = 0.002
    """Pieces split off a mask that are smaller than this share of the frame are cleared
    rather than made masks (slivers along the seam)."""


def depth_seams(depth: np.ndarray, config: HygieneConfig) -> np.ndarray:
    """(H, W) bool: pixels next to a depth jump (either side), or without depth."""
    d = np.asarray(depth, np.float32)
    valid = d > 0
    seam = np.zeros(d.shape, bool)
    for axis in (0, 1):
        a = d[:-1, :] if axis == 0 else d[:, :-1]
        b = d[1:, :] if axis == 0 else d[:, 1:]
        both = (a > 0) & (b > 0)
        jump = both & (np.abs(a - b) > config.depth_jump + config.depth_jump_rel * np.minimum(a, b))
        if axis == 0:
            seam[:-1, :] |= jump
            seam[1:, :] |= jump
        else:
            seam[:, :-1] |= jump
            seam[:, 1:] |= jump
    return seam & valid


def split_at_depth_seams(
    labels: np.ndarray, depth: np.ndarray, config: HygieneConfig
) -> np.ndarray:
    """Split masks at depth seams. (H, W) int32 label image, 0 = background.

    Within each connected piece of a mask (4-connectivity), the seam may cut it into
    parts: the largest part keeps the mask's id, the others get new ids above the
    current maximum (parts under ``min_piece_frac`` of the frame are cleared). Seam
    pixels of a split piece are cleared: they belong to neither side for sure.
    """
    from skimage.measure import label as connected

    lab = np.asarray(labels).astype(np.int32)
    if not config.split_depth_edges or not (lab > 0).any():
        return lab
    seam = depth_seams(depth, config)
    cut = np.where(seam, 0, lab)
    before = connected(lab, background=0, connectivity=1)  # pieces of masks in the image
    after = connected(cut, background=0, connectivity=1)  # pieces once seams are cut
    on = after > 0
    if not on.any():
        return cut
    # Each cut piece lies in exactly one uncut piece; keep the largest per uncut piece.
    piece, parent = after[on], before[on]
    n_after = int(after.max()) + 1
    size = np.bincount(piece, minlength=n_after)
    parent_of = np.zeros(n_after, np.int64)
    parent_of[piece] = parent
    ids = np.flatnonzero(size)
    order = np.lexsort((ids, -size[ids], parent_of[ids]))  # per parent: largest first
    ranked = ids[order]
    first = np.r_[True, parent_of[ranked][1:] != parent_of[ranked][:-1]]
    keeps = np.zeros(n_after, bool)
    keeps[ranked[first]] = True
    out = lab.copy()
    extra = ranked[~first]
    big = extra[size[extra] >= config.min_piece_frac * lab.size]
    small = extra[size[extra] < config.min_piece_frac * lab.size]
    new_id = np.zeros(n_after, np.int32)
    new_id[big] = int(lab.max()) + 1 + np.arange(big.size, dtype=np.int32)
    relabel = np.isin(after, big)
    out[relabel] = new_id[after[relabel]]
    out[np.isin(after, small)] = 0
    # Seam pixels are cleared only in pieces the seam actually split: elsewhere a depth
    # edge is just an object's silhouette and its mask stays as drawn.
    split_parent = np.zeros(int(before.max()) + 1, bool)
    split_parent[parent_of[extra]] = True
    out[seam & (cut == 0) & split_parent[before]] = 0
    return out
