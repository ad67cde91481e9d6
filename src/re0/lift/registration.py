"""Pose refinement: align each frame's depth to the point cloud before it is lifted.

re0 lifts a frame's masks by projecting the cloud with the frame's pose. A real scan's
poses are estimates (ScanNet's come from BundleFusion, a phone's from its AR tracker): a
degree of rotation moves a point 2 m away by 3.5 cm, five pixels at 240 x 320, and a
mask's border then votes for the points beside its object. The frame's own depth image
says where the camera was relative to the surfaces: a few iterations of point-to-plane
ICP of a sparse sample of its depth pixels against the cloud correct the pose: with
poses moved by a degree and a few cm (``bench_quality.py --pose-noise``), the lift gets
back to about what exact poses give (docs/quality.md, "Registration error").

The normals are the frame's (central differences on its depth), so the cloud needs
only a KD-tree, built once per scene.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from re0.masks.hygiene import depth_normals
from re0.scene.types import Frame, Intrinsics, Scene


@dataclass
class RegistrationConfig:
    """Per-frame pose refinement by ICP against the cloud (re0, opt-in; not in the paper)."""

    enabled: bool = False
    """Refine each frame's pose before projecting the cloud into it. ``re0 segment``
    switches it on by itself when the pose check finds the poses off (``check_frames``;
    ``--refine-poses`` forces it, ``--no-refine-poses`` keeps the poses). Not always on
    for its cost, 10-15 ms a frame (3D time past twice the paper pipeline's), and on
    exact poses it changes little; it pays on scans whose poses are off by a degree or a
    few cm."""

    stride: int = 8
    """Depth pixels sampled every ``stride`` rows and columns (8: 1,200 of 240 x 320; 4
    and 6 measured no better on scene0470_00 and synthetic seed 3)."""

    iterations: int = 6
    """ICP iterations at most (each: nearest cloud point per sample, one 6 x 6 solve)."""

    coarse_iterations: int = 3
    """The first iterations match within ``max_distance``, the rest within
    ``fine_distance`` (wide enough to catch the error, then tight against outliers)."""

    max_distance: float = 0.10
    """Metres: match radius of the coarse iterations."""

    fine_distance: float = 0.05
    """Metres: match radius of the later iterations."""

    huber: float = 0.01
    """Metres: residuals beyond this are down-weighted (Huber), so a moved chair or a
    mesh hole does not pull the pose."""

    min_matches: int = 200
    """Fewer matched samples than this: the pose is left as it is."""

    max_rotation: float = 5.0
    """Degrees: a correction larger than this (or than ``max_translation``) is taken as
    a failed alignment (a frame looking at a wall slides along it) and dropped."""

    max_translation: float = 0.2
    """Metres; see ``max_rotation``."""

    check_frames: int = 4
    """Before the 3D stages, ``re0 segment`` aligns this many frames (spread over the
    scan) without using the result (:func:`check_poses`, 0.1-0.2 s): ``summary.json``
    gets the median correction (``pose_offset``), and above ``warn_rotation`` or
    ``warn_translation`` the refinement is switched on for every frame, with a warning
    (scene0378_00's real poses read 0.20 degrees / 0.8 cm: left as they are). 0 = no
    check."""

    warn_rotation: float = 0.5
    """Degrees: a median correction above this says the poses are off, and switches the
    refinement on (from about this error on, poses cost AP; docs/quality.md)."""

    warn_translation: float = 0.015
    """Metres; see ``warn_rotation``."""


def rigid_motion(xi: np.ndarray) -> np.ndarray:
    """4 x 4 rigid motion of a 6-vector (rotation vector in radians, translation), by
    Rodrigues' formula."""
    w, t = xi[:3], xi[3:]
    angle = float(np.linalg.norm(w))
    rot = np.eye(3)
    if angle > 0:
        k = w / angle
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        rot = np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = t
    return out


def refine_pose(
    pose: np.ndarray,
    depth: np.ndarray,
    intrinsics: Intrinsics,
    tree: object,
    cloud: np.ndarray,
    config: RegistrationConfig,
) -> np.ndarray:
    """A frame's camera-to-world pose, refined by point-to-plane ICP against the cloud.

    Parameters
    ----------
    pose : (4, 4) float64
        The frame's pose as given.
    depth : (H, W) float32
        Metres, 0 = invalid.
    intrinsics : Intrinsics
        At the resolution of ``depth``.
    tree : scipy.spatial.cKDTree
        Over ``cloud``.
    cloud : (N, 3) float
        The scene's points.
    config : RegistrationConfig

    Returns
    -------
    (4, 4) float64
        The refined pose, or ``pose`` itself when too few samples match or the
        correction exceeds ``max_rotation`` / ``max_translation``.
    """
    s = max(1, config.stride)
    k = intrinsics
    pts, nrm, valid = depth_normals(depth, k.fx, k.fy, k.cx, k.cy)
    sub = (slice(s // 2, None, s), slice(s // 2, None, s))
    ok = valid[sub]
    src = pts[sub][ok].astype(np.float64)
    src_n = nrm[sub][ok].astype(np.float64)
    if src.shape[0] < config.min_matches:
        return pose
    cur = np.asarray(pose, np.float64).copy()
    for it in range(config.iterations):
        radius = config.max_distance if it < config.coarse_iterations else config.fine_distance
        rot, trans = cur[:3, :3], cur[:3, 3]
        world = src @ rot.T + trans
        normal = src_n @ rot.T
        dist, idx = tree.query(world, distance_upper_bound=radius)  # type: ignore[attr-defined]
        hit = np.isfinite(dist)
        if int(hit.sum()) < config.min_matches:
            return pose
        p, n, q = world[hit], normal[hit], cloud[idx[hit]]
        # Point-to-plane on the frame's normals, linearised about the current pose: the
        # residual n . (p - q) moves by (q x n) . w + n . t for a small motion (w, t).
        res = np.einsum("ij,ij->i", p - q, n)
        jac = np.concatenate([np.cross(q, n), n], axis=1)
        weight = 1.0 / np.maximum(1.0, np.abs(res) / config.huber)
        hess = (jac * weight[:, None]).T @ jac
        grad = (jac * weight[:, None]).T @ res
        # A little damping: a frame that sees one wall constrains only three of the six
        # directions, and the others must stay put rather than drift on round-off.
        damp = 1e-6 * float(np.trace(hess)) / 6.0 + 1e-12
        xi = -np.linalg.solve(hess + damp * np.eye(6), grad)
        cur = rigid_motion(xi) @ cur
        if float(np.abs(xi).max()) < 1e-4:
            # Converged: a hundredth of a degree, a tenth of a millimetre.
            break
    angle, shift = pose_change(cur, pose)
    if angle > config.max_rotation or shift > config.max_translation:
        return pose
    return cur


def pose_change(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(degrees, metres) of the rigid motion between two camera-to-world poses."""
    d = a @ np.linalg.inv(b)
    cos = np.clip((np.trace(d[:3, :3]) - 1) / 2, -1.0, 1.0)
    return float(np.degrees(np.arccos(cos))), float(np.linalg.norm(d[:3, 3]))


def perturb_poses(scene: Scene, degrees: float, metres: float, draw: int = 0) -> Scene:
    """``scene`` with every frame's pose moved by a random rigid motion in the camera's
    frame: a rotation about a random axis by an angle of standard deviation ``degrees``
    and a translation of standard deviation ``metres`` per axis, drawn from the frame id
    and ``draw`` (the same poses on every read). Images and depth are left as they are:
    the registration error of a real scan, for benchmarks and tests. ``Scene.poses``,
    when listed, are moved the same way."""
    load = scene.load_frame

    def moved(fid: int, pose: np.ndarray) -> np.ndarray:
        return pose @ random_motion(np.random.default_rng([draw, fid]), degrees, metres)

    def load_perturbed(fid: int) -> Frame:
        frame = load(fid)
        return dataclasses.replace(frame, pose=moved(fid, frame.pose))

    poses = None if scene.poses is None else {f: moved(f, p) for f, p in scene.poses.items()}
    return dataclasses.replace(scene, load_frame=load_perturbed, poses=poses)


def random_motion(rng: np.random.Generator, degrees: float, metres: float) -> np.ndarray:
    """(4, 4) rigid motion: a rotation about a random axis by an angle of standard
    deviation ``degrees`` and a translation of standard deviation ``metres`` per axis
    (draws axis, angle, translation from ``rng``, in that order)."""
    axis = rng.normal(size=3)
    angle = np.deg2rad(rng.normal() * degrees)
    return rigid_motion(
        np.concatenate([axis / np.linalg.norm(axis) * angle, rng.normal(size=3) * metres])
    )


def check_poses(scene: Scene, config: RegistrationConfig) -> tuple[float, float, int] | None:
    """How far off the point cloud the scan's poses look: median (degrees, metres) of the
    corrections :func:`refine_pose` finds on ``config.check_frames`` frames spread over
    the scan, and the number of frames; None without frames, points or checks. The whole
    cloud is searched: on a fused cloud, whose surfaces are centimetres thick, a quarter
    of it doubled the spread of the corrections (scene0378_00: 0.30 degrees / 1.1 cm
    against 0.20 / 0.8)."""
    from scipy.spatial import cKDTree

    ids = scene.frame_ids
    if config.check_frames <= 0 or not ids or scene.n_points == 0:
        return None
    cloud = np.asarray(scene.points, np.float64)
    tree = cKDTree(cloud)
    picks = sorted({ids[int(round(i))] for i in np.linspace(0, len(ids) - 1, config.check_frames)})
    moves = []
    for fid in picks:
        frame = scene.load_frame(fid)
        pose = refine_pose(frame.pose, frame.depth, frame.intrinsics, tree, cloud, config)
        moves.append(pose_change(pose, frame.pose))
    deg, metres = np.median(np.asarray(moves), axis=0)
    return float(deg), float(metres), len(moves)
