"""Synthetic scans written as ScanNet's raw ``.sens`` and as the peers' ScanNet
variants (``re0 synth --format sens|sai3d|open3dis|maskclustering``), for the round-trip
tests of :mod:`re0.scene.sens` and :mod:`re0.scene.scannet_variants`. Each writer has
the signature of :data:`re0.scene.layouts.FrameWriter` and returns the frame ids its
reader gives."""

from __future__ import annotations

import io
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from PIL import Image

from re0.scene.scannet_variants import MASKCLUSTERING_SIZE
from re0.scene.sens import encode_depth, write_sens
from re0.scene.synth import SynthScene
from re0.scene.types import Intrinsics


def _mm(depth: np.ndarray) -> np.ndarray:
    """Metres -> uint16 millimetres, 0 = invalid (ScanNet's depth units)."""
    return np.clip(np.rint(depth * 1000.0), 0, 65535).astype(np.uint16)


def _jpeg(rgb: np.ndarray, quality: int) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


def _k4(k: Intrinsics) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = k.matrix()
    return m


def _savetxt(path: Path, matrix: np.ndarray) -> None:
    np.savetxt(path, matrix, fmt="%f")  # as ScanNet's SensReader exports matrices


def write_sens_scan(
    out: Path, scene: SynthScene, cloud: str | None = None, invalid_poses: tuple[int, ...] = ()
) -> list[int]:
    """``<name>.sens``: JPEG colour, zlib depth (millimetres, depth shift 1000), both
    cameras in the header; the frames in ``invalid_poses`` get a -inf pose, as ScanNet
    marks frames where tracking was lost."""

    def frames() -> Iterator[tuple[np.ndarray, bytes, bytes]]:
        for f in range(scene.poses.shape[0]):
            pose = np.full((4, 4), -np.inf) if f in invalid_poses else scene.poses[f]
            color = _jpeg(scene.color_image(f), scene.config.jpeg_quality)
            yield pose, color, encode_depth(_mm(scene.depths[f]))

    write_sens(out / f"{out.name}.sens", frames(), color_k=scene.color_intrinsics,
               depth_k=scene.depth_intrinsics)  # fmt: skip
    return list(range(scene.poses.shape[0]))


def _frames(scene: SynthScene, color_dir: Path, depth_dir: Path, pose_dir: Path,
            names: list[str], color_size: tuple[int, int] | None = None) -> None:  # fmt: skip
    for d in {color_dir, depth_dir, pose_dir}:
        d.mkdir(parents=True, exist_ok=True)
    for f, stem in enumerate(names):
        rgb = scene.color_image(f)
        if color_size is not None and rgb.shape[1::-1] != color_size:
            rgb = np.asarray(Image.fromarray(rgb).resize(color_size, Image.Resampling.BILINEAR))
        Image.fromarray(rgb).save(color_dir / f"{stem}.jpg", quality=scene.config.jpeg_quality)
        Image.fromarray(_mm(scene.depths[f])).save(depth_dir / f"{stem}.png", compress_level=1)
        _savetxt(pose_dir / f"{stem}.txt", scene.poses[f])


def write_sai3d(
    out: Path, scene: SynthScene, cloud: str | None = None, single_intrinsic: bool = False
) -> list[int]:
    """SAI3D's ``posed_images/<scene>/``: ``NNNNN.jpg``, ``NNNNN.png``, ``NNNNN.txt`` in
    one folder with ``intrinsic_color.txt`` and ``intrinsic_depth.txt`` (or, with
    ``single_intrinsic``, mmdetection3d's one ``intrinsic.txt``, the colour camera)."""
    n = scene.poses.shape[0]
    _frames(scene, out, out, out, [f"{f:05d}" for f in range(n)])
    if single_intrinsic:
        _savetxt(out / "intrinsic.txt", _k4(scene.color_intrinsics))
    else:
        _savetxt(out / "intrinsic_color.txt", _k4(scene.color_intrinsics))
        _savetxt(out / "intrinsic_depth.txt", _k4(scene.depth_intrinsics))
    return list(range(n))


def write_open3dis(out: Path, scene: SynthScene, cloud: str | None = None) -> list[int]:
    """Open3DIS's 2D scene folder: ``color/``, ``depth/``, ``pose/`` as ``NNNNN`` files
    and ``intrinsic.txt``, the colour camera (its depth camera file lives a folder up,
    shared by a split; without it the depth shares the colour camera's view, as the
    synthetic camera does)."""
    n = scene.poses.shape[0]
    _frames(scene, out / "color", out / "depth", out / "pose", [f"{f:05d}" for f in range(n)])
    _savetxt(out / "intrinsic.txt", _k4(scene.color_intrinsics))
    return list(range(n))


def write_maskclustering(
    out: Path, scene: SynthScene, cloud: str | None = None, skip: int = 10
) -> list[int]:
    """MaskClustering's scene folder: ``color_640/N.jpg`` (colour at 640 x 480),
    ``depth/N.png``, ``pose/N.txt``, ``intrinsic_640.txt``; frames named by their number
    in a capture exported every ``skip``-th frame, as its preparation does (0, 10, 20...)."""
    n = scene.poses.shape[0]
    ids = [f * skip for f in range(n)]
    _frames(scene, out / "color_640", out / "depth", out / "pose", [str(i) for i in ids],
            color_size=MASKCLUSTERING_SIZE)  # fmt: skip
    k = scene.color_intrinsics.scaled(*MASKCLUSTERING_SIZE)
    _savetxt(out / "intrinsic_640.txt", k.matrix())
    return ids
