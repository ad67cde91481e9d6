"""Open a scan in any registered layout: ScanNet, 7-Scenes, TUM RGB-D, a JSON manifest, or
a plug-in's (``@re0.registry.scan_layout``).

:func:`open_scene` detects the layout from the folder (or takes ``SourceConfig.format``),
has it list its frames (:class:`~re0.scene.listing.FrameListing`) and builds the scene
from the listing the same way for every layout (:func:`re0.scene.build.build_scene`):
frames load lazily through :meth:`Scene.load_frame`, in the package conventions (OpenCV
camera axes, pose camera-to-world, depth float32 metres with 0 = invalid, colour
resampled into the depth camera at the processing size). A scan without a point cloud
gets one fused from its depth frames (:mod:`re0.scene.fuse`); ``ReadScene.fused`` says
so, and the caller saves it (:func:`save_fused_cloud`). The layouts and the manifest
schema are documented in ``docs/formats.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

from re0.registry import SCAN_LAYOUTS, scan_layout
from re0.scene.build import build_scene
from re0.scene.config import ReadConfig, SourceConfig
from re0.scene.files import find_point_cloud, point_cloud_or_none
from re0.scene.fuse import fuse_point_cloud
from re0.scene.listing import colour_camera
from re0.scene.manifest import MANIFEST_NAMES, ManifestLayout
from re0.scene.nerfstudio import NerfstudioLayout
from re0.scene.ply import read_mesh, write_ply
from re0.scene.record3d import Record3dLayout
from re0.scene.replica import ReplicaLayout
from re0.scene.rosbag import RosbagLayout
from re0.scene.scanner_app import ScannerAppLayout
from re0.scene.scannet import ScanNetLayout
from re0.scene.scannet_variants import MaskClusteringLayout, Open3disLayout, Sai3dLayout
from re0.scene.sens import SensLayout
from re0.scene.sevenscenes import SevenScenesLayout
from re0.scene.tum import TumLayout
from re0.scene.types import Scene, SceneError

# The built-in layouts, registered here in one place (the registry imports this module
# before its plug-ins) so that the --format choices keep this order whichever layout
# module was imported first. Detection goes by priority: the explicit manifest first,
# ScanNet's bare color/ folder, the loosest check, last (after plug-ins at the default).
scan_layout("scannet", priority=90, help="ScanNet color/")(ScanNetLayout)
scan_layout("7scenes", priority=30, help="7-Scenes seq-XX/frame-*.pose.txt")(SevenScenesLayout)
scan_layout("tum", priority=20, help="TUM rgb.txt + depth.txt")(TumLayout)
scan_layout("manifest", priority=10, help=" or ".join(MANIFEST_NAMES))(ManifestLayout)
# nerfstudio before the manifest, which would take a transforms.json path for its own.
scan_layout("nerfstudio", priority=9, help="nerfstudio transforms.json")(NerfstudioLayout)
scan_layout("replica", priority=35, help="Replica results/ + traj.txt")(ReplicaLayout)
scan_layout("record3d", priority=40, help="Record3D .r3d")(Record3dLayout)
scan_layout("3dscanner", priority=45, help="3D Scanner App frame_N.json")(ScannerAppLayout)
scan_layout("rosbag", priority=42, help="ROS bag (metadata.yaml + .db3/.mcap, or .bag)")(
    RosbagLayout
)
# The peers' ScanNet variants before ScanNet: their folders may hold a color/ folder too.
scan_layout("sai3d", priority=80, help="SAI3D NNNNN.jpg + intrinsic_color.txt")(Sai3dLayout)
scan_layout("maskclustering", priority=82, help="color_640/ + intrinsic_640.txt")(
    MaskClusteringLayout
)
scan_layout("open3dis", priority=84, help="Open3DIS color/ + intrinsic.txt")(Open3disLayout)
# A raw .sens after ScanNet: a folder that holds an export beside its .sens reads as before.
scan_layout("sens", priority=95, help="ScanNet <scene>.sens")(SensLayout)


@dataclass
class ReadScene(Scene):
    """A :class:`Scene` plus where it came from.

    Attributes
    ----------
    format : str
        The layout it was read as (a name of ``re0.registry.SCAN_LAYOUTS``).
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


