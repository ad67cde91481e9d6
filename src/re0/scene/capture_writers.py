"""Synthetic scans in the phone-capture and prepared-dataset layouts (nerfstudio,
Record3D ``.r3d``, the 3D Scanner App, Replica), for ``re0 synth --format`` and the
round-trip tests; each writer is a :data:`re0.scene.layouts.WRITERS` entry and returns
the frame ids its reader gives."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
from PIL import Image
from scipy.spatial.transform import Rotation

from re0.scene.nerfstudio import DISTORTION_KEYS
from re0.scene.replica import REPLICA_DEPTH_SCALE
from re0.scene.synth import SynthScene

#: ARKit's high depth confidence (``ARConfidenceLevel.high``), written where there is depth.
_HIGH = 2

# OpenCV camera axes <-> OpenGL / ARKit (flip y and z; its own inverse).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])

#: An ``applied_transform`` as ns-process-data writes for COLMAP data (swap x and y, flip
#: z): the synthetic poses and cloud are its "saved" coordinates, so a reader that applied
#: it to either would break the round trip.
COLMAP_APPLIED = [[0.0, 1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0]]


def _units(depth: np.ndarray, scale: float) -> np.ndarray:
    """Metres -> uint16 units; 0 stays 0 (no depth), and so does depth past the range
    (clipping it would move the surface)."""
    raw = np.rint(depth * scale)
    return np.where(raw <= 65535, raw, 0).astype(np.uint16)


def _jpeg(rgb: np.ndarray, quality: int) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


def write_nerfstudio(out: Path, scene: SynthScene, cloud: str | None = None) -> list[int]:
    """``transforms.json`` as ns-process-data writes it: shared OPENCV camera with zero
    distortion, ``images/frame_00001.jpg`` (numbered from 1, as ns-process-data does),
    ``depths/frame_00001.png`` in millimetres, OpenGL camera-to-world poses, an
    ``applied_transform`` and ``ply_file_path`` when there is a cloud."""
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "depths").mkdir(exist_ok=True)
    k = scene.color_intrinsics
    frames, ids = [], []
    for f in range(scene.poses.shape[0]):
        fid = f + 1
        name = f"frame_{fid:05d}"
        Image.fromarray(scene.color_image(f)).save(out / "images" / f"{name}.jpg", quality=92)
        Image.fromarray(_units(scene.depths[f], 1000.0)).save(
            out / "depths" / f"{name}.png", compress_level=1
        )
        frames.append(
            {"file_path": f"images/{name}.jpg", "depth_file_path": f"depths/{name}.png",
             "transform_matrix": np.round(scene.poses[f] @ _CV_TO_GL, 9).tolist()}
        )  # fmt: skip
        ids.append(fid)
    # nerfstudio counts pixel centres at +0.5: its cx is re0's plus half a pixel.
    doc: dict[str, object] = {
        "fl_x": k.fx, "fl_y": k.fy, "cx": k.cx + 0.5, "cy": k.cy + 0.5, "w": k.width,
        "h": k.height, "camera_model": "OPENCV", **dict.fromkeys(DISTORTION_KEYS[:4], 0.0),
        "p1": 0.0, "p2": 0.0, "frames": frames, "applied_transform": COLMAP_APPLIED,
    }  # fmt: skip
    if cloud is not None:
        doc["ply_file_path"] = cloud
    (out / "transforms.json").write_text(json.dumps(doc, indent=1) + "\n")
    return ids


def write_record3d(out: Path, scene: SynthScene, cloud: str | None = None) -> list[int]:
    """``<scene>.r3d``: a zip of ``metadata`` (column-major K of the colour camera,
    quaternion poses in ARKit axes) and ``rgbd/N.jpg``, ``N.depth`` (LZFSE float32 metres,
    NaN where there is none) and ``N.conf`` (LZFSE uint8: high confidence where there is
    depth, low where not)."""
    import liblzfse

    k = scene.color_intrinsics
    dh, dw = scene.depths.shape[1:]
    gl = scene.poses @ _CV_TO_GL
    quat = Rotation.from_matrix(gl[:, :3, :3]).as_quat()  # x, y, z, w
    poses = np.concatenate([quat, gl[:, :3, 3]], axis=1)
    meta = {
        "w": k.width, "h": k.height, "dw": int(dw), "dh": int(dh), "fps": 30,
        "cameraType": 1, "K": [k.fx, 0.0, 0.0, 0.0, k.fy, 0.0, k.cx, k.cy, 1.0],
        "poses": np.round(poses, 9).tolist(),
        "frameTimestamps": [f / 30.0 for f in range(len(poses))],
    }  # fmt: skip
    path = out / f"{out.name}.r3d"
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED) as z:
        z.writestr("metadata", json.dumps(meta))
        for f in range(len(poses)):
            depth = scene.depths[f].astype(np.float32)
            valid = depth > 0
            conf = np.where(valid, _HIGH, 0).astype(np.uint8)
            z.writestr(f"rgbd/{f}.jpg", _jpeg(scene.color_image(f), 92))
            nan_holes = np.where(valid, depth, np.float32(np.nan)).astype(np.float32)
            z.writestr(f"rgbd/{f}.depth", liblzfse.compress(nan_holes.tobytes()))
            z.writestr(f"rgbd/{f}.conf", liblzfse.compress(conf.tobytes()))
    return list(range(len(poses)))


def write_scanner_app(out: Path, scene: SynthScene, cloud: str | None = None) -> list[int]:
    """3D Scanner App "All Data": ``frame_00000.jpg`` + ``.json`` (row-major ARKit pose,
    row-major colour intrinsics), ``depth_00000.png`` in millimetres at the depth size
    (half the colour size in the synthetic scans) and ``conf_00000.png``."""
    k = scene.color_intrinsics.matrix()
    for f in range(scene.poses.shape[0]):
        d = f"{f:05d}"
        Image.fromarray(scene.color_image(f)).save(out / f"frame_{d}.jpg", quality=92)
        raw = _units(scene.depths[f], 1000.0)
        Image.fromarray(raw).save(out / f"depth_{d}.png", compress_level=1)
        conf = np.where(raw > 0, _HIGH, 0).astype(np.uint8)
        Image.fromarray(conf).save(out / f"conf_{d}.png", compress_level=1)
        doc = {
            "cameraPoseARFrame": np.round(scene.poses[f] @ _CV_TO_GL, 9).ravel().tolist(),
            "intrinsics": k.ravel().tolist(), "frame_index": f, "time": f / 30.0,
        }  # fmt: skip
        (out / f"frame_{d}.json").write_text(json.dumps(doc))
    return list(range(scene.poses.shape[0]))


def write_replica(out: Path, scene: SynthScene, cloud: str | None = None) -> list[int]:
    """NICE-SLAM's Replica: ``results/frame000000.jpg``, ``depth000000.png`` (6553.5 per
    metre), ``traj.txt`` (row-major camera-to-world per line) and the scene's
    ``cam_params.json`` for the colour camera."""
    (out / "results").mkdir(parents=True, exist_ok=True)
    for f in range(scene.poses.shape[0]):
        Image.fromarray(scene.color_image(f)).save(
            out / "results" / f"frame{f:06d}.jpg", quality=92
        )
        Image.fromarray(_units(scene.depths[f], REPLICA_DEPTH_SCALE)).save(
            out / "results" / f"depth{f:06d}.png", compress_level=1
        )
    rows = [" ".join(f"{v:.12e}" for v in p.ravel()) for p in scene.poses]
    (out / "traj.txt").write_text("\n".join(rows) + "\n")
    k = scene.color_intrinsics
    cam = {"w": k.width, "h": k.height, "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy,
           "scale": REPLICA_DEPTH_SCALE}  # fmt: skip
    (out / "cam_params.json").write_text(json.dumps({"camera": cam}, indent=1) + "\n")
    return list(range(scene.poses.shape[0]))
