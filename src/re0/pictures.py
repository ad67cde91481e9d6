"""Pictures of a result a person can look at: instance colours, the top-down view, and
the instances seen from the scan's own cameras (photo | instances, frame by frame).

The camera views answer the question a top-down view cannot, on a real scan without
ground truth: is the chair one instance, or its back one and its seat another? Each
panel projects the cloud into a frame with the pipeline's own depth test, so a pixel
shows the instance of the surface the camera saw there.
"""

from __future__ import annotations

import io
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from re0.checks import check_ranges
from re0.lift.filter import instance_groups
from re0.lift.merge import FrameObservation
from re0.lift.projection import ProjectionConfig, project
from re0.scene.types import Frame, Scene

#: Relative depth agreement for the sheet's gap filling: |d - d_src| < 0.04 (1 + d) m.
FILL_DEPTH_TOL = 0.04


@dataclass
class ViewsConfig:
    """The camera-view sheet (``<scene>_views.jpg``)."""

    frames: int = 6
    """Frames on the camera-view sheet ``<scene>_views.jpg`` (photo | instances, the
    instance numbers written on them), spread evenly over the frames the segmentation
    used. 0 = no sheet. Range: >= 0."""

    columns: int = 2
    """Photo | instances pairs per row of the sheet. Range: >= 1."""

    fill_px: int = 6
    """Pixels with depth but no projected point take the instance of the nearest pixel
    that has one, up to this many pixels away and where the two pixels' depths agree
    (within 4 cm + 4 %): a cloud (fused at about 1.5 cm, or a mesh's vertices) is sparser
    than the pixels of a close surface, which would otherwise read as dots. Range: >= 0."""

    mark_frac: float = 0.01
    """Instances covering at least this share of a frame get their number and name
    written on them (the numbers of ``re0 query`` and the top-down view). Range: in [0, 1]."""

    def __post_init__(self) -> None:
        check_ranges(
            self, {"frames": ">= 0", "columns": ">= 1", "fill_px": ">= 0", "mark_frac": "in [0, 1]"}
        )


def instance_colors(n: int, seed: int = 0) -> np.ndarray:
    """(n + 1, 3) uint8 distinct colours; row 0 (no instance) is grey."""
    k = np.arange(n, dtype=np.float64)
    hue = (k * 0.618033988749895 + 0.1 * seed) % 1.0
    sat = 0.55 + 0.35 * ((k * 0.37) % 1.0)
    val = 0.75 + 0.25 * ((k * 0.53) % 1.0)
    h6 = hue * 6
    i = np.floor(h6).astype(int) % 6
    f = h6 - np.floor(h6)
    p, q, t = val * (1 - sat), val * (1 - sat * f), val * (1 - sat * (1 - f))
    table = np.stack(
        [
            np.choose(i, [val, q, p, p, t, val]),
            np.choose(i, [t, val, val, q, p, p]),
            np.choose(i, [p, p, t, val, val, q]),
        ],
        axis=1,
    )
    out = np.vstack([[0.5, 0.5, 0.5], table]) if n else np.array([[0.5, 0.5, 0.5]])
    return (out * 255).round().astype(np.uint8)


def label_colors(labels: np.ndarray) -> np.ndarray:
    """(len(labels), 3) uint8: a colour per class id, the same id the same colour in
    every scene (row ``id`` of :func:`instance_colors`); id 0 (unknown) is grey."""
    labels = np.asarray(labels, np.int64)
    return instance_colors(int(labels.max(initial=0)))[np.maximum(labels, 0)]


