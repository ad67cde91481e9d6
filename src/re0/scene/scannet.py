"""The ScanNet export layout.

::

    SCENE/color/N.jpg                 colour frames (any size)
    SCENE/depth/N.png                 uint16 depth, millimetres, 0 = invalid
    SCENE/pose/N.txt                  4 x 4 camera-to-world
    SCENE/intrinsic/intrinsic_color.txt, intrinsic_depth.txt   4 x 4 (ScanNet format)
    SCENE/<scene>_vh_clean_2.ply      the point cloud (or the one .ply present)

Colour and depth may differ in size and intrinsics (raw ScanNet: 1296 x 968 colour,
640 x 480 depth); :mod:`re0.scene.pixels` brings both to the processing resolution.
Frames are the colour images, in numeric order; one whose depth or pose file is missing
is skipped (counted in the one warning of :func:`re0.scene.build.build_scene`).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np

from re0.scene.config import ReadConfig, SourceConfig
from re0.scene.files import numeric_stems, read_matrix, scan_folder
from re0.scene.listing import Cameras, FrameEntry, FrameListing
from re0.scene.types import Intrinsics, SceneError


def read_intrinsics(path: Path, width: int, height: int) -> Intrinsics:
    """ScanNet 4 x 4 intrinsic matrix -> :class:`Intrinsics` for an image of the given size.

    The 4th column (ScanNet's zeros, the paper's (bx, by)) is not distortion and is
    ignored.
    """
    k = read_matrix(path)
    if not np.isfinite(k).all() or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise SceneError(f"{path}: focal lengths must be finite and positive")
    return Intrinsics(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), width, height)


def scannet_cameras(root: Path) -> Cameras:
    """``intrinsic/intrinsic_color.txt`` at the colour size and ``intrinsic_depth.txt`` at
    the depth size; without the depth file the depth camera shares the colour one's view."""
    color_file = root / "intrinsic" / "intrinsic_color.txt"
    depth_file = root / "intrinsic" / "intrinsic_depth.txt"

    def cams(csize: tuple[int, int], dsize: tuple[int, int]) -> tuple[Intrinsics, Intrinsics]:
        color_k = read_intrinsics(color_file, *csize)
        if depth_file.exists():
            return color_k, read_intrinsics(depth_file, *dsize)
        return color_k, color_k.scaled(*dsize)

    return cams


def numbered_frames(
    color_dir: Path,
    depth_dir: Path,
    pose_dir: Path,
    expected: str,
    color_suffixes: tuple[str, ...] = (".jpg", ".jpeg", ".png"),
) -> list[FrameEntry]:
    """One entry per numbered colour image (``N.jpg`` or zero-padded ``NNNNN.jpg``), in
    numeric order, with the depth PNG and pose text of the same number; a missing depth
    or pose keeps the name it would have had (padded as the colour names are) for the
    skip reason. ScanNet's export and the peers' preparations all name frames so."""
    colors = numeric_stems(color_dir, color_suffixes)
    if not colors:
        raise SceneError(f"{color_dir}: no frames (expected {expected})")
    depths = numeric_stems(depth_dir, (".png",))
    poses = numeric_stems(pose_dir, (".txt",))
    first = colors[min(colors)].stem
    width = len(first) if first.startswith("0") else 1
    entries = []
    for fid in sorted(colors):
        stem = f"{fid:0{width}d}"
        pose_file = poses.get(fid, pose_dir / f"{stem}.txt")
        depth = depths.get(fid, depth_dir / f"{stem}.png")
        entries.append(
            FrameEntry(fid, colors[fid], depth, partial(read_matrix, pose_file),
                       pose_file=pose_file)
        )  # fmt: skip
    return entries


class ScanNetLayout:
    """ScanNet export: color/N.jpg, depth/N.png, pose/N.txt, intrinsic/, <scene>_vh_clean_2.ply."""

    def detect(self, root: Path) -> bool:
        return (root / "color").is_dir()

    def list_frames(self, root: Path, read: ReadConfig, source: SourceConfig) -> FrameListing:
        scan_folder(root)
        entries = numbered_frames(root / "color", root / "depth", root / "pose", "color/N.jpg")
        return FrameListing(
            root=root,
            name=root.name,
            entries=entries,
            cameras=scannet_cameras(root),
            depth_scale=read.depth_scale,
        )
