"""Superpoints and superpoint label smoothing, on point clouds whose patches are known."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from re0.lift.superpoints import SuperpointConfig, estimate_normals, smooth_labels, superpoints


def _grid(n: int, spacing: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    u, v = np.meshgrid(np.arange(n) * spacing, np.arange(n) * spacing)
    return u.ravel(), v.ravel()


def floor_and_wall(n: int = 40) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A floor (z = 0) meeting a wall (x = 0) at a crease, one grey; and a red picture on
    the wall. Returns points, colours and the true patch per point (0 floor, 1 wall,
    2 picture)."""
    u, v = _grid(n)
    floor = np.stack([u + 0.01, v, np.zeros_like(u)], 1)
    wall = np.stack([np.zeros_like(u), v, u + 0.01], 1)
    pts = np.concatenate([floor, wall]).astype(np.float32)
    cols = np.full((pts.shape[0], 3), 128, np.uint8)
    truth = np.repeat([0, 1], u.size)
    pic = (truth == 1) & (np.abs(pts[:, 1] - 0.2) < 0.08) & (np.abs(pts[:, 2] - 0.2) < 0.08)
    cols[pic] = (200, 30, 30)
    truth[pic] = 2
    return pts, cols, truth


def test_normals_of_a_plane_are_its_normal() -> None:
    u, v = _grid(20)
    pts = np.stack([u, v, 0.3 * u + 0.1 * v], 1)
    from scipy.spatial import cKDTree

    _, idx = cKDTree(pts).query(pts, k=8)
    normals, variation = estimate_normals(pts, idx)
    want = np.array([-0.3, -0.1, 1.0]) / np.linalg.norm([-0.3, -0.1, 1.0])
    assert np.allclose(np.abs(normals @ want), 1.0, atol=1e-4)
    assert variation.max() < 1e-6


def test_creases_and_colour_edges_cut_patches() -> None:
    pts, cols, truth = floor_and_wall()
    seg = superpoints(pts, cols, SuperpointConfig())
    # Every superpoint lies in one true patch (crease points may sit on either side).
    for s in np.unique(seg):
        assert np.unique(truth[seg == s]).size == 1
    # Each true patch is mostly one superpoint: the grid is not shattered.
    for t in range(3):
        _, counts = np.unique(seg[truth == t], return_counts=True)
        assert counts.max() >= 0.8 * (truth == t).sum()


def test_gaps_wider_than_max_distance_separate() -> None:
    u, v = _grid(20)
    a = np.stack([u, v, np.zeros_like(u)], 1)
    b = a + [0.3, 0.0, 0.0]
    pts = np.concatenate([a, b]).astype(np.float32)
    seg = superpoints(pts, np.zeros((pts.shape[0], 3), np.uint8), SuperpointConfig())
    assert np.intersect1d(seg[: u.size], seg[u.size :]).size == 0


def test_smoothing_takes_clear_majorities_only() -> None:
    cfg = SuperpointConfig(min_majority=0.6, min_labelled=0.3)
    seg = np.repeat([0, 1, 2, 3], 10)
    labels = np.zeros(40, np.int32)
    labels[0:10] = [5, 5, 5, 5, 5, 5, 5, 9, 9, 0]  # clear majority 5 (7 of 9 labelled)
    labels[10:20] = [4, 4, 4, 4, 4, 6, 6, 6, 6, 6]  # a tie: left alone
    labels[20:30] = [7, 7, 0, 0, 0, 0, 0, 0, 0, 0]  # 20 % labelled: no fill
    labels[30:40] = [8, 8, 8, 0, 0, 0, 0, 0, 0, 0]  # 30 % labelled: filled
    out = smooth_labels(labels, seg, cfg)
    assert (out[0:10] == 5).all()
    assert (out[10:20] == labels[10:20]).all()
    assert (out[20:30] == labels[20:30]).all()
    assert (out[30:40] == 8).all()


def test_well_voted_points_keep_their_label() -> None:
    seg = np.zeros(10, np.int64)
    labels = np.array([5, 5, 5, 5, 5, 5, 5, 9, 9, 0], np.int32)
    votes = np.array([1, 1, 1, 1, 1, 1, 1, 4, 2, 0], np.int32)
    out = smooth_labels(labels, seg, SuperpointConfig(keep_votes=3), votes)
    # The 9 that four frames agreed on stays; the one seen twice and the hole follow 5.
    assert list(out) == [5, 5, 5, 5, 5, 5, 5, 9, 5, 5]
    assert list(smooth_labels(labels, seg, SuperpointConfig(), votes)) == [5] * 10


def test_smoothing_without_labels_and_empty_clouds() -> None:
    cfg = SuperpointConfig()
    assert (smooth_labels(np.zeros(5, np.int32), np.zeros(5, np.int64), cfg) == 0).all()
    seg = superpoints(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8), cfg)
    assert seg.shape == (0,)


