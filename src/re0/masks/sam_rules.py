"""Mask rules of the ``sam`` provider: token stability, mask cleaning, overlaps,
painting, the colour tests (two touching objects, an object on a surface), gap prompts,
and the final dedup / parts / paint of one frame's masks (pure functions over mask
arrays; thresholds come from :class:`re0.masks.sam.SamConfig`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage

if TYPE_CHECKING:
    from re0.masks.sam import SamConfig


def stability_scores(logits: np.ndarray, threshold: float, offset: float) -> np.ndarray:
    """SAM's stability score per map of ``(..., h, w)`` logits (IoU of two thresholds)."""
    hi = (logits > threshold + offset).sum(axis=(-2, -1))
    lo = (logits > threshold - offset).sum(axis=(-2, -1))
    return np.where(lo > 0, hi / np.maximum(lo, 1), 0.0)


def clean_mask(mask: np.ndarray, min_area: int) -> np.ndarray:
    """Fill holes and drop islands smaller than ``min_area`` pixels (SAM AMG post-pass).

    Holes are the background components of the mask's complement that are small;
    islands are small components of the mask itself (the largest is kept if all are).
    """
    if min_area <= 0:
        return mask
    lab, n = ndimage.label(~mask)
    if n:
        sizes = np.bincount(lab.ravel(), minlength=n + 1)
        small = sizes < min_area
        small[0] = False
        mask = mask | small[lab]
    lab, n = ndimage.label(mask)
    if n > 1:
        sizes = np.bincount(lab.ravel(), minlength=n + 1)
        sizes[0] = 0
        keep = sizes >= min_area
        if not keep.any():
            keep[int(np.argmax(sizes))] = True
        keep[0] = False
        mask = keep[lab]
    return mask


