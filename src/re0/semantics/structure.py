"""Floors, walls and ceilings named from their geometry (re0; not in the paper).

An image classifier names objects; the room itself is a poor crop for it. The packaged
embedder's ImageNet classes have no floor or wall at all, so scene0378_00's floor came
out as a "folded chair" and its walls as "monitor" or "window", and ``re0 query "chair"``
could return the floor. A room's floor, walls and ceiling are, though, the easiest
things in it to recognise from 3D alone: a thin plane of room size at the bottom, the
sides or the top of the scan, with (almost) all of the scan on one side of it.

Up is the cameras' mean up direction (the -y axis of each OpenCV camera in world
coordinates): a hand-held or robot scan keeps the camera roughly upright, and pitching
it up and down averages out over a room. The test runs on the instances' moments (count,
mean, scatter from ``bincount``), so it costs a 3 x 3 eigen solve per instance plus a
side test of a point sample against each candidate plane.

An instance that passes takes the vocabulary's class of that name (``floor``, ``wall``,
``ceiling``, when the vocabulary has it) and label confidence ``StructureConfig.score``;
with the packaged embedder also the text embedding of that name as its feature, so a
text query for "floor" finds it and one for "folded chair" no longer does
(:func:`re0.semantics.stage.name_structure`). Other instances are left as the embedder
made them. The class-agnostic evaluation does not see labels; the ScanNet200 evaluation
leaves walls and floors out, so a floor no longer counts as a false "folded chair".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from re0.checks import check_ranges
from re0.lift.unions import instance_moments, uniform_extent

#: The kinds, as codes: 0 = none.
KINDS = ("", "floor", "wall", "ceiling")


@dataclass
class StructureConfig:
    """Which instances are the room's floor, walls and ceiling (by geometry)."""

    enabled: bool = True
    """Name floors, walls and ceilings from their geometry (overrides the embedder's
    label, and with the packaged embedder the feature, for those instances only).
    Needs the cameras' up direction; a scan whose cameras do not agree on one (mean up
    vector shorter than 0.5) is left alone."""

    max_tilt: float = 10.0
    """Degrees: a floor's or ceiling's normal within this of up, a wall's within this
    of horizontal. Range: in [0, 90]."""

    max_thickness: float = 0.03
    """Metres: RMS distance of the instance's points from its plane at most this (a
    floor that also holds a chair's legs is no plane). Range: >= 0."""

    min_extent: float = 1.0
    """Metres: a floor or ceiling spans at least this both ways in its plane (extent =
    ``sqrt(12 x`` the variance), the length of a uniform segment). Range: >= 0."""

    wall_height: float = 0.8
    """Metres: a wall spans at least this from bottom to top (ScanNet scans often stop
    at 1.3-1.5 m, and furniture hides the rest). Range: >= 0."""

    wall_length: float = 1.5
    """Metres: a wall spans at least this along the floor (a door is narrower). Range: >= 0."""

    wall_reach: float = 0.5
    """Metres: a wall comes down to within this of the floor level (a whiteboard or a
    window hangs higher). Range: >= 0."""

    level: float = 0.15
    """Metres: a floor's plane lies within this of the scan's low end (1st percentile
    of the points' heights), a ceiling's within this of its top (99th). Range: >= 0."""

    outside: float = 0.03
    """Share of the scan's points allowed beyond the plane (more than ``margin`` on
    its far side): the room is on one side of its floor, walls and ceiling; a cabinet
    front or a table top has scan on both sides. Range: in [0, 1]."""

    margin: float = 0.05
    """Metres: points this close to the plane count as on it. Range: >= 0."""

    sample: int = 20000
    """Points of the scan sampled for the side test (seeded, so results repeat). Range: >= 1."""

    score: float = 0.9
    """Label confidence given to an instance named this way. Range: in [0, 1]."""

    def __post_init__(self) -> None:
        check_ranges(
            self,
            {
                "max_tilt": "in [0, 90]",
                "max_thickness": ">= 0",
                "min_extent": ">= 0",
                "wall_height": ">= 0",
                "wall_length": ">= 0",
                "wall_reach": ">= 0",
                "level": ">= 0",
                "outside": "in [0, 1]",
                "margin": ">= 0",
                "sample": ">= 1",
                "score": "in [0, 1]",
            },
        )


def scene_up(ups: np.ndarray) -> np.ndarray | None:
    """Unit mean of the cameras' up vectors ``(F, 3)``; None without cameras or when
    they do not agree (mean shorter than 0.5)."""
    u = np.asarray(ups, np.float64).reshape(-1, 3)
    if u.shape[0] == 0:
        return None
    m = u.mean(axis=0)
    n = float(np.linalg.norm(m))
    return m / n if n >= 0.5 else None


