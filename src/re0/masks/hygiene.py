"""Mask hygiene: split 2D masks that straddle a depth discontinuity or a room corner.

A "segment everything" model often draws one mask over an object and the surface behind
it (a chair and the floor around it, a box and the wall): in the image they touch, in
3D they are metres apart. The depth image shows the seam. Pixels at a depth jump are
cleared and each mask's pieces that only the jump held together become masks of their
own; pieces of one mask that were already apart in the image (a table seen on both
sides of a chair in front of it) keep one id, since occlusion, not the object, split
them.

A mask can also run over a crease without a depth jump: two walls meeting at a corner,
a wall and the floor. Where such a mask is made of two or more large planar pieces of
different orientation, each spanning ``corner_min_extent`` along both of its in-plane
axes (so walls, floors, a bed's top, not a cabinet's front and side or a chair's seat
and back), it is split into them (:func:`split_at_corners`); beside such a piece, a strip
of the next wall needs less (``corner_second_extent``, ``corner_second_length``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from re0.checks import check_ranges
from re0.scene.types import Intrinsics


@dataclass
class HygieneConfig:
    """Mask clean-up before the masks are lifted (re0; the paper has none)."""

    split_depth_edges: bool = True
    """Split masks at depth discontinuities (see the module docstring)."""

    depth_jump: float = 0.10
    """Metres: neighbouring pixels whose depths differ by more than this plus
    ``depth_jump_rel`` x depth are a seam. Range: > 0."""

    depth_jump_rel: float = 0.15
    """Share of the nearer depth added to ``depth_jump`` (depth noise grows with range).
    Range: >= 0."""

    min_piece_frac: float = 0.002
    """Pieces split off a mask that are smaller than this share of the frame are cleared
    rather than made masks (slivers along the seam). Range: in [0, 1]."""

    split_corners: bool = True
    """Split masks made of two or more large planes of different orientation (two walls
    at a corner, a wall and the floor), each spanning ``corner_min_extent``."""

    corner_min_frac: float = 0.05
    """Only masks covering at least this share of the frame are examined. Range: in [0, 1]."""

    crease_angle: float = 40.0
    """Degrees: pixels whose depth normal differs by more than this from the one 3 px
    to the right or below lie on a crease. Range: > 0."""

    plane_angle: float = 20.0
    """Degrees: a piece is planar when ``plane_share`` of its normals lie within this of
    its mean normal; pieces within this of each other are one plane. Range: > 0."""

    plane_share: float = 0.8
    """See ``plane_angle``. Range: in [0, 1]."""

    corner_min_piece_frac: float = 0.02
    """Planar pieces must cover at least this share of the frame. Range: in [0, 1]."""

    corner_min_extent: float = 0.8
    """Metres (5-95 % range) a planar piece must span along both in-plane axes: walls,
    floors and large table tops, not a box side, a chair back or a cabinet's side. Range: >= 0."""

    corner_second_extent: float = 0.6
    """Beside one piece that spans ``corner_min_extent``, the others need only this on
    their shorter in-plane axis... Range: >= 0."""

    corner_second_length: float = 1.2
    """...and this on their longer one (a strip of the next wall seen past a corner).
    Range: >= 0."""

    corner_stride: int = 4
    """The corner test runs on every this-many-th pixel in each direction (speed). Range: >= 1."""

    def __post_init__(self) -> None:
        check_ranges(
            self,
            {
                "depth_jump": "> 0",
                "depth_jump_rel": ">= 0",
                "min_piece_frac": "in [0, 1]",
                "corner_min_frac": "in [0, 1]",
                "crease_angle": "> 0",
                "plane_angle": "> 0",
                "plane_share": "in [0, 1]",
                "corner_min_piece_frac": "in [0, 1]",
                "corner_min_extent": ">= 0",
                "corner_second_extent": ">= 0",
                "corner_second_length": ">= 0",
                "corner_stride": ">= 1",
            },
        )


