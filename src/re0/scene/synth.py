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
import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image
from scipy import ndimage
from scipy.spatial.transform import Rotation

from re0.scene.ply import write_ply
from re0.scene.types import Intrinsics

#: ScanNet200 ids and names of the classes the generator uses
#: (from ``data/scannet200_classes.tsv``).
CLASS_NAMES: dict[int, str] = {
    1: "wall",
    2: "chair",
    3: "floor",
    4: "table",
    5: "door",
    6: "couch",
    7: "cabinet",
    9: "desk",
    10: "office chair",
    11: "bed",
    13: "pillow",
    15: "picture",
    18: "bookshelf",
    19: "monitor",
    24: "coffee table",
    26: "box",
    28: "lamp",
    34: "nightstand",
    40: "plant",
    56: "trash can",
}

#: Classes that make up the room itself rather than objects in it.
STRUCTURAL_CLASSES: frozenset[int] = frozenset({1, 3})

_BOX = 0
_CYL = 1

# Two directional lights (towards the light) give each face orientation its own shade.
_LIGHT_KEY = np.array([0.3, 0.45, 0.85], dtype=np.float32) / np.float32(
    np.linalg.norm([0.3, 0.45, 0.85])
)
_LIGHT_FILL = np.array([-0.6, -0.35, 0.4], dtype=np.float32) / np.float32(
    np.linalg.norm([-0.6, -0.35, 0.4])
)

# Nothing is closer than this to a camera; corners nearer than it count as "behind".
_NEAR = 0.02

#: Frame step of a segmenter reading the video (ScanNet practice, the paper's "jump
#: frame"); at the default 300 frames, every ``JUMP``-th frame is a key pose.
JUMP = 10

# Largest change of heading between consecutive key poses, degrees (per frame: / JUMP).
_MAX_TURN = 50.0


@dataclass
class SynthConfig:
    """Parameters of one synthetic scan."""

    seed: int = 0
    """Seed of the layout, colours, trajectory and sensor noise; equal seeds give equal
    scans, byte for byte."""
    frames: int = 300
    """Number of camera frames: a smooth video, two loops around the room, through a
    key pose every ``min(10, frames // 30)`` frames (see :func:`_trajectory`)."""
    color_size: tuple[int, int] = (480, 640)
    """(height, width) of the colour images."""
    depth_size: tuple[int, int] = (240, 320)
    """(height, width) of the depth images and ground-truth masks; differs from the
    colour size on purpose, as in raw ScanNet. Same camera, scaled intrinsics."""
    fov_x_deg: float = 64.0
    """Horizontal field of view of the camera, degrees (ScanNet's depth camera: ~58)."""
    depth_noise: float = 0.005
    """Standard deviation of the Gaussian noise added to the written depth, metres."""
    hole_fraction: float = 0.02
    """Fraction of depth pixels dropped to 0 (invalid), in blobs, per frame."""
    voxel: float = 0.02
    """Voxel size of the fused point cloud, metres."""
    camera_height: float = 1.5
    """Mean camera height above the floor, metres (hand-held scanning height)."""
    jpeg_quality: int = 90
    """JPEG quality of the written colour images."""

    def __post_init__(self) -> None:
        if self.frames < 1:
            raise ValueError(f"frames must be >= 1, got {self.frames}")
        for name in ("color_size", "depth_size"):
            size = getattr(self, name)
            if len(size) != 2 or min(size) < 8:
                raise ValueError(f"{name} must be (height, width) >= 8, got {size}")
        if not 20.0 <= self.fov_x_deg <= 120.0:
            raise ValueError(f"fov_x_deg must be in [20, 120], got {self.fov_x_deg}")
        if self.depth_noise < 0:
            raise ValueError(f"depth_noise must be >= 0, got {self.depth_noise}")
        if not 0.0 <= self.hole_fraction < 0.5:
            raise ValueError(f"hole_fraction must be in [0, 0.5), got {self.hole_fraction}")
        if self.voxel <= 0:
            raise ValueError(f"voxel must be > 0, got {self.voxel}")
        if not 1.0 <= self.camera_height <= 2.0:
            # Below 1 m the camera would fly through furniture; above 2 m, near the ceiling.
            raise ValueError(f"camera_height must be in [1, 2] m, got {self.camera_height}")


@dataclass
class SynthObject:
    """One ground-truth instance.

    Attributes
    ----------
    instance : int
        Instance id, 1..K, unique in the scene (the value in masks and ``gt`` files).
    class_id : int
        ScanNet200 class id.
    class_name : str
        ScanNet200 class name.
    n_points : int
        Points of the fused cloud that belong to it.
    """

    instance: int
    class_id: int
    class_name: str
    n_points: int = 0


@dataclass
class SynthScene:
    """A generated scan held in memory.

    Attributes
    ----------
    config : SynthConfig
        What it was generated from.
    room : (3,) float64
        Room width (x), depth (y) and height (z), metres.
    objects : list of SynthObject
        Every instance, walls and floor included, in instance order.
    color_intrinsics, depth_intrinsics : Intrinsics
        Intrinsics of the colour and of the depth images (one camera).
    poses : (T, 4, 4) float64
        Camera-to-world poses.
    colors : (T, Hd, Wd, 3) uint8
        Colour renders on the depth pixel grid; :meth:`color_image` resizes one to
        ``color_size``, as written (before JPEG compression).
    depths : (T, Hd, Wd) float32
        Depth as written: noise, holes and millimetre rounding applied; 0 = invalid.
    depths_clean : (T, Hd, Wd) float32
        Exact depth (z in the camera frame), metres; 0 where nothing was hit.
    masks : (T, Hd, Wd) uint16
        Instance id of the surface seen at each depth pixel (0 = nothing).
    points : (N, 3) float32
        Fused point cloud, world coordinates.
    point_colors : (N, 3) uint8
        Point colours.
    point_instance : (N,) int32
        Ground-truth instance of each point (1..K).
    primitives : int
        Number of primitives the room was built from.
    """

    config: SynthConfig
    room: np.ndarray
    objects: list[SynthObject]
    color_intrinsics: Intrinsics
    depth_intrinsics: Intrinsics
    poses: np.ndarray
    colors: np.ndarray
    depths: np.ndarray
    depths_clean: np.ndarray
    masks: np.ndarray
    points: np.ndarray
    point_colors: np.ndarray
    point_instance: np.ndarray
    primitives: int = 0

    def color_image(self, frame: int) -> np.ndarray:
        """(Hc, Wc, 3) uint8: colour frame ``frame`` at ``color_size`` (bilinear resize of
        the render; a little soft, like colour frames of real scans)."""
        hc, wc = self.config.color_size
        render = self.colors[frame]
        if render.shape[:2] == (hc, wc):
            return render
        im = Image.fromarray(render).resize((wc, hc), Image.Resampling.BILINEAR)
        return np.asarray(im)

    @property
    def instance_class(self) -> np.ndarray:
        """(K + 1,) int64: class id of each instance id (index 0, nothing, maps to 0)."""
        table = np.zeros(len(self.objects) + 1, dtype=np.int64)
        for obj in self.objects:
            table[obj.instance] = obj.class_id
        return table

    @property
    def point_labels(self) -> np.ndarray:
        """(N,) int64: ScanNet instance labels, ``class_id * 1000 + instance_id``."""
        inst = self.point_instance.astype(np.int64)
        return self.instance_class[inst] * 1000 + inst


# --------------------------------------------------------------------------------------
# Scene description: parts (object-local primitives), objects, world primitives


@dataclass
class _Part:
    """A primitive in its object's frame (x along the width, y towards the front, z up)."""

    kind: int
    center: tuple[float, float, float]
    half: tuple[float, float, float]  # box half sizes; cylinder (r, r, half height)
    color: np.ndarray  # (3,) float, 0..1
    tex: tuple[float, float, float, float]  # noise amp, stripe amp, checker amp, scale (m)
    yaw: float = 0.0


@dataclass
class _Obj:
    """An object: its parts and its pose (x, y, z, yaw) in the parent frame."""

    class_id: int
    parts: list[_Part]
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    yaw: float = 0.0


# A primitive in world coordinates: kind, centre (3,), rotation (3, 3), half sizes (3,),
# colour (3,), texture parameters.
_WorldPrim = tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, tuple[float, ...]]


@dataclass
class _Placed:
    """An object in world coordinates."""

    class_id: int
    prims: list[_WorldPrim]
    aabb: np.ndarray  # (xmin, xmax, ymin, ymax, zmin, zmax)


