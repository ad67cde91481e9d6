"""Detach what a planar instance (floor, wall, table top) has swallowed.

With real masks a chair is often lifted together with the floor it stands on: SAM
paints the floor around a dark chair that it never masks on its own, the fill gives
the chair's unlabelled points the nearest (floor) label, and view consensus has no
frame that shows the two apart. Geometry does: a floor, a wall or a table top is a
plane, and whatever stands on it sits on the side the cameras look from. So for each
large instance that is mostly one plane, points more than ``detach_dist`` off the plane
on the cameras' side are cut off; their 3D connected pieces become instances of their
own (small ones are left unassigned). The legs of a table lie on the far side of its
top and stay; cups on it, chairs on a floor, a whiteboard's frame on a wall do not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from re0.arrays import col_mean
from re0.checks import check_ranges
from re0.lift.filter import instance_groups


@dataclass
class PlaneConfig:
    """Planar-instance cleanup (re0; the paper has none)."""

    enabled: bool = True
    """Cut off what stands out of planar instances (re0; the paper has no such step)."""

    min_points: int = 2000
    """Instances with fewer points are left alone (too small to be a structural plane).
    Range: >= 0."""

    inlier_dist: float = 0.03
    """A point within this distance (m) of the plane is an inlier. Range: > 0."""

    min_inlier_frac: float = 0.6
    """The instance counts as planar when at least this share of it is inliers. Range: in [0, 1]."""

    min_extent: float = 0.8
    """...and its inliers span at least this much (m, 5-95 % range) along both in-plane
    axes: floors, walls and table tops, not a chair back or a box side. Range: >= 0."""

    detach_dist: float = 0.06
    """Points farther than this (m) from the plane on the cameras' side are cut off. Range: > 0."""

    link_radius: float = 0.04
    """Cut-off points closer than this (m) belong to one piece. Range: > 0."""

    min_component: int = 300
    """Pieces with fewer points become unassigned instead of instances. Range: >= 0."""

    ransac_iters: int = 64
    """Plane hypotheses per instance (three random points each). Range: >= 1."""

    sample: int = 4000
    """Points an instance is subsampled to for scoring the hypotheses. Range: >= 1."""

    seed: int = 0
    """RNG seed of the hypotheses (results are deterministic). Range: >= 0."""

    def __post_init__(self) -> None:
        check_ranges(
            self,
            {
                "min_points": ">= 0",
                "inlier_dist": "> 0",
                "min_inlier_frac": "in [0, 1]",
                "min_extent": ">= 0",
                "detach_dist": "> 0",
                "link_radius": "> 0",
                "min_component": ">= 0",
                "ransac_iters": ">= 1",
                "sample": ">= 1",
                "seed": ">= 0",
            },
        )


def fit_plane(
    pts: np.ndarray, cfg: PlaneConfig, rng: np.random.Generator
) -> tuple[np.ndarray, float, np.ndarray]:
    """RANSAC plane, refined by PCA on its inliers.

    Returns
    -------
    normal : (3,) unit normal
    offset : float
        ``normal @ x == offset`` on the plane.
    inliers : (n,) bool
    """
    sub = pts[rng.choice(len(pts), min(cfg.sample, len(pts)), replace=False)].astype(np.float64)
    tri = sub[rng.integers(0, len(sub), (cfg.ransac_iters, 3))]  # (K, 3, 3)
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(nrm, axis=1)
    ok = length > 1e-9
    if not ok.any():  # every sample collinear: no plane to speak of
        return np.array([0.0, 0.0, 1.0]), 0.0, np.zeros(len(pts), dtype=bool)
    nrm = nrm[ok] / length[ok, None]
    off = np.einsum("kd,kd->k", nrm, tri[ok, 0])
    # All hypotheses scored at once on the subsample: (K, S) distances, in place (the
    # three temporaries of the plain expression cost more than the product), each
    # hypothesis a contiguous row to count along.
    dist = nrm @ sub.T
    dist -= off[:, None]
    np.abs(dist, out=dist)
    count = np.count_nonzero(dist < cfg.inlier_dist, axis=1)
    best = int(np.argmax(count))
    n, d = nrm[best], off[best]
    inl = np.abs(pts @ n - d) < cfg.inlier_dist
    if inl.sum() >= 3:
        q = pts[inl]
        c = col_mean(q)
        n = np.linalg.eigh(_scatter(q, c))[1][:, 0]
        d = float(n @ c)
        inl = np.abs(pts @ n - d) < cfg.inlier_dist
    return n, float(d), inl


