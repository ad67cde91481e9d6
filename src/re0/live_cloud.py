"""A point cloud that grows from depth frames as they arrive, for live runs without one.

The same fusion as the mesh-free path (:mod:`re0.scene.fuse`): each frame's valid depth
pixels are back-projected and binned into voxels (2 cm); a voxel's point is the mean
of its pixels, its colour their mean colour. What differs is that points keep their
index while the cloud grows (the running votes and observations refer to them), so
voxels are numbered in the order they are first seen; :meth:`GrowingCloud.final` gives
the offline cloud: voxels seen by ``min_views`` frames, in voxel-key order, with the
map from running indices to final ones.

Per frame the work is one ``np.unique`` of the frame's voxel keys and one
``searchsorted`` into the sorted keys seen so far; sums are added frame by frame in
frame order, the order the offline fusion adds them in, so the final means are equal
to the offline ones bit for bit.
"""

from __future__ import annotations

import numpy as np

from re0.scene.fuse import FuseConfig, backproject, voxel_keys
from re0.scene.types import Frame


class GrowingCloud:
    """Voxel means over the frames added so far, with stable point indices.

    Attributes
    ----------
    n_frames : int
        Frames added.
    """

    def __init__(self, config: FuseConfig | None = None) -> None:
        self.config = config or FuseConfig()
        self.n_frames = 0
        self._sorted = np.zeros(0, np.int64)  # voxel keys seen, ascending
        self._order = np.zeros(0, np.int64)  # running index of each sorted key
        self._keys = np.zeros(0, np.int64)  # voxel key of each running index
        self._sums = np.zeros((0, 6), np.float64)  # x y z r g b sums per running index
        self._pixels = np.zeros(0, np.int64)
        self._views = np.zeros(0, np.int64)
        self._n = 0

    @property
    def n_points(self) -> int:
        return self._n

    def add(self, frame: Frame) -> int:
        """Fuse one frame; returns how many new points it added (indices from the old
        :attr:`n_points` on)."""
        cfg = self.config
        depth = frame.depth
        if cfg.max_depth > 0:
            depth = np.where(depth > cfg.max_depth, np.float32(0), depth)
        pts, pix = backproject(depth, frame.intrinsics, frame.pose, cfg.stride)
        colors = frame.color.reshape(-1, 3)[pix]
        keys, inside = voxel_keys(pts, cfg.voxel)
        vals = np.concatenate([pts[inside], colors[inside].astype(np.float64)], axis=1)
        uniq, inv = np.unique(keys, return_inverse=True)
        k = uniq.size
        sums = np.empty((k, 6), np.float64)
        for c in range(6):
            sums[:, c] = np.bincount(inv, vals[:, c], k)
        pixels = np.bincount(inv, minlength=k).astype(np.int64)
        # Which of the frame's voxels are known, and their running indices.
        at = np.searchsorted(self._sorted, uniq)
        known = at < self._sorted.size
        known[known] = self._sorted[at[known]] == uniq[known]
        index = np.empty(k, np.int64)
        index[known] = self._order[at[known]]
        new = ~known
        n_new = int(new.sum())
        index[new] = self._n + np.arange(n_new)
        self._grow(n_new)
        self._keys[index[new]] = uniq[new]
        self._sums[index] += sums
        self._pixels[index] += pixels
        self._views[index] += 1
        # Insert the new keys into the sorted table (at[new] are their places in it).
        self._sorted = np.insert(self._sorted, at[new], uniq[new])
        self._order = np.insert(self._order, at[new], index[new])
        self._n += n_new
        self.n_frames += 1
        return n_new

    def _grow(self, extra: int) -> None:
        need = self._n + extra
        if need <= self._keys.size:
            return
        cap = max(need, 2 * self._keys.size, 1024)
        self._keys = np.resize(self._keys, cap)
        self._sums = np.concatenate([self._sums, np.zeros((cap - len(self._sums), 6))])
        self._pixels = np.concatenate([self._pixels, np.zeros(cap - self._pixels.size, np.int64)])
        self._views = np.concatenate([self._views, np.zeros(cap - self._views.size, np.int64)])

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """Mean position (float32) and colour (uint8) of every point so far, by running
        index."""
        n = self._n
        mean = self._sums[:n] / np.maximum(self._pixels[:n], 1)[:, None]
        colors = np.clip(np.rint(mean[:, 3:]), 0, 255).astype(np.uint8)
        return mean[:, :3].astype(np.float32), colors

    def final(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The offline cloud (:func:`re0.scene.fuse.fuse_point_cloud` of the same frames):
        points, colours and, for each running index, its index there (-1: dropped, seen
        by fewer than ``min_views`` frames)."""
        min_views = min(self.config.min_views, max(self.n_frames, 1))
        keep = self._views[self._order] >= min_views  # in key order
        kept = self._order[keep]
        new_index = np.full(self._n, -1, np.int64)
        new_index[kept] = np.arange(kept.size)
        pts, colors = self.points()
        return pts[kept], colors[kept], new_index