@dataclass
class _PrimTable:
    """All primitives of a scene as arrays (index = primitive id).

    Ids 0..5 are the room's faces (floor, ceiling, walls x=0, x=W, y=0, y=D), modelled
    as 10 cm slabs outside the room so that shading treats them like any box.
    """

    kind: np.ndarray  # (P,) int8
    center: np.ndarray  # (P, 3) float32
    rot: np.ndarray  # (P, 3, 3) float32, local -> world
    half: np.ndarray  # (P, 3) float32
    instance: np.ndarray  # (P,) int32
    color: np.ndarray  # (P, 3) float32
    tex: np.ndarray  # (P, 4) float32
    salt: np.ndarray  # (P,) uint32, decorrelates the noise of different primitives
    corners: np.ndarray = field(init=False)  # (P, 8, 3) float64, world bounding box
    face_light: np.ndarray = field(init=False)  # (P, 6) float32, light of faces +x -x +y ..

    def __post_init__(self) -> None:
        normals = np.concatenate([self.rot, -self.rot], axis=2)[:, :, [0, 3, 1, 4, 2, 5]]
        self.face_light = _light(normals[:, 0], normals[:, 1], normals[:, 2]).astype(np.float32)
        signs = np.array(
            [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64
        )
        local = signs[None] * self.half[:, None, :].astype(np.float64)
        self.corners = (
            np.einsum("pij,pkj->pki", self.rot.astype(np.float64), local) + self.center[:, None, :]
        )


def _rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _box(
    c: tuple[float, float, float],
    size: tuple[float, float, float],
    color: np.ndarray,
    tex: tuple[float, float, float, float],
    yaw: float = 0.0,
) -> _Part:
    half = (size[0] / 2, size[1] / 2, size[2] / 2)
    return _Part(_BOX, c, half, np.clip(color, 0, 1), tex, yaw)


def _cyl(
    x: float,
    y: float,
    z0: float,
    z1: float,
    r: float,
    color: np.ndarray,
    tex: tuple[float, float, float, float],
) -> _Part:
    return _Part(_CYL, (x, y, (z0 + z1) / 2), (r, r, (z1 - z0) / 2), np.clip(color, 0, 1), tex)


def _place(obj: _Obj, gx: float, gy: float, gyaw: float, gz: float = 0.0) -> _Placed:
    """Put an object, posed in a group frame, into the world (group at gx, gy, gyaw)."""
    rg = _rot_z(gyaw)
    pos = np.array([gx, gy, gz]) + rg @ np.array([obj.x, obj.y, obj.z])
    yaw = gyaw + obj.yaw
    ro = _rot_z(yaw)
    prims: list[_WorldPrim] = []
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for part in obj.parts:
        rot = ro @ _rot_z(part.yaw)
        center = pos + ro @ np.array(part.center)
        half = np.array(part.half)
        prims.append((part.kind, center, rot, half, part.color, part.tex))
        ext = np.abs(rot) @ half  # half extents of the world-axis-aligned box
        lo = np.minimum(lo, center - ext)
        hi = np.maximum(hi, center + ext)
    return _Placed(obj.class_id, prims, np.array([lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]]))


# --------------------------------------------------------------------------------------
# Object builders (object frame: origin on the floor under the footprint centre)


def _style(rng: np.random.Generator) -> tuple[float, float, float, float]:
    """A random surface texture: wood-like grain, checker, or mottled noise."""
    kind = rng.integers(3)
    scale = float(rng.uniform(0.06, 0.2))
    if kind == 0:
        return (0.06, 0.14, 0.0, scale)
    if kind == 1:
        return (0.05, 0.0, 0.16, scale)
    return (0.2, 0.0, 0.0, scale)


def _table(
    rng: np.random.Generator, length: float, width: float, height: float, color: np.ndarray
) -> list[_Part]:
    tex = _style(rng)
    top = float(rng.uniform(0.03, 0.05))
    leg = float(rng.uniform(0.04, 0.06))
    parts = [_box((0, 0, height - top / 2), (length, width, top), color, tex)]
    lx, ly, lh = length / 2 - 0.05 - leg / 2, width / 2 - 0.05 - leg / 2, height - top
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(_box((sx * lx, sy * ly, lh / 2), (leg, leg, lh), color * 0.75, tex))
    return parts


def _chair(rng: np.random.Generator, color: np.ndarray) -> tuple[list[_Part], float]:
    """A chair facing +y; returns its parts and seat depth."""
    tex = _style(rng)
    sw, sd = float(rng.uniform(0.42, 0.48)), float(rng.uniform(0.42, 0.48))
    sh, st = float(rng.uniform(0.44, 0.48)), 0.04
    bh, bt = float(rng.uniform(0.38, 0.48)), 0.04
    leg = 0.035
    parts = [
        _box((0, 0, sh - st / 2), (sw, sd, st), color, tex),
        _box((0, -sd / 2 + bt / 2, sh + bh / 2), (sw, bt, bh), color * 0.9, tex),
    ]
    for sx in (-1, 1):
        for sy in (-1, 1):
            c = (sx * (sw / 2 - leg / 2), sy * (sd / 2 - leg / 2), (sh - st) / 2)
            parts.append(_box(c, (leg, leg, sh - st), color * 0.6, tex))
    return parts, sd


def _office_chair(rng: np.random.Generator, color: np.ndarray) -> list[_Part]:
    tex = _style(rng)
    sh = float(rng.uniform(0.46, 0.52))
    sw = float(rng.uniform(0.46, 0.52))
    dark = np.array([0.15, 0.15, 0.17])
    return [
        _cyl(0, 0, 0.0, 0.06, 0.3, dark, (0.05, 0, 0, 0.05)),
        _cyl(0, 0, 0.06, sh - 0.07, 0.03, dark * 1.5, (0.05, 0, 0, 0.05)),
        _box((0, 0, sh - 0.035), (sw, sw, 0.07), color, tex),
        _box((0, -sw / 2 + 0.03, sh + 0.08 + 0.25), (sw * 0.95, 0.06, 0.5), color * 0.85, tex),
    ]


def _bed(
    rng: np.random.Generator, length: float, width: float, head: int, color: np.ndarray
) -> list[_Part]:
    tex = _style(rng)
    sheet = np.clip(color * 0.5 + 0.45, 0, 1)  # bedding: a light tint of the frame colour
    hb = 0.06
    hh = float(rng.uniform(0.75, 0.9))  # headboard: low, so that it hides little behind it
    return [
        _box((0, 0, 0.15), (length, width, 0.3), color, tex),
        _box((0, 0, 0.4), (length - 0.06, width - 0.04, 0.2), sheet, (0.1, 0, 0, 0.05)),
        _box((head * (length / 2 - hb / 2), 0, hh / 2), (hb, width + 0.02, hh), color * 0.8, tex),
    ]


def _cabinet(
    rng: np.random.Generator, w: float, d: float, h: float, color: np.ndarray
) -> list[_Part]:
    tex = _style(rng)
    parts = [_box((0, -0.01, h / 2), (w, d - 0.02, h), color, tex)]
    door_w = (w - 0.03) / 2
    for sx in (-1, 1):
        cx = sx * (door_w / 2 + 0.005)
        parts.append(
            _box((cx, d / 2 - 0.01, h / 2 + 0.02), (door_w, 0.02, h - 0.1), color * 1.1, tex)
        )
        parts.append(
            _box((sx * 0.04, d / 2 + 0.005, h * 0.6), (0.02, 0.02, 0.12), np.full(3, 0.8), tex)
        )
    return parts


def _bookshelf(
    rng: np.random.Generator, w: float, d: float, h: float, color: np.ndarray
) -> list[_Part]:
    tex = _style(rng)
    t = 0.025
    parts = [
        _box((-w / 2 + t / 2, 0, h / 2), (t, d, h), color, tex),
        _box((w / 2 - t / 2, 0, h / 2), (t, d, h), color, tex),
        _box((0, 0, h - t / 2), (w - 2 * t, d, t), color, tex),
        _box((0, 0, 0.05), (w - 2 * t, d, 0.1), color * 0.8, tex),
        _box((0, -d / 2 + 0.005, h / 2), (w - 2 * t, 0.01, h - 0.02), color * 0.6, tex),
    ]
    n_shelves = int(rng.integers(3, 6))
    for k in range(1, n_shelves):
        z = 0.1 + (h - 0.1) * k / n_shelves
        parts.append(_box((0, 0.005, z), (w - 2 * t, d - 0.01, t), color * 0.95, tex))
    return parts


def _desk(rng: np.random.Generator, w: float, d: float, h: float, color: np.ndarray) -> list[_Part]:
    tex = _style(rng)
    t = 0.03
    dw = float(rng.uniform(0.35, 0.45))
    side = 1 if rng.random() < 0.5 else -1
    return [
        _box((0, 0, h - t / 2), (w, d, t), color, tex),
        _box((-side * (w / 2 - 0.015), 0, (h - t) / 2), (0.03, d - 0.02, h - t), color * 0.8, tex),
        _box((side * (w / 2 - dw / 2), 0, (h - t) / 2), (dw, d - 0.02, h - t), color * 0.9, tex),
        _box((0, -d / 2 + 0.06, (h - t) * 0.6), (w - 0.1, 0.02, (h - t) * 0.6), color * 0.7, tex),
    ]


def _monitor(rng: np.random.Generator, color: np.ndarray) -> list[_Part]:
    w = float(rng.uniform(0.5, 0.62))
    sh = float(rng.uniform(0.3, 0.36))
    tex = (0.04, 0.0, 0.0, 0.05)
    screen = np.array([0.05, 0.06, 0.09])
    return [
        _box((0, 0, 0.01), (0.22, 0.16, 0.02), color * 0.6, tex),
        _box((0, -0.03, 0.02 + 0.06), (0.05, 0.03, 0.12), color * 0.6, tex),
        _box((0, 0, 0.12 + sh / 2), (w, 0.035, sh), color, tex),
        _box((0, 0.018, 0.12 + sh / 2), (w - 0.03, 0.004, sh - 0.03), screen, tex),
    ]