def _scatter(q: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Covariance-shaped 3x3 scatter of ``q`` about ``c`` (its eigenvectors are the
    covariance's; one BLAS product instead of ``np.cov``'s centred copy)."""
    return (q.T @ q) / len(q) - np.outer(c, c)


def plane_extent(pts: np.ndarray, normal: np.ndarray) -> float:
    """Smaller of the two in-plane 5-95 % ranges of ``pts``."""
    q = pts - col_mean(pts)
    q -= np.outer(q @ normal, normal)
    axes = np.linalg.eigh(_scatter(q, np.zeros(3)))[1][:, 1:]  # the two in-plane principal axes
    proj = q @ axes
    lo, hi = np.percentile(proj, [5, 95], axis=0)
    return float(np.min(hi - lo))


def radius_components(pts: np.ndarray, radius: float) -> np.ndarray:
    """Connected components of the ``radius`` graph; (n,) component ids."""
    pairs = cKDTree(pts).query_pairs(radius, output_type="ndarray")
    n = len(pts)
    g = sparse.coo_matrix((np.ones(len(pairs), np.int8), (pairs[:, 0], pairs[:, 1])), (n, n))
    return connected_components(g, directed=False)[1]


def number_pieces(comp: np.ndarray, min_size: int, first_id: int) -> tuple[np.ndarray, int]:
    """Ids for component labels ``comp``: components of at least ``min_size`` members
    get ``first_id, first_id + 1, ...``, smaller ones 0. Returns (ids per member, count)."""
    size = np.bincount(comp)
    big = np.flatnonzero(size >= min_size)
    fresh = np.zeros(size.size, np.int32)
    fresh[big] = first_id + np.arange(big.size, dtype=np.int32)
    return fresh[comp], int(big.size)


def detach_from_planes(
    points: np.ndarray,
    labels: np.ndarray,
    cameras: np.ndarray,
    config: PlaneConfig | None = None,
) -> tuple[np.ndarray, int]:
    """Cut off what sticks out of planar instances on the cameras' side.

    Parameters
    ----------
    points : (N, 3) float
    labels : (N,) int
        Instance per point, 0 = none.
    cameras : (C, 3) float
        Camera centres of the frames (their mean decides which side of a plane is
        "in front").
    config : PlaneConfig

    Returns
    -------
    labels : (N,) int32
        Detached pieces get fresh ids above the input's maximum; pieces under
        ``min_component`` points become 0.
    detached : int
        Number of new instances.
    """
    cfg = config or PlaneConfig()
    out = labels.astype(np.int32, copy=True)
    if not cfg.enabled or cameras.size == 0 or out.max(initial=0) == 0:
        return out, 0
    eye = cameras.mean(axis=0)
    rng = np.random.default_rng(cfg.seed)
    top = int(out.max())
    next_id = top + 1  # detached pieces are numbered from here
    order, bounds = instance_groups(out, top)
    new = 0
    # A loop over instances (tens), each step vectorised over its points.
    for inst in range(1, top + 1):
        idx = order[bounds[inst - 1] : bounds[inst]]
        if idx.size < cfg.min_points:
            continue
        pts = points[idx].astype(np.float64)
        n, d, inl = fit_plane(pts, cfg, rng)
        if inl.mean() < cfg.min_inlier_frac or plane_extent(pts[inl], n) < cfg.min_extent:
            continue
        if n @ eye < d:  # face the normal towards the cameras
            n, d = -n, -d
        cut = idx[pts @ n - d > cfg.detach_dist]
        if cut.size == 0:
            continue
        comp = radius_components(points[cut], cfg.link_radius)
        out[cut], k = number_pieces(comp, cfg.min_component, next_id)
        next_id += k
        new += k
    return out, new
