"""Synthetic indoor scans with exact ground truth, in ScanNet export layout.

A seeded generator builds a furnished room from primitives (oriented boxes and
vertical cylinders), flies an RGB-D camera around it, ray-casts every frame and fuses
the depth into a point cloud the way a real scan is made: only surfaces that some
camera saw get points. Because the scene is known, every point and every depth
pixel carries its true instance, so the per-frame instance images can stand in for a
perfect ("oracle") 2D segmenter and the fused labels are the 3D ground truth.

World frame: z up, the floor is ``z = 0`` and the room spans ``[0, W] x [0, D]``.
Cameras follow the package conventions (OpenCV axes: x right, y down, z forward;
``pose`` is camera-to-world).

Layout written by :func:`write_scene` (``NAME`` = the folder's name)::

    color/N.jpg                      colour, ``color_size``
    depth/N.png                      uint16 millimetres, 0 = invalid, ``depth_size``
    pose/N.txt                       4 x 4 camera-to-world
    intrinsic/intrinsic_color.txt    4 x 4, ScanNet format
    intrinsic/intrinsic_depth.txt
    intrinsic/extrinsic_color.txt    identity
    intrinsic/extrinsic_depth.txt    identity
    NAME_vh_clean_2.ply              fused point cloud, binary x y z red green blue
    gt/NAME.txt                      per PLY vertex: class_id * 1000 + instance_id
    gt/objects.json                  [{instance, class_id, class_name, n_points}]
    gt_masks/N.png                   uint16 instance id per depth pixel (0 = nothing)

Instances: the floor is 1, the four walls 2..5, then every object (ScanNet200 class
ids, see :data:`CLASS_NAMES`). The ceiling closes the room for the ray caster but is
no instance; the trajectory never looks up far enough to see it (it would read 0).

Rendering is vectorised over all rays of a frame; Python loops run only over
primitives (each tested against the rays inside its screen-space bounding box).
At the defaults (300 frames) a scene takes ~6 s to generate and ~1.5 s to write.
"""

from __future__ import annotations

import json
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from PIL import Image

from re0.scene.ply import write_ply
from re0.scene.synth.camera import JUMP, _intrinsics, _pixel_rays, _trajectory
from re0.scene.synth.config import (
    CLASS_NAMES,
    STRUCTURAL_CLASSES,
    SynthConfig,
    SynthObject,
    SynthScene,
)
from re0.scene.synth.render import _cast, _shade
from re0.scene.synth.room import _layout, _room_table
from re0.scene.synth.sensor import _fuse, _holes
from re0.scene.types import Intrinsics

__all__ = [
    "CLASS_NAMES",
    "JUMP",
    "STRUCTURAL_CLASSES",
    "SynthConfig",
    "SynthObject",
    "SynthScene",
    "generate",
    "write_scene",
]


def generate(config: SynthConfig | None = None) -> SynthScene:
    """Generate a synthetic scan in memory.

    Every frame is ray-cast once, on the depth pixel grid: depth, instance mask and
    colour. The colour image is that render resized (bilinear) to ``color_size``, a
    little soft, like colour frames of real scans.

    Parameters
    ----------
    config : SynthConfig, optional
        Defaults to ``SynthConfig()``.

    Returns
    -------
    SynthScene
        Frames, fused point cloud and ground truth; equal configs give equal arrays.
    """
    config = config or SynthConfig()
    rng = np.random.default_rng(config.seed)
    width, depth, height = (
        float(rng.uniform(5.0, 5.8)),
        float(rng.uniform(4.2, 4.8)),
        float(rng.uniform(2.5, 2.8)),
    )
    clutter = np.random.default_rng([config.seed, 2]) if config.clutter else None
    placed = _layout(rng, width, depth, clutter)
    table, objects = _room_table(rng, width, depth, height, placed)
    room = np.array([width, depth, height], dtype=np.float32)
    k_color, k_depth = _intrinsics(config)
    poses = _trajectory(rng, config, table, room, placed)
    rays = _pixel_rays(k_depth)
    t_frames = config.frames
    hd, wd = config.depth_size
    colors = np.empty((t_frames, hd, wd, 3), np.uint8)
    depths_clean = np.empty((t_frames, hd, wd), np.float32)
    masks = np.empty((t_frames, hd, wd), np.uint16)

    def render(f: int) -> None:
        t, pid, rects = _cast(table, room, poses[f], k_depth, rays)
        colors[f] = _shade(table, poses[f], rays, t, pid, rects)
        inst = table.instance[pid]
        masks[f] = inst
        depths_clean[f] = np.where((inst > 0) & np.isfinite(t), t, 0.0)

    for f in range(t_frames):  # (threads do not help: the loops over primitives hold the GIL)
        render(f)
    # Sensor model: noise, blob holes, millimetre quantisation (as the PNG stores it),
    # in chunks of frames (small temporaries).
    noise_rng = np.random.default_rng([config.seed, 1])
    depths = np.empty_like(depths_clean)
    chunk = 16
    for f0 in range(0, t_frames, chunk):
        clean = depths_clean[f0 : f0 + chunk]
        d = depths[f0 : f0 + chunk]
        if config.depth_noise > 0:
            noise_rng.standard_normal(d.shape, dtype=np.float32, out=d)
            d *= np.float32(config.depth_noise)
            d += clean
        else:
            d[...] = clean
        d[_holes(noise_rng, d.shape, config.hole_fraction) | (clean <= 0)] = 0.0
        d *= np.float32(1000.0)
        np.rint(d, out=d)
        np.clip(d, 0, 65535, out=d)
        d *= np.float32(1.0 / 1000.0)
    points, point_colors, point_instance = _fuse(
        depths_clean, masks, colors, poses, k_depth, room, config.voxel, len(objects)
    )
    n_points = np.bincount(point_instance, minlength=len(objects) + 1)
    for obj in objects:
        obj.n_points = int(n_points[obj.instance])
    return SynthScene(
        config=config,
        room=room.astype(np.float64),
        objects=objects,
        color_intrinsics=k_color,
        depth_intrinsics=k_depth,
        poses=poses,
        colors=colors,
        depths=depths,
        depths_clean=depths_clean,
        masks=masks,
        points=points,
        point_colors=point_colors,
        point_instance=point_instance,
        primitives=int(table.kind.shape[0]),
    )


