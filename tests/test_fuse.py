"""Depth fusion: points on the surfaces, colours averaged, views counted, memory bounded.

The 1000-frame memory benchmark runs in a subprocess when ``RE0_FUSE_BENCH=1``, or
directly: ``.venv/bin/python tests/test_fuse.py [FRAMES]`` prints peak RSS and time.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import time
from collections.abc import Iterator

import numpy as np
import pytest
from scipy.spatial import cKDTree

from re0.scene.fuse import (
    FuseConfig,
    VoxelAccumulator,
    backproject,
    fuse_point_cloud,
    voxel_keys,
)
from re0.scene.synth import SynthConfig, generate
from re0.scene.types import Frame, Intrinsics


def _synth_frames(scene) -> Iterator[Frame]:  # type: ignore[no-untyped-def]
    """Frames of a generated scan on its depth grid (colour renders share that grid)."""
    for f in range(scene.poses.shape[0]):
        yield Frame(f, scene.colors[f], scene.depths[f], scene.poses[f], scene.depth_intrinsics)


def test_fused_synthetic_scene_lies_on_its_surfaces() -> None:
    scene = generate(SynthConfig(frames=40, color_size=(120, 160), depth_size=(120, 160)))
    points, colors = fuse_point_cloud(_synth_frames(scene))
    assert points.dtype == np.float32 and colors.dtype == np.uint8
    assert points.shape == colors.shape and points.shape[0] > 10_000
    dist, idx = cKDTree(scene.points).query(points)
    assert np.quantile(dist, 0.95) < 0.03
    diff = np.abs(colors.astype(int) - scene.point_colors[idx].astype(int))
    assert np.median(diff) <= 10 and np.quantile(diff.max(axis=1), 0.9) < 60
    # Coverage: most of the generator's cloud has a fused point nearby.
    back, _ = cKDTree(points).query(scene.points)
    assert np.mean(back < 0.03) > 0.9


def test_one_point_per_voxel_at_the_mean() -> None:
    acc = VoxelAccumulator(voxel=1.0)
    p1 = np.array([[0.2, 0.2, 0.2], [0.4, 0.4, 0.4], [5.5, 0.5, 0.5]])
    c1 = np.array([[10, 20, 30], [30, 40, 50], [0, 0, 0]], np.uint8)
    acc.add(p1, c1)
    acc.add(np.array([[0.6, 0.6, 0.6]]), np.array([[50, 60, 70]], np.uint8))
    points, colors = acc.result(min_views=2)
    # The voxel at the origin was seen by both frames; (5, 0, 0) by one: dropped.
    np.testing.assert_allclose(points, [[0.4, 0.4, 0.4]], atol=1e-6)
    np.testing.assert_array_equal(colors, [[30, 40, 50]])
    assert acc.result(min_views=1)[0].shape == (2, 3)


def test_buffered_merges_match_one_merge() -> None:
    rng = np.random.default_rng(1)
    frames = [(rng.uniform(-1, 1, (500, 3)), rng.integers(0, 255, (500, 3), np.uint8))]
    frames += [(p + 0.01, c) for p, c in frames * 5]
    small, big = VoxelAccumulator(0.1, buffer=300), VoxelAccumulator(0.1, buffer=10**9)
    for p, c in frames:
        small.add(p, c)
        big.add(p, c)
    for a, b in zip(small.result(2), big.result(2), strict=True):
        np.testing.assert_array_equal(a, b)


def test_negative_coordinates_and_far_points() -> None:
    keys, inside = voxel_keys(np.array([[-0.01, 0.0, 0.0], [0.01, 0, 0], [1e9, 0, 0]]), 0.02)
    assert inside.tolist() == [True, True, False]
    assert keys[0] != keys[1]  # floor, not truncation: -0.01 and 0.01 are different cells


def test_backproject_centre_pixel_and_stride() -> None:
    k = Intrinsics(100.0, 100.0, 2.0, 1.0, 5, 3)
    depth = np.zeros((3, 5), np.float32)
    depth[1, 2] = 2.0
    depth[0, 0] = 1.0
    pose = np.eye(4)
    pose[:3, 3] = [1.0, 2.0, 3.0]
    pts, pix = backproject(depth, k, pose)
    np.testing.assert_allclose(pts, [[1 - 0.02, 2 - 0.01, 4.0], [1.0, 2.0, 5.0]])
    assert pix.tolist() == [0, 7]
    pts2, pix2 = backproject(depth, k, pose, stride=2)
    assert pix2.tolist() == [0]  # pixel (1, 2) is not on the stride-2 grid


def test_single_frame_keeps_its_points_and_depth_cut() -> None:
    k = Intrinsics(50.0, 50.0, 15.5, 11.5, 32, 24)
    depth = np.full((24, 32), 2.0, np.float32)
    depth[:, 16:] = 6.0
    frame = Frame(0, np.full((24, 32, 3), 200, np.uint8), depth, np.eye(4), k)
    points, colors = fuse_point_cloud([frame])  # min_views capped at 1 frame
    assert points.shape[0] > 0 and (colors == 200).all()
    near, _ = fuse_point_cloud([frame], FuseConfig(max_depth=5.0))
    assert near[:, 2].max() < 2.1 and near.shape[0] < points.shape[0]
    with pytest.raises(ValueError, match="min_views"):
        FuseConfig(min_views=0)


# --------------------------------------------------------------------------------------
# Memory benchmark: 1000 frames of 640 x 480 depth in a 6 x 5 x 3 m room.


def _room_frames(n: int, size: tuple[int, int] = (480, 640)) -> Iterator[Frame]:
    """A camera circling inside a box room; depth ray-cast to the walls with Kinect-like
    noise (sigma = 2.5 mm * z^2) and 2% random holes; colours from a 10 cm checker."""
    h, w = size
    k = Intrinsics(525.0 * w / 640, 525.0 * h / 480, (w - 1) / 2, (h - 1) / 2, w, h)
    lo, hi = np.zeros(3), np.array([6.0, 5.0, 3.0])
    v, u = np.mgrid[0:h, 0:w]
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u, float)], -1)
    rng = np.random.default_rng(0)
    for i in range(n):
        a = 2 * np.pi * i / n * 3
        c = np.array([3 + 1.5 * np.cos(a), 2.5 + 1.2 * np.sin(a), 1.4 + 0.2 * np.sin(5 * a)])
        yaw, pitch = a + np.pi / 2 + 0.5 * np.sin(7 * a), -0.3 + 0.2 * np.cos(3 * a)
        # Camera looks along +x of its yaw, OpenCV axes: z forward, y down.
        fwd = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), np.sin(pitch)])
        right = np.cross(fwd, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)
        pose = np.eye(4)
        pose[:3, :3] = np.stack([right, down, fwd], 1)
        pose[:3, 3] = c
        d = rays @ pose[:3, :3].T
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(d > 0, (hi - c) / d, (lo - c) / d)
        z = np.nanmin(np.where(np.isfinite(t) & (t > 0), t, np.inf), -1).astype(np.float32)
        z += rng.standard_normal(z.shape, np.float32) * np.float32(0.0025) * z * z
        z[rng.random(z.shape) < 0.02] = 0
        p = c + d * z[..., None]
        check = (np.floor(p * 10).astype(np.int64).sum(-1) % 2).astype(np.uint8)
        color = np.stack([check * 200 + 30, 120 - check * 60, np.full_like(check, 90)], -1)
        yield Frame(i, color, z, pose, k)


def bench(n: int = 1000) -> dict[str, float]:
    """Fuse ``n`` synthetic 640 x 480 frames; peak RSS (MiB) and seconds."""
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t0 = time.perf_counter()
    points, _ = fuse_point_cloud(_room_frames(n))
    secs = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {
        "frames": n,
        "points": int(points.shape[0]),
        "seconds": round(secs, 1),
        "rss_before_mib": round(base),
        "peak_rss_mib": round(peak),
    }


@pytest.mark.skipif(os.environ.get("RE0_FUSE_BENCH") != "1", reason="set RE0_FUSE_BENCH=1")
def test_1000_frames_peak_memory_under_3gb() -> None:
    out = subprocess.run(
        [sys.executable, __file__, "1000"], capture_output=True, text=True, check=True
    )
    stats = json.loads(out.stdout.strip().splitlines()[-1])
    assert stats["peak_rss_mib"] < 3 * 1024, stats


if __name__ == "__main__":
    print(json.dumps(bench(int(sys.argv[1]) if len(sys.argv) > 1 else 1000)))