def _couch(rng: np.random.Generator, length: float, d: float, color: np.ndarray) -> list[_Part]:
    tex = _style(rng)
    arm = float(rng.uniform(0.14, 0.2))
    seat_h, back_h, arm_h = 0.42, float(rng.uniform(0.8, 0.9)), float(rng.uniform(0.58, 0.66))
    inner = length - 2 * arm
    parts = [
        _box((0, 0, 0.15), (length, d, 0.3), color * 0.8, tex),
        _box((0, -d / 2 + 0.1, (back_h + 0.3) / 2), (inner, 0.2, back_h - 0.3), color, tex),
        _box((-length / 2 + arm / 2, 0, arm_h / 2), (arm, d, arm_h), color * 0.9, tex),
        _box((length / 2 - arm / 2, 0, arm_h / 2), (arm, d, arm_h), color * 0.9, tex),
    ]
    n = 2 if inner < 1.5 else 3
    cw = inner / n
    for k in range(n):
        cx = -inner / 2 + cw * (k + 0.5)
        parts.append(
            _box(
                (cx, 0.1, (0.3 + seat_h) / 2), (cw - 0.01, d - 0.2, seat_h - 0.3), color * 1.1, tex
            )
        )
    return parts


def _floor_lamp(rng: np.random.Generator, color: np.ndarray) -> list[_Part]:
    h = float(rng.uniform(1.35, 1.6))
    r = float(rng.uniform(0.16, 0.21))
    metal = np.array([0.25, 0.25, 0.27])
    tex = (0.05, 0.0, 0.0, 0.05)
    return [
        _cyl(0, 0, 0.0, 0.03, 0.15, metal, tex),
        _cyl(0, 0, 0.03, h - 0.3, 0.015, metal, tex),
        _cyl(0, 0, h - 0.3, h, r, color, (0.08, 0.1, 0.0, 0.04)),
    ]


def _table_lamp(rng: np.random.Generator, color: np.ndarray) -> list[_Part]:
    h = float(rng.uniform(0.38, 0.48))
    r = float(rng.uniform(0.1, 0.14))
    tex = (0.05, 0.0, 0.0, 0.05)
    return [
        _cyl(0, 0, 0.0, 0.03, 0.08, color * 0.5, tex),
        _cyl(0, 0, 0.03, h - 0.18, 0.015, color * 0.5, tex),
        _cyl(0, 0, h - 0.18, h, r, color, (0.08, 0.1, 0.0, 0.04)),
    ]


def _nightstand(
    rng: np.random.Generator, w: float, d: float, h: float, color: np.ndarray
) -> list[_Part]:
    tex = _style(rng)
    parts = [_box((0, -0.01, h / 2), (w, d - 0.02, h), color, tex)]
    dh = (h - 0.08) / 2
    for k in range(2):
        z = 0.04 + dh * (k + 0.5)
        parts.append(_box((0, d / 2 - 0.01, z), (w - 0.04, 0.02, dh - 0.02), color * 1.12, tex))
    return parts


def _trash_can(rng: np.random.Generator, color: np.ndarray) -> list[_Part]:
    r = float(rng.uniform(0.13, 0.18))
    h = float(rng.uniform(0.35, 0.5))
    tex = _style(rng)
    # An open bin: a dark disc just below the rim reads as the inside from above.
    return [
        _cyl(0, 0, 0.0, h, r, color, tex),
        _cyl(0, 0, h, h + 0.004, r - 0.012, color * 0.3, (0.05, 0, 0, 0.05)),
    ]


def _cardboard(
    rng: np.random.Generator, size: tuple[float, float, float], color: np.ndarray
) -> list[_Part]:
    tape = np.clip(color * 0.6 + 0.35, 0, 1)
    tex = (0.12, 0.0, 0.0, 0.06)
    return [
        _box((0, 0, size[2] / 2), size, color, tex),
        _box((0, 0, size[2] + 0.002), (0.05, size[1] + 0.004, 0.004), tape, tex),
    ]


def _plant(rng: np.random.Generator, color: np.ndarray) -> list[_Part]:
    r = float(rng.uniform(0.12, 0.16))
    ph = float(rng.uniform(0.25, 0.35))
    fh = float(rng.uniform(0.35, 0.55))
    pot = np.array([0.7, 0.38, 0.25])
    leaves = np.clip(color * 0.4 + np.array([0.05, 0.35, 0.08]), 0, 1)
    tex = (0.35, 0.0, 0.0, 0.08)
    return [
        _cyl(0, 0, 0.0, ph, r, pot, (0.08, 0.0, 0.0, 0.05)),
        _cyl(0, 0, ph, ph + fh, r * 1.7, leaves, tex),
        _cyl(0, 0, ph + fh, ph + fh * 1.35, r * 1.1, leaves * 0.85, tex),
    ]


def _door(rng: np.random.Generator, color: np.ndarray) -> tuple[list[_Part], float]:
    w = float(rng.uniform(0.82, 0.95))
    h = float(rng.uniform(2.0, 2.1))
    tex = _style(rng)
    side = 1 if rng.random() < 0.5 else -1
    return [
        _box((0, 0.02, h / 2), (w, 0.04, h), color, tex),
        _box((side * (w / 2 - 0.08), 0.05, 1.0), (0.12, 0.03, 0.03), np.full(3, 0.75), tex),
    ], w


def _picture(rng: np.random.Generator, color: np.ndarray) -> tuple[list[_Part], float, float]:
    w = float(rng.uniform(0.4, 0.9))
    h = float(rng.uniform(0.3, 0.7))
    frame = np.clip(color * 0.35, 0, 1)
    canvas = np.clip(1.0 - color * 0.6, 0, 1)  # contrasts with the frame
    return (
        [
            _box((0, 0.0125, 0), (w, 0.025, h), frame, (0.05, 0, 0, 0.05)),
            _box((0, 0.027, 0), (w - 0.08, 0.004, h - 0.08), canvas, (0.15, 0.0, 0.25, 0.06)),
        ],
        w,
        h,
    )


# --------------------------------------------------------------------------------------
# Layout


def _palette(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """``n`` distinct colours: golden-ratio hue steps, so consecutive ones differ most."""
    h0 = float(rng.random())
    out = []
    for i in range(n):
        hue = (h0 + 0.618034 * i) % 1.0
        sat = float(rng.uniform(0.35, 0.8))
        val = float(rng.uniform(0.45, 0.9))
        k = (np.array([5.0, 3.0, 1.0]) + hue * 6.0) % 6.0
        rgb = val - val * sat * np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)
        out.append(rgb)
    return out


