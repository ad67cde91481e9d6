"""Read a scan in any supported layout: ScanNet, 7-Scenes, TUM RGB-D or a JSON manifest.

:func:`read_scene` detects the layout from the folder (or takes ``fmt``), lists the
frames, and returns a :class:`ReadScene` whose frames load lazily through
:meth:`Scene.load_frame`, in the package conventions (OpenCV camera axes, pose
camera-to-world, depth float32 metres with 0 = invalid, colour resampled into the depth
camera at the processing size). A scan without a point cloud gets one fused from its
depth frames (:mod:`re0.scene.fuse`); ``ReadScene.fused`` says so, and the caller saves
it (:func:`save_fused_cloud`). The layouts and the manifest schema are documented in
``docs/formats.md``.

All readers share the pixel code of :mod:`re0.scene.scannet` (``load_color``,
``load_depth``, ``pose_problem``): colour and depth may differ in size; when a format
gives one set of intrinsics, both images are taken to share that field of view and
the intrinsics are scaled to each image's size.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from re0.scene.config import ReadConfig, SourceConfig
from re0.scene.fuse import FuseConfig, fuse_point_cloud
from re0.scene.ply import read_mesh, write_ply
from re0.scene.scannet import (
    depth_to_metres,
    find_point_cloud,
    frame_stride,
    image_size,
    load_color,
    load_depth,
    point_cloud_or_none,
    pose_problem,
    read_matrix,
    read_scannet,
    select_keyframes,
    warn_skipped,
)
from re0.scene.types import Frame, Intrinsics, Scene, SceneError

#: Layout names accepted by ``fmt`` (and the CLI's ``--format``).
FORMATS: tuple[str, ...] = ("scannet", "7scenes", "tum", "manifest")

#: Manifest file names looked for in a scan folder, in order.
MANIFEST_NAMES: tuple[str, ...] = ("scene.json", "manifest.json")

#: Official 7-Scenes calibration (no file ships with the dataset), for 640 x 480.
SEVEN_SCENES_INTRINSICS = Intrinsics(585.0, 585.0, 320.0, 240.0, 640, 480)

#: TUM RGB-D published colour-camera calibration per Freiburg sensor, for 640 x 480.
#: The depth images are registered to the colour camera, so these hold for both.
TUM_INTRINSICS: dict[int, Intrinsics] = {
    1: Intrinsics(517.3, 516.5, 318.6, 255.3, 640, 480),
    2: Intrinsics(520.9, 521.0, 325.1, 249.7, 640, 480),
    3: Intrinsics(535.4, 539.2, 320.1, 247.6, 640, 480),
}

#: TUM depth PNG units per metre.
TUM_DEPTH_SCALE = 5000.0

#: 7-Scenes depth PNG units per metre (millimetres) and its "no depth" value.
SEVEN_SCENES_DEPTH_SCALE = 1000.0
SEVEN_SCENES_INVALID = 65535

# OpenGL camera axes (x right, y up, z backward) -> OpenCV (x right, y down, z forward):
# flip y and z, applied on the camera side of a camera-to-world pose.
_GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])

Cameras = Callable[[tuple[int, int], tuple[int, int]], tuple[Intrinsics, Intrinsics]]
"""(colour (w, h), depth (w, h)) -> (colour intrinsics, depth intrinsics) at those sizes."""


def open_scene(
    root: Path | str, read: ReadConfig, source: SourceConfig, *, cloud: bool = True
) -> ReadScene:
    """:func:`read_scene` with the settings of a :class:`SourceConfig`."""
    return read_scene(
        root,
        read,
        None if source.format == "auto" else source.format,
        source.intrinsics,
        depth_scale=source.depth_scale,
        tolerance=source.tolerance,
        fuse=source.fuse,
        cloud=cloud,
    )


@dataclass
class ReadScene(Scene):
    """A :class:`Scene` plus where it came from.

    Attributes
    ----------
    format : str
        The layout it was read as (one of :data:`FORMATS`).
    fused : bool
        True when the scan had no point cloud and ``points``/``colors`` were fused from
        its depth frames; the caller should save them (:func:`save_fused_cloud`) so the
        outputs refer to a cloud that exists on disk.
    cloud_path : Path or None
        The point-cloud file read, None when fused.
    """

    format: str = "scannet"
    fused: bool = False
    cloud_path: Path | None = None


@dataclass(frozen=True)
class _Entry:
    """One listed frame: its files, its pose, and per-frame cameras if any."""

    fid: int
    color: Path
    depth: Path
    pose: np.ndarray
    cameras: Cameras | None = None


@dataclass
class _Listing:
    """What a layout's reader found, before cameras and depth scale are settled."""

    root: Path
    name: str
    entries: list[_Entry]
    skipped: dict[int, str]
    total: int
    cameras: Cameras | None
    depth_scale: float
    invalid: float | None
    cloud: Path | None


