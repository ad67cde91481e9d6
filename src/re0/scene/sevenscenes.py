"""The Microsoft 7-Scenes layout.

::

    SCENE/seq-XX/frame-NNNNNN.color.png    colour (640 x 480)
    SCENE/seq-XX/frame-NNNNNN.depth.png    uint16 millimetres, 65535 = no depth
    SCENE/seq-XX/frame-NNNNNN.pose.txt     4 x 4 camera-to-world
    SCENE/camera-intrinsics.txt            optional: the depth camera (3 x 3 or 4 x 4)

The frames may also lie directly in the given folder (one sequence). Several sequences
form one frame list, in sequence order; ids keep them apart (seq-03 frame 12 -> 3000012).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np

from re0.scene.config import ReadConfig, SourceConfig
from re0.scene.files import read_matrix, scan_folder
from re0.scene.listing import Cameras, FrameEntry, FrameListing, depth_camera, shared_fov
from re0.scene.types import Intrinsics, SceneError

#: Official 7-Scenes calibration (no file ships with the dataset), for 640 x 480.
SEVEN_SCENES_INTRINSICS = Intrinsics(585.0, 585.0, 320.0, 240.0, 640, 480)

#: 7-Scenes depth PNG units per metre (millimetres) and its "no depth" value.
SEVEN_SCENES_DEPTH_SCALE = 1000.0
SEVEN_SCENES_INVALID = 65535


def seven_scenes_seqs(root: Path) -> list[Path]:
    """The folders holding 7-Scenes frames: ``root`` itself, or its ``seq-XX`` folders."""
    if next(root.glob("frame-*.pose.txt"), None) is not None:
        return [root]
    seqs = [p for p in root.glob("seq-*") if p.is_dir() and p.name[4:].isdigit()]
    return sorted(seqs, key=lambda p: int(p.name[4:]))


def seven_scenes_cameras(root: Path, seqs: list[Path]) -> Cameras:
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
        return depth_camera(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]))
    return shared_fov(SEVEN_SCENES_INTRINSICS)


class SevenScenesLayout:
    """7-Scenes: seq-XX/frame-NNNNNN.{color.png,depth.png,pose.txt}."""

    def detect(self, root: Path) -> bool:
        return bool(seven_scenes_seqs(root))

    def list_frames(self, root: Path, read: ReadConfig, source: SourceConfig) -> FrameListing:
        scan_folder(root)
        seqs = seven_scenes_seqs(root)
        if not seqs:
            raise SceneError(f"{root}: no 7-Scenes frames (expected seq-XX/frame-XXXXXX.pose.txt)")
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
        entries = []
        for fid, seq, num in listed:
            color = seq / f"frame-{num}.color.png"
            if not color.is_file() and (seq / f"frame-{num}.color.jpg").is_file():
                color = seq / f"frame-{num}.color.jpg"
            pose = partial(read_matrix, seq / f"frame-{num}.pose.txt")
            entries.append(FrameEntry(fid, color, seq / f"frame-{num}.depth.png", pose))
        return FrameListing(
            root=root,
            name=root.name,
            entries=entries,
            cameras=seven_scenes_cameras(root, seqs),
            depth_scale=SEVEN_SCENES_DEPTH_SCALE,
            invalid=SEVEN_SCENES_INVALID,
        )
