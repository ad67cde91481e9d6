"""Mask hygiene: masks that straddle a depth seam are split, silhouettes are not touched."""

from __future__ import annotations

import numpy as np

from re0.masks.hygiene import (
    HygieneConfig,
    clean_labels,
    depth_seams,
    split_at_corners,
    split_at_depth_seams,
)
from re0.scene.types import Intrinsics

CFG = HygieneConfig()


def scene_40x60() -> tuple[np.ndarray, np.ndarray]:
    """A box 1 m away in front of a wall 3 m away; depth and an empty label image."""
    depth = np.full((40, 60), 3.0, np.float32)
    depth[10:30, 10:30] = 1.0
    return depth, np.zeros((40, 60), np.int32)


def test_one_mask_over_box_and_wall_is_split() -> None:
    depth, lab = scene_40x60()
    lab[5:35, 5:35] = 7  # the box and a rim of wall around it, one mask
    out = split_at_depth_seams(lab, depth, CFG)
    box = out[12:28, 12:28]
    rim = out[5:8, 5:35]
    assert np.unique(box).size == 1 and np.unique(rim).size == 1
    assert box[0, 0] != rim[0, 0] and box[0, 0] > 0 and rim[0, 0] > 0
    # The larger piece (the rim: 900 - 400 px) keeps the id; the other gets a new one.
    assert rim[0, 0] == 7 and box[0, 0] == 8
    # Seam pixels of the split mask belong to neither side.
    assert (out[depth_seams(depth, CFG) & (lab == 7)] == 0).all()


def test_silhouettes_and_separate_masks_are_kept() -> None:
    depth, lab = scene_40x60()
    lab[10:30, 10:30] = 1  # the box alone: its border is a seam, but nothing to split
    lab[0:5, :] = 2  # the wall above
    out = split_at_depth_seams(lab, depth, CFG)
    assert (out == lab).all()


def test_pieces_apart_in_the_image_keep_one_id() -> None:
    depth = np.full((20, 40), 2.0, np.float32)
    lab = np.zeros((20, 40), np.int32)
    lab[5:15, 2:12] = 3
    lab[5:15, 28:38] = 3  # the same table left and right of an occluder
    out = split_at_depth_seams(lab, depth, CFG)
    assert (out == lab).all()


def test_slivers_are_cleared_and_off_switch() -> None:
    depth, lab = scene_40x60()
    lab[9:31, 9:31] = 5  # the box plus a one-pixel ring of wall: a sliver after the cut
    cfg = HygieneConfig(min_piece_frac=0.05)
    out = split_at_depth_seams(lab, depth, cfg)
    assert set(np.unique(out)) == {0, 5}
    assert (out[12:28, 12:28] == 5).all()
    off = split_at_depth_seams(lab, depth, HygieneConfig(split_depth_edges=False))
    assert (off == lab).all()


def test_relative_jump_grows_with_range() -> None:
    near = np.array([[1.0, 1.15]], np.float32)  # 15 cm at 1 m: under 0.10 + 0.15 * 1.0
    far = np.array([[4.0, 4.5]], np.float32)  # 50 cm at 4 m: under 0.10 + 0.15 * 4.0
    assert not depth_seams(near, CFG).any()
    assert not depth_seams(far, CFG).any()
    assert depth_seams(np.array([[1.0, 2.0]], np.float32), CFG).all()


def corner_depth(scale: float = 1.0) -> tuple[np.ndarray, Intrinsics]:
    """Two walls meeting at a corner 3 m (x ``scale``) ahead: left wall z = 3 + x,
    right wall z = 3 - x, so depth = 3 / (1 + |x / z|). 120 x 160, 90 degree view."""
    k = Intrinsics(80.0, 80.0, 79.5, 59.5, 160, 120)
    a = np.abs((np.arange(160) - k.cx) / k.fx)
    depth = np.repeat((3.0 * scale / (1.0 + a))[None, :], 120, axis=0).astype(np.float32)
    return depth, k


def test_mask_over_two_walls_at_a_corner_is_split() -> None:
    depth, k = corner_depth()
    lab = np.ones((120, 160), np.int32)  # one mask over both walls
    out = split_at_corners(lab, depth, k, CFG)
    left, right = out[:, :76], out[:, 84:]
    assert np.unique(left).size == 1 and np.unique(right).size == 1
    assert {int(left[0, 0]), int(right[0, 0])} == {1, 2}
    # Every pixel keeps a label; the cut runs at the corner (column 80).
    assert (out > 0).all()
    assert abs(int((out == out[0, 0]).sum(axis=1).mean()) - 80) <= 4
    assert (clean_labels(lab, depth, k, CFG) == out).all()  # no depth seam here


def test_small_faces_and_single_planes_are_kept() -> None:
    # The same corner at a tenth of the size: a box's two faces, 0.2 m wide.
    depth, k = corner_depth(0.1)
    lab = np.ones((120, 160), np.int32)
    assert (split_at_corners(lab, depth, k, CFG) == lab).all()
    # One flat wall, and the switch off.
    flat = np.full((120, 160), 3.0, np.float32)
    assert (split_at_corners(lab, flat, k, CFG) == lab).all()
    depth, k = corner_depth()
    off = HygieneConfig(split_corners=False)
    assert (split_at_corners(lab, depth, k, off) == lab).all()


def test_a_strip_of_the_next_wall_is_split_beside_a_whole_wall() -> None:
    # The mask holds the left wall and a strip of the right one, 20 px wide: under
    # corner_min_extent (0.8 m) along that wall, but tall.
    depth, k = corner_depth()
    lab = np.zeros((120, 160), np.int32)
    lab[:, :100] = 1
    out = split_at_corners(lab, depth, k, CFG)
    assert np.unique(out[:, :76]).tolist() == [1] and np.unique(out[:, 84:100]).tolist() == [2]
    # Without the second-piece rule both walls must span 0.8 m: the strip does not.
    strict = HygieneConfig(corner_second_extent=0.8, corner_second_length=0.0)
    assert (split_at_corners(lab, depth, k, strict) == lab).all()
    # Second pieces alone split nothing: with no piece spanning corner_min_extent (set
    # above the wall's size here) the mask stays whole, as a cabinet's front and side do.
    unanchored = HygieneConfig(corner_min_extent=5.0, corner_second_extent=0.6)
    assert (split_at_corners(lab, depth, k, unanchored) == lab).all()
