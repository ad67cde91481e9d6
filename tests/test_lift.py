"""Small cases with known answers for projection, Alg. 1, votes, merge and filter."""

from __future__ import annotations

import numpy as np

from re0.lift.align import AlignConfig, align
from re0.lift.filter import filter_small, relabel
from re0.lift.merge import FrameObservation, MergeConfig, frame_table, merge_instances
from re0.lift.projection import ProjectionConfig, project
from re0.lift.votes import VoteTable
from re0.scene.types import Intrinsics

K = Intrinsics(fx=100.0, fy=100.0, cx=49.5, cy=39.5, width=100, height=80)


def test_projection_pixels_and_depth_test() -> None:
    pose = np.eye(4)
    # On the optical axis at 2 m -> pixel centre (row 39.5 -> 40 after floor(v + .5))
    pts = np.array(
        [
            [0.0, 0.0, 2.0],  # centre, depth agrees
            [0.0, 0.0, 2.5],  # behind the surface: occluded (0.5 m > tol)
            [0.0, 0.0, -1.0],  # behind the camera
            [10.0, 0.0, 1.0],  # outside the image (u = 1049.5)
            [-0.99, -0.79, 2.0],  # u = -0.0, v = -0.0 -> pixel (0, 0)
        ],
        dtype=np.float32,
    )
    depth = np.full((80, 100), 2.05, np.float32)
    p = project(pts, pose, K, depth)
    assert p.index.tolist() == [0, 4]
    assert p.pixel.tolist() == [[40, 50], [0, 0]]
    # A relative tolerance admits the occluded point once it is wide enough.
    p2 = project(pts, pose, K, depth, ProjectionConfig(depth_tol=0.1, depth_rel_tol=0.25))
    assert p2.index.tolist() == [0, 1, 4]
    # Invalid depth (0) rejects everything.
    assert project(pts, pose, K, np.zeros_like(depth)).index.size == 0


def test_projection_uses_inverse_pose() -> None:
    # Camera 1 m along +x in the world, looking down +z: a world point at x = 1 is centred.
    pose = np.eye(4)
    pose[0, 3] = 1.0
    pts = np.array([[1.0, 0.0, 3.0]], np.float32)
    p = project(pts, pose, K, np.full((80, 100), 3.0, np.float32))
    assert p.pixel.tolist() == [[40, 50]]


PAPER = AlignConfig(min_labelled=-1.0, exclusive=False)


def test_align_paper_rule_adopts_majority_and_makes_new_ids() -> None:
    running = np.array([5, 5, 5, 0, 7, 7, 0, 0, 0, 3], np.int32)
    masks = np.array([1, 1, 1, 1, 2, 2, 2, 2, 0, 4], np.int32)
    out, nxt = align(running, masks, next_id=8, config=PAPER)
    # mask 1: label 5 covers 3/4 > .5 -> 5; mask 2: 7 covers 2/4, not > .5 -> new id 8;
    # mask 4: label 3 covers 1/1 -> 3; background stays 0.
    assert out.tolist() == [5, 5, 5, 5, 8, 8, 8, 8, 0, 3]
    assert nxt == 9
    cfg = AlignConfig(k_align=0.49, min_labelled=-1.0, exclusive=False)
    out, nxt = align(running, masks, next_id=8, config=cfg)
    assert out[4:8].tolist() == [7, 7, 7, 7] and nxt == 8
    # Alg. 1 lets two masks of one frame adopt the same label.
    out, _ = align(np.array([5, 5, 5, 5]), np.array([1, 1, 2, 2]), 9, PAPER)
    assert out.tolist() == [5, 5, 5, 5]


def test_align_re0_majority_over_labelled_points() -> None:
    # Mask 2 holds 2 points of label 7 and 2 new ones: 7 is the whole labelled part
    # (2/2 > .5) and labelled points are 50 % >= 20 % of the mask: extend 7.
    running = np.array([5, 5, 5, 0, 7, 7, 0, 0, 0, 3], np.int32)
    masks = np.array([1, 1, 1, 1, 2, 2, 2, 2, 0, 4], np.int32)
    out, nxt = align(running, masks, next_id=8)
    assert out.tolist() == [5, 5, 5, 5, 7, 7, 7, 7, 0, 3] and nxt == 8
    # A mask over two labels with no majority: labelled points cast no vote, the new
    # point starts an instance (never one fresh id across two objects).
    out, nxt = align(np.array([5, 5, 6, 6, 0]), np.array([1, 1, 1, 1, 1]), 9)
    assert out.tolist() == [0, 0, 0, 0, 9] and nxt == 10


def test_align_re0_exclusive_label_per_frame() -> None:
    # Both masks would adopt 5; the one holding more of its points keeps it.
    out, nxt = align(np.array([5, 5, 5, 5, 5]), np.array([1, 1, 2, 2, 2]), 9)
    assert out.tolist() == [9, 9, 5, 5, 5] and nxt == 10