def _shared_fov(k: Intrinsics) -> Cameras:
    """Both images share the field of view of ``k``; scale it to each image's size."""
    return lambda csize, dsize: (k.scaled(*csize), k.scaled(*dsize))


def _override(intrinsics: tuple[float, float, float, float]) -> Cameras:
    """``--intrinsics``: the colour camera at its own size, depth scaled from it."""

    def cams(csize: tuple[int, int], dsize: tuple[int, int]) -> tuple[Intrinsics, Intrinsics]:
        fx, fy, cx, cy = (float(v) for v in intrinsics)
        ck = Intrinsics(fx, fy, cx, cy, csize[0], csize[1])
        return ck, ck.scaled(*dsize)

    return cams


# --------------------------------------------------------------------------------------
# Detection


def _seven_scenes_seqs(root: Path) -> list[Path]:
    """The folders holding 7-Scenes frames: ``root`` itself, or its ``seq-XX`` folders."""
    if next(root.glob("frame-*.pose.txt"), None) is not None:
        return [root]
    seqs = [p for p in root.glob("seq-*") if p.is_dir() and p.name[4:].isdigit()]
    return sorted(seqs, key=lambda p: int(p.name[4:]))


def _manifest_file(root: Path) -> Path | None:
    if root.is_file() and root.suffix.lower() == ".json":
        return root
    for name in MANIFEST_NAMES:
        if (root / name).is_file():
            return root / name
    return None


def detect_format(root: Path | str) -> str:
    """The layout of a scan folder (one of :data:`FORMATS`).

    A manifest (``scene.json`` / ``manifest.json``, or a ``.json`` path) wins, because it
    is explicit; then TUM (``rgb.txt`` + ``depth.txt``), 7-Scenes (``frame-*.pose.txt``
    here or in ``seq-XX/``), ScanNet (a ``color/`` folder).

    Raises
    ------
    SceneError
        When nothing matches, listing what was looked for.
    """
    root = Path(root)
    if _manifest_file(root) is not None:
        return "manifest"
    if not root.is_dir():
        raise SceneError(f"{root}: not a folder")
    if (root / "rgb.txt").is_file() and (root / "depth.txt").is_file():
        return "tum"
    if _seven_scenes_seqs(root):
        return "7scenes"
    if (root / "color").is_dir():
        return "scannet"
    raise SceneError(
        f"{root}: unknown scan layout (looked for {' or '.join(MANIFEST_NAMES)}, TUM rgb.txt + "
        "depth.txt, 7-Scenes seq-XX/frame-*.pose.txt, ScanNet color/); force one with --format"
    )


# --------------------------------------------------------------------------------------
# The shared frame list -> Scene step


