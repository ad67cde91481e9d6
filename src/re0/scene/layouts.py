"""Write a synthetic scan in the other layouts the readers take: 7-Scenes, TUM RGB-D and
the JSON manifest (``docs/formats.md``), so each reader and the whole pipeline can be
tested on data with exact ground truth. :func:`re0.scene.synth.write_scene` writes the
ScanNet layout.

Besides the frames, every layout gets ``gt_masks/<id>.png`` under the id the reader gives
the frame (7-Scenes ``seq-01``: 1000000 + frame), so ``--masks oracle`` works on it.
With ``cloud=True`` the synthetic point cloud is written too (``<scene>.ply``; for the
manifest its ``point_cloud`` field) with ``gt/<scene>.txt`` for ``re0 eval``; without it
the scan is mesh-free and the readers fuse a cloud from depth (the ground truth, which
refers to the synthetic cloud's points, is then left out).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image
from scipy.spatial.transform import Rotation

from re0.scene.capture_writers import (
    write_nerfstudio,
    write_record3d,
    write_replica,
    write_scanner_app,
)
from re0.scene.manifest import manifest_pose
from re0.scene.ply import write_ply
from re0.scene.rosbag_writer import write_rosbag, write_rosbag1
from re0.scene.scannet_writers import (
    write_maskclustering,
    write_open3dis,
    write_sai3d,
    write_sens_scan,
)
from re0.scene.sevenscenes import SEVEN_SCENES_INVALID
from re0.scene.synth import SynthScene
from re0.scene.tum import TUM_DEPTH_SCALE

#: A layout's frame writer: ``(out, scene, cloud=NAME or None, **options) -> frame ids``
#: in the order of ``scene``'s frames, the ids its reader will give them (for
#: ``gt_masks/<id>.png``). ``cloud`` is the file name the point cloud is written under
#: in ``out`` afterwards (None: mesh-free), for a layout that names it.
FrameWriter = Callable[..., list[int]]

#: Layouts :func:`write_layout` writes, by name (``re0 synth --format``); a writer of a
#: new layout is added here. ScanNet's is :func:`re0.scene.synth.write_scene`.
WRITERS: dict[str, FrameWriter] = {}

#: First TUM timestamp written (a plausible Unix time, as in the real sequences).
TUM_T0 = 1305031102.0


def _units(depth: np.ndarray, scale: float, invalid: int = 0) -> np.ndarray:
    """Metres -> uint16 units; 0 (no depth) becomes ``invalid``."""
    raw = np.clip(np.rint(depth * scale), 0, 65535).astype(np.uint16)
    if invalid:
        raw[depth <= 0] = invalid
    return raw


def _write_gt(out: Path, scene: SynthScene, name: str) -> None:
    (out / "gt").mkdir(exist_ok=True)
    labels = scene.point_labels
    (out / "gt" / f"{name}.txt").write_text("\n".join(map(str, labels.tolist())) + "\n")


def _mask(out: Path, fid: int, scene: SynthScene, f: int) -> None:
    Image.fromarray(scene.masks[f]).save(out / "gt_masks" / f"{fid}.png", compress_level=1)


def write_7scenes(out: Path, scene: SynthScene, cloud: str | None = None) -> list[int]:
    """``seq-01/frame-XXXXXX.{color.png,depth.png,pose.txt}`` + ``camera-intrinsics.txt``
    (3 x 3, depth camera); invalid depth written as 65535, as the Kinect data has it."""
    seq = out / "seq-01"
    seq.mkdir(parents=True, exist_ok=True)
    ids = []
    for f in range(scene.poses.shape[0]):
        stem = seq / f"frame-{f:06d}"
        Image.fromarray(scene.color_image(f)).save(f"{stem}.color.png", compress_level=1)
        raw = _units(scene.depths[f], 1000.0, SEVEN_SCENES_INVALID)
        Image.fromarray(raw).save(f"{stem}.depth.png", compress_level=1)
        np.savetxt(f"{stem}.pose.txt", scene.poses[f], fmt="%.8f")
        ids.append(1_000_000 + f)
    np.savetxt(out / "camera-intrinsics.txt", scene.depth_intrinsics.matrix(), fmt="%.6f")
    return ids


def write_tum(out: Path, scene: SynthScene, cloud: str | None = None) -> list[int]:
    """``rgb.txt``, ``depth.txt``, ``groundtruth.txt`` at 30 Hz; each depth image 5 ms
    after its colour image (association by nearest timestamp), poses as quaternions."""
    (out / "rgb").mkdir(parents=True, exist_ok=True)
    (out / "depth").mkdir(exist_ok=True)
    rgb, dep = ["# color images", "# timestamp filename"], ["# depth maps"]
    gt = ["# ground truth trajectory", "# timestamp tx ty tz qx qy qz qw"]
    n = scene.poses.shape[0]
    quats = Rotation.from_matrix(scene.poses[:, :3, :3]).as_quat()
    for f in range(n):
        t = TUM_T0 + f / 30.0
        td = t + 0.005
        Image.fromarray(scene.color_image(f)).save(out / "rgb" / f"{t:.6f}.png", compress_level=1)
        raw = _units(scene.depths[f], TUM_DEPTH_SCALE)
        Image.fromarray(raw).save(out / "depth" / f"{td:.6f}.png", compress_level=1)
        rgb.append(f"{t:.6f} rgb/{t:.6f}.png")
        dep.append(f"{td:.6f} depth/{td:.6f}.png")
        tx, ty, tz = scene.poses[f][:3, 3]
        gt.append(f"{t:.6f} {tx:.7f} {ty:.7f} {tz:.7f} " + " ".join(f"{v:.8f}" for v in quats[f]))
    for name, lines in (("rgb.txt", rgb), ("depth.txt", dep), ("groundtruth.txt", gt)):
        (out / name).write_text("\n".join(lines) + "\n")
    return list(range(n))


def write_manifest(
    out: Path,
    scene: SynthScene,
    pose_convention: str = "world_to_camera",
    camera_axes: str = "opengl",
    cloud: str | None = None,
) -> list[int]:
    """``scene.json`` with colour JPEGs, millimetre depth PNGs and both cameras; poses in
    the requested convention (default: world-to-camera, OpenGL axes, the awkward case)."""
    (out / "rgb").mkdir(parents=True, exist_ok=True)
    (out / "depth").mkdir(exist_ok=True)
    # manifest_pose maps stored -> package convention; the inverse maps back. Both
    # conversions are involutions composed in reverse order.
    to_gl = np.diag([1.0, -1.0, -1.0, 1.0])
    frames = []
    for f in range(scene.poses.shape[0]):
        Image.fromarray(scene.color_image(f)).save(out / "rgb" / f"{f:06d}.jpg", quality=92)
        Image.fromarray(_units(scene.depths[f], 1000.0)).save(
            out / "depth" / f"{f:06d}.png", compress_level=1
        )
        pose = scene.poses[f] @ to_gl if camera_axes == "opengl" else scene.poses[f]
        if pose_convention == "world_to_camera":
            pose = np.linalg.inv(pose)
        assert np.allclose(manifest_pose(pose, pose_convention, camera_axes), scene.poses[f])
        frames.append(
            {"id": f, "color": f"rgb/{f:06d}.jpg", "depth": f"depth/{f:06d}.png",
             "pose": np.round(pose, 9).tolist()}
        )  # fmt: skip

    def cam(k: object) -> dict[str, float]:
        return {a: getattr(k, a) for a in ("fx", "fy", "cx", "cy", "width", "height")}

    doc: dict[str, object] = {
        "name": out.name,
        "depth_scale": 1000,
        "pose_convention": pose_convention,
        "camera_axes": camera_axes,
        "intrinsics": cam(scene.color_intrinsics),
        "depth_intrinsics": cam(scene.depth_intrinsics),
        "frames": frames,
    }
    if cloud is not None:
        doc["point_cloud"] = cloud
    (out / "scene.json").write_text(json.dumps(doc, indent=1) + "\n")
    return list(range(scene.poses.shape[0]))


WRITERS.update({"7scenes": write_7scenes, "tum": write_tum, "manifest": write_manifest})
WRITERS["nerfstudio"] = write_nerfstudio
WRITERS["record3d"] = write_record3d
WRITERS["3dscanner"] = write_scanner_app
WRITERS["replica"] = write_replica
WRITERS["sens"] = write_sens_scan
WRITERS["sai3d"] = write_sai3d
WRITERS["open3dis"] = write_open3dis
WRITERS["maskclustering"] = write_maskclustering
WRITERS["rosbag"] = write_rosbag
WRITERS["rosbag1"] = write_rosbag1


def write_layout(
    out_dir: Path | str, scene: SynthScene, fmt: str, *, cloud: bool = True, **options: Any
) -> Path:
    """Write ``scene`` in layout ``fmt`` (one of :data:`WRITERS`) into ``out_dir``.

    Parameters
    ----------
    out_dir : Path or str
        Scan folder, created; its name is the scene name.
    scene : SynthScene
    fmt : str
    cloud : bool
        Write the synthetic point cloud and its ground truth; False leaves the scan
        mesh-free.
    options : str
        Manifest only: ``pose_convention``, ``camera_axes``.

    Returns
    -------
    Path
        ``out_dir``.
    """
    if fmt not in WRITERS:
        raise ValueError(f"layout {fmt!r}: choose from {', '.join(WRITERS)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "gt_masks").mkdir(exist_ok=True)
    name = out.name
    ply = f"{name}.ply" if cloud else None
    ids = WRITERS[fmt](out, scene, cloud=ply, **options)
    for f, fid in enumerate(ids):
        _mask(out, fid, scene, f)
    if ply is not None:
        write_ply(out / ply, scene.points, scene.point_colors, comments=["re0 synthetic scene"])
        _write_gt(out, scene, name)
    return out