def detect_format(root: Path | str) -> str:
    """The layout of a scan folder: the first registered layout, by priority, whose
    ``detect`` takes it.

    The built-ins are tried as: a manifest (``scene.json`` / ``manifest.json``, or a
    ``.json`` path), because it is explicit; TUM (``rgb.txt`` + ``depth.txt``); 7-Scenes
    (``frame-*.pose.txt`` here or in ``seq-XX/``); ScanNet (a ``color/`` folder).

    Raises
    ------
    SceneError
        When nothing matches, listing what was looked for.
    """
    root = Path(root)
    specs = sorted((spec for _, spec in SCAN_LAYOUTS.items()), key=lambda s: s.priority)
    for spec in specs:
        if spec.detect(root):
            return spec.name
    if not root.is_dir():
        raise SceneError(f"{root}: not a folder")
    looked = ", ".join(spec.help or spec.name for spec in specs)
    raise SceneError(f"{root}: unknown scan layout (looked for {looked}); force one with --format")


def open_scene(
    root: Path | str, read: ReadConfig, source: SourceConfig, *, cloud: bool = True
) -> ReadScene:
    """Open a scan in any registered layout; fuse a point cloud if it has none.

    Parameters
    ----------
    root : Path or str
        The scan folder (or, for a manifest, the ``.json`` file).
    read : ReadConfig
        Frame step, processing size, ``max_depth``, ``ply``. ``read.depth_scale`` is
        used by the ScanNet layout only; the others carry their own.
    source : SourceConfig
        The layout (``auto`` detects it, :func:`detect_format`) and the overrides every
        layout takes: ``intrinsics`` (the colour camera at its own size; the depth
        camera shares its field of view), ``depth_scale``, the TUM ``tolerance``, and
        ``fuse``, how a scan without a cloud (``ReadConfig.ply``, the manifest's
        ``point_cloud``, or a single ``.ply`` in the folder) gets one.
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
    root = Path(root)
    forced = None if source.format == "auto" else SCAN_LAYOUTS.get(source.format)
    if read.frame_step < 1:
        raise SceneError(f"--frame-step {read.frame_step}: must be at least 1")
    if source.depth_scale is not None and not source.depth_scale > 0:
        raise SceneError(f"--depth-scale {source.depth_scale}: must be positive")
    spec = forced or SCAN_LAYOUTS.get(detect_format(root))
    listing = spec.list_frames(root, read, source)
    if source.intrinsics is not None:
        cameras = colour_camera(source.intrinsics)
    elif listing.cameras is not None:
        cameras = listing.cameras
    else:
        raise SceneError(
            f"{root}: the {spec.name} layout gives no camera intrinsics; give them with "
            "--intrinsics FX,FY,CX,CY"
        )
    scene = build_scene(
        listing, read, cameras, source.depth_scale or listing.depth_scale,
        lambda: (scene.points, scene.colors),
    )  # fmt: skip
    cloud_path: Path | None
    if read.ply is not None:
        cloud_path = find_point_cloud(listing.root, listing.name, read.ply)
    elif listing.cloud is not None or not listing.find_cloud:
        cloud_path = listing.cloud
    else:
        cloud_path = point_cloud_or_none(listing.root, listing.name, None)
    if cloud_path is not None and cloud:
        scene.points, scene.colors, scene.faces = read_mesh(cloud_path)
    fused = cloud_path is None and cloud
    if fused:
        scene.points, scene.colors = fuse_point_cloud(scene.frames(), source.fuse)
        if scene.n_points == 0:
            raise SceneError(f"{root}: no valid depth to fuse a point cloud from")
    base = {f.name: getattr(scene, f.name) for f in fields(Scene)}
    return ReadScene(**base, format=spec.name, fused=fused, cloud_path=cloud_path)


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
