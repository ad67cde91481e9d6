"""The TUM RGB-D layout.

::

    SCENE/rgb.txt, depth.txt         "timestamp filename" lines
    SCENE/groundtruth.txt            "timestamp tx ty tz qx qy qz qw" (camera-to-world)
    SCENE/rgb/*.png, depth/*.png     colour; uint16 depth, 5000 units per metre

Frames are the colour images in ``rgb.txt`` order; each takes the depth image and the
pose nearest in time (within ``SourceConfig.tolerance``). The camera is the published
calibration of the Freiburg sensor the folder name says, else ``--intrinsics``.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from re0.scene.config import ReadConfig, SourceConfig
from re0.scene.files import scan_folder
from re0.scene.listing import FrameEntry, FrameListing, shared_fov
from re0.scene.types import Intrinsics, SceneError

#: TUM RGB-D published colour-camera calibration per Freiburg sensor, for 640 x 480.
#: The depth images are registered to the colour camera, so these hold for both.
TUM_INTRINSICS: dict[int, Intrinsics] = {
    1: Intrinsics(517.3, 516.5, 318.6, 255.3, 640, 480),
    2: Intrinsics(520.9, 521.0, 325.1, 249.7, 640, 480),
    3: Intrinsics(535.4, 539.2, 320.1, 247.6, 640, 480),
}

#: TUM depth PNG units per metre.
TUM_DEPTH_SCALE = 5000.0


def _read_tum_list(path: Path, columns: int) -> list[list[str]]:
    """Non-comment lines of a TUM text file, split on whitespace, each checked for width."""
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError as err:
        raise SceneError(f"{path}: missing") from err
    except UnicodeDecodeError as err:
        raise SceneError(f"{path}: not a text file") from err
    rows = []
    for n, line in enumerate(lines, 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) < columns:
            raise SceneError(f"{path}:{n}: expected {columns} columns, found {len(parts)}")
        rows.append(parts)
    return rows


def _times(path: Path, rows: list[list[str]], cols: int) -> np.ndarray:
    try:
        return np.array([r[:cols] for r in rows], dtype=np.float64).reshape(len(rows), cols)
    except ValueError as err:
        raise SceneError(f"{path}: timestamps and values must be numbers") from err


def tum_intrinsics(root: Path) -> Intrinsics | None:
    """The published calibration for the Freiburg sensor named in the folder path
    (``rgbd_dataset_freiburg2_desk``, ``fr3_office``...), nearest folder first."""
    for part in reversed(root.resolve().parts):
        m = re.search(r"freiburg([123])|(?:^|[_-])fr([123])(?:[_-]|$)", part.lower())
        if m:
            return TUM_INTRINSICS[int(m.group(1) or m.group(2))]
    return None


def _nearest(sorted_t: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the nearest entry of ``sorted_t`` to each ``t`` and the time difference."""
    if sorted_t.size == 1:
        idx = np.zeros(t.size, np.int64)
    else:
        hi = np.clip(np.searchsorted(sorted_t, t), 1, sorted_t.size - 1)
        lo = hi - 1
        idx = np.where(np.abs(sorted_t[lo] - t) <= np.abs(sorted_t[hi] - t), lo, hi)
    return idx, np.abs(sorted_t[idx] - t)