def _wall_frames(width: float, depth: float) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Per wall: origin, direction along the wall (x of the group frame) and length.

    A group's y axis points into the room; frames are right-handed with z up.
    """
    return [
        (np.array([0.0, 0.0]), np.array([1.0, 0.0]), width),
        (np.array([width, 0.0]), np.array([0.0, 1.0]), depth),
        (np.array([width, depth]), np.array([-1.0, 0.0]), width),
        (np.array([0.0, depth]), np.array([0.0, -1.0]), depth),
    ]


class _Layout:
    """Rejection sampling of object groups on the floor plan (axis-aligned footprints)."""

    def __init__(self, width: float, depth: float, rng: np.random.Generator) -> None:
        self.width, self.depth, self.rng = width, depth, rng
        self.placed: list[_Placed] = []
        self.blocked: list[np.ndarray] = []  # footprints kept free (door swing)

    def fits(self, items: list[_Placed], margin: float = 0.06) -> bool:
        for it in items:
            x0, x1, y0, y1 = it.aabb[:4]
            if x0 < 0.0 or y0 < 0.0 or x1 > self.width or y1 > self.depth:
                return False
            for other in [p.aabb for p in self.placed] + self.blocked:
                if (
                    x0 < other[1] + margin
                    and other[0] < x1 + margin
                    and y0 < other[3] + margin
                    and other[2] < y1 + margin
                ):
                    return False
        return True

    def on_wall(self, group: list[_Obj], span: float, tries: int = 60) -> list[_Placed] | None:
        """Place a group (x in [0, span] along a wall, y into the room) on some wall."""
        frames = _wall_frames(self.width, self.depth)
        for w in self.rng.permutation(4):
            origin, ex, length = frames[int(w)]
            if span > length - 0.1:
                continue
            yaw = math.atan2(ex[1], ex[0])
            for _ in range(tries):
                s = float(self.rng.uniform(0.05, length - span - 0.05))
                o = origin + s * ex
                items = [_place(obj, float(o[0]), float(o[1]), yaw) for obj in group]
                if self.fits(items):
                    self.placed += items
                    return items
        return None


def _layout(rng: np.random.Generator, width: float, depth: float) -> list[_Placed]:
    """Furnish the room: wall groups first, then the dining set, door, extras, pictures."""
    pal = iter(_palette(rng, 40))
    lay = _Layout(width, depth, rng)
    u = rng.uniform

    def jitter(a: float = 0.06) -> float:
        return float(u(-a, a))

    groups: list[tuple[list[_Obj], float]] = []

    # Sleeping corner: bed along the wall, nightstand at its head with a lamp, a pillow.
    length, bw = float(u(1.9, 2.05)), float(u(0.9, 1.25))
    nw, nd, nh = float(u(0.4, 0.5)), float(u(0.35, 0.42)), float(u(0.5, 0.6))
    head = -1 if rng.random() < 0.5 else 1
    bed_x = nw + 0.03 + length / 2 if head < 0 else length / 2
    ns_x = nw / 2 if head < 0 else length + 0.03 + nw / 2
    bed = _Obj(11, _bed(rng, length, bw, head, next(pal)), bed_x, 0.03 + bw / 2)
    pw = min(0.65, bw - 0.25)
    pillow = _Obj(
        13,
        [_box((0, 0, 0.06), (0.36, pw, 0.12), next(pal), (0.1, 0, 0.0, 0.05))],
        bed_x + head * (length / 2 - 0.3),
        0.03 + bw / 2 + jitter(0.05),
        0.5,
        jitter(0.15),
    )
    stand = _Obj(34, _nightstand(rng, nw, nd, nh, next(pal)), ns_x, 0.03 + nd / 2)
    lamp = _Obj(28, _table_lamp(rng, next(pal)), ns_x + jitter(0.05), 0.03 + nd / 2, nh)
    groups.append(([bed, pillow, stand, lamp], nw + 0.03 + length))

    # Lounge: couch with a floor lamp beside it and a coffee table in front.
    cl, cd = float(u(1.7, 2.0)), float(u(0.8, 0.9))
    couch = _Obj(6, _couch(rng, cl, cd, next(pal)), 0.45 + cl / 2, 0.03 + cd / 2)
    flamp = _Obj(28, _floor_lamp(rng, next(pal)), 0.2, 0.25)
    tl, tw = float(u(0.8, 1.1)), float(u(0.45, 0.55))
    ctable = _Obj(
        24,
        _table(rng, tl, tw, float(u(0.38, 0.45)), next(pal)),
        0.45 + cl / 2 + jitter(0.1),
        0.03 + cd + float(u(0.3, 0.4)) + tw / 2,
        0.0,
        jitter(0.08),
    )
    groups.append(([couch, flamp, ctable], 0.45 + cl))

    # Work corner: desk, monitor, office chair in front of it, a bin beside it.
    dw, dd, dh = float(u(1.1, 1.4)), float(u(0.6, 0.7)), float(u(0.73, 0.77))
    desk = _Obj(9, _desk(rng, dw, dd, dh, next(pal)), dw / 2, 0.03 + dd / 2)
    monitor = _Obj(19, _monitor(rng, next(pal)), dw / 2 + jitter(0.15), 0.03 + 0.2, dh)
    chair = _Obj(
        10,
        _office_chair(rng, next(pal)),
        dw / 2 + jitter(0.2),
        dd + float(u(0.2, 0.35)),
        0.0,
        math.pi + jitter(0.4),
    )
    trash = _Obj(56, _trash_can(rng, next(pal)), dw + 0.25, 0.25)
    groups.append(([desk, monitor, chair, trash], dw + 0.45))

    # Storage: two cabinets side by side (touching), then a bookshelf.
    cw, cdp, ch = float(u(0.5, 0.65)), float(u(0.42, 0.5)), float(u(0.8, 1.0))
    cab1 = _Obj(7, _cabinet(rng, cw, cdp, ch, next(pal)), cw / 2, 0.03 + cdp / 2)
    cab2 = _Obj(7, _cabinet(rng, cw, cdp, ch, next(pal)), cw * 1.5 + 0.005, 0.03 + cdp / 2)
    gap = float(u(0.1, 0.3))
    sw, sd, sh = float(u(0.7, 0.95)), float(u(0.28, 0.36)), float(u(1.6, 1.95))
    shelf = _Obj(18, _bookshelf(rng, sw, sd, sh, next(pal)), 2 * cw + gap + sw / 2, 0.03 + sd / 2)
    groups.append(([cab1, cab2, shelf], 2 * cw + gap + sw))

    # Big groups first: they are the hardest to fit.
    groups.sort(key=lambda g: -g[1])
    for group, span in groups:
        lay.on_wall(group, span)

    # Dining set in the middle: table, chairs pushed in (touching it), a box on top.
    for n_chairs in (4, 3, 2, 0):
        tl, tw, th = float(u(1.1, 1.45)), float(u(0.78, 0.95)), float(u(0.72, 0.77))
        objs = [_Obj(4, _table(rng, tl, tw, th, next(pal)))]
        spots = [(0.0, -1.0, 0.0), (0.0, 1.0, math.pi), (-1.0, 0.0, -math.pi / 2)]
        spots.append((1.0, 0.0, math.pi / 2))
        for sx, sy, yaw in spots[:n_chairs]:
            parts, sd = _chair(rng, next(pal))
            tuck = float(u(0.05, 0.12))  # the seat's front slides under the table top
            cx = sx * (tl / 2 + sd / 2 - tuck) + jitter(0.03)
            cy = sy * (tw / 2 + sd / 2 - tuck) + jitter(0.03)
            objs.append(_Obj(2, parts, cx, cy, 0.0, yaw + jitter(0.12)))
        bs = (float(u(0.2, 0.35)), float(u(0.2, 0.3)), float(u(0.12, 0.25)))
        objs.append(
            _Obj(
                26,
                _cardboard(rng, bs, next(pal)),
                jitter(tl / 2 - 0.25),
                jitter(tw / 2 - 0.2),
                th,
                jitter(0.6),
            )
        )
        done = False
        for _ in range(80):
            yaw = (0.0 if width >= depth else math.pi / 2) + jitter(0.15)
            if rng.random() < 0.25:
                yaw += math.pi / 2
            cx, cy = width / 2 + jitter(0.5), depth / 2 + jitter(0.4)
            items = [_place(o, cx, cy, yaw) for o in objs]
            if lay.fits(items):
                lay.placed += items
                done = True
                break
        if done:
            break

    frames = _wall_frames(width, depth)

    # Door: flat on a wall, with its swing area kept free of other objects.
    parts, dwid = _door(rng, next(pal))
    for _ in range(200):
        w = int(rng.integers(4))
        origin, ex, length = frames[w]
        s = float(u(0.1 + dwid / 2, length - 0.1 - dwid / 2))
        o = origin + s * ex
        yaw = math.atan2(ex[1], ex[0])
        item = _place(_Obj(5, parts), float(o[0]), float(o[1]), yaw)
        swing = _place(
            _Obj(0, [_box((0, 0.45, 0.5), (dwid, 0.9, 1.0), np.zeros(3), (0, 0, 0, 1))]),
            float(o[0]),
            float(o[1]),
            yaw,
        )
        if lay.fits([swing], margin=0.02):
            lay.placed.append(item)
            lay.blocked.append(swing.aabb)
            break

    # Extras near the walls: a stack of two boxes (touching), a plant.
    b1 = (float(u(0.35, 0.55)), float(u(0.3, 0.45)), float(u(0.25, 0.4)))
    b2 = (b1[0] * float(u(0.6, 0.85)), b1[1] * float(u(0.6, 0.85)), float(u(0.15, 0.3)))
    box1 = _Obj(26, _cardboard(rng, b1, next(pal)), 0.0, 0.0)
    box2 = _Obj(
        26, _cardboard(rng, b2, next(pal)), jitter(0.04), jitter(0.04), b1[2] + 0.004, jitter(0.3)
    )
    plant = _Obj(40, _plant(rng, next(pal)))
    for group, reach in (([box1, box2], 0.3), ([plant], 0.3)):
        for _ in range(200):
            w = int(rng.integers(4))
            origin, ex, length = frames[w]
            s = float(u(0.3, length - 0.3))
            o = origin + s * ex + np.array([-ex[1], ex[0]]) * float(u(0.3, 0.3 + reach))
            yaw = math.atan2(ex[1], ex[0]) + jitter(0.3)
            items = [_place(obj, float(o[0]), float(o[1]), yaw) for obj in group]
            if lay.fits(items):
                lay.placed += items
                break

    # Pictures: on a wall above whatever is lower than them.
    for _ in range(2):
        parts, pw, ph = _picture(rng, next(pal))
        for _ in range(200):
            w = int(rng.integers(4))
            origin, ex, length = frames[w]
            s = float(u(0.1 + pw / 2, length - 0.1 - pw / 2))
            zc = float(u(1.35, 1.75))
            o = origin + s * ex
            yaw = math.atan2(ex[1], ex[0])
            item = _place(_Obj(15, parts, 0.0, 0.0, zc), float(o[0]), float(o[1]), yaw)
            x0, x1, y0, y1 = item.aabb[:4]
            clash = any(
                x0 < b[1] + 0.05
                and b[0] < x1 + 0.05
                and y0 < b[3] + 0.3
                and b[2] < y1 + 0.3
                and b[5] > zc - ph / 2 - 0.1
                for b in [p.aabb for p in lay.placed]
            )
            if not clash:
                lay.placed.append(item)
                break
    return lay.placed


def _room_table(
    rng: np.random.Generator, width: float, depth: float, height: float, placed: list[_Placed]
) -> tuple[_PrimTable, list[SynthObject]]:
    """Primitive arrays and the instance list: floor = 1, walls 2..5, then the objects."""
    t = 0.1
    floor_color = _palette(rng, 1)[0] * 0.6 + 0.15
    wall_base = np.clip(_palette(rng, 1)[0] * 0.25 + 0.6, 0, 1)
    floor_tex = (0.08, 0.0, 0.18, float(rng.uniform(0.3, 0.6)))
    rows: list[tuple[int, np.ndarray, np.ndarray, np.ndarray, int, np.ndarray, tuple]] = []
    eye = np.eye(3)
    rows.append(
        (
            _BOX,
            np.array([width / 2, depth / 2, -t / 2]),
            eye,
            np.array([width / 2, depth / 2, t / 2]),
            1,
            floor_color,
            floor_tex,
        )
    )
    # The ceiling closes the room for the ray caster but is no instance (id 0): the
    # trajectory never looks up enough to see it.
    rows.append(
        (
            _BOX,
            np.array([width / 2, depth / 2, height + t / 2]),
            eye,
            np.array([width / 2, depth / 2, t / 2]),
            0,
            np.full(3, 0.9),
            (0.0, 0.0, 0.0, 1.0),
        )
    )
    walls = [
        (np.array([-t / 2, depth / 2, height / 2]), np.array([t / 2, depth / 2, height / 2])),
        (
            np.array([width + t / 2, depth / 2, height / 2]),
            np.array([t / 2, depth / 2, height / 2]),
        ),
        (np.array([width / 2, -t / 2, height / 2]), np.array([width / 2, t / 2, height / 2])),
        (
            np.array([width / 2, depth + t / 2, height / 2]),
            np.array([width / 2, t / 2, height / 2]),
        ),
    ]
    for k, (c, h) in enumerate(walls):
        # Each wall its own slightly different paint, so walls meet at visible seams.
        shade = wall_base * float(rng.uniform(0.85, 1.05)) + rng.uniform(-0.04, 0.04, 3)
        rows.append((_BOX, c, eye, h, 2 + k, np.clip(shade, 0, 1), (0.07, 0.0, 0.0, 0.05)))
    objects = [SynthObject(1, 3, CLASS_NAMES[3])]
    objects += [SynthObject(2 + k, 1, CLASS_NAMES[1]) for k in range(4)]
    for obj in placed:
        inst = len(objects) + 1
        objects.append(SynthObject(inst, obj.class_id, CLASS_NAMES[obj.class_id]))
        for kind, center, rot, half, color, tex in obj.prims:
            rows.append((kind, center, rot, half, inst, color, tex))
    table = _PrimTable(
        kind=np.array([r[0] for r in rows], dtype=np.int8),
        center=np.array([r[1] for r in rows], dtype=np.float32),
        rot=np.array([r[2] for r in rows], dtype=np.float32),
        half=np.array([r[3] for r in rows], dtype=np.float32),
        instance=np.array([r[4] for r in rows], dtype=np.int32),
        color=np.array([r[5] for r in rows], dtype=np.float32),
        tex=np.array([r[6] for r in rows], dtype=np.float32),
        salt=(np.arange(len(rows), dtype=np.uint32) + np.uint32(1)) * np.uint32(0x27D4EB2F),
    )
    return table, objects


# --------------------------------------------------------------------------------------
# Camera


def _camera(size: tuple[int, int], fov_x_deg: float) -> Intrinsics:
    """Intrinsics of an image of ``size`` (height, width) with the given field of view."""
    h, w = size
    f = round(w / 2 / math.tan(math.radians(fov_x_deg) / 2), 4)
    # A principal point a little off-centre, as in real calibrations, so that code which
    # assumes the image centre shows up in tests.
    return Intrinsics(
        f, f, round((w - 1) / 2 + 0.004 * w, 4), round((h - 1) / 2 - 0.003 * h, 4), w, h
    )


def _intrinsics(config: SynthConfig) -> tuple[Intrinsics, Intrinsics]:
    """Colour intrinsics from the field of view; depth = the same camera, scaled."""
    color = _camera(config.color_size, config.fov_x_deg)
    hd, wd = config.depth_size
    return color, color.scaled(wd, hd)


def _look(position: np.ndarray, yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Camera-to-world pose looking along ``yaw`` (from +x), ``pitch`` down, ``roll``."""
    cp, sp = math.cos(pitch), math.sin(pitch)
    fwd = np.array([cp * math.cos(yaw), cp * math.sin(yaw), -sp])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    down = np.cross(fwd, right)
    cr, sr = math.cos(roll), math.sin(roll)
    x = cr * right + sr * down
    y = -sr * right + cr * down
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = x, y, fwd, position
    return pose