def test_cache_returns_the_same_segments_and_rebuilds_bad_entries(tmp_path: Path) -> None:
    from re0.lift.superpoints import cached_superpoints, superpoint_key

    pts, cols, _ = floor_and_wall(20)
    cfg = SuperpointConfig()
    fresh = superpoints(pts, cols, cfg)
    first = cached_superpoints(pts, cols, cfg, tmp_path)
    entry = tmp_path / f"{superpoint_key(pts, cols, cfg)}.npy"
    assert entry.is_file() and (first == fresh).all()
    assert (cached_superpoints(pts, cols, cfg, tmp_path) == fresh).all()
    entry.write_bytes(entry.read_bytes()[:40])  # truncated: rebuilt, not trusted
    assert (cached_superpoints(pts, cols, cfg, tmp_path) == fresh).all()
    assert np.load(entry).shape == fresh.shape
    # Smoothing settings do not change the graph, so they share the entry.
    assert superpoint_key(pts, cols, SuperpointConfig(min_majority=0.9)) == entry.stem
    assert superpoint_key(pts, cols, SuperpointConfig(max_color_diff=0.2)) != entry.stem


def test_scannet_segs_json_is_read_and_checked(tmp_path: Path) -> None:
    import json

    import pytest

    from re0.lift.superpoints import read_segs_json

    assert read_segs_json(tmp_path, "s", 4) is None  # none shipped
    f = tmp_path / "s_vh_clean_2.0.010000.segs.json"
    f.write_text(json.dumps({"sceneId": "s", "segIndices": [7, 7, 3, 9]}))
    assert read_segs_json(tmp_path, "s", 4).tolist() == [1, 1, 0, 2]
    with pytest.warns(UserWarning, match="4 segment ids for a cloud of 5 points"):
        assert read_segs_json(tmp_path, "s", 5) is None  # another cloud (e.g. fused)
    f.write_text("{not json")
    with pytest.warns(UserWarning, match=r"segs\.json: unreadable"):
        assert read_segs_json(tmp_path, "s", 4) is None


def test_pipeline_smooths_on_the_shipped_segments(tmp_path: Path) -> None:
    import json

    from scenes import plane_scene

    from re0.config import RunConfig
    from re0.masks.providers import make_provider
    from re0.pipeline import segment
    from re0.scene.config import ReadConfig, SourceConfig
    from re0.scene.readers import open_scene

    root = plane_scene(tmp_path / "p", frames=3)
    read = ReadConfig(frame_step=1, size=(24, 32))
    sc = open_scene(root, read, SourceConfig())
    x = sc.points[:, 0]
    # One ScanNet segment holds the left half and a strip of the right: smoothing on it
    # must hand the strip to the left instance.
    seg = np.where(x < 0.25, 0, 1)
    (root / "p_vh_clean_2.0.010000.segs.json").write_text(json.dumps({"segIndices": seg.tolist()}))

    def run(use: bool) -> np.ndarray:
        cfg = RunConfig(embedder="none")
        cfg.read = read
        cfg.hygiene.split_depth_edges = False
        cfg.superpoints.use_segs_json = use
        cfg.superpoints.cache = False
        res = segment(sc, make_provider("oracle", sc), cfg, progress=False)
        return res.point_instance

    strip = (x >= 0.1) & (x < 0.25)
    with_segs, without = run(True), run(False)
    left = np.bincount(with_segs[x < -0.2]).argmax()
    assert (with_segs[strip] == left).all()
    assert (without[strip] != np.bincount(without[x < -0.2]).argmax()).all()


def test_a_cloud_too_noisy_to_be_flat_is_not_built_into_a_graph() -> None:
    """Thick, noisy surfaces (a fused cloud) fail the flatness test almost everywhere:
    superpoints are then single points, unless min_flat_frac is 0."""
    from scipy.spatial import cKDTree

    from re0.lift.superpoints import flat_share

    pts, cols, _ = floor_and_wall()
    noisy = (pts + np.random.default_rng(1).normal(0, 0.01, pts.shape)).astype(np.float32)
    cfg = SuperpointConfig(flat_sample=500)
    assert flat_share(pts, cKDTree(pts), cfg) > 0.8
    assert flat_share(noisy, cKDTree(noisy), cfg) < cfg.min_flat_frac
    np.testing.assert_array_equal(superpoints(noisy, cols, cfg), np.arange(len(pts)))
    built = superpoints(noisy, cols, SuperpointConfig(min_flat_frac=0.0))
    assert np.unique(built).size < len(pts)  # the few flat points still join
    assert np.unique(superpoints(pts, cols, cfg)).size < 20


def test_smoothing_single_point_superpoints_changes_nothing() -> None:
    labels = np.array([0, 3, 3, 0, 5, 2])
    out = smooth_labels(labels, np.arange(6), SuperpointConfig())
    np.testing.assert_array_equal(out, labels)
    # Ids with a gap are not singletons: [0, 0, 2] still smooths the pair.
    cfg = SuperpointConfig(min_labelled=0.5)
    out = smooth_labels(np.array([4, 0, 1]), np.array([0, 0, 2]), cfg)
    np.testing.assert_array_equal(out, [4, 4, 1])