def test_align_first_frame_all_new_in_mask_order() -> None:
    out, nxt = align(np.zeros(5, np.int32), np.array([9, 3, 3, 0, 9], np.int32), next_id=1)
    assert out.tolist() == [2, 1, 1, 0, 2]
    assert nxt == 3


def test_votes_most_frequent() -> None:
    v = VoteTable(4)
    v.add(np.array([0, 1, 2]), np.array([1, 1, 2]))
    v.add(np.array([0, 1]), np.array([2, 1]))  # point 0: {1:1, 2:1} tie -> latest (2)
    assert v.labels.tolist() == [2, 1, 2, 0]
    v.add(np.array([0, 3]), np.array([1, 0]))  # label 0 casts no vote; 0: {1:2, 2:1}
    assert v.labels.tolist() == [1, 1, 2, 0]
    v.add(np.array([0]), np.array([3]))
    assert v.labels[0] == 1 and v.n_entries == 5


def test_votes_match_a_dense_count_through_table_growth() -> None:
    rng = np.random.default_rng(1)
    n, labels = 3000, 40
    v = VoteTable(n)
    dense = np.zeros((n, labels + 1), np.int64)
    for _ in range(30):
        idx = np.sort(rng.choice(n, size=2000, replace=False))
        lab = rng.integers(0, labels + 1, size=idx.size)
        v.add(idx, lab)
        on = lab > 0
        dense[idx[on], lab[on]] += 1
    # The winner always holds the maximum count (ties may go either way by arrival).
    seen = dense.max(axis=1) > 0
    assert (dense[np.arange(n), v.labels][seen] == dense.max(axis=1)[seen]).all()
    assert (v.labels[~seen] == 0).all()
    assert v.n_entries == int((dense[:, 1:] > 0).sum())


def _obs(frame: int, index: list[int], mask: list[int]) -> FrameObservation:
    idx = np.array(index, np.int32)
    return FrameObservation(frame, idx, np.array(mask, np.int32), np.zeros((idx.size, 2), np.int16))


def test_frame_table_alpha_beta() -> None:
    labels = np.array([1, 1, 1, 1, 2, 2, 0], np.int32)
    obs = [_obs(0, [0, 1, 2, 4, 6], [3, 3, 4, 3, 3])]
    t = frame_table(labels, obs)
    assert t.instance_ids.tolist() == [1, 2]
    assert t.inst.tolist() == [0, 1]
    np.testing.assert_allclose(t.alpha, [3 / 4, 1 / 2])
    np.testing.assert_allclose(t.beta, [2 / 3, 1.0])
    assert t.best_mask.tolist() == [3, 3]


def test_merge_paper_rule_single_frame() -> None:
    # Instances 1 and 2 lie on one mask in frame 0 -> merged; 3 is on its own mask.
    labels = np.array([1, 1, 2, 2, 3, 3], np.int32)
    obs = [_obs(0, [0, 1, 2, 3, 4, 5], [1, 1, 1, 1, 2, 2])]
    merged, it = merge_instances(labels, obs, MergeConfig(min_support_ratio=0.0))
    assert merged.tolist() == [1, 1, 1, 1, 3, 3]
    assert it == 1


def test_merge_consensus_needs_majority_of_views() -> None:
    labels = np.array([1, 1, 2, 2], np.int32)
    together = _obs(0, [0, 1, 2, 3], [1, 1, 1, 1])
    apart = [_obs(t, [0, 1, 2, 3], [1, 1, 2, 2]) for t in (1, 2)]
    paper = MergeConfig(min_support_ratio=0.0)
    assert merge_instances(labels, [together, *apart], paper)[0].tolist() == [1, 1, 1, 1]
    cons = MergeConfig(min_support_ratio=0.5)
    assert merge_instances(labels, [together, *apart], cons)[0].tolist() == [1, 1, 2, 2]
    twice = [together, _obs(3, [0, 1, 2, 3], [4, 4, 4, 4]), apart[0]]
    assert merge_instances(labels, twice, cons)[0].tolist() == [1] * 4


def test_merge_respects_kproj_and_kmask() -> None:
    labels = np.array([1, 1, 1, 1, 2, 2], np.int32)
    # Instance 1 only 1/4 visible (alpha .25 < .4): no merge.
    o = _obs(0, [0, 4, 5], [1, 1, 1])
    assert merge_instances(labels, [o], MergeConfig(min_support_ratio=0))[0].tolist() == [
        1, 1, 1, 1, 2, 2
    ]  # fmt: skip
    # Instance 1 fully visible but split 2/2 over masks (beta .5 < .6): no merge.
    o = _obs(0, [0, 1, 2, 3, 4, 5], [1, 1, 2, 2, 1, 1])
    assert merge_instances(labels, [o], MergeConfig(min_support_ratio=0))[0].tolist() == [
        1, 1, 1, 1, 2, 2
    ]  # fmt: skip