def tum_poses(gt: np.ndarray, t: np.ndarray, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """Camera-to-world poses at times ``t`` from a TUM trajectory.

    Parameters
    ----------
    gt : (G, 8) float64
        ``timestamp tx ty tz qx qy qz qw`` rows, sorted by time.
    t : (T,) float64
        Query times.
    tolerance : float
        A pose exists when a trajectory sample lies within this many seconds; when
        samples within it lie on both sides, the pose is interpolated between them
        (linear position, spherical rotation), else the nearest sample is used.

    Returns
    -------
    poses : (T, 4, 4) float64
        Camera-to-world (NaN where none).
    ok : (T,) bool
        Which times have a pose.
    """
    ts = gt[:, 0]
    nearest, dt = _nearest(ts, t)
    ok = dt <= tolerance
    if ts.size > 1:
        hi = np.clip(np.searchsorted(ts, t), 1, ts.size - 1)
        lo = hi - 1
        # Interpolate only between samples that bracket t, both within the tolerance.
        both = (ts[lo] <= t) & (t <= ts[hi]) & (t - ts[lo] <= tolerance)
        both &= ts[hi] - t <= tolerance
    else:
        lo = hi = np.zeros(t.size, np.int64)
        both = np.zeros(t.size, bool)
    lo = np.where(both, lo, nearest)
    hi = np.where(both, hi, nearest)
    span = ts[hi] - ts[lo]
    alpha = np.where(span > 0, (t - ts[lo]) / np.where(span > 0, span, 1.0), 0.0)
    quats = gt[:, 4:8]
    norms = np.linalg.norm(quats, axis=1, keepdims=True)
    finite = np.isfinite(gt).all(axis=1) & (norms[:, 0] > 0)
    ok &= finite[lo] & finite[hi]
    poses = np.full((t.size, 4, 4), np.nan)
    if ok.any():
        q = np.where(finite[:, None], quats / np.where(norms > 0, norms, 1.0), [0, 0, 0, 1])
        r0 = Rotation.from_quat(q[lo[ok]])
        r1 = Rotation.from_quat(q[hi[ok]])
        a = alpha[ok]
        rot = r0 * Rotation.from_rotvec((r0.inv() * r1).as_rotvec() * a[:, None])
        pos = gt[lo[ok], 1:4] * (1 - a[:, None]) + gt[hi[ok], 1:4] * a[:, None]
        m = np.zeros((int(ok.sum()), 4, 4))
        m[:, :3, :3] = rot.as_matrix()
        m[:, :3, 3] = pos
        m[:, 3, 3] = 1.0
        poses[ok] = m
    return poses, ok


class TumLayout:
    """TUM RGB-D: rgb.txt, depth.txt, groundtruth.txt and their rgb/, depth/ images."""

    def detect(self, root: Path) -> bool:
        return (root / "rgb.txt").is_file() and (root / "depth.txt").is_file()

    def list_frames(self, root: Path, read: ReadConfig, source: SourceConfig) -> FrameListing:
        scan_folder(root)
        tolerance = source.tolerance
        rgb_rows = _read_tum_list(root / "rgb.txt", 2)
        depth_rows = _read_tum_list(root / "depth.txt", 2)
        gt_path = root / "groundtruth.txt"
        if not gt_path.is_file():
            raise SceneError(
                f"{gt_path}: missing (TUM poses come from the ground-truth trajectory)"
            )
        gt_rows = _read_tum_list(gt_path, 8)
        if not rgb_rows or not depth_rows or not gt_rows:
            empty = next(p for p, r in [("rgb.txt", rgb_rows), ("depth.txt", depth_rows),
                                        ("groundtruth.txt", gt_rows)] if not r)  # fmt: skip
            raise SceneError(f"{root / empty}: no entries")
        t_rgb = _times(root / "rgb.txt", rgb_rows, 1)[:, 0]
        t_depth = _times(root / "depth.txt", depth_rows, 1)[:, 0]
        gt = _times(gt_path, gt_rows, 8)
        gt = gt[np.argsort(gt[:, 0], kind="stable")]
        d_order = np.argsort(t_depth, kind="stable")
        di, ddt = _nearest(t_depth[d_order], t_rgb)
        # Poses belong to the colour camera: look them up at the colour timestamp.
        poses, has_pose = tum_poses(gt, t_rgb, tolerance)
        entries = []
        for fid, (stamp, name) in enumerate(r[:2] for r in rgb_rows):
            problem = None
            if ddt[fid] > tolerance:
                problem = f"no depth within {tolerance} s of rgb {stamp}"
            elif not has_pose[fid]:
                problem = f"no ground-truth pose within {tolerance} s of rgb {stamp}"
            depth = root / depth_rows[int(d_order[di[fid]])][1]
            entries.append(FrameEntry(fid, root / name, depth, poses[fid], problem=problem))
        k = tum_intrinsics(root)
        if k is None and source.intrinsics is None:
            raise SceneError(
                f"{root}: TUM folder name does not say freiburg1/2/3; give the camera "
                "with --intrinsics FX,FY,CX,CY"
            )
        return FrameListing(
            root=root,
            name=root.name,
            entries=entries,
            cameras=shared_fov(k) if k is not None else None,
            depth_scale=TUM_DEPTH_SCALE,
        )
