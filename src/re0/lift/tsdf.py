"""Superpoints for clouds too rough for the point graph: segment a TSDF mesh of the frames.

A cloud fused from depth frames (a robot's or a phone's scan, scene0378_00) is
centimetres thick where depth noise and pose error stack the surfaces; its PCA normals
are noise, so the point graph's flatness test rejects it (2.5 % of scene0378_00's points
pass) and no superpoints are built. The frames themselves still hold the surfaces: a
truncated signed distance (TSDF, the fusion that made ScanNet's own meshes) averages the
depth of every view into one thin zero level, marching cubes turns it into a mesh, and
ScanNet's segmentation of that mesh (``re0.lift.mesh_segments``), with edges between
vertices of different colour cut (a blackboard is one plane with its wall), gives the
superpoints. Each cloud point takes the segment of its nearest mesh vertex. The settings
are ``SuperpointConfig.fused_*``.

Only the cells within ``band`` voxels of the cloud's points are integrated (the surfaces
are where the cloud is), and a cube is meshed only when all eight of its corners were
observed: an unobserved corner would otherwise put a surface behind every wall.
Measured on seven fused scans with ground truth (``docs/quality.md``, "Mesh-free scans").
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from re0.arrays import PointGrid, near_cells, point_grid
from re0.scene.types import Frame


def band_cells(grid: PointGrid, band: int) -> np.ndarray:
    """Flat indices of the cells of ``grid`` (a cloud's :func:`re0.arrays.point_grid`,
    padded by more than ``band``) within ``band`` steps (26-neighbourhood) of a cell
    holding a point."""
    return np.flatnonzero(near_cells(grid, grid.flat, band))


def integrate(
    centres: np.ndarray, frames: Iterable[Frame], truncation: float
) -> tuple[np.ndarray, np.ndarray]:
    """Truncated signed distance at ``centres`` (M, 3) from posed depth frames.

    Per frame, each centre in front of the camera and inside the image takes the depth
    ``d`` of its pixel (nearest pixel centre); with ``d > 0`` and ``d - z > -truncation``
    (not far behind the surface) it adds ``min((d - z) / truncation, 1)`` to a running
    mean. Returns ``(tsdf (M,) float32, observations (M,) float32)``; unobserved centres
    have 0 observations.
    """
    c = np.asarray(centres, np.float32)
    total = np.zeros(len(c), np.float32)
    count = np.zeros(len(c), np.float32)
    for frame in frames:
        r = frame.pose[:3, :3].astype(np.float32)
        t = frame.pose[:3, 3].astype(np.float32)
        cam = (c - t) @ r  # R^T (x - t), row vectors
        z = cam[:, 2]
        h, w = frame.depth.shape
        k = frame.intrinsics
        front = np.flatnonzero(z > 1e-3)
        zf = z[front]
        u = np.floor(cam[front, 0] / zf * np.float32(k.fx) + np.float32(k.cx + 0.5))
        v = np.floor(cam[front, 1] / zf * np.float32(k.fy) + np.float32(k.cy + 0.5))
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        idx = front[inside]
        d = frame.depth[v[inside].astype(np.int64), u[inside].astype(np.int64)]
        sdf = d - zf[inside]
        seen = (d > 0) & (sdf > -truncation)
        idx = idx[seen]
        total[idx] += np.minimum(sdf[seen] / np.float32(truncation), np.float32(1.0))
        count[idx] += 1.0
    return np.divide(total, count, out=np.zeros_like(total), where=count > 0), count


def tsdf_mesh(
    points: np.ndarray,
    frames: Iterable[Frame],
    voxel: float,
    truncation: float,
    band: int,
    max_cells: int,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Vertices (V, 3) float32 and triangles (F, 3) int64 of the TSDF's zero level around
    ``points``; None when the grid would exceed ``max_cells`` (the volume is dense for
    marching cubes: four bytes and two flags per cell)."""
    from skimage.measure import marching_cubes

    if len(points) == 0:
        return None
    # Cell (i, j, k) has its corner at origin + voxel * (i, j, k); band + 1 cells of
    # margin keep the band and the cubes around it inside the grid. The cap comes before
    # any dense grid is allocated: a building-sized scan would not fit.
    grid = point_grid(points, voxel, pad=band + 1)
    if int(np.prod(grid.dims)) > max_cells:
        return None
    cells = band_cells(grid, band)
    shape = tuple(grid.dims)
    corners = np.stack(np.unravel_index(cells, shape), axis=1)
    tsdf, count = integrate(grid.origin + voxel * corners, frames, truncation)
    volume = np.ones(shape, np.float32)  # unobserved: free space (never meshed)
    volume.ravel()[cells] = np.where(count > 0, tsdf, np.float32(1.0))
    seen = np.zeros(shape, bool)
    seen.ravel()[cells] = count > 0
    # The cube with corners i..i+1 (per axis) is meshed only when all eight corners were
    # observed; scikit-image reads a cube's mask at its far corner, i + 1.
    n0, n1, n2 = (int(n) - 1 for n in grid.dims)
    mask = np.zeros_like(seen)
    mask[1:, 1:, 1:] = np.logical_and.reduce(
        [seen[a : a + n0, b : b + n1, c : c + n2] for a, b, c in np.ndindex(2, 2, 2)]
    )
    if not (volume[mask] < 0).any():
        return None  # nothing behind a surface: no zero level to mesh
    try:
        verts, faces, _, _ = marching_cubes(volume, level=0.0, spacing=(voxel,) * 3, mask=mask)
    except RuntimeError:  # no cube where the level is crossed
        return None
    return (verts + grid.origin).astype(np.float32), faces.astype(np.int64)


def fused_segments(
    points: np.ndarray,
    frames: Iterable[Frame],
    voxel: float = 0.02,
    truncation: float = 0.06,
    band: int = 2,
    k: float = 0.005,
    max_distance: float = 0.05,
    max_cells: int = 1 << 25,
    colors: np.ndarray | None = None,
    max_color_diff: float = np.inf,
) -> np.ndarray | None:
    """Superpoint id per point (N,) int64 from the TSDF mesh of ``frames``, None when no
    mesh can be made (grid too large, no surface). Points farther than ``max_distance``
    from every vertex (what no frame saw in the band) are superpoints of their own."""
    from scipy.spatial import cKDTree

    from re0.lift.mesh_segments import mesh_segments

    mesh = tsdf_mesh(points, frames, voxel, truncation, band, max_cells)
    if mesh is None or len(mesh[1]) == 0:
        return None
    verts, faces = mesh
    vert_colors = None
    if colors is not None and np.isfinite(max_color_diff):
        # Each vertex the colour of its nearest cloud point.
        vert_colors = np.asarray(colors)[cKDTree(points).query(verts, k=1, workers=-1)[1]]
    seg = mesh_segments(verts, faces, k, colors=vert_colors, max_color_diff=max_color_diff)
    dist, nearest = cKDTree(verts).query(np.asarray(points, np.float32), k=1, workers=-1)
    out = seg[nearest]
    far = np.flatnonzero(dist > max_distance)
    out[far] = int(seg.max()) + 1 + np.arange(far.size)
    return np.unique(out, return_inverse=True)[1].astype(np.int64).ravel()
