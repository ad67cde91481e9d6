"""ScanNet as the peers' data preparations leave it: SAI3D's ``posed_images/``,
Open3DIS's 2D folders and MaskClustering's ``color_640/``. Each holds the frames of a
ScanNet ``.sens`` export (camera-to-world poses in OpenCV axes, uint16 millimetre depth)
under other names; ``docs/formats.md`` says where each layout was read from.

::

    SAI3D (posed_images/SCENE/, after mmdetection3d's extract_posed_images.py)
        NNNNN.jpg, NNNNN.png (depth), NNNNN.txt (pose), all in one folder
        intrinsic_color.txt + intrinsic_depth.txt, or one intrinsic.txt (colour)
        cloud: ../../scans/SCENE/SCENE_vh_clean_2.ply, or a .ply in the folder
    Open3DIS (Scannet200_2D_5interval/SPLIT/SCENE/)
        color/NNNNN.jpg, depth/NNNNN.png, pose/NNNNN.txt
        intrinsic.txt (colour camera); ../intrinsic_depth.txt (depth camera, optional)
        cloud: Scannet200_3D/SPLIT/original_ply_files/SCENE.ply, or a .ply in the folder
    MaskClustering (data/demo/SCENE/, data/scannet/SCENE/ before April 2024)
        color_640/N.jpg (colour resized to 640 x 480), depth/N.png, pose/N.txt
        intrinsic_640.txt (the camera at 640 x 480, 3 x 3 or 4 x 4)
        SCENE_vh_clean_2.ply
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from re0.scene.config import ReadConfig, SourceConfig
from re0.scene.files import read_matrix, scan_folder
from re0.scene.listing import Cameras, FrameListing
from re0.scene.scannet import numbered_frames
from re0.scene.types import Intrinsics, SceneError

#: The size MaskClustering's ``intrinsic_640.txt`` describes (its ``color_640`` frames).
MASKCLUSTERING_SIZE = (640, 480)


def read_camera(path: Path, width: int, height: int) -> Intrinsics:
    """A 3 x 3 or ScanNet 4 x 4 intrinsic matrix file -> :class:`Intrinsics` at the given
    size (the peers write either)."""
    try:
        n = len(path.read_text().split())
    except FileNotFoundError as err:
        raise SceneError(f"{path}: missing") from err
    except UnicodeDecodeError as err:
        raise SceneError(f"{path}: not a text file") from err
    k = read_matrix(path, (3, 3) if n == 9 else (4, 4))
    if not np.isfinite(k).all() or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise SceneError(f"{path}: focal lengths must be finite and positive")
    return Intrinsics(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), width, height)


def _cameras(color_file: Path, depth_file: Path | None) -> Cameras:
    """The colour camera at the colour size; the depth camera from its own file at the
    depth size, or sharing the colour camera's field of view without one."""

    def cams(csize: tuple[int, int], dsize: tuple[int, int]) -> tuple[Intrinsics, Intrinsics]:
        ck = read_camera(color_file, *csize)
        if depth_file is not None and depth_file.is_file():
            return ck, read_camera(depth_file, *dsize)
        return ck, ck.scaled(*dsize)

    return cams


class Sai3dLayout:
    """SAI3D posed_images/SCENE: NNNNN.jpg, NNNNN.png, NNNNN.txt, intrinsic_color.txt."""

    def detect(self, root: Path) -> bool:
        if not root.is_dir() or (root / "color").is_dir():
            return False
        if not any((root / n).is_file() for n in ("intrinsic_color.txt", "intrinsic.txt")):
            return False
        return any(p.stem.isdigit() for p in root.glob("*.jpg"))

    def list_frames(self, root: Path, read: ReadConfig, source: SourceConfig) -> FrameListing:
        scan_folder(root)
        entries = numbered_frames(
            root, root, root, "NNNNN.jpg beside NNNNN.png, NNNNN.txt", (".jpg", ".jpeg")
        )
        color_file = root / "intrinsic_color.txt"
        if not color_file.is_file():
            # mmdetection3d's extract_posed_images.py writes the colour camera as intrinsic.txt
            color_file = root / "intrinsic.txt"
        name = root.name
        # SAI3D keeps the mesh in the scans/ folder beside posed_images/.
        mesh = root.parent.parent / "scans" / name / f"{name}_vh_clean_2.ply"
        return FrameListing(
            root=root,
            name=name,
            entries=entries,
            cameras=_cameras(color_file, root / "intrinsic_depth.txt"),
            depth_scale=read.depth_scale,
            cloud=mesh if root.parent.name == "posed_images" and mesh.is_file() else None,
        )


class Open3disLayout:
    """Open3DIS SCENE: color/, depth/, pose/ (NNNNN) and intrinsic.txt (no intrinsic/)."""

    def detect(self, root: Path) -> bool:
        return (
            (root / "color").is_dir()
            and (root / "intrinsic.txt").is_file()
            and not (root / "intrinsic" / "intrinsic_color.txt").is_file()
        )

    def list_frames(self, root: Path, read: ReadConfig, source: SourceConfig) -> FrameListing:
        scan_folder(root)
        entries = numbered_frames(root / "color", root / "depth", root / "pose", "color/NNNNN.jpg")
        name = root.name
        # Open3DIS: <data>/<X>_2D_<n>interval/<split>/<scene> beside
        # <data>/<X>_3D/<split>/original_ply_files/<scene>.ply.
        split = root.parent
        plys = sorted(split.parent.parent.glob(f"*_3D/{split.name}/original_ply_files/{name}.ply"))
        return FrameListing(
            root=root,
            name=name,
            entries=entries,
            cameras=_cameras(root / "intrinsic.txt", split / "intrinsic_depth.txt"),
            depth_scale=read.depth_scale,
            cloud=plys[0] if plys else None,
        )


class MaskClusteringLayout:
    """MaskClustering SCENE: color_640/N.jpg, depth/N.png, pose/N.txt, intrinsic_640.txt."""

    def detect(self, root: Path) -> bool:
        return (root / "color_640").is_dir() and (root / "intrinsic_640.txt").is_file()

    def list_frames(self, root: Path, read: ReadConfig, source: SourceConfig) -> FrameListing:
        scan_folder(root)
        entries = numbered_frames(
            root / "color_640", root / "depth", root / "pose", "color_640/N.jpg"
        )
        k_file = root / "intrinsic_640.txt"

        def cams(csize: tuple[int, int], dsize: tuple[int, int]) -> tuple[Intrinsics, Intrinsics]:
            # One camera for 640 x 480 images: colour and depth are both scaled from it.
            k = read_camera(k_file, *MASKCLUSTERING_SIZE)
            return k.scaled(*csize), k.scaled(*dsize)

        return FrameListing(
            root=root, name=root.name, entries=entries, cameras=cams, depth_scale=read.depth_scale
        )
