"""Camera: intrinsics from the field of view, camera poses, and the trajectory (key
poses on two loops around the room, the second planned for coverage with coarse
renders, interpolated into a smooth video), plus the per-pixel camera rays.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from re0.scene.synth.config import SynthConfig
from re0.scene.synth.primitives import _Placed, _PrimTable
from re0.scene.synth.render import _cast
from re0.scene.types import Intrinsics

#: Frame step of a segmenter reading the video (ScanNet practice, the paper's "jump
#: frame"); at the default 300 frames, every ``JUMP``-th frame is a key pose.
JUMP = 10

# Largest change of heading between consecutive key poses, degrees (per frame: / JUMP).
_MAX_TURN = 50.0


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