def _key_step(frames: int) -> int:
    """Frames from one key pose of the trajectory to the next: the segmentation tool's
    default frame step (:data:`JUMP`) once there are enough frames for ~30 key poses."""
    return max(1, min(JUMP, frames // 30))


def _wrap(angle: float) -> float:
    """An angle in [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def _trajectory(
    rng: np.random.Generator,
    config: SynthConfig,
    table: _PrimTable,
    room: np.ndarray,
    placed: list[_Placed],
) -> np.ndarray:
    """Camera poses, (T, 4, 4) float64: a smooth video through ~30 key poses.

    Key pose ``k`` is frame ``k * step`` (``step`` = :func:`_key_step`, 10 at the
    default 300 frames, so the frames a segmenter reads at its default step are exactly
    the key poses); the frames between are interpolated, positions on a closed
    Catmull-Rom spline and orientations by quaternion slerp, so consecutive frames are
    a few cm and a few degrees apart and the video ends where it started.

    The key poses make two loops around the room (see :func:`_key_poses`): the first
    on an ellipse about 1 m inside the walls looking across the room, the second a
    little further in and planned for coverage.
    """
    n = config.frames
    step = _key_step(n)
    n_keys = -(-n // step)
    keys, fallback = _key_poses(rng, config, table, room, placed, n_keys)
    width, depth = float(room[0]), float(room[1])
    while True:
        poses = _interpolate(keys, n, step)
        # A planned key pulled towards its object may bring the path between two keys
        # near a tall object: such keys go back to their viewpoint on the loop.
        bad = {
            int(f // step) + d
            for f in range(n)
            if not _clear(poses[f, :3, 3], placed, width, depth)
            for d in (0, 1)
        }
        changed = [k % n_keys for k in bad if k % n_keys in fallback]
        if not changed:
            return poses
        for k in changed:
            keys[k] = fallback.pop(k)


def _clear(pos: np.ndarray, placed: list[_Placed], width: float, depth: float) -> bool:
    """Whether a camera here is inside the room and away from anything as tall as it."""
    if not (0.3 < pos[0] < width - 0.3 and 0.3 < pos[1] < depth - 0.3):
        return False
    for o in placed:
        if o.aabb[5] > pos[2] - 0.3:
            gx = max(o.aabb[0] - pos[0], 0.0, pos[0] - o.aabb[1])
            gy = max(o.aabb[2] - pos[1], 0.0, pos[1] - o.aabb[3])
            if math.hypot(gx, gy) < 0.25:
                return False
    return True


def _interpolate(keys: list[np.ndarray], n: int, step: int) -> np.ndarray:
    """``n`` poses through cyclic key poses, key ``k`` at frame ``k * step``.

    Positions: uniform Catmull-Rom spline (passes through the keys, continuous
    velocity); orientations: slerp between consecutive keys.
    """
    k = len(keys)
    key = np.array(keys)
    f = np.arange(n)
    seg = f // step
    s = ((f % step) / step)[:, None]
    pts = key[:, :3, 3]
    p0, p1, p2, p3 = (pts[(seg + d) % k] for d in (-1, 0, 1, 2))
    pos = 0.5 * (
        2 * p1
        + (p2 - p0) * s
        + (2 * p0 - 5 * p1 + 4 * p2 - p3) * s**2
        + (3 * p1 - p0 - 3 * p2 + p3) * s**3
    )
    q = Rotation.from_matrix(key[:, :3, :3]).as_quat()
    qa, qb = q[seg], q[(seg + 1) % k]
    dot = np.sum(qa * qb, axis=1, keepdims=True)
    qb = np.where(dot < 0, -qb, qb)  # the shorter way round
    angle = np.arccos(np.clip(np.abs(dot), 0.0, 1.0))
    small = angle < 1e-6
    sin = np.where(small, 1.0, np.sin(angle))
    wa = np.where(small, 1.0 - s, np.sin((1.0 - s) * angle) / sin)
    wb = np.where(small, s, np.sin(s * angle) / sin)
    quat = wa * qa + wb * qb
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.from_quat(quat).as_matrix()
    poses[:, :3, 3] = pos
    return poses


def _key_poses(
    rng: np.random.Generator,
    config: SynthConfig,
    table: _PrimTable,
    room: np.ndarray,
    placed: list[_Placed],
    n_keys: int,
) -> tuple[list[np.ndarray], dict[int, np.ndarray]]:
    """Key poses of the trajectory, and a fallback for those pulled off the loop.

    Keys advance evenly in angle about the room's centre, two turns in all. The first
    half looks across the room. The second half is planned for coverage: each key looks
    at the object seen in the fewest keys so far among those it can turn to (a key
    turns at most :data:`_MAX_TURN` from the previous one, so the video stays smooth),
    from the best of a few viewpoints near its place on the loop (checked with a coarse
    render), pulled towards the object where it is hidden from the loop. So objects
    tucked into corners or behind others get their views too.

    The camera stays above everything but the tall objects, which stand against the
    walls, out of its way. Pitch stays >= ~17 degrees so that (for 4:3 images and the
    default field of view) no ray reaches the ceiling.
    """
    n1 = (n_keys + 1) // 2
    width, depth = float(room[0]), float(room[1])
    cx, cy = width / 2, depth / 2
    a, b = width / 2 - 1.0, depth / 2 - 1.0
    phase = float(rng.uniform(0, 2 * math.pi))
    d_th = 4 * math.pi / max(n_keys, 2)
    keys: list[np.ndarray] = []
    yaws: list[float] = []
    pitches: list[float] = []
    for i in range(n1):
        th = phase + d_th * i
        z = config.camera_height + float(rng.uniform(-0.07, 0.07))
        pos = np.array([cx + a * math.cos(th), cy + b * math.sin(th), z])
        pos[:2] += rng.uniform(-0.05, 0.05, 2)
        yaw = th + math.pi + math.radians(25) * math.sin(2 * th + phase)
        pitch = math.radians(22 + 4 * math.sin(3 * th))
        keys.append(_look(pos, yaw, pitch, math.radians(float(rng.uniform(-3, 3)))))
        yaws.append(yaw)
        pitches.append(pitch)
    fallback: dict[int, np.ndarray] = {}
    if n_keys == n1 or not placed:
        return keys, fallback

    # Coverage bookkeeping on coarse renders, independent of the image sizes (so the
    # trajectory is too).
    hd, wd = config.depth_size
    low = _camera((max(12, round(80 * hd / wd)), 80), config.fov_x_deg)
    rays = _pixel_rays(low)
    n_inst = int(table.instance.max())
    min_px = max(2, low.width * low.height // 1000)

    def seen(pose: np.ndarray) -> np.ndarray:
        _, pid, _ = _cast(table, room, pose, low, rays)
        return np.bincount(table.instance[pid].ravel(), minlength=n_inst + 1)

    frames_seen = np.zeros(n_inst + 1, np.int64)
    for pose in keys:
        frames_seen += seen(pose) >= min_px
    first = 6  # instances 1..5 are the floor and the walls: seen anyway
    centres = [
        ((o.aabb[0] + o.aabb[1]) / 2, (o.aabb[2] + o.aabb[3]) / 2, (o.aabb[4] + o.aabb[5]) / 2)
        for o in placed
    ]
    max_turn = math.radians(_MAX_TURN)
    for k in range(n1, n_keys):
        th0 = phase + d_th * k
        prev_yaw, prev_pitch = yaws[-1], pitches[-1]
        # The next key (the first, at the end) bounds the turn too.
        next_yaw = yaws[0] if k == n_keys - 1 else None
        home = np.array([cx + 0.85 * a * math.cos(th0), cy + 0.85 * b * math.sin(th0)])

        def reachable(yaw: float, prev_yaw: float = prev_yaw, nxt: float | None = next_yaw) -> bool:
            ok = abs(_wrap(yaw - prev_yaw)) <= max_turn
            return ok and (nxt is None or abs(_wrap(nxt - yaw)) <= max_turn)

        order = np.argsort(frames_seen[first:], kind="stable")
        inst = -1
        for j in order:
            tx, ty, _ = centres[int(j)]
            if reachable(math.atan2(ty - home[1], tx - home[0])):
                inst = first + int(j)
                break
        best: tuple[int, float, float, np.ndarray, np.ndarray, bool] | None = None
        # Viewpoints on the loop beside the object; if none sees it well (it is hidden
        # behind something from there), also viewpoints nearer to it, looking down steeply.
        for pull in (0.0, 0.5) if inst >= 0 else (0.0,):
            if best is not None and best[0] >= 4 * min_px:
                break
            for offset in (-0.25, 0.0, 0.25):
                th = th0 + offset * d_th + float(rng.uniform(-0.02, 0.02))
                z = config.camera_height + float(rng.uniform(-0.07, 0.07))
                pos = np.array([cx + 0.85 * a * math.cos(th), cy + 0.85 * b * math.sin(th), z])
                roll = math.radians(float(rng.uniform(-3, 3)))
                if inst < 0:  # nothing to turn to: look as far across as the turn allows
                    turn = _wrap(th + math.pi - prev_yaw)
                    yaw = prev_yaw + max(-max_turn, min(max_turn, turn))
                    pitch = math.radians(24)
                else:
                    tx, ty, tz = centres[inst - first]
                    pos[:2] += pull * (np.array([tx, ty]) - pos[:2])
                    if pull > 0 and not _clear(pos, placed, width, depth):
                        continue
                    dx, dy = tx - pos[0], ty - pos[1]
                    yaw = math.atan2(dy, dx) + math.radians(float(rng.uniform(-6, 6)))
                    if not reachable(yaw):
                        continue
                    pitch = math.atan2(z - tz, math.hypot(dx, dy))
                    lo, hi = max(20.0, math.degrees(prev_pitch) - 30), math.degrees(prev_pitch) + 30
                    pitch = min(max(pitch, math.radians(lo)), math.radians(min(hi, 70.0)))
                pose = _look(pos, yaw, pitch, roll)
                counts = seen(pose)
                score = int(counts[inst]) if inst >= 0 else 0
                if best is None or score > best[0]:
                    best = (score, yaw, pitch, pose, counts, pull > 0)
        if best is None:  # every viewpoint ruled out: the plain loop view
            yaw = prev_yaw + max(-max_turn, min(max_turn, _wrap(th0 + math.pi - prev_yaw)))
            pose = _look(np.array([*home, config.camera_height]), yaw, math.radians(24), 0.0)
            best = (0, yaw, math.radians(24), pose, seen(pose), False)
        score, yaw, pitch, pose, counts, pulled = best
        frames_seen += counts >= min_px
        if inst >= 0:
            # Move on from an object that stays hard to see rather than spend every key on it.
            frames_seen[inst] += 1 if score >= min_px else 3
        if pulled:
            home_pose = pose.copy()
            home_pose[:2, 3] = home
            fallback[len(keys)] = home_pose
        keys.append(pose)
        yaws.append(yaw)
        pitches.append(pitch)
    return keys, fallback


def _pixel_rays(k: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame ray directions per pixel, with z = 1 so that a ray's parameter t is
    the depth. Returns the x and y components, two (H, W) float32 arrays.

    Rays are kept as separate component arrays (structure of arrays) throughout:
    numpy is far faster on long 1-D arithmetic than on (n, 3) matmuls and reductions.
    """
    u = ((np.arange(k.width, dtype=np.float64) - k.cx) / k.fx).astype(np.float32)
    v = ((np.arange(k.height, dtype=np.float64) - k.cy) / k.fy).astype(np.float32)
    rx = np.ascontiguousarray(np.broadcast_to(u[None, :], (k.height, k.width)))
    ry = np.ascontiguousarray(np.broadcast_to(v[:, None], (k.height, k.width)))
    return rx, ry


# --------------------------------------------------------------------------------------
# Ray casting


_EDGES = np.array([(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1])


def _screen_rects(table: _PrimTable, pose: np.ndarray, k: Intrinsics) -> np.ndarray:
    """Per primitive, the pixel rectangle (v0, v1, u0, u1) its bounding box covers
    after clipping at the near plane; v0 == v1 for primitives out of view. (P, 4) int.
    """
    rot, origin = pose[:3, :3], pose[:3, 3]
    cam = (table.corners - origin) @ rot  # (P, 8, 3), world -> camera
    z = cam[..., 2]
    # Points of the clipped box: corners in front of the near plane, plus where the
    # box edges cross it (their projections may lie far outside the image: clipped).
    pa, pb = cam[:, _EDGES[:, 0]], cam[:, _EDGES[:, 1]]
    za, zb = pa[..., 2], pb[..., 2]
    crosses = (za - _NEAR) * (zb - _NEAR) < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(crosses, (_NEAR - za) / np.where(crosses, zb - za, 1.0), 0.0)
    cut = pa + s[..., None] * (pb - pa)
    pts = np.concatenate([cam, cut], axis=1)
    ok = np.concatenate([z > _NEAR, crosses], axis=1)
    zz = np.where(ok, pts[..., 2], 1.0)
    big = 1e6  # keep projections of near-plane points finite before the int cast
    u = np.clip(k.fx * pts[..., 0] / zz + k.cx, -big, big)
    v = np.clip(k.fy * pts[..., 1] / zz + k.cy, -big, big)
    u0 = np.where(ok, u, big).min(axis=1)
    u1 = np.where(ok, u, -big).max(axis=1)
    v0 = np.where(ok, v, big).min(axis=1)
    v1 = np.where(ok, v, -big).max(axis=1)
    rect = np.stack(
        [
            np.clip(np.floor(v0), 0, k.height),
            np.clip(np.ceil(v1) + 1, 0, k.height),
            np.clip(np.floor(u0), 0, k.width),
            np.clip(np.ceil(u1) + 1, 0, k.width),
        ],
        axis=1,
    ).astype(np.int64)
    empty = (rect[:, 0] >= rect[:, 1]) | (rect[:, 2] >= rect[:, 3])
    rect[empty, 1] = rect[empty, 0]
    return rect


def _local_frame(
    table: _PrimTable, p: int, rot: np.ndarray, origin: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Camera -> primitive-local rotation (3, 3) and the camera centre in local coordinates."""
    r_p = table.rot[p]
    return r_p.T @ rot, r_p.T @ (origin - table.center[p])


def _intersect(
    kind: int, m: np.ndarray, o: np.ndarray, half: np.ndarray, rx: np.ndarray, ry: np.ndarray
) -> np.ndarray:
    """Entry distance of the rays ``o + t m (rx, ry, 1)`` into a box or a cylinder (axis
    = local z), in the primitive's local frame; inf where missed or behind the camera.

    Parameters
    ----------
    kind : int
        ``_BOX`` or ``_CYL``.
    m : (3, 3) float32
        Camera -> local rotation.
    o : (3,) float32
        Camera centre in local coordinates.
    half : (3,) float32
        Half sizes (cylinder: radius, radius, half height).
    rx, ry : (h, w) float32
        Camera-frame ray components (z = 1).

    Returns
    -------
    (h, w) float32
        Depth of the hit.
    """
    d = [m[i, 0] * rx + m[i, 1] * ry + m[i, 2] for i in range(3)]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if kind == _BOX:
            # Slab method: the ray is inside the box between the latest entry and the
            # earliest exit over the three pairs of parallel faces.
            t_in = t_out = None
            for i in range(3):
                inv = 1.0 / d[i]
                ta = (-half[i] - o[i]) * inv
                tb = (half[i] - o[i]) * inv
                lo, hi = np.minimum(ta, tb), np.maximum(ta, tb)
                t_in = lo if t_in is None else np.maximum(t_in, lo)
                t_out = hi if t_out is None else np.minimum(t_out, hi)
        else:
            # The z slab intersected with the infinite cylinder x^2 + y^2 <= r^2.
            inv = 1.0 / d[2]
            ta = (-half[2] - o[2]) * inv
            tb = (half[2] - o[2]) * inv
            a = d[0] * d[0] + d[1] * d[1]
            b = o[0] * d[0] + o[1] * d[1]
            c = o[0] * o[0] + o[1] * o[1] - half[0] * half[0]
            disc = b * b - a * c
            root = np.sqrt(np.maximum(disc, 0.0))
            miss = disc < 0
            tr1 = np.where(miss, np.inf, (-b - root) / a)
            tr2 = np.where(miss, -np.inf, (-b + root) / a)
            t_in = np.maximum(np.minimum(ta, tb), tr1)
            t_out = np.minimum(np.maximum(ta, tb), tr2)
        assert t_in is not None and t_out is not None
        hit = (t_in <= t_out) & (t_in > _NEAR)
    return np.where(hit, t_in, np.float32(np.inf))


def _cast(
    table: _PrimTable,
    room: np.ndarray,
    pose: np.ndarray,
    k: Intrinsics,
    rays: tuple[np.ndarray, np.ndarray],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest hit per pixel.

    Returns
    -------
    t : (H, W) float32
        Depth (z in the camera frame) of the closest surface.
    pid : (H, W) int32
        Its primitive id (0..5: room faces).
    rects : (P, 4) int64
        Screen rectangles of the primitives (see :func:`_screen_rects`).
    """
    rx, ry = rays
    rot = pose[:3, :3].astype(np.float32)
    origin = pose[:3, 3].astype(np.float32)
    # Inside the room box every ray leaves through exactly one face: the smallest exit
    # distance over the three axes. Cheap, and it is the background of every pixel.
    best_t: np.ndarray | None = None
    best_id: np.ndarray | None = None
    for axis, base in ((0, 2), (1, 4), (2, 0)):  # face ids: x -> 2/3, y -> 4/5, z -> 0/1
        dw = rot[axis, 0] * rx + rot[axis, 1] * ry + rot[axis, 2]
        forward = dw >= 0
        with np.errstate(divide="ignore", invalid="ignore"):
            ti = (np.where(forward, room[axis], np.float32(0.0)) - origin[axis]) / dw
        ti = np.where(ti > 0, ti, np.float32(np.inf))  # a -0.0 direction gives -inf
        fid = np.where(forward, np.int32(base + 1), np.int32(base))
        if best_t is None or best_id is None:
            best_t, best_id = ti, fid
        else:
            closer = ti < best_t
            best_t = np.where(closer, ti, best_t)
            best_id = np.where(closer, fid, best_id)
    assert best_t is not None and best_id is not None
    best_t = best_t.astype(np.float32, copy=False)
    best_id = best_id.astype(np.int32, copy=False)
    rects = _screen_rects(table, pose, k)
    for p in range(6, table.kind.shape[0]):
        v0, v1, u0, u1 = rects[p]
        if v0 >= v1:
            continue
        m, o = _local_frame(table, p, rot, origin)
        tp = _intersect(int(table.kind[p]), m, o, table.half[p], rx[v0:v1, u0:u1], ry[v0:v1, u0:u1])
        sub_t = best_t[v0:v1, u0:u1]
        closer = tp < sub_t
        np.copyto(sub_t, tp, where=closer)
        np.copyto(best_id[v0:v1, u0:u1], np.int32(p), where=closer)
    return best_t, best_id, rects


def _hash01(ix: np.ndarray, iy: np.ndarray, iz: np.ndarray, salt: np.uint32) -> np.ndarray:
    """Deterministic pseudo-random value in [0, 1) per integer cell.

    ix, iy, iz : (n,) int32 cell coordinates. Returns (n,) float32.
    """
    h = ix.view(np.uint32) * np.uint32(0x9E3779B1)
    h ^= iy.view(np.uint32) * np.uint32(0x85EBCA77)
    h ^= iz.view(np.uint32) * np.uint32(0xC2B2AE3D)
    h ^= salt
    # murmur3 finaliser: neighbouring cells get unrelated values.
    h ^= h >> np.uint32(16)
    h *= np.uint32(0x85EBCA6B)
    h ^= h >> np.uint32(13)
    h *= np.uint32(0xC2B2AE35)
    h ^= h >> np.uint32(16)
    return (h >> np.uint32(8)).astype(np.float32) * np.float32(1.0 / (1 << 24))


def _light(nx: np.ndarray, ny: np.ndarray, nz: np.ndarray) -> np.ndarray:
    """Diffuse lighting of world normals: ambient + key light + fill light."""
    key = nx * _LIGHT_KEY[0] + ny * _LIGHT_KEY[1] + nz * _LIGHT_KEY[2]
    fill = nx * _LIGHT_FILL[0] + ny * _LIGHT_FILL[1] + nz * _LIGHT_FILL[2]
    return 0.38 + 0.47 * np.maximum(key, 0.0) + 0.22 * np.maximum(fill, 0.0)


def _shade(
    table: _PrimTable,
    pose: np.ndarray,
    rays: tuple[np.ndarray, np.ndarray],
    t: np.ndarray,
    pid: np.ndarray,
    rects: np.ndarray,
) -> np.ndarray:
    """Colour of each hit: base colour x face lighting x procedural texture.

    Each primitive shades only the pixels it won inside its screen rectangle, in its
    own local frame (where texture coordinates and face normals are simple). Pixels
    are addressed by flat index: far faster in numpy than boolean-mask indexing.

    Returns
    -------
    (H, W, 3) uint8
    """
    h_img, w_img = t.shape
    rx, ry, t_flat, pid_flat = rays[0].reshape(-1), rays[1].reshape(-1), t.reshape(-1), pid
    rot = pose[:3, :3].astype(np.float32)
    origin = pose[:3, 3].astype(np.float32)
    shade = np.zeros(h_img * w_img, np.float32)
    for p in range(table.kind.shape[0]):
        v0, v1, u0, u1 = (0, h_img, 0, w_img) if p < 6 else rects[p]
        if v0 >= v1:
            continue
        idx = np.flatnonzero(pid_flat[v0:v1, u0:u1] == p)
        if idx.shape[0] == 0:
            continue
        if u1 - u0 != w_img:  # rectangle index -> image index
            idx = (idx // (u1 - u0) + v0) * w_img + idx % (u1 - u0) + u0
        else:
            idx += v0 * w_img
        ts, xs, ys = t_flat[idx], rx[idx], ry[idx]
        m, o = _local_frame(table, p, rot, origin)
        local = [o[i] + ts * (m[i, 0] * xs + m[i, 1] * ys + m[i, 2]) for i in range(3)]
        half = table.half[p]
        q = [local[i] / half[i] for i in range(3)]
        aq = [np.abs(qi) for qi in q]
        r_p = table.rot[p]
        if table.kind[p] == _BOX:
            # The face hit is the local axis where the point is furthest out.
            is_x = (aq[0] >= aq[1]) & (aq[0] >= aq[2])
            is_y = ~is_x & (aq[1] >= aq[2])
            is_z = ~(is_x | is_y)
            neg = (is_x & (q[0] < 0)) | (is_y & (q[1] < 0)) | (is_z & (q[2] < 0))
            face = 2 * (is_y.view(np.int8) + 2 * is_z.view(np.int8)) + neg.view(np.int8)
            light = table.face_light[p][face]
            # Texture coordinates in the face's plane (the normal coordinate is ~ +-half
            # and would flicker between cells through rounding).
            uvw = [
                np.where(flag, 0.0, c) for flag, c in zip((is_x, is_y, is_z), local, strict=True)
            ]
        else:
            radial = np.sqrt(q[0] * q[0] + q[1] * q[1])
            inv_r = 1.0 / np.maximum(radial, 1e-6)
            nlx, nly = q[0] * inv_r, q[1] * inv_r
            side = _light(
                r_p[0, 0] * nlx + r_p[0, 1] * nly,
                r_p[1, 0] * nlx + r_p[1, 1] * nly,
                r_p[2, 0] * nlx + r_p[2, 1] * nly,
            )
            cap = table.face_light[p][4 + (q[2] < 0).view(np.int8)]
            light = np.where(radial > aq[2], side, cap)
            uvw = local
        noise_amp, stripe_amp, checker_amp, scale = (float(x) for x in table.tex[p])
        pattern: np.ndarray = np.ones(ts.shape[0], np.float32)
        if noise_amp > 0:
            cell = scale / 3.0
            cells = [np.floor(c / cell).astype(np.int32) for c in uvw]
            noise = _hash01(cells[0], cells[1], cells[2], np.uint32(table.salt[p]))
            pattern += 2.0 * noise_amp * (noise - 0.5)
        if stripe_amp > 0:
            wobble = 0.35 * np.sin(uvw[1] * (2 * np.pi / (3 * scale)))
            pattern += stripe_amp * np.sin(2 * np.pi * (uvw[0] / scale + wobble))
        if checker_amp > 0:
            parity = sum(np.floor(c / scale).astype(np.int64) for c in uvw)
            pattern -= checker_amp * (np.asarray(parity) & 1)
        shade[idx] = light * pattern
    # Base colours scaled to 0..255 (+ 0.5 to round), times the shade, clipped.
    rgb = table.color[pid.reshape(-1)] * np.float32(255.0)
    rgb *= shade[:, None]
    np.clip(rgb, 0.0, 255.0, out=rgb)
    rgb += np.float32(0.5)
    return rgb.astype(np.uint8).reshape(h_img, w_img, 3)


# --------------------------------------------------------------------------------------
# Sensor model and fusion


def _holes(rng: np.random.Generator, shape: tuple[int, ...], fraction: float) -> np.ndarray:
    """(T, H, W) bool: per frame, blobs covering ``fraction`` of the pixels (smoothed
    noise at half resolution, thresholded at its per-frame quantile, upsampled)."""
    if fraction <= 0:
        return np.zeros(shape, dtype=bool)
    t, h, w = shape
    hl, wl = (h + 1) // 2, (w + 1) // 2
    sigma = max(hl, wl) / 80.0  # blobs of a few pixels at 320 x 240, scaling with the image
    noise = rng.standard_normal((t, hl, wl), dtype=np.float32)
    noise = ndimage.gaussian_filter(noise, (0.0, sigma, sigma), truncate=3.0)
    flat = noise.reshape(t, hl * wl)
    rank = min(hl * wl - 1, int(round((1.0 - fraction) * (hl * wl - 1))))
    threshold = np.partition(flat, rank, axis=1)[:, rank : rank + 1]
    low = (flat > threshold).reshape(t, hl, wl)
    return low.repeat(2, axis=1).repeat(2, axis=2)[:, :h, :w]


def _fuse(
    depths: np.ndarray,
    masks: np.ndarray,
    colors: np.ndarray,
    poses: np.ndarray,
    k: Intrinsics,
    room: np.ndarray,
    voxel: float,
    n_instances: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fuse exact depth frames into a voxel-downsampled cloud, as a scanner would.

    One pass over chunks of frames (small arrays: fresh large allocations are slow):
    a dense voxel -> index table, numbered as voxels first appear, and ``np.bincount``
    sums; no sorting of the samples.

    Parameters
    ----------
    depths : (T, H, W) float32
        Exact depth, 0 where nothing was measured.
    masks : (T, H, W) uint16
        Instance per pixel.
    colors : (T, H, W, 3) uint8
        Colour per pixel (rendered on the depth pixel grid).
    poses : (T, 4, 4) float64
        Camera-to-world.
    k : Intrinsics
        Intrinsics of the depth images.
    room : (3,) float
        Room size; all points lie in ``[0, room]``.
    voxel : float
        Voxel size, metres.
    n_instances : int
        Largest instance id.

    Returns
    -------
    points : (N, 3) float32
        Mean position of the samples in each occupied voxel (voxels in grid order).
    colors : (N, 3) uint8
        Mean colour of the samples.
    instances : (N,) int32
        The majority instance of the voxel's samples (the lowest id on ties).
    """
    t_frames = depths.shape[0]
    rx, ry = (r.reshape(1, -1) for r in _pixel_rays(k))
    rot = poses[:, :3, :3].astype(np.float32)
    trans = poses[:, :3, 3].astype(np.float32)
    # The grid is offset by an odd fraction of a voxel so that the room's planes
    # (x = 0, z = 0, ...) do not fall on voxel boundaries and split into two layers.
    offset = np.float32(0.37 * voxel + voxel)  # +1 voxel: points a hair below 0 stay in
    inv_voxel = np.float32(1.0 / voxel)
    dims = np.floor((np.asarray(room, np.float64) + offset) / voxel).astype(np.int64) + 2
    lut = np.full(int(np.prod(dims)), -1, np.int32)
    n_vox = 0
    # count, x, y, z, r, g, b
    sums: list[np.ndarray] = [np.zeros(0, np.int64)] + [np.zeros(0) for _ in range(6)]
    first: list[np.ndarray] = []  # instance of each voxel's first sample
    odd_vox: list[np.ndarray] = []  # samples whose instance differs from that
    odd_ins: list[np.ndarray] = []
    chunk = max(1, (1 << 19) // max(1, rx.shape[1]))  # ~0.5 M samples
    for f0 in range(0, t_frames, chunk):
        fs = slice(f0, min(t_frames, f0 + chunk))
        z = depths[fs].reshape(-1, rx.shape[1])
        cx, cy = rx * z, ry * z
        ok = (z > 0).reshape(-1)
        sel = np.flatnonzero(ok) if not ok.all() else None
        key = np.zeros(z.size, np.int64)
        xyz: list[np.ndarray] = []
        for i in range(3):
            w = rot[fs, i, 0, None] * cx
            w += rot[fs, i, 1, None] * cy
            w += rot[fs, i, 2, None] * z
            w += trans[fs, i, None]
            w = w.reshape(-1)
            xyz.append(w)
            g = np.floor((w + offset) * inv_voxel)
            np.clip(g, 0, dims[i] - 1, out=g)
            key *= dims[i]
            key += g.astype(np.int64)
        ins = masks[fs].reshape(-1)
        rgb = colors[fs].reshape(-1, 3)
        if sel is not None:
            key, ins, rgb = key[sel], ins[sel], rgb[sel]
            xyz = [w[sel] for w in xyz]
        inv = lut[key]
        new = inv < 0
        if new.any():
            new_keys, at = np.unique(key[new], return_index=True)
            lut[new_keys] = np.arange(n_vox, n_vox + new_keys.shape[0], dtype=np.int32)
            first.append(ins[np.flatnonzero(new)[at]])
            n_vox += new_keys.shape[0]
            inv = lut[key]
        weights = [None, *xyz, rgb[:, 0], rgb[:, 1], rgb[:, 2]]
        for j, wt in enumerate(weights):
            add = np.bincount(inv, weights=wt, minlength=n_vox)
            add[: sums[j].shape[0]] += sums[j]
            sums[j] = add
        first_ins = np.concatenate(first)
        odd = np.flatnonzero(ins != first_ins[inv])
        odd_vox.append(inv[odd])
        odd_ins.append(ins[odd])
    counts = sums[0]
    first_ins = np.concatenate(first).astype(np.int64)
    instances = first_ins.astype(np.int32)
    ov, oi = np.concatenate(odd_vox), np.concatenate(odd_ins).astype(np.int64)
    if ov.shape[0]:
        # Full votes only for the voxels whose samples disagree.
        vox, local = np.unique(ov, return_inverse=True)
        votes = np.bincount(
            local * (n_instances + 1) + oi, minlength=vox.shape[0] * (n_instances + 1)
        ).reshape(vox.shape[0], n_instances + 1)
        n_odd = votes.sum(axis=1)
        votes[np.arange(vox.shape[0]), first_ins[vox]] = counts[vox].astype(np.int64) - n_odd
        instances[vox] = votes.argmax(axis=1)
    # Grid order (x-major), independent of the order the voxels were first seen in.
    order = lut[np.flatnonzero(lut >= 0)]
    points = np.empty((n_vox, 3), np.float32)
    colours = np.empty((n_vox, 3), np.uint8)
    for i in range(3):
        points[:, i] = (sums[1 + i] / counts)[order]
        colours[:, i] = np.clip(np.rint(sums[4 + i] / counts), 0, 255)[order]
    return points, colours, instances[order]


# --------------------------------------------------------------------------------------
# Public API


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
    placed = _layout(rng, width, depth)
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