def depth_seams(depth: np.ndarray, config: HygieneConfig) -> np.ndarray:
    """(H, W) bool: pixels next to a depth jump (either side), or without depth."""
    d = np.asarray(depth, np.float32)
    valid = d > 0
    seam = np.zeros(d.shape, bool)
    for axis in (0, 1):
        a = d[:-1, :] if axis == 0 else d[:, :-1]
        b = d[1:, :] if axis == 0 else d[:, 1:]
        # |a - b| > jump + rel * min(a, b) where both have depth (min > 0), written with
        # two temporaries instead of six (the same float32 arithmetic, the same pixels).
        near = np.minimum(a, b)
        limit = near * np.float32(config.depth_jump_rel)
        limit += np.float32(config.depth_jump)
        diff = a - b
        np.abs(diff, out=diff)
        jump = diff > limit
        jump &= near > 0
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
    # Per-piece lookup tables rather than np.isin over the image (no sort per frame).
    new_id = np.zeros(n_after, np.int32)
    new_id[big] = int(lab.max()) + 1 + np.arange(big.size, dtype=np.int32)
    new_id[small] = -1
    moved = new_id[after]
    out[moved > 0] = moved[moved > 0]
    out[moved < 0] = 0
    # Seam pixels are cleared only in pieces the seam actually split: elsewhere a depth
    # edge is just an object's silhouette and its mask stays as drawn.
    split_parent = np.zeros(int(before.max()) + 1, bool)
    split_parent[parent_of[extra]] = True
    out[seam & (cut == 0) & split_parent[before]] = 0
    return out


