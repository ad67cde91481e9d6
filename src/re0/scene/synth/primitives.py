"""Scene description: parts (object-local primitives), objects, world primitives.

The primitive kinds (oriented boxes and vertical cylinders), the part, object and
placed-object records, the scene's primitive table (:class:`_PrimTable`, arrays the
ray caster reads, with per-primitive bounding-box corners and per-face light), the
part builders :func:`_box` / :func:`_cyl`, :func:`_place` (object frame -> world),
and the lighting model :func:`_light` that the table bakes into its faces and the
shader applies to curved surfaces.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

_BOX = 0
_CYL = 1

# Two directional lights (towards the light) give each face orientation its own shade.
_LIGHT_KEY = np.array([0.3, 0.45, 0.85], dtype=np.float32) / np.float32(
    np.linalg.norm([0.3, 0.45, 0.85])
)
_LIGHT_FILL = np.array([-0.6, -0.35, 0.4], dtype=np.float32) / np.float32(
    np.linalg.norm([-0.6, -0.35, 0.4])
)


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


def _light(nx: np.ndarray, ny: np.ndarray, nz: np.ndarray) -> np.ndarray:
    """Diffuse lighting of world normals: ambient + key light + fill light."""
    key = nx * _LIGHT_KEY[0] + ny * _LIGHT_KEY[1] + nz * _LIGHT_KEY[2]
    fill = nx * _LIGHT_FILL[0] + ny * _LIGHT_FILL[1] + nz * _LIGHT_FILL[2]
    return 0.38 + 0.47 * np.maximum(key, 0.0) + 0.22 * np.maximum(fill, 0.0)
