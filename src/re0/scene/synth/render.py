"""Ray casting and shading: screen-space bounding rectangles of the primitives,
ray-box and ray-cylinder intersection, the closest hit per pixel (:func:`_cast`),
and the colour of each hit (:func:`_shade`: base colour x face lighting x
procedural texture, with :func:`_hash01` noise).
"""

from __future__ import annotations

import numpy as np

from re0.scene.synth.primitives import _BOX, _light, _PrimTable
from re0.scene.types import Intrinsics

# Nothing is closer than this to a camera; corners nearer than it count as "behind".
_NEAR = 0.02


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