def _load_depth_any(
    path: Path,
    depth_size: tuple[int, int],
    size: tuple[int, int],
    scale: float,
    max_depth: float,
    invalid: float | None,
) -> np.ndarray:
    """Depth PNG (integer) or ``.npy`` (any numeric) -> (H, W) float32 metres."""
    if path.suffix.lower() != ".npy":
        return load_depth(
            path, depth_size, size, scale, max_depth, None if invalid is None else int(invalid)
        )
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise SceneError(f"{path}: corrupt or unreadable depth array ({err})") from err
    if arr.dtype.kind not in "uif":
        raise SceneError(f"{path}: depth array must be numeric, got {arr.dtype}")
    return depth_to_metres(arr, path, depth_size, size, scale, max_depth, invalid)


def _build(listing: _Listing, cfg: ReadConfig, cameras: Cameras, depth_scale: float) -> Scene:
    """Drop frames whose files or pose are unusable, warn once, and wrap the rest lazily.

    Colour and depth sizes come from the first usable frame's headers; every other
    frame is checked against them when it loads (the error names the file).
    """
    root, skipped, invalid = listing.root, listing.skipped, listing.invalid
    kept: dict[int, _Entry] = {}
    for e in listing.entries:
        if not e.color.is_file():
            skipped[e.fid] = f"missing {e.color}"
        elif not e.depth.is_file():
            skipped[e.fid] = f"missing {e.depth}"
        elif why := pose_problem(e.pose):
            skipped[e.fid] = f"frame {e.fid}: {why}"
        else:
            kept[e.fid] = e
    if not kept:
        reasons = "; ".join(list(skipped.values())[:3]) or "no frames listed"
        raise SceneError(f"{root}: no usable frames ({reasons})")
    warn_skipped(root, skipped, listing.total, stacklevel=4)
    if cfg.key_motion is not None:
        order = list(kept)
        keys = select_keyframes(np.stack([kept[f].pose for f in order]), cfg.key_motion)
        kept = {order[k]: kept[order[k]] for k in keys}
    first = next(iter(kept.values()))
    csize = image_size(first.color)
    dsize = image_size(first.depth) if first.depth.suffix.lower() != ".npy" else _npy_size(first)
    h, w = cfg.size

    def load(fid: int) -> Frame:
        e = kept[fid]
        color_k, depth_k = (e.cameras or cameras)(csize, dsize)
        proc_k = depth_k.scaled(w, h)
        depth = _load_depth_any(
            e.depth, (dsize[1], dsize[0]), (h, w), depth_scale, cfg.max_depth, invalid
        )
        return Frame(
            index=fid,
            color=load_color(e.color, color_k, proc_k),
            depth=depth,
            pose=e.pose,
            intrinsics=proc_k,
            color_path=e.color,
            color_intrinsics=color_k,
        )

    return Scene(
        name=listing.name,
        root=root,
        points=np.zeros((0, 3), np.float32),
        colors=np.zeros((0, 3), np.uint8),
        frame_ids=list(kept),
        load_frame=load,
        skipped=skipped,
        poses={fid: e.pose for fid, e in kept.items()},
    )


def _npy_size(e: _Entry) -> tuple[int, int]:
    """(width, height) of a ``.npy`` depth array from its header (no data read)."""
    try:
        arr = np.load(e.depth, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError) as err:
        raise SceneError(f"{e.depth}: corrupt or unreadable depth array ({err})") from err
    if arr.ndim != 2:
        raise SceneError(f"{e.depth}: depth must be 2-D, got shape {arr.shape}")
    return int(arr.shape[1]), int(arr.shape[0])


# --------------------------------------------------------------------------------------
# 7-Scenes


def _seven_scenes_cameras(root: Path, seqs: list[Path]) -> Cameras:
    """``camera-intrinsics.txt`` (3 x 3, or ScanNet-style 4 x 4) of the depth image, in
    the sequence folder or the scene folder, else the official calibration."""
    for folder in (seqs[0], root):
        p = folder / "camera-intrinsics.txt"
        if not p.is_file():
            continue
        n = len(p.read_text().split())
        k = read_matrix(p, (4, 4) if n == 16 else (3, 3))
        if not np.isfinite(k).all() or k[0, 0] <= 0 or k[1, 1] <= 0:
            raise SceneError(f"{p}: focal lengths must be finite and positive")
        return _depth_camera(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]))
    return _shared_fov(SEVEN_SCENES_INTRINSICS)


