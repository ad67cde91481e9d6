"""Views rendered from a point cloud: find them, and close their pinholes before the
mask model sees them.

A scan published as a point cloud with views drawn from its points (every point a
dot, nearest first) has no surfaces between the dots: the colour is speckled with the
background colour, the depth is full of pinholes, and through the pinholes show the
dots of what lies behind (a wall's dots between a chair's). A mask model sees texture
there, not objects, and splits everything into fragments. Such a view is closed by
letting every pixel take the nearest surface within a few pixels: the dot with the
smallest depth in a small disc, for the pixels with no depth and for those whose depth
lies well behind it (the see-through dots). Real depth cameras leave holes as blobs
(shadows, glass, range), which a small closing leaves alone; a dot render's holes are
thin, which is how a scan is told to be one. When the colour was drawn at another size
than the depth (ScanNet's layout: 1296 x 968 colour, 640 x 480 depth), its own dots
cannot be told from what shows through them (the colour has no depth); each closed
depth pixel then takes the colour of the cloud point its dot was drawn from
(:func:`cloud_colour`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy import ndimage

from re0.scene.fuse import backproject
from re0.scene.types import Intrinsics

#: Bits of the pixel index in the z-buffer key (images up to 4 M pixels).
_INDEX_BITS = 22


#: Image width in pixels that the closing's radii are given at; a view of another width
#: scales them, since its dots lie as many times further apart in pixels.
REFERENCE_WIDTH = 640


def scaled_radius(radius: float, width: int) -> int:
    """``radius`` pixels of a :data:`REFERENCE_WIDTH`-wide view, in a view ``width``
    pixels wide (at least 1)."""
    return max(1, int(round(radius * width / REFERENCE_WIDTH)))


def disc(radius: int) -> np.ndarray:
    """A boolean disc footprint of ``radius`` pixels."""
    r = int(radius)
    y, x = np.mgrid[-r : r + 1, -r : r + 1]
    return np.asarray(x * x + y * y <= r * r)


def thin_hole_share(depth: np.ndarray, radius: int = 3) -> float:
    """Share of the image that is a hole a closing of ``radius`` pixels (of a
    :data:`REFERENCE_WIDTH`-wide view: scaled to the image's width) fills: near 0 for
    a depth camera's frame, a large share for one drawn from points."""
    valid = np.asarray(depth) > 0
    r = scaled_radius(radius, valid.shape[1])
    closed = ndimage.binary_closing(valid, structure=disc(r), border_value=1)
    return float((closed & ~valid).mean())


def front_source(depth: np.ndarray, radius: int, behind: float) -> np.ndarray:
    """For each pixel, the flat index of the pixel it takes colour and depth from.

    The nearest surface is the dot of smallest depth within ``radius`` pixels (a
    minimum filter over a key of depth and pixel index, so one pass also says which
    pixel it is). A pixel takes it when it has no depth, or when its own depth exceeds
    the nearest's by more than the factor ``behind`` (a dot seen through the gaps of a
    nearer surface); every other pixel keeps its own.
    """
    d = np.asarray(depth, np.float64)
    h, w = d.shape
    if h * w >= 1 << _INDEX_BITS:
        raise ValueError(f"image of {w}x{h} pixels is too large to close")
    index = np.arange(h * w, dtype=np.int64).reshape(h, w)
    # Depth in tenths of a millimetre orders the dots (ties: the lower pixel index).
    units = np.round(d * 1e4).astype(np.int64)
    # 2**62, not int64's largest: the filter's fill value (cval) goes through a float,
    # which holds 2**62 exactly but rounds int64's largest up to 2**63, which wraps to
    # the smallest (every pixel near the border then took the top-left pixel).
    none = 1 << 62
    key = np.where(d > 0, (units << _INDEX_BITS) | index, none)
    near = ndimage.minimum_filter(key, footprint=disc(radius), mode="constant", cval=none)
    found = near != none
    near_depth = np.where(found, near >> _INDEX_BITS, 0) / 1e4
    take = found & ((d <= 0) | (d > near_depth * behind))
    source = index.copy()
    source[take] = near[take] & ((1 << _INDEX_BITS) - 1)
    return source.ravel()


def close_depth(depth: np.ndarray, radius: int, behind: float) -> tuple[np.ndarray, np.ndarray]:
    """A point-rendered view's depth (h, w) with every pixel taken from its nearest
    surface, and that source (:func:`front_source`, as an (h, w) int32 array:
    :func:`close_labels` closes masks drawn on the raw view with it)."""
    h, w = depth.shape
    source = front_source(depth, radius, behind)
    return np.asarray(depth).ravel()[source].reshape(h, w), source.reshape(h, w).astype(np.int32)


def close_view(
    color: np.ndarray, depth: np.ndarray, radius: int, behind: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`close_depth`, with the colour (h, w, 3) of the same size closed alike:
    the closed colour, depth and source."""
    closed_depth, source = close_depth(depth, radius, behind)
    closed_color = np.asarray(color).reshape(source.size, -1)[source.ravel()]
    return closed_color.reshape(color.shape), closed_depth, source


def cloud_colour(
    depth: np.ndarray,
    source: np.ndarray,
    intrinsics: Intrinsics,
    pose: np.ndarray,
    nearest: Callable[[np.ndarray], np.ndarray],
    colors: np.ndarray,
) -> np.ndarray:
    """The colour of a closed view (the raw ``depth`` and :func:`close_depth`'s
    ``source``, both (h, w)) taken from the cloud it was drawn from: every pixel closed
    from a dot gets the colour of the cloud point ``nearest`` (world points (n, 3) ->
    indices (n,)) finds where that dot lies (through the depth camera ``intrinsics``
    and the camera-to-world ``pose``), 0 elsewhere. For a scan whose colour was drawn
    at another size than its depth: there the colour's own pinholes and see-through
    dots cannot be told apart, since the colour image has no depth of its own."""
    h, w = depth.shape
    # One lookup per dot; the pixels closed from it share its colour.
    world, dots = backproject(depth, intrinsics, pose)
    dot_rgb = np.zeros((h * w, 3), np.uint8)
    dot_rgb[dots] = colors[nearest(world)]
    return dot_rgb[source.ravel()].reshape(h, w, 3)


def close_labels(labels: np.ndarray, source: np.ndarray | None) -> np.ndarray:
    """A label image drawn on a raw point-rendered view, closed as its view was
    (unchanged when there is no closing or the sizes differ)."""
    if source is None or labels.shape != source.shape:
        return labels
    return labels.ravel()[source.ravel()].reshape(labels.shape)


def render_points(
    points: np.ndarray,
    values: np.ndarray,
    pose: np.ndarray,
    K: np.ndarray,
    shape: tuple[int, int],
    size: np.ndarray,
    max_radius: float = 8.0,
) -> tuple[np.ndarray, np.ndarray]:
    """A view drawn from points, as a scan published as a cloud with rendered views is
    made (for tests and benchmarks).

    Parameters
    ----------
    points : (N, 3) world coordinates
    values : (N, C) what each point draws (colour, an instance id...)
    pose : (4, 4) camera-to-world (OpenCV axes)
    K : (3, 3) intrinsics
    shape : (h, w) image size
    size : (N,) each point's disc radius in metres (drawn as 1 to ``max_radius``
        pixels: 0 draws every point as a dot)
    max_radius : pixels at most

    Returns
    -------
    depth : (h, w) metres of the nearest disc, 0 = none
    image : (h, w, C) its point's values (0 = none)
    """
    h, w = shape
    world_to_cam = np.linalg.inv(pose)
    cam = points @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
    front = cam[:, 2] > 0.05
    cam, vals, size = cam[front], values[front], np.asarray(size)[front]
    z = cam[:, 2]
    u = K[0, 0] * cam[:, 0] / z + K[0, 2]
    v = K[1, 1] * cam[:, 1] / z + K[1, 2]
    radius = np.clip(size * K[0, 0] / z, 1.0, max_radius)
    r = int(np.ceil(radius.max(initial=1.0)))
    dy, dx = (a[disc(r)].astype(np.float64) for a in np.mgrid[-r : r + 1, -r : r + 1])
    pi, oi = np.nonzero(np.hypot(dy, dx)[None, :] <= radius[:, None])  # each disc's pixels
    row = np.round(v[pi] + dy[oi]).astype(np.int64)
    col = np.round(u[pi] + dx[oi]).astype(np.int64)
    ok = (row >= 0) & (row < h) & (col >= 0) & (col < w)
    pix, pz, pv = row[ok] * w + col[ok], z[pi[ok]], vals[pi[ok]]
    order = np.lexsort((pz, pix))  # per pixel, nearest first
    pix, pz, pv = pix[order], pz[order], pv[order]
    first = np.r_[True, pix[1:] != pix[:-1]]
    depth = np.zeros(h * w)
    depth[pix[first]] = pz[first]
    image = np.zeros((h * w, *values.shape[1:]), values.dtype)
    image[pix[first]] = pv[first]
    return depth.reshape(h, w), image.reshape((h, w, *values.shape[1:]))
