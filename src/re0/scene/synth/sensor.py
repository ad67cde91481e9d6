"""Sensor model and fusion: blob-shaped holes in the written depth (:func:`_holes`)
and the fusion of the exact depth frames into a voxel-downsampled point cloud with
per-point instances (:func:`_fuse`), as a scanner would.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from re0.scene.synth.camera import _pixel_rays
from re0.scene.types import Intrinsics


def _holes(rng: np.random.Generator, shape: tuple[int, ...], fraction: float) -> np.ndarray:
    """(T, H, W) bool: per frame, blobs covering ``fraction`` of the pixels (smoothed
    noise at half resolution, thresholded at its per-frame quantile, upsampled)."""
    if fraction <= 0:
        return np.zeros(shape, dtype=bool)
    t, h, w = shape
    hl, wl = (h + 1) // 2, (w + 1) // 2
    sigma = max(hl, wl) / 80.0  # blobs of a few pixels at 320 x 240, scaling with the image
    noise = rng.standard_normal((t, hl, wl), dtype=np.float32)
    noise = ndimage.gaussian_filter(noise, (0.0, sigma, sigma), truncate=3.0)
    flat = noise.reshape(t, hl * wl)
    rank = min(hl * wl - 1, int(round((1.0 - fraction) * (hl * wl - 1))))
    threshold = np.partition(flat, rank, axis=1)[:, rank : rank + 1]
    low = (flat > threshold).reshape(t, hl, wl)
    return low.repeat(2, axis=1).repeat(2, axis=2)[:, :h, :w]


def _fuse(
    depths: np.ndarray,
    masks: np.ndarray,
    colors: np.ndarray,
    poses: np.ndarray,
    k: Intrinsics,
    room: np.ndarray,
    voxel: float,
    n_instances: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fuse exact depth frames into a voxel-downsampled cloud, as a scanner would.

    One pass over chunks of frames (small arrays: fresh large allocations are slow):
    a dense voxel -> index table, numbered as voxels first appear, and ``np.bincount``
    sums; no sorting of the samples.

    Parameters
    ----------
    depths : (T, H, W) float32
        Exact depth, 0 where nothing was measured.
    masks : (T, H, W) uint16
        Instance per pixel.
    colors : (T, H, W, 3) uint8
        Colour per pixel (rendered on the depth pixel grid).
    poses : (T, 4, 4) float64
        Camera-to-world.
    k : Intrinsics
        Intrinsics of the depth images.
    room : (3,) float
        Room size; all points lie in ``[0, room]``.
    voxel : float
        Voxel size, metres.
    n_instances : int
        Largest instance id.

    Returns
    -------
    points : (N, 3) float32
        Mean position of the samples in each occupied voxel (voxels in grid order).
    colors : (N, 3) uint8
        Mean colour of the samples.
    instances : (N,) int32
        The majority instance of the voxel's samples (the lowest id on ties).
    """
    t_frames = depths.shape[0]
    rx, ry = (r.reshape(1, -1) for r in _pixel_rays(k))
    rot = poses[:, :3, :3].astype(np.float32)
    trans = poses[:, :3, 3].astype(np.float32)
    # The grid is offset by an odd fraction of a voxel so that the room's planes
    # (x = 0, z = 0, ...) do not fall on voxel boundaries and split into two layers.
    offset = np.float32(0.37 * voxel + voxel)  # +1 voxel: points a hair below 0 stay in
    inv_voxel = np.float32(1.0 / voxel)
    dims = np.floor((np.asarray(room, np.float64) + offset) / voxel).astype(np.int64) + 2
    lut = np.full(int(np.prod(dims)), -1, np.int32)
    n_vox = 0
    # count, x, y, z, r, g, b
    sums: list[np.ndarray] = [np.zeros(0, np.int64)] + [np.zeros(0) for _ in range(6)]
    first: list[np.ndarray] = []  # instance of each voxel's first sample
    odd_vox: list[np.ndarray] = []  # samples whose instance differs from that
    odd_ins: list[np.ndarray] = []
    chunk = max(1, (1 << 19) // max(1, rx.shape[1]))  # ~0.5 M samples
    for f0 in range(0, t_frames, chunk):
        fs = slice(f0, min(t_frames, f0 + chunk))
        z = depths[fs].reshape(-1, rx.shape[1])
        cx, cy = rx * z, ry * z
        ok = (z > 0).reshape(-1)
        sel = np.flatnonzero(ok) if not ok.all() else None
        key = np.zeros(z.size, np.int64)
        xyz: list[np.ndarray] = []
        for i in range(3):
            w = rot[fs, i, 0, None] * cx
            w += rot[fs, i, 1, None] * cy
            w += rot[fs, i, 2, None] * z
            w += trans[fs, i, None]
            w = w.reshape(-1)
            xyz.append(w)
            g = np.floor((w + offset) * inv_voxel)
            np.clip(g, 0, dims[i] - 1, out=g)
            key *= dims[i]
            key += g.astype(np.int64)
        ins = masks[fs].reshape(-1)
        rgb = colors[fs].reshape(-1, 3)
        if sel is not None:
            key, ins, rgb = key[sel], ins[sel], rgb[sel]
            xyz = [w[sel] for w in xyz]
        inv = lut[key]
        new = inv < 0
        if new.any():
            new_keys, at = np.unique(key[new], return_index=True)
            lut[new_keys] = np.arange(n_vox, n_vox + new_keys.shape[0], dtype=np.int32)
            first.append(ins[np.flatnonzero(new)[at]])
            n_vox += new_keys.shape[0]
            inv = lut[key]
        weights = [None, *xyz, rgb[:, 0], rgb[:, 1], rgb[:, 2]]
        for j, wt in enumerate(weights):
            add = np.bincount(inv, weights=wt, minlength=n_vox)
            add[: sums[j].shape[0]] += sums[j]
            sums[j] = add
        first_ins = np.concatenate(first)
        odd = np.flatnonzero(ins != first_ins[inv])
        odd_vox.append(inv[odd])
        odd_ins.append(ins[odd])
    counts = sums[0]
    first_ins = np.concatenate(first).astype(np.int64)
    instances = first_ins.astype(np.int32)
    ov, oi = np.concatenate(odd_vox), np.concatenate(odd_ins).astype(np.int64)
    if ov.shape[0]:
        # Full votes only for the voxels whose samples disagree.
        vox, local = np.unique(ov, return_inverse=True)
        votes = np.bincount(
            local * (n_instances + 1) + oi, minlength=vox.shape[0] * (n_instances + 1)
        ).reshape(vox.shape[0], n_instances + 1)
        n_odd = votes.sum(axis=1)
        votes[np.arange(vox.shape[0]), first_ins[vox]] = counts[vox].astype(np.int64) - n_odd
        instances[vox] = votes.argmax(axis=1)
    # Grid order (x-major), independent of the order the voxels were first seen in.
    order = lut[np.flatnonzero(lut >= 0)]
    points = np.empty((n_vox, 3), np.float32)
    colours = np.empty((n_vox, 3), np.uint8)
    for i in range(3):
        points[:, i] = (sums[1 + i] / counts)[order]
        colours[:, i] = np.clip(np.rint(sums[4 + i] / counts), 0, 255)[order]
    return points, colours, instances[order]