def _depth_camera(fx: float, fy: float, cx: float, cy: float) -> Cameras:
    """Intrinsics given for the depth image at its own size; colour shares its view."""

    def cams(csize: tuple[int, int], dsize: tuple[int, int]) -> tuple[Intrinsics, Intrinsics]:
        dk = Intrinsics(fx, fy, cx, cy, dsize[0], dsize[1])
        return dk.scaled(*csize), dk

    return cams


def _list_7scenes(root: Path, cfg: ReadConfig) -> _Listing:
    seqs = _seven_scenes_seqs(root)
    if not seqs:
        raise SceneError(f"{root}: no 7-Scenes frames (expected seq-XX/frame-XXXXXX.pose.txt)")
    # Several sequences form one frame list, in sequence order; ids keep them apart
    # (seq-03 frame 12 -> 3000012).
    listed: list[tuple[int, Path, str]] = []
    for seq in seqs:
        base = int(seq.name[4:]) * 1_000_000 if seq != root else 0
        for pose_file in seq.glob("frame-*.pose.txt"):
            num = pose_file.name[len("frame-") : -len(".pose.txt")]
            if num.isdigit():
                listed.append((base + int(num), seq, num))
    if not listed:
        raise SceneError(f"{seqs[0]}: no frame-XXXXXX.pose.txt files")
    listed.sort()
    picked = listed[:: frame_stride(len(listed), cfg, seqs[0].parent)]
    entries = []
    for fid, seq, num in picked:
        color = seq / f"frame-{num}.color.png"
        if not color.is_file() and (seq / f"frame-{num}.color.jpg").is_file():
            color = seq / f"frame-{num}.color.jpg"
        pose = read_matrix(seq / f"frame-{num}.pose.txt")
        entries.append(_Entry(fid, color, seq / f"frame-{num}.depth.png", pose))
    return _Listing(
        root=root,
        name=root.name,
        entries=entries,
        skipped={},
        total=len(picked),
        cameras=_seven_scenes_cameras(root, seqs),
        depth_scale=SEVEN_SCENES_DEPTH_SCALE,
        invalid=SEVEN_SCENES_INVALID,
        cloud=None,
    )


# --------------------------------------------------------------------------------------
# TUM RGB-D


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


def _list_tum(root: Path, cfg: ReadConfig, tolerance: float) -> _Listing:
    rgb_rows = _read_tum_list(root / "rgb.txt", 2)
    depth_rows = _read_tum_list(root / "depth.txt", 2)
    gt_path = root / "groundtruth.txt"
    if not gt_path.is_file():
        raise SceneError(f"{gt_path}: missing (TUM poses come from the ground-truth trajectory)")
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
    # Frames are the colour images in rgb.txt order, every frame_step-th.
    picked = np.arange(len(rgb_rows))[:: frame_stride(len(rgb_rows), cfg, root)]
    di, ddt = _nearest(t_depth[d_order], t_rgb[picked])
    # Poses belong to the colour camera: look them up at the colour timestamp.
    poses, has_pose = tum_poses(gt, t_rgb[picked], tolerance)
    skipped: dict[int, str] = {}
    entries = []
    for j, fid in enumerate(picked.tolist()):
        if ddt[j] > tolerance:
            skipped[fid] = f"no depth within {tolerance} s of rgb {rgb_rows[fid][0]}"
        elif not has_pose[j]:
            skipped[fid] = f"no ground-truth pose within {tolerance} s of rgb {rgb_rows[fid][0]}"
        else:
            depth_name = depth_rows[int(d_order[di[j]])][1]
            entries.append(_Entry(fid, root / rgb_rows[fid][1], root / depth_name, poses[j]))
    k = tum_intrinsics(root)
    return _Listing(
        root=root,
        name=root.name,
        entries=entries,
        skipped=skipped,
        total=len(picked),
        cameras=_shared_fov(k) if k is not None else None,
        depth_scale=TUM_DEPTH_SCALE,
        invalid=None,
        cloud=None,
    )


