"""The 3D Scanner App's "All Data" export (iOS, LiDAR; ``docs/formats.md``).

::

    SCENE/frame_00012.jpg     colour
    SCENE/frame_00012.json    {"cameraPoseARFrame": 16 numbers, "intrinsics": 9 numbers, ...}
    SCENE/depth_00012.png     uint16 millimetres, lower resolution than the colour
    SCENE/conf_00012.png      optional: ARKit confidence 0/1/2 per depth pixel
    SCENE/export.obj or *.ply optional: the app's mesh

``cameraPoseARFrame`` is the row-major 4 x 4 camera-to-world of ARKit (OpenGL camera
axes: x right, y up, z back); ``intrinsics`` the row-major 3 x 3 matrix of the colour
image at its own size. The depth image shares the colour camera's field of view, so its
intrinsics are the colour ones scaled to its size. Depth below
:data:`re0.scene.capture.MIN_CONFIDENCE` is dropped where a ``conf_N.png`` is present.
The cloud is the one ``.ply`` or ``.obj`` in the folder (its vertices; in ARKit's world,
as the poses), else one is fused from depth. Frame N is the number in ``frame_N.json``.
"""

from __future__ import annotations

import os
import re
from functools import lru_cache, partial
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, UnidentifiedImageError

from re0.scene.capture import confident, numbers, opengl_pose, pinhole, read_json
from re0.scene.config import ReadConfig, SourceConfig
from re0.scene.listing import FrameEntry, FrameListing
from re0.scene.types import FrameBlob, Intrinsics, SceneError

_FRAME_JSON = re.compile(r"frame_(\d+)\.json")

#: Depth units per metre of the app's depth PNGs (millimetres).
SCANNER_APP_DEPTH_SCALE = 1000.0


def _frames(root: Path) -> dict[int, str]:
    """Frame number -> its digits as written (zero padding kept, for the sibling files)."""
    out: dict[int, str] = {}
    for name in os.listdir(root):
        m = _FRAME_JSON.fullmatch(name)
        if m:
            out[int(m.group(1))] = m.group(1)
    return out


class _FrameJson:
    """The frames' JSON files, each read once and only for the frames used."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.get = lru_cache(maxsize=64)(self._read)

    def _read(self, digits: str) -> dict[str, Any]:
        path = self.root / f"frame_{digits}.json"
        doc = read_json(path)
        if not isinstance(doc, dict):
            raise SceneError(f"{path}: must be a JSON object")
        for key in ("cameraPoseARFrame", "intrinsics"):
            if key not in doc:
                raise SceneError(f"{path}: missing {key!r}")
        return doc

    def pose(self, digits: str) -> np.ndarray:
        path = self.root / f"frame_{digits}.json"
        m = numbers(self.get(digits)["cameraPoseARFrame"], 16, "'cameraPoseARFrame'", path)
        return opengl_pose(m.reshape(4, 4))  # row-major camera-to-world, ARKit axes

    def cameras(
        self, digits: str, csize: tuple[int, int], dsize: tuple[int, int]
    ) -> tuple[Intrinsics, Intrinsics]:
        """The frame's colour camera (the matrix is for the colour image as exported, at
        ``csize``) and its depth camera, scaled to ``dsize``."""
        path = self.root / f"frame_{digits}.json"
        k = numbers(self.get(digits)["intrinsics"], 9, "'intrinsics'", path).reshape(3, 3)
        fx, fy, cx, cy = float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])
        pinhole(fx, fy, cx, cy, "'intrinsics': ", path)
        ck = Intrinsics(fx, fy, cx, cy, csize[0], csize[1])
        return ck, ck.scaled(*dsize)


def _png(path: Path) -> np.ndarray:
    try:
        with Image.open(path) as im:
            im.load()
            return np.asarray(im)
    except FileNotFoundError as err:
        raise SceneError(f"{path}: missing") from err
    except (OSError, UnidentifiedImageError, SyntaxError, ValueError) as err:
        raise SceneError(f"{path}: corrupt or unreadable image ({err})") from err


class _ConfidentDepth:
    """A depth PNG with the low-confidence pixels of its ``conf_N.png`` set to 0."""

    def __init__(self, depth: Path, conf: Path) -> None:
        self.depth, self.conf = depth, conf

    def __call__(self) -> np.ndarray:
        depth = _png(self.depth)
        if depth.ndim != 2 or depth.dtype.kind not in "ui":
            raise SceneError(f"{self.depth}: depth must be a single-channel integer PNG")
        conf = _png(self.conf)
        if conf.ndim == 3:
            conf = conf[..., 0]
        if conf.size and int(conf.max()) > 2:
            # Saved as a visible 8-bit image (0/127/255...): back to ARKit's 0/1/2.
            conf = np.rint(conf.astype(np.float32) * (2 / 255)).astype(np.uint8)
        return confident(depth, conf, str(self.conf))


def _cloud(root: Path, read: ReadConfig) -> Path | None:
    """The app's mesh: the one ``.ply`` or ``.obj`` in the folder (None: fuse one)."""
    if read.ply is not None:
        return None  # open_scene takes --ply
    found = sorted(
        p for p in root.iterdir()
        if p.suffix.lower() in (".ply", ".obj") and not p.name.endswith(".labels.ply")
    )  # fmt: skip
    if len(found) > 1:
        names = ", ".join(p.name for p in found)
        raise SceneError(f"{root}: several meshes ({names}); say which with --ply")
    return found[0] if found else None


class ScannerAppLayout:
    """3D Scanner App "All Data" export: frame_N.jpg + frame_N.json + depth_N.png."""

    def detect(self, root: Path) -> bool:
        if not root.is_dir():
            return False
        return next(root.glob("frame_*.json"), None) is not None and (
            next(root.glob("depth_*.png"), None) is not None
        )

    def list_frames(self, root: Path, read: ReadConfig, source: SourceConfig) -> FrameListing:
        if not root.is_dir():
            raise SceneError(f"{root}: not a folder")
        frames = _frames(root)
        if not frames:
            raise SceneError(f"{root}: no frame_N.json files")
        present = set(os.listdir(root))
        js = _FrameJson(root)
        entries = []
        for fid in sorted(frames):
            d = frames[fid]
            color = root / f"frame_{d}.jpg"
            if color.name not in present and f"frame_{d}.png" in present:
                color = root / f"frame_{d}.png"
            dpath = root / f"depth_{d}.png"
            depth: Path | FrameBlob = dpath
            if dpath.name in present and f"conf_{d}.png" in present:
                depth = FrameBlob(str(dpath), _ConfidentDepth(dpath, root / f"conf_{d}.png"))
            # Pose and camera are read from the frame's JSON only if the step picks it.
            entries.append(
                FrameEntry(fid, color, depth, partial(js.pose, d), cameras=partial(js.cameras, d))
            )
        return FrameListing(
            root=root,
            name=root.name,
            entries=entries,
            cameras=entries[0].cameras,
            depth_scale=SCANNER_APP_DEPTH_SCALE,
            cloud=_cloud(root, read),
            find_cloud=False,
        )
