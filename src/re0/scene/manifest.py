"""A JSON manifest: any scan whose files, poses and cameras it lists (``docs/formats.md``).

``scene.json`` or ``manifest.json`` in the folder, or the ``.json`` path itself::

    {"depth_scale": 1000, "pose_convention": "camera_to_world" | "world_to_camera",
     "camera_axes": "opencv" | "opengl", "intrinsics": {fx, fy, cx, cy, width, height},
     "depth_intrinsics": {...}, "depth_invalid": 65535, "point_cloud": "cloud.ply",
     "frames": [{"id": 0, "color": "rgb/0.jpg", "depth": "depth/0.png", "pose": 4 x 4,
                 "intrinsics": {...}}, ...]}

Only the manifest's own ``point_cloud`` is taken as the cloud (no guessing from other
files in the folder).
"""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from re0.scene.config import ReadConfig, SourceConfig
from re0.scene.listing import Cameras, FrameEntry, FrameListing
from re0.scene.types import Intrinsics, SceneError

#: Manifest file names looked for in a scan folder, in order.
MANIFEST_NAMES: tuple[str, ...] = ("scene.json", "manifest.json")

# OpenGL camera axes (x right, y up, z backward) -> OpenCV (x right, y down, z forward):
# flip y and z, applied on the camera side of a camera-to-world pose.
_GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])


def _manifest_file(root: Path) -> Path | None:
    if root.is_file() and root.suffix.lower() == ".json":
        return root
    for name in MANIFEST_NAMES:
        if (root / name).is_file():
            return root / name
    return None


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


def _frame_pose(
    fr: dict[str, Any], where: str, path: Path, convention: str, axes: str
) -> np.ndarray:
    """A frame's ``pose`` in the package convention; read when the frame step picks it."""
    try:
        m = np.array(fr["pose"], dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise SceneError(f"{path}: {where}'pose' must be a 4x4 list of numbers") from err
    if m.shape != (4, 4):
        raise SceneError(f"{path}: {where}'pose' must be 4x4, got shape {m.shape}")
    if not np.isfinite(m).all() or abs(np.linalg.det(m)) < 1e-12:
        return m  # unusable: build_scene skips it with pose_problem's reason
    return manifest_pose(m, convention, axes)


class ManifestLayout:
    """A JSON manifest (scene.json or manifest.json) listing frames, poses and cameras."""

    def detect(self, root: Path) -> bool:
        # Explicit, so tried first.
        return _manifest_file(root) is not None

    def list_frames(self, root: Path, read: ReadConfig, source: SourceConfig) -> FrameListing:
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
        entries = [
            FrameEntry(fid, base / str(fr["color"]), base / str(fr["depth"]),
                       partial(_frame_pose, fr, where, path, convention, axes),
                       _manifest_cameras(fr, where, path))
            for fid, fr, where in listed
        ]  # fmt: skip
        cloud = doc.get("point_cloud")
        cloud_path = None
        if cloud is not None:
            cloud_path = base / str(cloud)
            if not cloud_path.is_file():
                raise SceneError(f"{path}: 'point_cloud' {cloud_path} not found")
        return FrameListing(
            root=base,
            name=str(doc.get("name", base.name)),
            entries=entries,
            cameras=default,
            depth_scale=scale,
            invalid=invalid,
            cloud=cloud_path,
            find_cloud=False,
        )