# --------------------------------------------------------------------------------------
# JSON manifest


def _field(obj: dict[str, Any], key: str, where: str, path: Path) -> Any:
    if key not in obj:
        raise SceneError(f"{path}: {where}missing required field {key!r}")
    return obj[key]


def _choice(obj: dict[str, Any], key: str, allowed: tuple[str, ...], path: Path) -> str:
    val = _field(obj, key, "", path)
    if val not in allowed:
        raise SceneError(f"{path}: {key!r} is {val!r}, expected one of {', '.join(allowed)}")
    return str(val)


def _manifest_intrinsics(spec: Any, where: str, path: Path) -> Intrinsics:
    """``{"fx", "fy", "cx", "cy", "width", "height"}``: pixels of an image of that size."""
    if not isinstance(spec, dict):
        raise SceneError(f"{path}: {where} must be an object with fx, fy, cx, cy, width, height")
    vals = [
        _field(spec, k, f"{where}: ", path) for k in ("fx", "fy", "cx", "cy", "width", "height")
    ]
    try:
        fx, fy, cx, cy = (float(v) for v in vals[:4])
        width, height = int(vals[4]), int(vals[5])
    except (TypeError, ValueError) as err:
        raise SceneError(f"{path}: {where}: fx, fy, cx, cy, width, height must be numbers") from err
    if not (fx > 0 and fy > 0 and width > 0 and height > 0 and np.isfinite([cx, cy]).all()):
        raise SceneError(f"{path}: {where}: fx, fy, width, height must be positive")
    return Intrinsics(fx, fy, cx, cy, width, height)


def _manifest_cameras(obj: dict[str, Any], where: str, path: Path) -> Cameras | None:
    """Colour intrinsics (``intrinsics``) and optional ``depth_intrinsics``, each scaled
    from the size they are given for to the actual image size."""
    if "intrinsics" not in obj:
        if "depth_intrinsics" in obj:
            raise SceneError(f"{path}: {where}'depth_intrinsics' given without 'intrinsics'")
        return None
    ck = _manifest_intrinsics(obj["intrinsics"], f"{where}intrinsics", path)
    dk = (
        _manifest_intrinsics(obj["depth_intrinsics"], f"{where}depth_intrinsics", path)
        if "depth_intrinsics" in obj
        else ck
    )
    return lambda csize, dsize: (ck.scaled(*csize), dk.scaled(*dsize))


def manifest_pose(matrix: np.ndarray, pose_convention: str, camera_axes: str) -> np.ndarray:
    """A manifest pose in the package convention (camera-to-world, OpenCV axes).

    Parameters
    ----------
    matrix : (4, 4) float64
        The pose as stored.
    pose_convention : {"camera_to_world", "world_to_camera"}
    camera_axes : {"opencv", "opengl"}
        OpenGL: x right, y up, looking down -z.

    Returns
    -------
    (4, 4) float64
    """
    c2w = np.linalg.inv(matrix) if pose_convention == "world_to_camera" else matrix
    return c2w @ _GL_TO_CV if camera_axes == "opengl" else c2w


