"""Fuse posed depth frames into a coloured point cloud, for scans that come without one.

Each frame's valid depth pixels are back-projected to world coordinates and binned
into cubic voxels (default 2 cm). Per voxel the fusion keeps running sums of position
and colour, the number of pixels and the number of *frames* that saw it; the result
is one point per voxel at the mean position with the mean colour. Voxels seen by fewer
than ``min_views`` frames (default 2) are dropped: a surface seen once is usually a
flying pixel at a depth edge or sensor noise, and real surfaces are seen by many
frames of a video.

Memory is bounded by the number of *occupied voxels*, not by the number of frames:
each frame is reduced to its own unique voxels (``np.unique`` + ``np.bincount``) and
those partial sums wait in a small buffer that is merged into the running sorted
voxel table whenever it holds ``buffer`` entries. No step ever holds the points of
more than one frame. Measured figures are in ``docs/formats.md``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from re0.checks import check_ranges
from re0.scene.types import Frame, Intrinsics

# Voxel keys pack three signed 21-bit cell indices into one int64 (63 bits), so the
# grid spans +-2**20 cells per axis: +-21 km at 2 cm, far beyond any indoor scan.
_BITS = 21
_OFFSET = 1 << (_BITS - 1)
_MASK = (1 << _BITS) - 1


@dataclass
class FuseConfig:
    """How depth frames are fused into a point cloud."""

    voxel: float = 0.02
    """Voxel edge, metres: one output point per occupied voxel (2 cm, like ScanNet's
    ``vh_clean_2`` density). Range: > 0."""

    min_views: int = 2
    """Drop voxels seen by fewer frames than this (flying pixels, noise). Capped at the
    number of frames fused, so a one-frame scan still gives a cloud. Range: >= 0."""

    stride: int = 1
    """Use every ``stride``-th depth pixel in each direction (1 = all pixels of the
    frame at the processing resolution). Range: >= 1."""

    max_depth: float = 0.0
    """Ignore depth beyond this many metres (noisier far away); 0 keeps everything. Range: >= 0."""

    buffer: int = 2_000_000
    """Per-frame voxel entries held before they are merged into the running table;
    bounds the merge temporaries (~70 bytes per entry). Range: >= 1."""

    def __post_init__(self) -> None:
        check_ranges(
            self,
            {
                "voxel": "> 0",
                "min_views": ">= 0",
                "stride": ">= 1",
                "max_depth": ">= 0",
                "buffer": ">= 1",
            },
        )
        if not self.voxel > 0:
            raise ValueError(f"voxel must be > 0, got {self.voxel}")
        if self.min_views < 1:
            raise ValueError(f"min_views must be >= 1, got {self.min_views}")
        if self.stride < 1:
            raise ValueError(f"stride must be >= 1, got {self.stride}")


def backproject(
    depth: np.ndarray, intrinsics: Intrinsics, pose: np.ndarray, stride: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """World coordinates of the valid depth pixels of one frame.

    Parameters
    ----------
    depth : (H, W) float32
        Depth in metres, 0 (or non-finite) = invalid.
    intrinsics : Intrinsics
        Pinhole model of ``depth`` (its width and height must match).
    pose : (4, 4) float64
        Camera-to-world, OpenCV axes.
    stride : int
        Use pixels ``[::stride, ::stride]``.

    Returns
    -------
    points : (M, 3) float64
        World coordinates of the M valid pixels, row-major pixel order.
    pixels : (M,) int64
        Flat index ``v * W + u`` of each point's pixel in ``depth`` (to gather colours).
    """
    h, w = depth.shape
    if (intrinsics.width, intrinsics.height) != (w, h):
        raise ValueError(f"intrinsics are {intrinsics.width}x{intrinsics.height}, depth is {w}x{h}")
    vs = np.arange(0, h, stride)
    us = np.arange(0, w, stride)
    sub = depth[::stride, ::stride]
    valid = np.isfinite(sub) & (sub > 0)
    rows, cols = np.nonzero(valid)
    z = sub[rows, cols].astype(np.float64)
    v = vs[rows]
    u = us[cols]
    x = (u - intrinsics.cx) / intrinsics.fx * z
    y = (v - intrinsics.cy) / intrinsics.fy * z
    # Row by row of the rotation rather than ``cam @ R.T``: a (M, 3) x (3, 3) BLAS call
    # is dominated by threading overhead (measured 30x slower on a busy 2-core host).
    world = np.empty((z.size, 3), dtype=np.float64)
    for i in range(3):
        world[:, i] = pose[i, 0] * x + pose[i, 1] * y + pose[i, 2] * z + pose[i, 3]
    return world, v * w + u


def voxel_keys(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """Packed int64 voxel key of each point.

    Parameters
    ----------
    points : (M, 3) float
        World coordinates.
    voxel : float
        Voxel edge, metres.

    Returns
    -------
    keys : (K,) int64
        Keys of the points inside the representable grid.
    inside : (M,) bool
        Which points those are (the rest lie over 2**20 voxels from the origin).
    """
    cell = np.floor(points / voxel)
    inside = np.all(np.abs(cell) < _OFFSET, axis=1)
    c = cell[inside].astype(np.int64) + _OFFSET
    keys = (c[:, 0] << (2 * _BITS)) | (c[:, 1] << _BITS) | c[:, 2]
    return keys, inside


class VoxelAccumulator:
    """Running per-voxel sums over frames, in memory proportional to occupied voxels.

    Attributes
    ----------
    n_frames : int
        Frames added so far.
    """

    def __init__(self, voxel: float = 0.02, buffer: int = 2_000_000) -> None:
        self.voxel = float(voxel)
        self.buffer = int(buffer)
        self.n_frames = 0
        # The table: sorted unique keys; per voxel the sums x y z r g b (float64), the
        # number of pixels and the number of frames that contributed.
        self._keys = np.zeros(0, np.int64)
        self._sums = np.zeros((0, 6), np.float64)
        self._pixels = np.zeros(0, np.int64)
        self._views = np.zeros(0, np.int64)
        self._pending: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self._pending_size = 0

    @property
    def n_voxels(self) -> int:
        """Distinct voxels seen so far (merges the buffer)."""
        self._merge()
        return int(self._keys.size)

    def add(self, points: np.ndarray, colors: np.ndarray) -> None:
        """Add the points of one frame (each voxel it touches gets one view).

        Parameters
        ----------
        points : (M, 3) float
            World coordinates.
        colors : (M, 3) uint8
            Their colours.
        """
        self.n_frames += 1
        keys, inside = voxel_keys(points, self.voxel)
        if keys.size == 0:
            return
        if not inside.all():
            points, colors = points[inside], colors[inside]
        uniq, inv, pixels = np.unique(keys, return_inverse=True, return_counts=True)
        sums = np.empty((uniq.size, 6), np.float64)
        for c in range(3):  # per channel: bincount sums float64 weights in one pass
            sums[:, c] = np.bincount(inv, points[:, c], uniq.size)
            sums[:, 3 + c] = np.bincount(inv, colors[:, c], uniq.size)
        # The frame's voxels are unique, so each entry is exactly one view.
        self._pending.append((uniq, sums, pixels.astype(np.int64), np.ones(uniq.size, np.int64)))
        self._pending_size += uniq.size
        if self._pending_size >= self.buffer:
            self._merge()

    def _merge(self) -> None:
        if not self._pending:
            return
        parts = [(self._keys, self._sums, self._pixels, self._views), *self._pending]
        self._pending, self._pending_size = [], 0
        keys = np.concatenate([p[0] for p in parts])
        sums = np.concatenate([p[1] for p in parts])
        pixels = np.concatenate([p[2] for p in parts])
        views = np.concatenate([p[3] for p in parts])
        del parts
        uniq, inv = np.unique(keys, return_inverse=True)
        del keys
        n = uniq.size
        self._keys = uniq
        self._sums = np.empty((n, 6), np.float64)
        for c in range(6):
            self._sums[:, c] = np.bincount(inv, sums[:, c], n)
        del sums
        self._pixels = np.bincount(inv, pixels, n).astype(np.int64)
        self._views = np.bincount(inv, views, n).astype(np.int64)

    def result(self, min_views: int = 2) -> tuple[np.ndarray, np.ndarray]:
        """Mean position and colour of every voxel seen by at least ``min_views`` frames.

        Returns
        -------
        points : (N, 3) float32
            Voxel means, in voxel key order (x-major grid order).
        colors : (N, 3) uint8
            Mean colours, rounded.
        """
        self._merge()
        keep = self._views >= min_views
        sums = self._sums[keep]
        mean = sums / self._pixels[keep, None]
        points = mean[:, :3].astype(np.float32)
        colors = np.clip(np.rint(mean[:, 3:]), 0, 255).astype(np.uint8)
        return points, colors


def fuse_point_cloud(
    frames: Iterable[Frame], config: FuseConfig | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Fuse depth frames into a voxel-downsampled, coloured point cloud.

    Frames are consumed one at a time (pass ``scene.frames()``); only the running voxel
    table is kept between them.

    Parameters
    ----------
    frames : iterable of Frame
        Posed frames: ``depth`` (H, W) float32 metres with 0 = invalid, ``color``
        (H, W, 3) uint8 on the same pixel grid, ``pose`` camera-to-world, ``intrinsics``
        of that grid.
    config : FuseConfig, optional
        Voxel size, minimum views, pixel stride, depth cut.

    Returns
    -------
    points : (N, 3) float32
        One point per kept voxel: the mean of the pixels that fell in it.
    colors : (N, 3) uint8
        The mean colour of those pixels.
    """
    cfg = config or FuseConfig()
    acc = VoxelAccumulator(cfg.voxel, cfg.buffer)
    for frame in frames:
        depth = frame.depth
        if cfg.max_depth > 0:
            depth = np.where(depth > cfg.max_depth, np.float32(0), depth)
        pts, pix = backproject(depth, frame.intrinsics, frame.pose, cfg.stride)
        acc.add(pts, frame.color.reshape(-1, 3)[pix])
    return acc.result(min(cfg.min_views, max(acc.n_frames, 1)))