def test_merge_is_transitive() -> None:
    # Frame 0 joins 1+2, frame 1 joins both with 3: one instance (union-find closure).
    labels = np.array([1, 1, 2, 2, 3, 3, 3], np.int32)
    f0 = _obs(0, [0, 1, 2, 3], [1, 1, 1, 1])
    f1 = _obs(1, [1, 2, 4, 5, 6], [5, 5, 5, 5, 5])  # 1 and 2: alpha .5 each; union .5
    merged, it = merge_instances(labels, [f0, f1], MergeConfig(min_support_ratio=0))
    assert merged.tolist() == [1] * 7
    assert it >= 1


def test_filter_and_relabel() -> None:
    labels = np.array([4, 4, 4, 9, 9, 0, 7], np.int32)
    kept = filter_small(labels, 2)
    assert kept.tolist() == [4, 4, 4, 9, 9, 0, 0]
    score = np.zeros(10)
    score[9] = 0.9
    score[4] = 0.5
    new, old = relabel(kept, score)
    assert new.tolist() == [2, 2, 2, 1, 1, 0, 0]
    assert old.tolist() == [9, 4]


def test_fill_unassigned_within_radius() -> None:
    from re0.lift.filter import fill_unassigned

    pts = np.array([[0, 0, 0], [0.03, 0, 0], [1, 0, 0], [1.2, 0, 0]], np.float32)
    lab = np.array([4, 0, 7, 0], np.int32)
    assert fill_unassigned(pts, lab, 0.05).tolist() == [4, 4, 7, 0]
    assert fill_unassigned(pts, lab, 0.0).tolist() == [4, 0, 7, 0]


def test_mutual_best_merges_a_matching_per_iteration() -> None:
    from re0.lift.merge import _mutual_best

    # 0-1 scores .9, 1-2 scores .8, 2-3 scores .7: 1's best is 0 and 0's best is 1;
    # 2's best is 1 (taken), 3's best is 2, 2's best is 1: only 0-1 is mutual.
    a, b = np.array([0, 1, 2]), np.array([1, 2, 3])
    keep = _mutual_best(a, b, np.array([0.9, 0.8, 0.7]), np.array([3, 3, 3]))
    assert keep.tolist() == [True, False, False]


def test_size_prior_ranks_fragments_below_whole_objects() -> None:
    from re0.lift.filter import size_prior

    scores = np.array([0.9, 0.6, 0.6])
    n = np.array([150, 3000, 6000])
    out = size_prior(scores, n, 2000.0)
    assert out[0] < out[1] < out[2] and (out <= scores).all()
    assert np.allclose(size_prior(scores, n, 0.0), scores)


def test_mean_visibility_averages_alpha_over_the_frames_seeing_an_instance() -> None:
    from re0.lift.merge import mean_visibility

    # Instance 1 (4 points): 3 of 4 visible in frame 0, 1 of 4 in frame 1, so
    # (9/16 + 1/16) / (3/4 + 1/4) = 0.625: the better view counts more. Instance 2
    # (2 points): both in frame 1 only; frames that see none of it do not count.
    labels = np.array([1, 1, 1, 1, 2, 2], np.int32)
    obs = [_obs(0, [0, 1, 2], [1, 1, 1]), _obs(1, [3, 4, 5], [1, 2, 2])]
    np.testing.assert_allclose(mean_visibility(frame_table(labels, obs)), [0.625, 1.0])


def test_fill_with_its_grid_gives_the_labels_of_the_plain_query() -> None:
    from re0.lift.filter import fill_grid, fill_unassigned

    rng = np.random.default_rng(5)
    # Three clusters of labelled and unlabelled points, and unlabelled points far off:
    # the grid skips those, and must not change a single label elsewhere.
    pts = np.concatenate(
        [rng.normal(c, 0.05, (400, 3)) for c in ([0, 0, 0], [0.3, 0, 0], [2, 1, 0.5])]
        + [rng.uniform(5, 6, (300, 3))]
    ).astype(np.float32)
    lab = rng.integers(1, 4, len(pts)).astype(np.int32)
    lab[rng.random(len(pts)) < 0.5] = 0
    lab[-300:] = 0
    for radius in (0.02, 0.05, 0.2):
        plain = fill_unassigned(pts, lab, radius)
        assert (plain != lab).any()
        assert np.array_equal(fill_unassigned(pts, lab, radius, fill_grid(pts, radius)), plain)
    # A grid finer than the radius cannot stand in for the search: it is not used.
    coarse = fill_unassigned(pts, lab, 0.2, fill_grid(pts, 0.05))
    assert np.array_equal(coarse, fill_unassigned(pts, lab, 0.2))
