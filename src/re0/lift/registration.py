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
from typing import NamedTuple

import numpy as np

from re0.checks import check_ranges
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
    and 6 measured no better on scene0470_00 and synthetic seed 3). Range: >= 1."""

    iterations: int = 6
    """ICP iterations at most (each: nearest cloud point per sample, one 6 x 6 solve).
    Range: >= 0."""

    coarse_iterations: int = 3
    """The first iterations match within ``max_distance``, the rest within
    ``fine_distance`` (wide enough to catch the error, then tight against outliers). Range: >= 0."""

    max_distance: float = 0.10
    """Metres: match radius of the coarse iterations. Range: > 0."""

    fine_distance: float = 0.05
    """Metres: match radius of the later iterations. Range: > 0."""

    huber: float = 0.01
    """Metres: residuals beyond this are down-weighted (Huber), so a moved chair or a
    mesh hole does not pull the pose. Range: > 0."""

    min_matches: int = 200
    """Fewer matched samples than this: the pose is left as it is. Range: >= 0."""

    max_rotation: float = 5.0
    """Degrees: a correction larger than this (or than ``max_translation``) is taken as
    a failed alignment (a frame looking at a wall slides along it) and dropped. Range: > 0."""

    max_translation: float = 0.2
    """Metres; see ``max_rotation``. Range: > 0."""

    check_frames: int = 4
    """Before the 3D stages, ``re0 segment`` aligns this many frames (spread over the
    scan) without using the result (:func:`check_poses`, 0.1-0.2 s): ``summary.json``
    gets the median correction (``pose_offset``), and above ``warn_rotation`` or
    ``warn_translation`` the refinement is switched on for every frame, with a warning
    (scene0378_00's real poses read 0.20 degrees / 0.8 cm: left as they are). 0 = no
    check. Range: >= 0."""

    warn_rotation: float = 0.5
    """Degrees: a median correction above this says the poses are off, and switches the
    refinement on (from about this error on, poses cost AP; docs/quality.md). Range: >= 0."""

    warn_translation: float = 0.015
    """Metres; see ``warn_rotation``. Range: >= 0."""

    inlier_distance: float = 0.03
    """Metres: the pose check counts a depth sample as agreeing with the cloud when its
    nearest cloud point is this close (the inlier shares in ``summary.json``'s
    ``pose_offset``). Range: > 0."""

    min_inliers: float = 0.6
    """The pose check's test of agreement: when fewer of the check frames' depth
    samples than this share lie within ``inlier_distance`` of the cloud after the
    per-frame ICP, the frames are searched for a scan-wide offset (a large one, which
    the ICP's match radius cannot see: docs/quality.md, "Registration error"); when even
    the best offset found leaves fewer, the frames cannot be registered (a warning, the
    poses kept). Range: in [0, 1]."""

    search_yaw: float = 45.0
    """Degrees: the offset search tries rotations about the vertical (z) axis up to this
    either way, each with every translation (``search_translation``). Range: in [0, 180]."""

    search_yaw_step: float = 5.0
    """Degrees between the rotations the offset search tries. Range: > 0."""

    search_translation: float = 1.0
    """Metres: the offset search tries every translation up to this on each axis, on
    the grid of ``search_voxel`` (all at once, by an FFT cross-correlation of occupancy
    grids). Range: >= 0."""

    search_voxel: float = 0.1
    """Metres: the occupancy grids' voxel in the offset search; joint ICP of the check
    frames with a shrinking match radius (4 x, 2 x, 1 x this, then ``fine_distance``)
    takes the offset found from there. Range: > 0."""

    correction: tuple[float, ...] = ()
    """A scan-wide correction, 16 values (a 4 x 4 world-frame rigid motion, row by row),
    applied on the left of every frame's pose before its refinement (:func:`start_pose`);
    () = none. The pose check sets it (in the run's copy of the config) when it finds a
    common offset. Range: finite."""

    def __post_init__(self) -> None:
        check_ranges(
            self,
            {
                "stride": ">= 1",
                "iterations": ">= 0",
                "coarse_iterations": ">= 0",
                "max_distance": "> 0",
                "fine_distance": "> 0",
                "huber": "> 0",
                "min_matches": ">= 0",
                "max_rotation": "> 0",
                "max_translation": "> 0",
                "check_frames": ">= 0",
                "warn_rotation": ">= 0",
                "warn_translation": ">= 0",
                "inlier_distance": "> 0",
                "min_inliers": "in [0, 1]",
                "search_yaw": "in [0, 180]",
                "search_yaw_step": "> 0",
                "search_translation": ">= 0",
                "search_voxel": "> 0",
                "correction": "finite",
            },
        )


def start_pose(pose: np.ndarray, config: RegistrationConfig) -> np.ndarray:
    """The pose a frame's refinement starts from: ``pose`` with ``config.correction``
    applied on the left (``pose`` itself without one)."""
    if not config.correction:
        return pose
    out: np.ndarray = np.asarray(config.correction, np.float64).reshape(4, 4) @ pose
    return out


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
    src, src_n = depth_samples(depth, intrinsics, config.stride)
    if src.shape[0] < config.min_matches:
        return pose
    cur = np.asarray(pose, np.float64).copy()
    for it in range(config.iterations):
        radius = config.max_distance if it < config.coarse_iterations else config.fine_distance
        xi = _icp_step(cur, src, src_n, tree, cloud, radius, config.huber, config.min_matches)
        if xi is None:
            return pose
        cur = rigid_motion(xi) @ cur
        if float(np.abs(xi).max()) < 1e-4:
            # Converged: a hundredth of a degree, a tenth of a millimetre.
            break
    angle, shift = pose_change(cur, pose)
    if angle > config.max_rotation or shift > config.max_translation:
        return pose
    return cur


def depth_samples(
    depth: np.ndarray, intrinsics: Intrinsics, stride: int
) -> tuple[np.ndarray, np.ndarray]:
    """(M, 3) points and (M, 3) normals, float64, in the camera's frame, of the valid
    depth pixels every ``stride`` rows and columns (normals by central differences)."""
    s = max(1, stride)
    k = intrinsics
    pts, nrm, valid = depth_normals(depth, k.fx, k.fy, k.cx, k.cy)
    sub = (slice(s // 2, None, s), slice(s // 2, None, s))
    ok = valid[sub]
    return pts[sub][ok].astype(np.float64), nrm[sub][ok].astype(np.float64)


def _icp_step(
    cur: np.ndarray,
    src: np.ndarray,
    src_n: np.ndarray,
    tree: object,
    cloud: np.ndarray,
    radius: float,
    huber: float,
    min_matches: int,
) -> np.ndarray | None:
    """One point-to-plane ICP step: the 6-vector of the small motion that, applied on
    the left of ``cur``, brings ``src`` (with normals ``src_n``, in ``cur``'s source
    frame) onto the cloud; None with fewer than ``min_matches`` matches within
    ``radius``."""
    rot, trans = cur[:3, :3], cur[:3, 3]
    world = src @ rot.T + trans
    normal = src_n @ rot.T
    dist, idx = tree.query(world, distance_upper_bound=radius)  # type: ignore[attr-defined]
    hit = np.isfinite(dist)
    if int(hit.sum()) < min_matches:
        return None
    p, n, q = world[hit], normal[hit], cloud[idx[hit]]
    # Point-to-plane on the frame's normals, linearised about the current pose: the
    # residual n . (p - q) moves by (q x n) . w + n . t for a small motion (w, t).
    res = np.einsum("ij,ij->i", p - q, n)
    jac = np.concatenate([np.cross(q, n), n], axis=1)
    weight = 1.0 / np.maximum(1.0, np.abs(res) / huber)
    hess = (jac * weight[:, None]).T @ jac
    grad = (jac * weight[:, None]).T @ res
    # A little damping: a frame that sees one wall constrains only three of the six
    # directions, and the others must stay put rather than drift on round-off.
    damp = 1e-6 * float(np.trace(hess)) / 6.0 + 1e-12
    xi: np.ndarray = -np.linalg.solve(hess + damp * np.eye(6), grad)
    return xi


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


class PoseCheck(NamedTuple):
    """What :func:`check_poses` found."""

    degrees: float
    """Median over the check frames of the rotation, degrees, from the given pose to the
    registered one."""
    metres: float
    """The same for the camera's translation, metres."""
    frames: int
    """Frames checked."""
    inliers_before: float
    """Share of the check frames' depth samples within ``inlier_distance`` of the cloud
    with the poses as given."""
    inliers_after: float
    """The same after the registration (the per-frame ICP, or the offset found and the
    per-frame ICP from there)."""
    correction: np.ndarray | None
    """(4, 4) world-frame scan-wide correction found by the offset search (None: none
    searched or none that helps)."""
    registered: bool
    """Whether the frames agree with the cloud (``inliers_after`` at least
    ``min_inliers``)."""


def inlier_share(world: np.ndarray, tree: object, radius: float) -> float:
    """Share of the (M, 3) points within ``radius`` of the tree's points (0 for none)."""
    if world.shape[0] == 0:
        return 0.0
    dist, _ = tree.query(world, distance_upper_bound=radius)  # type: ignore[attr-defined]
    return float(np.isfinite(dist).mean())


def _voxel_counts(
    points: np.ndarray, lo: np.ndarray, shape: tuple[int, ...], voxel: float
) -> np.ndarray:
    """Points per voxel of the grid at ``lo`` of ``shape`` (points outside dropped)."""
    cell = np.floor((points - lo) / voxel).astype(np.int64)
    inside = np.all((cell >= 0) & (cell < np.asarray(shape)), axis=1)
    flat = np.ravel_multi_index(tuple(cell[inside].T), shape)
    return np.bincount(flat, minlength=int(np.prod(shape))).reshape(shape).astype(np.float32)


def search_offset(world: np.ndarray, cloud: np.ndarray, config: RegistrationConfig) -> np.ndarray:
    """(4, 4) world-frame rigid motion that best lays ``world`` (depth samples placed by
    their poses) onto ``cloud``: rotations about the vertical axis through the samples'
    centroid (``search_yaw`` either way, every ``search_yaw_step``) and, for each, every
    translation up to ``search_translation`` on the grid of ``search_voxel``, scored by
    the samples that fall into voxels the cloud occupies: one FFT cross-correlation of
    the two occupancy grids per rotation, all rotations in one batched transform."""
    from scipy import fft

    v = config.search_voxel
    reach = int(np.ceil(config.search_translation / v))
    pad = (reach + 1) * v
    lo = cloud.min(axis=0) - pad
    shape = tuple(int(n) for n in np.ceil((cloud.max(axis=0) + pad - lo) / v).astype(int) + 1)
    occupied = (_voxel_counts(cloud, lo, shape, v) > 0).astype(np.float32)
    step = max(config.search_yaw_step, 1e-3)
    half = int(np.floor(config.search_yaw / step + 1e-9))
    yaws = np.deg2rad(np.arange(-half, half + 1) * step)
    centre = world.mean(axis=0)
    c, s = np.cos(yaws), np.sin(yaws)
    rot = np.zeros((yaws.size, 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
    turned = np.einsum("yij,nj->yni", rot, world - centre) + centre
    grids = np.stack([_voxel_counts(t, lo, shape, v) for t in turned])
    axes = (1, 2, 3)
    spectrum = fft.rfftn(occupied, workers=-1)
    # score[y, s] = sum_x grids[y, x] occupied[x + s] (circular; the pad keeps the
    # shifts searched from wrapping onto the cloud).
    score = fft.irfftn(
        np.conj(fft.rfftn(grids, axes=axes, workers=-1)) * spectrum, s=shape, axes=axes, workers=-1
    )
    for ax, n in zip(axes, shape, strict=True):
        k = np.arange(n)
        far = np.minimum(k, n - k) > reach
        index = [None] * 4
        index[ax] = slice(None)  # type: ignore[call-overload]
        score = np.where(far[tuple(index)], -np.inf, score)
    y, *cell = np.unravel_index(int(np.argmax(score)), score.shape)
    shift = np.array([k if k <= n // 2 else k - n for k, n in zip(cell, shape, strict=True)]) * v
    out = np.eye(4)
    out[:3, :3] = rot[y]
    out[:3, 3] = centre + shift - rot[y] @ centre
    return out


def _joint_icp(
    world: np.ndarray,
    normals: np.ndarray,
    start: np.ndarray,
    tree: object,
    cloud: np.ndarray,
    config: RegistrationConfig,
) -> np.ndarray:
    """``start`` refined by point-to-plane ICP of all the check frames' samples at once
    (world points as their poses place them), the match radius shrinking from 4 x
    ``search_voxel`` to ``fine_distance``, up to ``iterations`` steps at each."""
    v = config.search_voxel
    cur = start
    for radius in (4 * v, 2 * v, v, config.fine_distance):
        for _ in range(config.iterations):
            xi = _icp_step(
                cur, world, normals, tree, cloud, radius, config.huber, config.min_matches
            )
            if xi is None:
                break
            cur = rigid_motion(xi) @ cur
            if float(np.abs(xi).max()) < 1e-4:
                break
    return cur


def check_poses(scene: Scene, config: RegistrationConfig) -> PoseCheck | None:
    """How far off the point cloud the scan's poses look, and whether the frames agree
    with it at all; None without frames, points or checks.

    ``config.check_frames`` frames spread over the scan are aligned by :func:`refine_pose`
    (today's check: the median correction). When fewer than ``min_inliers`` of their
    depth samples then lie within ``inlier_distance`` of the cloud, the poses may be off
    by more than the ICP's match radius sees (20 cm read as 0.9 cm): the samples of all
    check frames together are searched for a scan-wide offset (:func:`search_offset`,
    then joint ICP), and every frame refined from the offset found. The offset is kept
    (``correction``) when it leaves more samples agreeing than the ICP alone did and at
    least ``min_inliers``. The whole cloud is searched: on a fused cloud, whose surfaces
    are centimetres thick, a quarter of it doubled the spread of the corrections
    (scene0378_00: 0.30 degrees / 1.1 cm against 0.20 / 0.8)."""
    from scipy.spatial import cKDTree

    ids = scene.frame_ids
    if config.check_frames <= 0 or not ids or scene.n_points == 0:
        return None
    cloud = np.asarray(scene.points, np.float64)
    tree = cKDTree(cloud)
    picks = sorted({ids[int(round(i))] for i in np.linspace(0, len(ids) - 1, config.check_frames)})
    frames = [scene.load_frame(fid) for fid in picks]
    given = [np.asarray(f.pose, np.float64) for f in frames]
    samples = [depth_samples(f.depth, f.intrinsics, config.stride) for f in frames]

    def placed(poses: list[np.ndarray]) -> np.ndarray:
        parts = [p @ q[:3, :3].T + q[:3, 3] for (p, _), q in zip(samples, poses, strict=True)]
        return np.concatenate(parts) if parts else np.zeros((0, 3))

    def refined(starts: list[np.ndarray]) -> list[np.ndarray]:
        return [
            refine_pose(s, f.depth, f.intrinsics, tree, cloud, config)
            for s, f in zip(starts, frames, strict=True)
        ]

    r = config.inlier_distance
    before = inlier_share(placed(given), tree, r)
    poses = refined(given)
    after = inlier_share(placed(poses), tree, r)
    correction = None
    if after < config.min_inliers and before > 0:
        world = placed(given)
        normals = np.concatenate(
            [n @ q[:3, :3].T for (_, n), q in zip(samples, given, strict=True)]
        )
        found = search_offset(world, cloud, config)
        found = _joint_icp(world, normals, found, tree, cloud, config)
        moved = refined([found @ q for q in given])
        share = inlier_share(placed(moved), tree, r)
        if share > after:
            correction, poses, after = found, moved, share
    moves = np.asarray([pose_change(p, q) for p, q in zip(poses, given, strict=True)])
    deg, metres = np.median(moves, axis=0)
    return PoseCheck(
        float(deg),
        float(metres),
        len(frames),
        before,
        after,
        correction,
        after >= config.min_inliers,
    )


def offset_poses(scene: Scene, motion: np.ndarray) -> Scene:
    """``scene`` with every frame's pose moved by the same (4, 4) world-frame rigid
    motion (applied on the left): poses and cloud off by a scan-wide offset, as when a
    scan's poses and its cloud come from different alignments. Images and depth are
    left as they are; ``Scene.poses``, when listed, are moved the same way."""
    load = scene.load_frame
    m = np.asarray(motion, np.float64)

    def load_moved(fid: int) -> Frame:
        frame = load(fid)
        return dataclasses.replace(frame, pose=m @ frame.pose)

    poses = None if scene.poses is None else {f: m @ p for f, p in scene.poses.items()}
    return dataclasses.replace(scene, load_frame=load_moved, poses=poses)