def _list_manifest(root: Path, cfg: ReadConfig) -> _Listing:
    path = _manifest_file(root)
    if path is None:
        raise SceneError(f"{root}: no {' or '.join(MANIFEST_NAMES)}")
    base = path.parent
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise SceneError(f"{path}: invalid JSON at line {err.lineno} ({err.msg})") from err
    except (OSError, UnicodeDecodeError) as err:
        raise SceneError(f"{path}: unreadable ({err})") from err
    if not isinstance(doc, dict):
        raise SceneError(f"{path}: the manifest must be a JSON object")
    try:
        scale = float(_field(doc, "depth_scale", "", path))
    except (TypeError, ValueError) as err:
        raise SceneError(f"{path}: 'depth_scale' must be a number (units per metre)") from err
    if not scale > 0:
        raise SceneError(f"{path}: 'depth_scale' must be positive")
    convention = _choice(doc, "pose_convention", ("camera_to_world", "world_to_camera"), path)
    axes = _choice(doc, "camera_axes", ("opencv", "opengl"), path)
    invalid = doc.get("depth_invalid")
    if invalid is not None and not isinstance(invalid, int | float):
        raise SceneError(f"{path}: 'depth_invalid' must be a number")
    frames = _field(doc, "frames", "", path)
    if not isinstance(frames, list) or not frames:
        raise SceneError(f"{path}: 'frames' must be a non-empty list")
    default = _manifest_cameras(doc, "", path)
    listed: list[tuple[int, dict[str, Any], str]] = []
    seen: set[int] = set()
    for i, fr in enumerate(frames):
        where = f"frames[{i}]: "
        if not isinstance(fr, dict):
            raise SceneError(f"{path}: {where}must be an object")
        fid = fr.get("id", i)
        if not isinstance(fid, int) or fid < 0 or fid in seen:
            raise SceneError(f"{path}: {where}'id' must be a unique non-negative integer")
        seen.add(fid)
        for key in ("color", "depth", "pose"):
            _field(fr, key, where, path)
        if default is None and "intrinsics" not in fr:
            raise SceneError(
                f"{path}: {where}missing required field 'intrinsics' (no scene-level default)"
            )
        listed.append((fid, fr, where))
    picked = listed[:: frame_stride(len(listed), cfg, path)]
    entries = []
    for fid, fr, where in picked:
        try:
            m = np.array(fr["pose"], dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise SceneError(f"{path}: {where}'pose' must be a 4x4 list of numbers") from err
        if m.shape != (4, 4):
            raise SceneError(f"{path}: {where}'pose' must be 4x4, got shape {m.shape}")
        if not np.isfinite(m).all() or abs(np.linalg.det(m)) < 1e-12:
            pose = m  # unusable: _build skips it with pose_problem's reason
        else:
            pose = manifest_pose(m, convention, axes)
        entries.append(
            _Entry(fid, base / str(fr["color"]), base / str(fr["depth"]), pose,
                   _manifest_cameras(fr, where, path))
        )  # fmt: skip
    cloud = doc.get("point_cloud")
    cloud_path = None
    if cloud is not None:
        cloud_path = base / str(cloud)
        if not cloud_path.is_file():
            raise SceneError(f"{path}: 'point_cloud' {cloud_path} not found")
    return _Listing(
        root=base,
        name=str(doc.get("name", base.name)),
        entries=entries,
        skipped={},
        total=len(picked),
        cameras=default,
        depth_scale=scale,
        invalid=invalid,
        cloud=cloud_path,
    )


# --------------------------------------------------------------------------------------
# Entry point


def read_scene(
    root: Path | str,
    config: ReadConfig | None = None,
    fmt: str | None = None,
    intrinsics: tuple[float, float, float, float] | None = None,
    *,
    depth_scale: float | None = None,
    tolerance: float = 0.02,
    fuse: FuseConfig | None = None,
    cloud: bool = True,
) -> ReadScene:
    """Open a scan in any supported layout; fuse a point cloud if it has none.

    Parameters
    ----------
    root : Path or str
        The scan folder (or, for a manifest, the ``.json`` file).
    config : ReadConfig, optional
        Frame step, processing size, ``max_depth``, ``ply``. ``config.depth_scale`` is
        used by the ScanNet layout only; the others carry their own (see
        ``depth_scale``).
    fmt : str, optional
        Force a layout (one of :data:`FORMATS`); None detects it (:func:`detect_format`).
    intrinsics : (fx, fy, cx, cy), optional
        Replace the scan's intrinsics: pixels of the colour image at its own size; the
        depth camera is taken to share its field of view. Required for TUM folders whose
        name does not say freiburg1/2/3.
    depth_scale : float, optional
        Depth units per metre, overriding the format's (ScanNet: ``config.depth_scale``;
        7-Scenes 1000; TUM 5000; manifest: its ``depth_scale`` field).
    tolerance : float
        TUM: largest timestamp difference, seconds, for pairing colour with depth and
        for finding a pose.
    fuse : FuseConfig, optional
        How to fuse the cloud when the scan has none (``ReadConfig.ply``, the manifest's
        ``point_cloud``, or a single ``.ply`` in the folder).
    cloud : bool
        False: frames only (``points`` empty, nothing read or fused), for work that
        needs no cloud (``re0 masks``).

    Returns
    -------
    ReadScene
        ``fused`` is True when ``points``/``colors`` were fused from depth.

    Raises
    ------
    SceneError
        One line naming the file (and field) for anything that stops the scan being read.
    """
    cfg = config or ReadConfig()
    root = Path(root)
    if fmt is not None and fmt not in FORMATS:
        raise SceneError(f"--format {fmt!r}: choose from {', '.join(FORMATS)}")
    if cfg.frame_step < 1:
        raise SceneError(f"--frame-step {cfg.frame_step}: must be at least 1")
    if depth_scale is not None and not depth_scale > 0:
        raise SceneError(f"--depth-scale {depth_scale}: must be positive")
    kind = fmt or detect_format(root)
    if kind != "manifest" and not root.is_dir():
        raise SceneError(f"{root}: not a folder")
    if kind == "scannet":
        if depth_scale is not None:
            cfg = replace(cfg, depth_scale=depth_scale)
        scene = read_scannet(root, cfg, intrinsics=intrinsics, allow_missing_cloud=True)
        cloud_path = point_cloud_or_none(root, root.name, cfg.ply)
    else:
        if kind == "7scenes":
            listing = _list_7scenes(root, cfg)
        elif kind == "tum":
            listing = _list_tum(root, cfg, tolerance)
        else:
            listing = _list_manifest(root, cfg)
        cameras = _override(intrinsics) if intrinsics is not None else listing.cameras
        if cameras is None:
            # Only TUM lacks intrinsics in the data (a manifest must state them).
            raise SceneError(
                f"{root}: TUM folder name does not say freiburg1/2/3; give the camera "
                "with --intrinsics FX,FY,CX,CY"
            )
        scene = _build(listing, cfg, cameras, depth_scale or listing.depth_scale)
        if cfg.ply is not None:
            cloud_path = find_point_cloud(listing.root, listing.name, cfg.ply)
        elif kind == "manifest":
            cloud_path = listing.cloud  # explicit field only: no guessing from stray files
        else:
            cloud_path = point_cloud_or_none(root, root.name, None)
        if cloud_path is not None and cloud:
            scene.points, scene.colors, scene.faces = read_mesh(cloud_path)
    fused = cloud_path is None and cloud
    if fused:
        scene.points, scene.colors = fuse_point_cloud(scene.frames(), fuse)
        if scene.n_points == 0:
            raise SceneError(f"{root}: no valid depth to fuse a point cloud from")
    base = {f.name: getattr(scene, f.name) for f in fields(Scene)}
    return ReadScene(**base, format=kind, fused=fused, cloud_path=cloud_path)


def save_fused_cloud(scene: ReadScene, out_dir: Path | str) -> Path | None:
    """Write a fused cloud as ``OUT/<scene>_fused.ply`` (nothing for a read cloud).

    Returns
    -------
    Path or None
        The file written, or None when the scene's cloud came from a file.
    """
    if not scene.fused:
        return None
    path = Path(out_dir) / f"{scene.name}_fused.ply"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_ply(path, scene.points, scene.colors, comments=["re0: fused from the depth frames"])
    return path