def level_up(
    up: np.ndarray, normal: np.ndarray, n: np.ndarray, planar: np.ndarray, max_angle: float = 30.0
) -> np.ndarray:
    """``up`` levelled on the scan's horizontal planes: the point-weighted mean normal of
    the ``planar`` instances whose normal lies within ``max_angle`` degrees of it (the
    floor, table tops), twice; ``up`` itself when there are none. The cameras' mean up
    can lean by ten degrees or more (a scan that looks down one way more than others);
    a floor does not."""
    u = up / np.linalg.norm(up)
    for _ in range(2):
        c = normal @ u
        sel = planar & (np.abs(c) >= np.cos(np.radians(max_angle)))
        if not sel.any():
            break
        v = (normal[sel] * (np.sign(c[sel]) * n[sel])[:, None]).sum(axis=0)
        u = v / np.linalg.norm(v)
    return u


def structure_kinds(
    points: np.ndarray,
    point_instance: np.ndarray,
    k: int,
    up: np.ndarray,
    config: StructureConfig | None = None,
) -> np.ndarray:
    """Which instances are floor (1), wall (2) or ceiling (3); 0 for the others.

    Parameters
    ----------
    points : (N, 3) float
    point_instance : (N,) int
        0..k, 0 = none.
    k : int
        Number of instances.
    up : (3,) float
        Unit up direction (:func:`scene_up`).
    config : StructureConfig

    Returns
    -------
    (k,) int8
        Kind of instance row k-1 (codes of :data:`KINDS`).
    """
    cfg = config or StructureConfig()
    kinds = np.zeros(k, np.int8)
    pts = np.asarray(points, np.float64)
    if k == 0 or pts.shape[0] == 0:
        return kinds
    n, mean, scatter = instance_moments(pts, point_instance, k)
    n, mean, scatter = n[1:], mean[1:], scatter[1:]
    cov = scatter / np.maximum(n, 1.0)[:, None, None]
    lam, vec = np.linalg.eigh(cov)  # ascending: vec[:, :, 0] is the plane normal
    normal = vec[:, :, 0]
    thin = (np.sqrt(np.maximum(lam[:, 0], 0.0)) <= cfg.max_thickness) & (n >= 3)
    ext = uniform_extent
    up = level_up(np.asarray(up, np.float64), normal, n, thin & (ext(lam[:, 1]) >= 0.5))
    cos_up = np.abs(normal @ up)
    heights = pts @ up
    low, high = np.percentile(heights, [1.0, 99.0])
    mean_h = mean @ up
    # Variance along a direction d: d' C d, for d = up and d = the horizontal axis
    # of the plane (for a wall).
    var_up = np.einsum("i,kij,j->k", up, cov, up)
    horiz = np.cross(np.broadcast_to(up, normal.shape), normal)
    horiz /= np.maximum(np.linalg.norm(horiz, axis=1, keepdims=True), 1e-12)
    var_h = np.einsum("ki,kij,kj->k", horiz, cov, horiz)
    flat = cos_up >= np.cos(np.radians(cfg.max_tilt))
    upright = cos_up <= np.sin(np.radians(cfg.max_tilt))
    big_plane = (ext(lam[:, 1]) >= cfg.min_extent) & (ext(lam[:, 2]) >= cfg.min_extent)
    floor = thin & flat & big_plane & (np.abs(mean_h - low) <= cfg.level)
    ceiling = thin & flat & big_plane & (np.abs(mean_h - high) <= cfg.level)
    # A uniform vertical spread of extent e around the mean reaches mean - e / 2.
    bottom = mean_h - ext(var_up) / 2
    wall = (
        thin
        & upright
        & (ext(var_h) >= cfg.wall_length)
        & (ext(var_up) >= cfg.wall_height)
        & (bottom - low <= cfg.wall_reach)
    )
    cand = np.flatnonzero(floor | wall | ceiling)
    if cand.size == 0:
        return kinds
    rng = np.random.default_rng(0)
    probe = pts[rng.choice(pts.shape[0], size=min(cfg.sample, pts.shape[0]), replace=False)]
    # Signed distances of the probe points to each candidate's plane: the room lies on
    # one side of its floor, walls and ceiling.
    d = np.einsum("cpj,cj->cp", probe[None, :, :] - mean[cand][:, None, :], normal[cand])
    beyond = np.minimum((d > cfg.margin).mean(axis=1), (d < -cfg.margin).mean(axis=1))
    one_side = np.zeros(k, bool)
    one_side[cand] = beyond <= cfg.outside
    kinds[wall & one_side] = 2
    kinds[ceiling & one_side] = 3
    kinds[floor & one_side] = 1
    return kinds
