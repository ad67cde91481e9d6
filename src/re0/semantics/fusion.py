"""Eq. 6-7: aligned feature fusion, one image-text feature per 3D instance.

For instance i and each frame t where it is valid (``alpha_t^i > k_proj``, as in the
merge): ``beta_t^i`` is the share of its visible points on its best mask there, and
``w_t^i = softmax_t(beta_t^i)`` (Eq. 6). The ``k_scale`` frames with the largest weights
(paper: 3) each give the bounding box of the instance's projected points (Eq. 7),
mapped from the processing image to the full-resolution colour image and grown at
``len(lambdas)`` scales (paper: 0.1, 0.2, 0.3). The ``k_scale x 3`` crops go to the
embedder; their embeddings are averaged and L2-normalised.

Decisions (the paper leaves them open):

- **lambda** is a fraction of the box's width (height) added on *each* side, and a
  positive value *enlarges* the box: ``x0 - lambda * w, x1 + lambda * w``. Eq. 7 writes
  ``min u + lambda`` / ``max u - lambda`` in pixels, which with lambda = 0.1 px would
  give three identical crops; a fraction gives three real scales, and context around
  the object is what CLIP-style models need (the published code's two larger crops
  come out empty: see DESIGN.md).
- **Frames without a valid view**: an instance never more than ``k_proj`` visible
  (a long wall, a floor) would get no feature at all; with ``fallback=True`` its
  ``k_scale`` most visible frames are used instead, ranked by the same beta.
- **Average**: the plain mean of the crop embeddings (the paper); ``weighted=True``
  weights them by w_t instead.
- Boxes are ``(x0, y0, x1, y1)`` integer slice bounds in full-resolution colour pixels
  (``image[y0:y1, x0:x1]``), -1 where unused.

Work: one pass over the observations (per frame, a lookup table and ``np.minimum.at``
over the visible points), one decode of each needed colour image, and the crops
streamed to the embedder in batches that mix frames.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from PIL import UnidentifiedImageError

from re0.arrays import l2_normalise
from re0.checks import check_ranges
from re0.lift.merge import FrameObservation, frame_table
from re0.scene.pixels import open_image
from re0.scene.types import Frame, Intrinsics, Scene, SceneError
from re0.semantics.embedders import Embedder

if TYPE_CHECKING:
    from re0.pipeline import SegmentResult


@dataclass
class FusionConfig:
    """Settings of the aligned feature fusion (Eq. 6-7)."""

    k_scale: int = 3
    """Frames per instance: the top ``k_scale`` by softmax(beta) (paper: 3). Range: >= 1."""

    lambdas: tuple[float, ...] = (0.1, 0.2, 0.3)
    """Box scales: a fraction of the box width/height added on each side; positive
    enlarges, negative shrinks (paper: 0.1, 0.2, 0.3; see the module docstring). Range: > -0.5."""

    k_proj: float = 0.4
    """A frame is a valid view of an instance when more than this share of its points is
    visible there (the merge module's k_proj, paper: 0.4). Range: in [0, 1]."""

    fallback: bool = True
    """Instances with no valid view use their most visible frames instead of none."""

    min_box_pixels: int = 8
    """Skip a view whose box (before growing) is narrower or lower than this many
    full-resolution pixels: a sliver says nothing about the object. Range: >= 0."""

    batch_size: int = 64
    """Crops collected (across frames) before each call to the embedder; bounds the
    memory held by crops. Range: >= 1."""

    use_full_res: bool = True
    """Cut crops from the full-resolution colour file (``frame.color_path``) when there
    is one; otherwise from the processing-resolution colour."""

    weighted: bool = False
    """Average crop embeddings weighted by w_t instead of the paper's plain mean."""

    def __post_init__(self) -> None:
        check_ranges(
            self,
            {
                "k_scale": ">= 1",
                "lambdas": "> -0.5",
                "k_proj": "in [0, 1]",
                "min_box_pixels": ">= 0",
                "batch_size": ">= 1",
            },
        )


@dataclass
class Fusion:
    """One feature per instance and the views that made it.

    Row k is instance ``k + 1`` of the segmentation.

    Attributes
    ----------
    features : (K, D) float32
        Unit vectors; all zero for an instance without any usable view.
    frames : (K, k_scale) int64
        Scene frame ids of the chosen views, best first; -1 where fewer.
    boxes : (K, k_scale, L, 4) int32
        ``(x0, y0, x1, y1)`` slice bounds of each crop in the image it was cut from
        (full-resolution colour unless ``full_res`` is False), one per lambda; -1 unused.
    weights : (K, k_scale) float64
        ``w_t`` of each chosen view, the softmax of beta over all the instance's valid
        views (Eq. 6); 0 where unused.
    beta, alpha : (K, k_scale) float64
        Mask score and visible share of each chosen view; 0 where unused.
    crop_features : (K, k_scale * L, D) float32
        The embedding of every crop (view-major), zero rows where unused; for
        multi-view agreement in the labels.
    n_crops : (K,) int64
        Crops that went into each feature.
    full_res : bool
        Whether boxes are in full-resolution colour pixels.
    embedder : str
        ``embedder.name``.
    seconds : dict
        ``select`` (tables and boxes), ``read`` (colour decoding), ``embed``, ``total``.
    counts : dict
        ``crops``, ``frames_read``, ``instances_without_view``.
    """

    features: np.ndarray
    frames: np.ndarray
    boxes: np.ndarray
    weights: np.ndarray
    beta: np.ndarray
    alpha: np.ndarray
    crop_features: np.ndarray
    n_crops: np.ndarray
    full_res: bool
    embedder: str
    seconds: dict[str, float] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def n_instances(self) -> int:
        return int(self.features.shape[0])


@dataclass
class _Views:
    """Chosen (instance, frame) views, one row each."""

    inst: np.ndarray  # (R,) 0-based instance row
    pos: np.ndarray  # (R,) observation position
    rank: np.ndarray  # (R,) 0..k_scale-1 within the instance
    weight: np.ndarray  # (R,) softmax(beta) over the instance's valid views
    beta: np.ndarray
    alpha: np.ndarray


def softmax_by_group(values: np.ndarray, group: np.ndarray, n_groups: int) -> np.ndarray:
    """Softmax of ``values`` within each group (Eq. 6), vectorised.

    Parameters
    ----------
    values : (R,) float
    group : (R,) int
        Group of each entry, 0..n_groups-1.
    n_groups : int

    Returns
    -------
    (R,) float64
        Sums to 1 over each group that has entries.
    """
    vmax = np.full(n_groups, -np.inf)
    np.maximum.at(vmax, group, values)
    e = np.exp(values - vmax[group])
    return e / np.bincount(group, weights=e, minlength=n_groups)[group]


def select_views(
    point_instance: np.ndarray, observations: list[FrameObservation], config: FusionConfig
) -> _Views:
    """The top ``k_scale`` views of every instance by softmax(beta) (Eq. 6).

    Ties in beta go to the more visible view (larger alpha), then the earlier frame.
    """
    n_inst = int(point_instance.max(initial=0))
    tab = frame_table(point_instance, observations)
    inst = tab.instance_ids[tab.inst].astype(np.int64) - 1
    keep = inst >= 0
    pos = tab.frame[keep].astype(np.int64)
    inst = inst[keep]
    alpha = tab.alpha[keep].astype(np.float64)
    beta = tab.beta[keep].astype(np.float64)
    valid = alpha > config.k_proj
    if config.fallback:
        has_valid = np.bincount(inst[valid], minlength=n_inst) > 0
        # Instances without any valid view keep all their views (ranked below).
        valid |= ~has_valid[inst]
    inst, pos, alpha, beta = inst[valid], pos[valid], alpha[valid], beta[valid]
    weight = softmax_by_group(beta, inst, n_inst) if inst.size else beta
    order = np.lexsort((pos, -alpha, -beta, inst))
    inst_s = inst[order]
    first = np.searchsorted(inst_s, inst_s, side="left")
    rank = np.arange(inst_s.size) - first
    top = order[rank < config.k_scale]
    return _Views(
        inst=inst[top],
        pos=pos[top],
        rank=(rank[rank < config.k_scale]).astype(np.int64),
        weight=weight[top],
        beta=beta[top],
        alpha=alpha[top],
    )


def pixel_boxes(
    point_instance: np.ndarray, observations: list[FrameObservation], views: _Views
) -> np.ndarray:
    """Bounding boxes of each view's projected points at the processing resolution.

    Returns
    -------
    (R, 4) int64
        ``(col_min, row_min, col_max, row_max)`` of the pixels (inclusive); rows whose
        view had no point keep (big, big, -1, -1).
    """
    r = views.inst.size
    lo = np.full((r, 2), np.iinfo(np.int64).max, dtype=np.int64)
    hi = np.full((r, 2), -1, dtype=np.int64)
    n_inst = int(point_instance.max(initial=0))
    by_pos: dict[int, list[int]] = {}
    for row, p in enumerate(views.pos.tolist()):
        by_pos.setdefault(p, []).append(row)
    lookup = np.full(n_inst + 1, -1, dtype=np.int64)
    for o in observations:
        rows = by_pos.get(o.frame)
        if rows is None:
            continue
        rows_a = np.asarray(rows, dtype=np.int64)
        lookup[views.inst[rows_a] + 1] = rows_a
        sel = lookup[point_instance[o.index]]
        m = sel >= 0
        pix = o.pixel[m].astype(np.int64)  # (row, col)
        np.minimum.at(lo, sel[m], pix)
        np.maximum.at(hi, sel[m], pix)
        lookup[views.inst[rows_a] + 1] = -1
    return np.stack([lo[:, 1], lo[:, 0], hi[:, 1], hi[:, 0]], axis=1)


def to_color_boxes(boxes: np.ndarray, proc: Intrinsics, color: Intrinsics | None) -> np.ndarray:
    """Processing pixel boxes -> continuous edges in the colour image, pixel corners.

    A processing pixel i spans [i - 0.5, i + 0.5] around its centre; both cameras share
    the optical centre, so a centre coordinate maps as ``u_c = fx_c / fx_p (u - cx_p) +
    cx_c`` (``color_to_depth_affine``). The result is in slice coordinates (pixel j of
    the colour image spans [j, j + 1)).

    Parameters
    ----------
    boxes : (R, 4) int
        Inclusive ``(col_min, row_min, col_max, row_max)``.
    proc : Intrinsics
        Processing camera.
    color : Intrinsics or None
        Full-resolution colour camera; None keeps processing coordinates.

    Returns
    -------
    (R, 4) float64
        ``(x0, y0, x1, y1)``.
    """
    b = boxes.astype(np.float64)
    edges = np.stack([b[:, 0] - 0.5, b[:, 1] - 0.5, b[:, 2] + 0.5, b[:, 3] + 0.5], axis=1)
    if color is None:
        return edges + 0.5
    ax, ay = color.fx / proc.fx, color.fy / proc.fy
    x = ax * (edges[:, [0, 2]] - proc.cx) + color.cx + 0.5
    y = ay * (edges[:, [1, 3]] - proc.cy) + color.cy + 0.5
    return np.stack([x[:, 0], y[:, 0], x[:, 1], y[:, 1]], axis=1)


def scale_boxes(
    edges: np.ndarray, lambdas: tuple[float, ...], width: int, height: int
) -> np.ndarray:
    """Grow each box by every lambda (fraction of its size, per side), round outwards, clip.

    Parameters
    ----------
    edges : (R, 4) float
        ``(x0, y0, x1, y1)`` slice coordinates.
    lambdas : tuple of L floats
    width, height : int
        Image size for clipping.

    Returns
    -------
    (R, L, 4) int32
        Integer slice bounds with at least one pixel each way.
    """
    lam = np.asarray(lambdas, dtype=np.float64)[None, :]
    w = (edges[:, 2] - edges[:, 0])[:, None]
    h = (edges[:, 3] - edges[:, 1])[:, None]
    x0 = np.floor(edges[:, [0]] - lam * w)
    x1 = np.ceil(edges[:, [2]] + lam * w)
    y0 = np.floor(edges[:, [1]] - lam * h)
    y1 = np.ceil(edges[:, [3]] + lam * h)
    x0 = np.clip(x0, 0, width - 1)
    y0 = np.clip(y0, 0, height - 1)
    x1 = np.clip(np.maximum(x1, x0 + 1), 1, width)
    y1 = np.clip(np.maximum(y1, y0 + 1), 1, height)
    return np.stack([x0, y0, x1, y1], axis=-1).astype(np.int32)


def read_color(frame: Frame, use_full_res: bool) -> tuple[np.ndarray, bool]:
    """The image crops are cut from: the full-resolution colour file when there is one.

    Returns
    -------
    image : (H, W, 3) uint8
    full_res : bool
    """
    if use_full_res and frame.color_path is not None and frame.color_intrinsics is not None:
        try:
            with open_image(frame.color_path) as im:
                return np.asarray(im.convert("RGB"), dtype=np.uint8), True
        except (OSError, UnidentifiedImageError, SyntaxError, ValueError) as err:
            raise SceneError(f"{frame.color_path}: unreadable colour image ({err})") from err
    return np.asarray(frame.color, dtype=np.uint8), False


def fuse_features(
    scene: Scene,
    result: SegmentResult,
    embedder: Embedder,
    config: FusionConfig | None = None,
) -> Fusion:
    """Aligned feature fusion (Eq. 6-7) for every instance of a segmentation.

    Parameters
    ----------
    scene : Scene
        The scene that was segmented (frames are re-read for their colour).
    result : SegmentResult
        ``point_instance`` (N,) 1..K, ``observations`` and ``frame_ids``.
    embedder : Embedder
    config : FusionConfig, optional

    Returns
    -------
    Fusion
        Row k is instance k + 1.
    """
    cfg = config or FusionConfig()
    t_start = time.perf_counter()
    n_lam = len(cfg.lambdas)
    k_inst = int(result.n_instances)
    point_instance = np.asarray(result.point_instance, dtype=np.int64)
    if k_inst == 0:
        # No instances, no views (``frame_table`` needs at least one instance).
        empty_i, empty_f = np.zeros(0, np.int64), np.zeros(0)
        views = _Views(empty_i, empty_i, empty_i, empty_f, empty_f, empty_f)
    else:
        views = select_views(point_instance, result.observations, cfg)
    pix = pixel_boxes(point_instance, result.observations, views)
    seconds = {"select": time.perf_counter() - t_start, "read": 0.0, "embed": 0.0}

    frames = np.full((k_inst, cfg.k_scale), -1, dtype=np.int64)
    boxes = np.full((k_inst, cfg.k_scale, n_lam, 4), -1, dtype=np.int32)
    weights = np.zeros((k_inst, cfg.k_scale))
    beta = np.zeros((k_inst, cfg.k_scale))
    alpha = np.zeros((k_inst, cfg.k_scale))
    dim = int(embedder.dim)
    crop_feats = np.zeros((k_inst, cfg.k_scale * n_lam, dim), dtype=np.float32)

    pending: list[np.ndarray] = []
    slots: list[tuple[int, int]] = []  # (instance, crop slot) of each pending crop

    def flush() -> None:
        if not pending:
            return
        t0 = time.perf_counter()
        emb = embedder.embed_images(pending)
        seconds["embed"] += time.perf_counter() - t0
        idx = np.asarray(slots, dtype=np.int64)
        crop_feats[idx[:, 0], idx[:, 1]] = emb
        pending.clear()
        slots.clear()

    full_res_used: set[bool] = set()
    frames_read = 0
    ok_rows = pix[:, 2] >= 0
    order = np.argsort(views.pos, kind="stable")
    order = order[ok_rows[order]]
    bounds = np.flatnonzero(np.r_[True, views.pos[order][1:] != views.pos[order][:-1]])
    bounds = bounds[: order.size]  # no usable view at all: no group (r_ adds a start)
    for g, start in enumerate(bounds.tolist()):
        stop = int(bounds[g + 1]) if g + 1 < bounds.size else order.size
        rows = order[start:stop]
        fid = result.frame_ids[int(views.pos[rows[0]])]
        t0 = time.perf_counter()
        frame = scene.load_frame(fid)
        image, full = read_color(frame, cfg.use_full_res)
        seconds["read"] += time.perf_counter() - t0
        frames_read += 1
        full_res_used.add(full)
        edges = to_color_boxes(
            pix[rows], frame.intrinsics, frame.color_intrinsics if full else None
        )
        size_ok = np.minimum(edges[:, 2] - edges[:, 0], edges[:, 3] - edges[:, 1])
        size_ok = size_ok >= (cfg.min_box_pixels if full else 1)
        scaled = scale_boxes(edges, cfg.lambdas, image.shape[1], image.shape[0])
        for j, row in enumerate(rows.tolist()):
            if not size_ok[j]:
                continue
            k, r = int(views.inst[row]), int(views.rank[row])
            frames[k, r] = fid
            boxes[k, r] = scaled[j]
            weights[k, r] = views.weight[row]
            beta[k, r] = views.beta[row]
            alpha[k, r] = views.alpha[row]
            for s, (x0, y0, x1, y1) in enumerate(scaled[j].tolist()):
                # Copies: the frame's image is released when the next frame is read.
                pending.append(np.ascontiguousarray(image[y0:y1, x0:x1]))
                slots.append((k, r * n_lam + s))
        if len(pending) >= cfg.batch_size:
            flush()
    flush()

    used = frames >= 0
    n_crops = used.sum(axis=1) * n_lam
    if cfg.weighted:
        w = np.repeat(weights * used, n_lam, axis=1)[:, :, None]
    else:
        w = np.repeat(used.astype(np.float64), n_lam, axis=1)[:, :, None]
    features = l2_normalise((crop_feats * w.astype(np.float32)).sum(axis=1))
    seconds["total"] = time.perf_counter() - t_start
    return Fusion(
        features=features,
        frames=frames,
        boxes=boxes,
        weights=weights,
        beta=beta,
        alpha=alpha,
        crop_features=crop_feats,
        n_crops=n_crops.astype(np.int64),
        full_res=full_res_used != {False},
        embedder=str(embedder.name),
        seconds=seconds,
        counts={
            "crops": int(n_crops.sum()),
            "frames_read": frames_read,
            "instances_without_view": int((~used.any(axis=1)).sum()),
        },
    )


def instance_crops(
    scene: Scene, fusion: Fusion, k: int, use_full_res: bool = True
) -> list[np.ndarray]:
    """The crops that made instance row ``k``'s feature (for ``re0 query --save-crops``).

    Returns
    -------
    list of (h, w, 3) uint8
        View-major, one per lambda.
    """
    return view_crops(scene, fusion.frames[k], fusion.boxes[k], use_full_res and fusion.full_res)


def view_crops(
    scene: Scene, frames: np.ndarray, boxes: np.ndarray, full_res: bool = True
) -> list[np.ndarray]:
    """Crops cut again from stored views (``instances.npz`` ``view_frames``/``view_boxes``).

    Parameters
    ----------
    scene : Scene
    frames : (k_scale,) int
        Scene frame ids, -1 unused.
    boxes : (k_scale, L, 4) int
        ``(x0, y0, x1, y1)`` slice bounds.
    full_res : bool
        Boxes are in full-resolution colour pixels (else processing pixels).

    Returns
    -------
    list of (h, w, 3) uint8
        View-major, one per lambda.
    """
    out: list[np.ndarray] = []
    for r, fid in enumerate(np.asarray(frames).tolist()):
        if fid < 0:
            continue
        image, _ = read_color(scene.load_frame(int(fid)), full_res)
        for x0, y0, x1, y1 in np.asarray(boxes[r]).tolist():
            out.append(np.ascontiguousarray(image[y0:y1, x0:x1]))
    return out