def topdown_png(
    points: np.ndarray,
    colors: np.ndarray,
    size: int = 800,
    z_max: float | None = None,
    cell: float = 0.025,
    marks: list[tuple[float, float, str]] | None = None,
) -> bytes:
    """A top-down quick look: each pixel shows the highest point above it.

    Parameters
    ----------
    points : (N, 3) float32, z up
    colors : (N, 3) uint8
    size : int
        Longer image side in pixels, at least (cells are upscaled by an integer factor).
    z_max : float, optional
        Points above this height are left out (a ceiling would hide the room); default:
        the 95th percentile of z plus 5 cm.
    cell : float
        Metres per cell: about the point spacing of a fused scan, so surfaces come out
        solid rather than as dots.
    marks : list of (x, y, text), optional
        Texts written at these world positions (instance numbers and labels).

    Returns
    -------
    bytes
        A PNG image.
    """
    from PIL import Image

    if points.shape[0] == 0:
        img = np.full((size, size, 3), 255, np.uint8)
    else:
        z = points[:, 2]
        top = float(np.percentile(z, 95)) + 0.05 if z_max is None else z_max
        keep = z <= top
        p, c = points[keep], colors[keep]
        lo, hi = p[:, :2].min(axis=0), p[:, :2].max(axis=0)
        scale = 1.0 / cell
        w, h = (np.ceil((hi - lo) * scale).astype(int) + 1).tolist()
        col = ((p[:, 0] - lo[0]) * scale).astype(np.int64)
        row = ((hi[1] - p[:, 1]) * scale).astype(np.int64)  # north up
        pix = row * w + col
        # Sort by pixel, then height: the last entry per pixel is its highest point.
        order = np.lexsort((p[:, 2], pix))
        last = np.r_[pix[order][1:] != pix[order][:-1], True]
        img = np.full((h * w, 3), 255, np.uint8)
        img[pix[order][last]] = c[order][last]
        img = img.reshape(h, w, 3)
        rep = max(1, size // max(h, w))
        img = np.repeat(np.repeat(img, rep, axis=0), rep, axis=1)
    pic = Image.fromarray(img)
    if marks and points.shape[0]:
        from PIL import ImageDraw

        draw = ImageDraw.Draw(pic)
        for x, y, text in marks:
            u = (x - lo[0]) * scale * rep
            v = (hi[1] - y) * scale * rep
            # Dark text on a light halo: readable over any instance colour.
            draw.text((u, v), text, fill=(0, 0, 0), anchor="mm", stroke_width=2,
                      stroke_fill=(255, 255, 255))  # fmt: skip
    buf = io.BytesIO()
    pic.save(buf, format="PNG")
    return buf.getvalue()


def topdown_marks(
    points: np.ndarray, point_instance: np.ndarray, names: list[str], most: int = 40
) -> list[tuple[float, float, str]]:
    """``(x, y, "k name")`` at the median x, y of each instance, for the ``most``
    instances with the most points (walls and floor included: they are labelled too)."""
    k = len(names)
    if k == 0:
        return []
    counts = np.bincount(point_instance, minlength=k + 1)[1:]
    keep = np.sort(np.argsort(-counts, kind="stable")[:most]) + 1
    order, bounds = instance_groups(point_instance, k)
    marks = []
    for i in keep.tolist():
        idx = order[bounds[i - 1] : bounds[i]]
        if idx.size == 0:
            continue
        x, y = np.median(points[idx, :2], axis=0).tolist()
        marks.append((float(x), float(y), f"{i} {names[i - 1]}".strip()))
    return marks


def overlay(color: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Saturated label colours over a frame (row ``k`` of :func:`instance_colors` for
    label ``k``), dark boundaries between labels; label 0 in dimmed grey and negative
    labels (nothing there) darker still, so that what no label holds stands out (a pale
    colour over a pale object would read as unlabelled).

    Parameters
    ----------
    color : (H, W, 3) uint8
    labels : (H, W) int

    Returns
    -------
    (H, W, 3) uint8
    """
    lab = np.asarray(labels)
    lut = instance_colors(int(lab.max(initial=0))).astype(np.float32)
    rgb = color.astype(np.float32)
    grey = rgb.mean(axis=2, keepdims=True)
    on = lab[..., None] > 0
    tinted = rgb * 0.45 + lut[np.maximum(lab, 0)] * 0.55
    out = np.where(on, tinted, grey * 0.45 + 30.0)
    out[lab < 0] *= 0.5
    edge = np.zeros(lab.shape, bool)
    edge[:, 1:] |= lab[:, 1:] != lab[:, :-1]
    edge[1:, :] |= lab[1:, :] != lab[:-1, :]
    out[edge] = 0
    return np.clip(out, 0, 255).astype(np.uint8)


def paint_instances(
    point_instance: np.ndarray,
    index: np.ndarray,
    pixel: np.ndarray,
    depth: np.ndarray,
    fill_px: int = 6,
) -> np.ndarray:
    """The instance seen at each pixel of a frame, from the points it sees.

    Parameters
    ----------
    point_instance : (N,) int, 0 = none
    index : (V,) int
        The points the frame sees (a :class:`re0.lift.projection.Projection`'s, or a
        segmentation's own ``FrameObservation.index``).
    pixel : (V, 2) int
        Their (row, col).
    depth : (H, W) float32
        The frame's depth, 0 = none: gaps are filled only where there is depth.
    fill_px : int
        See :attr:`ViewsConfig.fill_px`.

    Returns
    -------
    (H, W) int32
        Instance id; 0 where a point without instance lies; -1 where no point does.
    """
    from scipy import ndimage

    d = np.asarray(depth, np.float32)
    img = np.full(d.shape, -1, np.int32)
    img[pixel[:, 0], pixel[:, 1]] = np.asarray(point_instance, np.int32)[index]
    hit = img >= 0
    if fill_px > 0 and hit.any() and not hit.all():
        dist, (ii, jj) = ndimage.distance_transform_edt(~hit, return_indices=True)
        # Only across the same surface: where the frame's depth at the pixel and at the
        # pixel it copies from agree, so a silhouette does not bleed onto the background.
        same = np.abs(d - d[ii, jj]) < FILL_DEPTH_TOL * (1.0 + d)
        near = (dist <= fill_px) & (d > 0) & same
        img = np.where(near, img[ii, jj], -1)
    return img


def frame_instances(
    points: np.ndarray,
    point_instance: np.ndarray,
    frame: Frame,
    projection: ProjectionConfig | None = None,
    fill_px: int = 6,
) -> np.ndarray:
    """:func:`paint_instances` of the points ``frame`` sees under the depth test
    ``projection``, for frames a segmentation did not use (its own ones carry their
    projections: ``SegmentResult.observations``)."""
    pr = project(points, frame.pose, frame.intrinsics, frame.depth, projection)
    return paint_instances(point_instance, pr.index, pr.pixel, frame.depth, fill_px)


def pick_frames(frame_ids: Sequence[int], n: int) -> list[int]:
    """``n`` of ``frame_ids`` spread evenly from the first to the last (all when fewer)."""
    ids = list(frame_ids)
    if n <= 0 or not ids:
        return []
    pos = np.unique(np.linspace(0, len(ids) - 1, min(n, len(ids))).round().astype(int))
    return [ids[i] for i in pos.tolist()]


def region_marks(
    labels: np.ndarray, names: Sequence[str], min_frac: float
) -> list[tuple[int, int, str]]:
    """``(row, col, "k name")`` for each instance covering at least ``min_frac`` of the
    image: at its pixel nearest its pixels' mean (inside the region, unlike the mean
    of an L-shaped one)."""
    lab = np.asarray(labels).ravel()
    k = len(names)
    on = (lab > 0) & (lab <= k)
    counts = np.bincount(lab[on], minlength=k + 1)
    big = np.flatnonzero(counts >= max(1.0, min_frac * lab.size))
    big = big[big > 0]
    if big.size == 0:
        return []
    w = labels.shape[1]
    order, bounds = instance_groups(np.where(on, lab, 0), k)
    marks = []
    # A loop over the few large instances of one frame, each step vectorised.
    for i in big.tolist():
        idx = order[bounds[i - 1] : bounds[i]]
        r, c = np.divmod(idx, w)
        j = int(np.argmin((r - r.mean()) ** 2 + (c - c.mean()) ** 2))
        name = names[i - 1][:16]
        marks.append((int(r[j]), int(c[j]), f"{i} {name}".strip()))
    return marks


def views_jpg(
    panels: Sequence[tuple[str, np.ndarray, np.ndarray]],
    names: Sequence[str],
    config: ViewsConfig | None = None,
    prompts: Sequence[np.ndarray | None] | None = None,
) -> bytes:
    """A sheet of ``title`` / photo | instances panels, instance numbers written on them
    (a JPEG).

    Parameters
    ----------
    panels : sequence of (title, color (H, W, 3) uint8, labels (H, W) int)
        Labels as :func:`frame_instances` gives them.
    names : sequence of str
        Name per instance (row ``k - 1`` for instance ``k``; "" = none).
    config : ViewsConfig
    prompts : sequence of (n, 2) arrays or None, optional
        Per panel, the point prompts its masks were asked with (pixels, x y), drawn as
        dots on the photo; None = none to draw.

    Returns
    -------
    bytes
        A JPEG image.
    """
    from PIL import Image, ImageDraw

    cfg = config or ViewsConfig()
    h = max(int(c.shape[0]) for _, c, _ in panels)
    w = max(int(c.shape[1]) for _, c, _ in panels)
    cols = max(1, min(cfg.columns, len(panels)))
    rows = -(-len(panels) // cols)
    gap, head = 8, 16
    sheet = Image.new("RGB", (cols * 2 * w + (cols - 1) * gap, rows * (h + head)), "white")
    draw = ImageDraw.Draw(sheet)
    for n, (title, color, labels) in enumerate(panels):
        r, c = divmod(n, cols)
        x, y = c * (2 * w + gap), r * (h + head)
        xy = prompts[n] if prompts is not None else None
        photo = color if xy is None else prompt_dots(color, xy, max(2, w // 160))
        sheet.paste(Image.fromarray(photo), (x, y + head))
        sheet.paste(Image.fromarray(overlay(color, labels)), (x + w, y + head))
        draw.text((x + 2, y + 2), title, fill="black")
        for row, col, text in region_marks(labels, names, cfg.mark_frac):
            # Dark text on a light halo: readable over any instance colour.
            draw.text((x + w + col, y + head + row), text, fill=(0, 0, 0), anchor="mm",
                      stroke_width=2, stroke_fill=(255, 255, 255))  # fmt: skip
    buf = io.BytesIO()
    # JPEG: the sheet is mostly photographs; PNG cost 0.3 s and 1.5 MB for six frames.
    sheet.save(buf, format="JPEG", quality=88)
    return buf.getvalue()


def prompt_dots(color: np.ndarray, xy: np.ndarray, radius: int) -> np.ndarray:
    """``color`` (H, W, 3) uint8 with a yellow dot ringed in black (seen on any photo) at
    each pixel ``xy`` (n, 2) (x, y); a copy."""
    out = color.copy()
    h, w = out.shape[:2]
    r = np.arange(-radius - 1, radius + 2)
    dy, dx = (a.ravel() for a in np.meshgrid(r, r, indexing="ij"))
    d2 = dy**2 + dx**2
    c = np.rint(np.asarray(xy, np.float64)).astype(np.int64)
    for near, rgb in ((d2 <= (radius + 1) ** 2, (0, 0, 0)), (d2 <= radius**2, (255, 220, 0))):
        rows = c[:, 1, None] + dy[near]
        cols = c[:, 0, None] + dx[near]
        on = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
        out[rows[on], cols[on]] = rgb
    return out


def camera_views(
    scene: Scene,
    point_instance: np.ndarray,
    frame_ids: Sequence[int],
    names: Sequence[str],
    projection: ProjectionConfig | None = None,
    config: ViewsConfig | None = None,
    observations: Sequence[FrameObservation] | None = None,
    prompts: Callable[[Frame], np.ndarray | None] | None = None,
) -> bytes | None:
    """The camera-view sheet of a segmentation (:func:`views_jpg` over
    :func:`pick_frames` of ``frame_ids``); None without frames to show.

    With ``observations`` (a segmentation's, one per frame of ``frame_ids``) each panel
    paints the points that frame voted on, through the pose it was lifted with (refined
    or not), and nothing is projected again; without, the frames are projected under
    ``projection``. ``prompts`` (a mask provider's ``frame_prompts``) gives the point
    prompts of a frame, drawn on its photo and counted in its title."""
    cfg = config or ViewsConfig()
    # Observation.frame is the frame's position in frame_ids.
    seen_by = {} if observations is None else {frame_ids[o.frame]: o for o in observations}
    panels = []
    dots: list[np.ndarray | None] = []
    for fid in pick_frames(frame_ids, cfg.frames):
        frame = scene.load_frame(fid)
        if observations is None:
            labels = frame_instances(scene.points, point_instance, frame, projection, cfg.fill_px)
        else:
            obs = seen_by[fid]
            labels = paint_instances(point_instance, obs.index, obs.pixel, frame.depth, cfg.fill_px)
        seen = np.unique(labels[labels > 0]).size
        title = f"frame {fid}: {seen} instances"
        xy = prompts(frame) if prompts is not None else None
        if xy is not None:
            title += f", {len(xy)} prompts"
        panels.append((title, frame.color, labels))
        dots.append(xy)
    return views_jpg(panels, names, cfg, dots) if panels else None