def camera_points(depth: np.ndarray, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """(H, W, 3) float32 camera-frame points of a depth image (pinhole, OpenCV axes)."""
    z = np.asarray(depth, np.float32)
    h, w = z.shape
    u = (np.arange(w, dtype=np.float32) - cx) / fx
    v = (np.arange(h, dtype=np.float32) - cy) / fy
    return np.stack([u[None, :] * z, v[:, None] * z, z], axis=-1)


def depth_normals(
    depth: np.ndarray, fx: float, fy: float, cx: float, cy: float, step: int = 1
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera-frame points, unit normals and their validity from a depth image.

    Returns ``(points (H, W, 3), normals (H, W, 3), valid (H, W) bool)``; normals come
    from central differences ``step`` pixels apart (one orientation for every surface
    the camera sees), invalid where the pixel's own depth or one they use is missing.
    """
    z = np.asarray(depth, np.float32)
    h, w = z.shape
    pts = camera_points(z, fx, fy, cx, cy)
    dx = np.zeros_like(pts)
    dy = np.zeros_like(pts)
    dx[:, step:-step] = pts[:, 2 * step :] - pts[:, : -2 * step]
    dy[step:-step] = pts[2 * step :] - pts[: -2 * step]
    # The cross product by components (np.cross costs more than the arithmetic here).
    nrm = np.stack(
        [
            dx[..., 1] * dy[..., 2] - dx[..., 2] * dy[..., 1],
            dx[..., 2] * dy[..., 0] - dx[..., 0] * dy[..., 2],
            dx[..., 0] * dy[..., 1] - dx[..., 1] * dy[..., 0],
        ],
        axis=-1,
    )
    length = np.sqrt(np.einsum("ijk,ijk->ij", nrm, nrm))
    valid = np.zeros((h, w), bool)
    ok = z > 0
    valid[step:-step, step:-step] = (
        ok[step:-step, step:-step]  # the point itself: a hole would sit at the camera
        & ok[step:-step, 2 * step :]
        & ok[step:-step, : -2 * step]
        & ok[2 * step :, step:-step]
        & ok[: -2 * step, step:-step]
    )
    valid &= length > 0
    return pts, nrm / np.maximum(length, 1e-12)[..., None], valid


def _plane_normal(
    pts: np.ndarray, nrm: np.ndarray, cfg: HygieneConfig
) -> tuple[np.ndarray, bool] | None:
    """The mean normal of one piece (its points and normals) if it is a large plane, and
    whether it spans ``corner_min_extent`` both ways (else only the second-piece test)."""
    mean = nrm.mean(axis=0)
    mean /= max(float(np.linalg.norm(mean)), 1e-12)
    if np.mean(nrm @ mean >= np.cos(np.deg2rad(cfg.plane_angle))) < cfg.plane_share:
        return None
    # Two in-plane axes orthogonal to the normal; the span is the 5-95 % range on each.
    x, y, z = (float(v) for v in mean)
    a = np.array([0.0, z, -y] if abs(x) < 0.9 else [-z, 0.0, x])  # mean x (1,0,0) / (0,1,0)
    a /= np.linalg.norm(a)
    b = np.array([y * a[2] - z * a[1], z * a[0] - x * a[2], x * a[1] - y * a[0]])
    proj = pts @ np.stack([a, b], axis=1)
    lo, hi = np.percentile(proj, [5, 95], axis=0)
    short, long = float((hi - lo).min()), float((hi - lo).max())
    if short >= cfg.corner_min_extent:
        return mean, True
    if short >= cfg.corner_second_extent and long >= cfg.corner_second_length:
        return mean, False
    return None


def split_at_corners(
    labels: np.ndarray, depth: np.ndarray, k: Intrinsics, config: HygieneConfig
) -> np.ndarray:
    """Split masks made of large planes of different orientation (walls at a corner).

    A mask covering ``corner_min_frac`` of the frame is cut at creases of the depth
    normals; its connected pieces of ``corner_min_piece_frac`` that are planar and span
    ``corner_min_extent`` on both axes are grouped by orientation. With two or more
    groups every pixel of the mask goes to the group of the nearest such piece: the
    largest group keeps the id, the others get new ids above the current maximum.
    The test runs on every ``corner_stride``-th pixel: a corner is a line across the
    frame, and the frame's full grid costs four times as much for the same answer.
    """
    from skimage.measure import label as connected

    lab = np.asarray(labels, dtype=np.int32)  # no copy for the seam split's output
    if not config.split_corners or not (lab > 0).any():
        return lab
    st = max(1, int(config.corner_stride))
    small = lab[::st, ::st]
    n_pix = small.size
    area = np.bincount(small.ravel())
    big = np.flatnonzero(area >= config.corner_min_frac * n_pix)
    big = big[big > 0]
    if big.size == 0:
        return lab
    off = (st - 1) / 2  # coarse pixel i is the centre of fine pixels st*i .. st*i+st-1
    pts, nrm, valid = depth_normals(
        depth[::st, ::st], k.fx / st, k.fy / st, (k.cx - off) / st, (k.cy - off) / st
    )
    cos = np.cos(np.deg2rad(config.crease_angle))
    gap = max(1, round(3 / st))  # normals about 3 full-size pixels apart
    crease = ~valid
    crease[:, :-gap] |= np.einsum("ijk,ijk->ij", nrm[:, :-gap], nrm[:, gap:]) < cos
    crease[:-gap] |= np.einsum("ijk,ijk->ij", nrm[:-gap], nrm[gap:]) < cos
    examined = np.zeros(area.size, bool)
    examined[big] = True
    cut = np.where(examined[small] & ~crease, small, 0)
    comp = connected(cut, background=0, connectivity=1)
    size = np.bincount(comp.ravel())
    pieces = np.flatnonzero(size >= config.corner_min_piece_frac * n_pix)
    pieces = pieces[pieces > 0]
    if pieces.size < 2:
        return lab
    flat = comp.ravel()
    is_piece = np.zeros(size.size, bool)
    is_piece[pieces] = True
    in_piece = np.flatnonzero(is_piece[flat])
    order = in_piece[np.argsort(flat[in_piece], kind="stable")]
    starts = np.searchsorted(flat[order], pieces)
    owner = small.ravel()[order[starts]]
    p3, n3 = pts.reshape(-1, 3), nrm.reshape(-1, 3)
    same = np.cos(np.deg2rad(config.plane_angle))
    out = lab.copy()
    next_id = int(lab.max()) + 1
    # Only masks with two or more candidate pieces need the plane test.
    for m in np.flatnonzero(np.bincount(owner) >= 2):
        normals: list[np.ndarray] = []
        group_of = np.zeros(int(comp.max()) + 1, np.int32)  # piece -> group (1-based)
        anchored = False  # some piece spans corner_min_extent both ways
        for c, s0 in zip(pieces[owner == m], starts[owner == m], strict=True):
            idx = order[s0 : s0 + size[c]]
            plane = _plane_normal(p3[idx], n3[idx], config)
            if plane is None:
                continue
            mean, full = plane
            anchored |= full
            dots = [float(g @ mean) for g in normals]
            if dots and max(dots) >= same:
                group_of[c] = int(np.argmax(dots)) + 1
            else:
                normals.append(mean)
                group_of[c] = len(normals)
        if len(normals) < 2 or not anchored:
            continue
        # Each pixel of the mask joins the group of its nearest planar piece.
        rows, cols = np.nonzero(lab == m)
        r0, c0 = rows.min() // st, cols.min() // st
        seed = group_of[comp[r0 : rows.max() // st + 1, c0 : cols.max() // st + 1]]
        _, (iy, ix) = ndimage.distance_transform_edt(seed == 0, return_indices=True)
        near = seed[iy, ix][rows // st - r0, cols // st - c0]
        keep = int(np.argmax(np.bincount(near, minlength=len(normals) + 1)[1:])) + 1
        for g in range(1, len(normals) + 1):
            if g != keep:
                sel = near == g
                out[rows[sel], cols[sel]] = next_id
                next_id += 1
    return out


def clean_labels(
    labels: np.ndarray, depth: np.ndarray, k: Intrinsics, config: HygieneConfig
) -> np.ndarray:
    """Every hygiene step on one label image: depth seams, then corners."""
    return split_at_corners(split_at_depth_seams(labels, depth, config), depth, k, config)
