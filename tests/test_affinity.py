"""Superpoint affinity clustering: regions grow by how often views' masks cover them
together, recounted as they grow."""

from __future__ import annotations

import numpy as np
import pytest

from re0.config import RunConfig
from re0.lift.affinity import (
    AffinityConfig,
    _mutual_best,
    cluster_superpoints,
    merged_fragments,
    superpoint_pairs,
)
from re0.lift.merge import FrameObservation

#: 4 superpoints of 50 points per object, objects A (superpoints 0-3) and B (4-7) side
#: by side along x, 1 cm apart point to point.
N_PER = 50


def _segments() -> tuple[np.ndarray, np.ndarray]:
    seg = np.repeat(np.arange(8), N_PER)
    x = np.arange(seg.size) * 0.01 + 0.015  # neighbours across a boundary share a cell
    points = np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1).astype(np.float32)
    return seg, points


def _view(frame: int, seg: np.ndarray, mask_of_superpoint: list[int]) -> FrameObservation:
    index = np.arange(seg.size, dtype=np.int32)
    mask = np.asarray(mask_of_superpoint, np.int32)[seg]
    return FrameObservation(frame, index, mask, np.zeros((seg.size, 2), np.int16))


def test_views_that_agree_join_an_object_one_view_that_joins_two_does_not() -> None:
    """A is split into halves in one view and whole in three; one view of four has a
    single mask over A and B. A comes out one instance, B another."""
    seg, points = _segments()
    views = [
        _view(0, seg, [1, 1, 2, 2, 3, 3, 3, 3]),  # A split in two
        _view(1, seg, [1, 1, 1, 1, 2, 2, 2, 2]),
        _view(2, seg, [1, 1, 1, 1, 2, 2, 2, 2]),
        _view(3, seg, [1, 1, 1, 1, 1, 1, 1, 1]),  # one mask over both
    ]
    pairs = superpoint_pairs(points, seg, 0.04)
    assert {tuple(p) for p in pairs} >= {(0, 1), (3, 4), (6, 7)}
    labels, rounds = cluster_superpoints(seg, views, pairs, AffinityConfig(enabled=True))
    a, b = labels[seg < 4], labels[seg >= 4]
    assert (a == a[0]).all() and (b == b[0]).all()
    assert a[0] != b[0] and a[0] > 0 and b[0] > 0
    assert rounds >= 1


def test_regions_are_recounted_as_they_grow() -> None:
    """Superpoints 3 and 4 look alike in every view that sees them both (one mask), but
    the views that see all of A show 3 with A's mask and 4 with B's: once A is one
    region the pair counts against merging, where averaging the superpoints' pairwise
    affinities (or single linkage) would join A and B."""
    seg, points = _segments()
    k = 5
    views = [_view(f, seg, [1, 1, 1, 1, 2, 2, 2, 2]) for f in range(k)]
    # Views that see only superpoints 3 and 4, under one mask.
    near = np.flatnonzero((seg == 3) | (seg == 4)).astype(np.int32)
    for f in range(k, k + 3):
        views.append(
            FrameObservation(
                f, near, np.ones(near.size, np.int32), np.zeros((near.size, 2), np.int16)
            )
        )
    pairs = superpoint_pairs(points, seg, 0.04)
    cfg = AffinityConfig(enabled=True, thresholds=(0.6,))
    labels, _ = cluster_superpoints(seg, views, pairs, cfg)
    assert labels[seg == 0][0] == labels[seg == 3][0]
    assert labels[seg == 3][0] != labels[seg == 4][0]


def test_unseen_and_unmasked_regions_stay_unassigned() -> None:
    seg, points = _segments()
    half = np.flatnonzero(seg < 4).astype(np.int32)  # B never seen
    views = [
        FrameObservation(f, half, np.zeros(half.size, np.int32), np.zeros((half.size, 2), np.int16))
        for f in range(3)
    ]
    labels, _ = cluster_superpoints(
        seg, views, superpoint_pairs(points, seg, 0.04), AffinityConfig()
    )
    assert (labels == 0).all()


def test_mutual_best_pairs_only() -> None:
    # Region 1's best is 2 (0.9) and 2's best is 1; region 0's best is 1 but 1 prefers 2.
    edges = np.array([[0, 1], [1, 2], [2, 3]])
    score = np.array([0.8, 0.9, 0.5])
    assert _mutual_best(edges, score, 4).tolist() == [1]
    # Ties go to the lower edge index.
    assert _mutual_best(np.array([[0, 1], [0, 2]]), np.array([0.7, 0.7]), 3).tolist() == [0]


def test_merged_fragments_take_back_bled_borders_and_keep_objects_on_a_surface() -> None:
    # Superpoints 0-2 hold instance 5 (a chair, 9 points), 3 holds 7's 2 points that
    # bled onto the chair's superpoint 2 besides 7's 8 points of its own in 4; 5 is a
    # uniform wall under two whole objects (8 and 9); 6 is never labelled.
    seg = np.array([0, 0, 0, 1, 1, 1, 2, 2, 2, 2, 2, 3, 3, 3, 3, 3, 3, 3, 3, 5, 5, 5, 5, 6, 6])
    lab = np.array([5, 5, 5, 5, 5, 5, 5, 5, 5, 7, 7, 7, 7, 7, 7, 7, 7, 7, 7, 8, 8, 9, 9, 0, 0])
    pieces, start = merged_fragments(lab, seg, 0.5)
    region = start[pieces]
    assert (region[:11] == 5).all()  # the bled border is the chair's again
    assert (region[11:19] == 7).all()
    assert (region[19:21] == 8).all() and (region[21:23] == 9).all()  # both kept
    assert region[23] == region[24] and region[23] not in (5, 7, 8, 9)


def test_config_is_checked() -> None:
    with pytest.raises(ValueError, match="thresholds"):
        AffinityConfig(thresholds=(0.5, 1.5))
    with pytest.raises(ValueError, match="start"):
        AffinityConfig(start="everything")
    cfg = RunConfig().with_values({"affinity.enabled": True, "affinity.thresholds": [0.8, 0.6]})
    assert cfg.affinity.thresholds == (0.8, 0.6)