def mask_overlaps(masks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairwise intersections and areas of ``(n, H, W)`` boolean masks (one GEMM)."""
    flat = masks.reshape(masks.shape[0], -1).astype(np.float32)
    inter = flat @ flat.T
    return inter, np.diag(inter).copy()


def mask_ious(inter: np.ndarray, area: np.ndarray) -> np.ndarray:
    """Pairwise IoU from :func:`mask_overlaps`' intersections and areas."""
    return inter / np.maximum(area[:, None] + area[None, :] - inter, 1.0)


def paint_labels(masks: np.ndarray, min_area: int) -> np.ndarray:
    """Paint masks large to small into an int32 label image, ids 1..m, 0 = background.

    Large first so that a small object lying on a big surface (a box on a desk) is
    painted last and stays visible. Labels left with fewer than ``min_area`` visible
    pixels are cleared, and ids are renumbered contiguously in painting order.
    """
    h, w = masks.shape[1:] if masks.ndim == 3 else (0, 0)
    labels = np.zeros((h, w), dtype=np.int32)
    if masks.shape[0] == 0:
        return labels
    order = np.argsort(-masks.reshape(masks.shape[0], -1).sum(axis=1), kind="stable")
    for k, i in enumerate(order, start=1):
        labels[masks[i]] = k
    counts = np.bincount(labels.ravel(), minlength=len(order) + 1)
    alive = counts >= max(min_area, 1)
    alive[0] = False
    remap = np.zeros(len(order) + 1, dtype=np.int32)
    remap[alive] = np.arange(1, int(alive.sum()) + 1, dtype=np.int32)
    return remap[labels]


def distinct_part_tokens(
    masks: np.ndarray,
    ok: np.ndarray,
    largest: np.ndarray,
    color: np.ndarray,
    min_dist: float,
    max_overlap: float = 0.7,
) -> np.ndarray:
    """Per prompt, the largest passing token, or the next smaller one where the rest of
    the larger token differs from it in colour (see ``SamConfig.part_color_dist``).

    Parameters
    ----------
    masks : (n, 3, a, b) bool
        Low-resolution masks of the three multimask tokens (small to large).
    ok : (n, 3) bool
        Tokens that pass the thresholds.
    largest : (n,) int
        Index (0..2) of each prompt's largest passing token.
    color : (a, b, 3) float
        The frame's colour on the same grid, 0..1.
    min_dist : float
        RGB distance between the two regions' mean colours above which the smaller
        token is taken.
    max_overlap : float
        A smaller token with mask IoU above this with the largest one is the same mask,
        not a part of it.

    Returns
    -------
    (n,) int
        The chosen token index (0..2) per prompt.
    """
    n = masks.shape[0]
    if n == 0:
        return largest
    m = masks.reshape(n, 3, -1).astype(np.float32)
    c = color.reshape(-1, 3).astype(np.float32)
    rows = np.arange(n)
    area = m.sum(axis=2)  # (n, 3)
    sums = m @ c  # (n, 3, 3): colour sums per token
    big = m[rows, largest]  # (n, P)
    inter = np.einsum("ntp,np->nt", m, big)
    iou = inter / np.maximum(area + area[rows, largest][:, None] - inter, 1.0)
    cand = ok & (np.arange(3)[None, :] < largest[:, None]) & (iou < max_overlap) & (area > 0)
    small = np.argmax(np.where(cand, np.arange(1, 4)[None, :], 0), axis=1)
    has = cand[rows, small]
    # Mean colour of the smaller token, and of what the largest adds to it.
    mean_small = sums[rows, small] / np.maximum(area[rows, small], 1.0)[:, None]
    rest_area = area[rows, largest] - inter[rows, small]
    rest_sum = sums[rows, largest] - (m[rows, small] * big) @ c
    mean_rest = rest_sum / np.maximum(rest_area, 1.0)[:, None]
    dist = np.linalg.norm(mean_small - mean_rest, axis=1)
    switch = has & (rest_area > 0) & (dist > min_dist)
    return np.where(switch, small, largest)


def gap_points(painted: np.ndarray, min_frac: float, max_n: int) -> np.ndarray:
    """Prompts for the regions no accepted mask covers, ``(n, 2)`` float32 ``(x, y)``.

    One point per connected uncovered region of at least ``min_frac`` of the frame
    (largest first, at most ``max_n``): the pixel farthest from any covered pixel and
    from the frame's edge, where a prompt is least likely to re-find a neighbour.
    """
    from skimage.measure import label as connected

    free = ~np.asarray(painted, bool)
    comp = connected(free, background=0, connectivity=1)
    size = np.bincount(comp.ravel())
    size[0] = 0
    ids = np.flatnonzero(size >= max(1.0, min_frac * free.size))
    if ids.size == 0:
        return np.zeros((0, 2), np.float32)
    ids = ids[np.argsort(-size[ids], kind="stable")][:max_n]
    dist = ndimage.distance_transform_edt(np.pad(free, 1))[1:-1, 1:-1]
    pos = np.asarray(ndimage.maximum_position(dist, comp, ids), dtype=np.float32)
    return (pos[:, ::-1] + 0.5).astype(np.float32)  # (row, col) -> pixel-centre (x, y)


def colour_distinct(
    masks: np.ndarray, pairs: np.ndarray, area: np.ndarray, color: np.ndarray, min_dist: float
) -> np.ndarray:
    """Whether mask i of each pair (i, j) differs in colour from the rest of mask j.

    Parameters
    ----------
    masks : (n, H, W) bool
    pairs : (m, 2) int
        (i, j) index pairs, i inside j (the part rule's candidates).
    area : (n,)
        Mask areas (:func:`mask_overlaps`).
    color : (H, W, 3) uint8
        The frame.
    min_dist : float
        RGB distance (0..1 per channel) between mask i's mean colour and that of mask j
        minus i, above which i is distinct from j.

    Returns
    -------
    (m,) bool
    """
    if len(pairs) == 0:
        return np.zeros(0, dtype=bool)
    i, j = pairs[:, 0], pairs[:, 1]
    c = color.reshape(-1, 3).astype(np.float32) / 255.0
    flat = masks.reshape(masks.shape[0], -1)
    # Colour sums of the masks in a pair and of the pairs' intersections, as float32
    # products (BLAS) over the candidate rows only, not over every pair of masks.
    used, slot = np.unique(pairs, return_inverse=True)
    sums = flat[used].astype(np.float32) @ c
    slot = slot.reshape(pairs.shape)
    both_mask = (flat[i] & flat[j]).astype(np.float32)
    both = both_mask @ c
    n_both = both_mask.sum(axis=1)
    mean_i = sums[slot[:, 0]] / np.maximum(area[i], 1.0)[:, None]
    rest = (sums[slot[:, 1]] - both) / np.maximum(area[j] - n_both, 1.0)[:, None]
    return np.linalg.norm(mean_i - rest, axis=1) > min_dist


def resolve_masks(
    masks_list: list[np.ndarray],
    scores_list: list[float],
    color: np.ndarray,
    cfg: SamConfig,
    min_mask: int,
) -> np.ndarray:
    """Drop duplicates and parts of one frame's accepted masks, then paint them.

    Parameters
    ----------
    masks_list : list of (H, W) bool
        Accepted masks, in the order found.
    scores_list : list of float
        Their scores (predicted IoU x stability); the higher wins a duplicate.
    color : (H, W, 3) uint8
        The frame (for ``part_keep_color_dist``).
    cfg : SamConfig
    min_mask : int
        Pixels a painted label keeps at least (see :func:`paint_labels`).

    Returns
    -------
    (H, W) int32
        The label image.
    """
    shape = (int(color.shape[0]), int(color.shape[1]))
    if not masks_list:
        return np.zeros(shape, dtype=np.int32)
    masks = np.stack(masks_list)
    scores = np.asarray(scores_list)
    inter, area = mask_overlaps(masks)
    iou = mask_ious(inter, area)
    # Greedy dedup by score (loop over masks, not pixels).
    keep: list[int] = []
    for i in np.argsort(-scores, kind="stable"):
        if all(iou[i, j] <= cfg.mask_nms_thresh for j in keep):
            keep.append(int(i))
    # part[i, j]: mask i lies mostly inside mask j.
    part = inter / np.maximum(area, 1.0)[:, None] >= cfg.part_thresh
    np.fill_diagonal(part, False)
    if cfg.part_keep_color_dist > 0:
        # ...unless it is an object on j: small next to it and of other colour.
        small = area[:, None] <= cfg.part_keep_max_share * area[None, :]
        pairs = np.argwhere(part & small)
        on_top = colour_distinct(masks, pairs, area, color, cfg.part_keep_color_dist)
        part[pairs[on_top, 0], pairs[on_top, 1]] = False
    # Parts: visit large to small; a mask that is a part of a larger kept mask goes.
    final: list[int] = []
    hosts: list[int] = []  # kept masks small enough to absorb parts
    max_host = cfg.part_max_frac * shape[0] * shape[1]
    for i in sorted(keep, key=lambda k: -area[k]):
        if not part[i, hosts].any():
            final.append(i)
            if area[i] <= max_host:
                hosts.append(i)
    return paint_labels(masks[final], min_mask)
