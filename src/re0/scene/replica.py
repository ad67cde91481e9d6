"""Replica as prepared for NICE-SLAM and OpenMask3D (``docs/formats.md``).

::

    Replica/cam_params.json           {"camera": {"w", "h", "fx", "fy", "cx", "cy", "scale"}}
    Replica/room0_mesh.ply            optional: the scene's mesh (NICE-SLAM's download)
    Replica/room0/traj.txt            line N: row-major 4 x 4 camera-to-world of frame N
    Replica/room0/results/frame000000.jpg, depth000000.png (uint16, ``scale`` per metre)

The scan folder is ``room0``; its own ``cam_params.json`` wins over the dataset's. Poses
are camera-to-world in OpenCV camera axes (NICE-SLAM flips y and z to reach its OpenGL
convention; SplaTAM reads them as they are). Depth units per metre are the camera's
``scale`` (6553.5 in the published files). The cloud is ``../<scene>_mesh.ply``, else the
folder's one ``.ply``, else fused from depth.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from re0.scene.capture import pinhole, read_json
from re0.scene.config import ReadConfig, SourceConfig
from re0.scene.listing import FrameEntry, FrameListing, shared_fov
from re0.scene.types import Intrinsics, SceneError

#: Replica's published depth units per metre (NICE-SLAM's cam_params.json ``scale``).
REPLICA_DEPTH_SCALE = 6553.5

_FRAME = re.compile(r"frame(\d+)\.(jpg|png)")


def _cam_params(root: Path) -> tuple[Intrinsics | None, float]:
    """The camera and depth scale of ``cam_params.json`` (the scene's, else the
    dataset's); (None, 6553.5) when there is none (``--intrinsics`` then gives it)."""
    for path in (root / "cam_params.json", root.parent / "cam_params.json"):
        if not path.is_file():
            continue
        doc = read_json(path)
        cam: Any = doc.get("camera", doc) if isinstance(doc, dict) else None
        if not isinstance(cam, dict):
            raise SceneError(f'{path}: expected {{"camera": {{w, h, fx, fy, cx, cy, scale}}}}')
        missing = [k for k in ("w", "h", "fx", "fy", "cx", "cy") if k not in cam]
        if missing:
            raise SceneError(f"{path}: camera is missing {', '.join(missing)}")
        try:
            fx, fy, cx, cy = (float(cam[k]) for k in ("fx", "fy", "cx", "cy"))
            w, h = int(cam["w"]), int(cam["h"])
            scale = float(cam.get("scale", REPLICA_DEPTH_SCALE))
        except (TypeError, ValueError) as err:
            raise SceneError(f"{path}: w, h, fx, fy, cx, cy, scale must be numbers") from err
        pinhole(fx, fy, cx, cy, "camera: ", path)
        if w <= 0 or h <= 0 or not scale > 0:
            raise SceneError(f"{path}: w, h and scale must be positive")
        return Intrinsics(fx, fy, cx, cy, w, h), scale
    return None, REPLICA_DEPTH_SCALE


def _trajectory(path: Path) -> np.ndarray:
    """(T, 4, 4) from one 16-number row per line."""
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise SceneError(f"{path}: unreadable ({err})") from err
    rows = []
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            vals = [float(v) for v in line.split()]
        except ValueError as err:
            raise SceneError(f"{path}:{n}: not a row of numbers") from err
        if len(vals) != 16:
            raise SceneError(f"{path}:{n}: expected 16 numbers (a 4x4 pose), found {len(vals)}")
        rows.append(vals)
    if not rows:
        raise SceneError(f"{path}: no poses")
    return np.array(rows, dtype=np.float64).reshape(-1, 4, 4)


class ReplicaLayout:
    """Replica (NICE-SLAM / OpenMask3D): results/frameN.jpg, depthN.png, traj.txt."""

    def detect(self, root: Path) -> bool:
        return (root / "traj.txt").is_file() and (root / "results").is_dir()

    def list_frames(self, root: Path, read: ReadConfig, source: SourceConfig) -> FrameListing:
        results = root / "results"
        if not results.is_dir():
            raise SceneError(f"{root}: no results/ folder")
        traj = _trajectory(root / "traj.txt")
        frames = {}
        for name in os.listdir(results):
            m = _FRAME.fullmatch(name)
            if m:
                frames[int(m.group(1))] = m.group(1)
        if not frames:
            raise SceneError(f"{results}: no frameN.jpg images")
        entries = []
        for fid in sorted(frames):
            d = frames[fid]
            color = results / f"frame{d}.jpg"
            if not color.is_file():
                color = results / f"frame{d}.png"
            problem = None if fid < len(traj) else f"no line {fid + 1} in {root / 'traj.txt'}"
            pose = traj[fid] if fid < len(traj) else np.full((4, 4), np.nan)
            entries.append(FrameEntry(fid, color, results / f"depth{d}.png", pose, problem=problem))
        k, scale = _cam_params(root)
        mesh = root.parent / f"{root.name}_mesh.ply"
        return FrameListing(
            root=root,
            name=root.name,
            entries=entries,
            cameras=shared_fov(k) if k is not None else None,
            depth_scale=scale,
            cloud=mesh if mesh.is_file() and read.ply is None else None,
        )
