"""Depth fusion: points on the surfaces, colours averaged, views counted, memory bounded.

The 1000-frame memory figure is a benchmark: ``benchmarks/bench_fuse.py``.
"""

from __future__ import annotations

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
