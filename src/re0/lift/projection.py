"""Eq. 1: points -> pixels of one frame, with the depth test.

Output is sparse: the indices of the points that pass, never an N x T matrix.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from re0.checks import check_ranges
from re0.scene.types import Intrinsics


@dataclass
class ProjectionConfig:
    """Which projected points count as seen by a frame."""

    depth_tol: float = 0.10
    """Absolute depth tolerance |z - D(u, v)| in metres (paper's code: 0.1 m). Range: > 0."""

    depth_rel_tol: float = 0.0
    """Extra tolerance proportional to the measured depth (e.g. 0.02 = 2 %), for sensors
    whose noise grows with range. The test is ``|z - d| < depth_tol + depth_rel_tol * d``.
    Range: >= 0."""

    def __post_init__(self) -> None:
        check_ranges(self, {"depth_tol": "> 0", "depth_rel_tol": ">= 0"})


@dataclass
class Projection:
    """The points of a scene visible in one frame.

    Attributes
    ----------
    index : (V,) int32
        Indices into the scene's points, ascending.
    pixel : (V, 2) int16
        ``(row, col)`` of each point at the processing resolution.
    """

    index: np.ndarray
    pixel: np.ndarray


def world_to_camera(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Points (N, 3) in world coordinates -> camera coordinates with the inverse pose.

    The rigid inverse ``R^T (p - t)`` avoids a general matrix inverse.
    """
    r = pose[:3, :3].astype(np.float32)
    t = pose[:3, 3].astype(np.float32)
    return (points - t) @ r


def project(
    points: np.ndarray,
    pose: np.ndarray,
    intrinsics: Intrinsics,
    depth: np.ndarray,
    config: ProjectionConfig | None = None,
) -> Projection:
    """Project points into a frame and keep those the depth image confirms.

    Parameters
    ----------
    points : (N, 3) float32
        World coordinates.
    pose : (4, 4) float64
        Camera-to-world.
    intrinsics : Intrinsics
        At the resolution of ``depth``.
    depth : (H, W) float32
        Metres, 0 = invalid.

    Returns
    -------
    Projection
        Points with z > 0, inside the image, valid depth and ``|z - D(u, v)|`` under the
        tolerance. Pixel = nearest pixel centre (``floor(u + 0.5)``).
    """
    cfg = config or ProjectionConfig()
    h, w = depth.shape
    r = pose[:3, :3].astype(np.float32)
    t = pose[:3, 3].astype(np.float32)
    # (3, N) rows keep x, y, z contiguous; R^T (p - t) = R^T p - R^T t (rigid inverse).
    cam = r.T @ points.T
    cam -= (r.T @ t)[:, None]
    x, y, z = cam
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_z = np.float32(1.0) / z
    # Eq. 1 with (bx, by) = 0: ScanNet frames are undistorted. +0.5 then truncation =
    # nearest pixel centre for the non-negative coordinates that survive the bounds test.
    u = x * inv_z
    u *= np.float32(intrinsics.fx)
    u += np.float32(intrinsics.cx + 0.5)
    v = y * inv_z
    v *= np.float32(intrinsics.fy)
    v += np.float32(intrinsics.cy + 0.5)
    ok = (z > 1e-6) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    idx = np.flatnonzero(ok)
    ci = u[idx].astype(np.int32)
    ri = v[idx].astype(np.int32)
    d = depth[ri, ci]
    tol = np.float32(cfg.depth_tol) + np.float32(cfg.depth_rel_tol) * d
    keep = (d > 0) & (np.abs(z[idx] - d) < tol)
    idx, ri, ci = idx[keep], ri[keep], ci[keep]
    return Projection(
        index=idx.astype(np.int32),
        pixel=np.stack([ri, ci], axis=1).astype(np.int16),
    )