def _k4(k: Intrinsics) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = k.matrix()
    return m


def _savetxt(path: Path, matrix: np.ndarray) -> None:
    # ScanNet's exporter writes each row with "%f", space separated.
    np.savetxt(path, matrix, fmt="%f")


def write_scene(
    out_dir: Path | str, config: SynthConfig | None = None, scene: SynthScene | None = None
) -> Path:
    """Generate a scan and write it in ScanNet export layout (see the module docstring).

    Parameters
    ----------
    out_dir : Path or str
        Scene folder, created if needed; its name is the scene name.
    config : SynthConfig, optional
        Generation parameters (default ``SynthConfig()``); ignored when ``scene`` is given.
    scene : SynthScene, optional
        An already generated scene to write instead of generating one.

    Returns
    -------
    Path
        ``out_dir``.
    """
    out_dir = Path(out_dir)
    if scene is None:
        scene = generate(config)
    name = out_dir.name
    for sub in ("color", "depth", "pose", "intrinsic", "gt", "gt_masks"):
        (out_dir / sub).mkdir(parents=True, exist_ok=True)
    quality = scene.config.jpeg_quality

    def write_frame(f: int) -> None:
        color = Image.fromarray(scene.color_image(f))
        color.save(out_dir / "color" / f"{f}.jpg", quality=quality)
        mm = np.rint(scene.depths[f] * 1000.0).astype(np.uint16)
        # Fast zlib level: noisy depth barely compresses better at higher levels.
        Image.fromarray(mm).save(out_dir / "depth" / f"{f}.png", compress_level=1)
        Image.fromarray(scene.masks[f]).save(out_dir / "gt_masks" / f"{f}.png", compress_level=1)
        _savetxt(out_dir / "pose" / f"{f}.txt", scene.poses[f])

    # The encoders release the GIL: threads write frames in parallel (each file's bytes
    # depend only on its frame, so the output is the same).
    with ThreadPoolExecutor(max_workers=min(4, os.cpu_count() or 1)) as pool:
        list(pool.map(write_frame, range(scene.poses.shape[0])))
    _savetxt(out_dir / "intrinsic" / "intrinsic_color.txt", _k4(scene.color_intrinsics))
    _savetxt(out_dir / "intrinsic" / "intrinsic_depth.txt", _k4(scene.depth_intrinsics))
    _savetxt(out_dir / "intrinsic" / "extrinsic_color.txt", np.eye(4))
    _savetxt(out_dir / "intrinsic" / "extrinsic_depth.txt", np.eye(4))
    write_ply(
        out_dir / f"{name}_vh_clean_2.ply",
        scene.points,
        scene.point_colors,
        comments=[f"re0 synthetic scene, seed {scene.config.seed}, voxel {scene.config.voxel} m"],
    )
    labels = scene.point_labels
    (out_dir / "gt" / f"{name}.txt").write_text("\n".join(map(str, labels.tolist())) + "\n")
    objects = [
        {
            "instance": o.instance,
            "class_id": o.class_id,
            "class_name": o.class_name,
            "n_points": o.n_points,
        }
        for o in scene.objects
    ]
    (out_dir / "gt" / "objects.json").write_text(json.dumps(objects, indent=1) + "\n")
    return out_dir
