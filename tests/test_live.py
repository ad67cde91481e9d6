"""re0.Segmenter: frames one by one give the offline result; snapshots on the way hold
what was seen; a grown cloud ends as the offline fused cloud."""

from __future__ import annotations

import filecmp
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

import re0
from re0.evaluation.scannet import EvalConfig, evaluate_arrays, read_gt
from re0.live import Segmenter, feed
from re0.live_cloud import GrowingCloud
from re0.scene.fuse import fuse_point_cloud
from re0.scene.synth import SynthConfig, write_scene

SMALL = SynthConfig(seed=6, frames=40, color_size=(120, 160), depth_size=(90, 120))


def _config(**values: object) -> re0.RunConfig:
    cfg = re0.RunConfig(masks="oracle", embedder="none")
    cfg.read.size = (90, 120)
    cfg.read.min_frames = 0
    cfg.read.frame_step = 2
    return cfg.with_values(values) if values else cfg


@pytest.fixture(scope="module")
def room(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("live")
    return write_scene(root / "room", SMALL)


def _open(path: Path, cfg: re0.RunConfig) -> re0.Scene:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return re0.open_scene(path, cfg)


def _same_outputs(a: Path, b: Path, name: str) -> None:
    for f in ("instances.npz", f"{name}.txt"):
        assert filecmp.cmp(a / f, b / f, shallow=False), f
    for f in (a / "pred_mask").iterdir():
        assert filecmp.cmp(f, b / "pred_mask" / f.name, shallow=False), f.name


def test_frames_one_by_one_give_the_offline_result(room: Path, tmp_path: Path) -> None:
    cfg = _config()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        offline = re0.segment_scene(room, tmp_path / "offline", cfg, quiet=True)
    scene = _open(room, cfg)
    seg = Segmenter(cfg, cloud=scene)
    frames = list(scene.frames())
    changes = feed(seg, frames)
    assert [c.frame for c in changes] == scene.frame_ids
    # Every instance id was created by exactly one frame, and grew only afterwards.
    created = [i for c in changes for i in c.created]
    assert len(created) == len(set(created)) > 5
    first = {i: k for k, c in enumerate(changes) for i in c.created}
    assert all(first[i] < k for k, c in enumerate(changes) for i in c.grown)
    snap = seg.snapshot()
    assert np.array_equal(snap.point_instance, offline.point_instance)
    live = seg.finish(tmp_path / "live")
    assert np.array_equal(live.point_instance, offline.point_instance)
    assert np.array_equal(live.scores, offline.scores)
    _same_outputs(tmp_path / "offline", tmp_path / "live", "room")


def test_a_snapshot_halfway_holds_the_objects_seen_so_far(room: Path) -> None:
    cfg = _config()
    scene = _open(room, cfg)
    frames = list(scene.frames())
    seg = Segmenter(cfg, cloud=scene)
    feed(seg, frames[: len(frames) // 2])
    snap = seg.snapshot()
    # The objects whose points the first half saw mostly: the snapshot finds them.
    seen = np.zeros(scene.n_points, bool)
    for o in seg.lifter.observations:
        seen[o.index] = True
    gt = read_gt(room / "gt" / "room.txt")
    ids, counts = np.unique(gt[gt > 0], return_counts=True)
    seen_share = np.bincount(gt, seen.astype(float), gt.max() + 1)[ids] / counts
    visible = ids[seen_share > 0.8]
    assert visible.size >= 5 and visible.size < ids.size  # the test has both kinds
    half_gt = np.where(np.isin(gt, visible), gt, 0)
    preds = [(snap.point_instance == k + 1, 0, float(s)) for k, s in enumerate(snap.scores)]
    ap = evaluate_arrays({"room": (half_gt, preds)}, EvalConfig(label_mode="agnostic"))
    assert ap["AP50"] > 0.8, ap["AP50"]
    # Snapshots leave the state alone: the finish is the same as without them.
    feed(seg, frames[len(frames) // 2 :])
    again = Segmenter(cfg, cloud=scene)
    feed(again, frames)
    assert np.array_equal(seg.snapshot().point_instance, again.snapshot().point_instance)
    assert seg.seconds["merge"] == 0.0  # a snapshot's stage times are its own


def test_a_grown_cloud_ends_as_the_offline_fused_cloud(room: Path, tmp_path: Path) -> None:
    cfg = _config()
    bare = tmp_path / "room"
    shutil.copytree(room, bare)
    for ply in bare.glob("*.ply"):
        ply.unlink()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        offline = re0.segment_scene(bare, tmp_path / "offline", cfg, quiet=True)
        scene = re0.open_scene(bare, cfg, cloud=False)
    frames = list(scene.frames())
    grown = GrowingCloud(cfg.source.fuse)
    for f in frames:
        grown.add(f)
    points, colors, _ = grown.final()
    ref_points, ref_colors = fuse_point_cloud(frames, cfg.source.fuse)
    assert np.array_equal(points, ref_points) and np.array_equal(colors, ref_colors)
    # Re-lifted at the end (the default): the offline run's outputs, byte for byte.
    seg = Segmenter(cfg, load_frame=scene.load_frame, name="room", root=bare)
    feed(seg, frames[:10])
    assert 0 < seg.snapshot().point_instance.shape[0] < points.shape[0]  # still growing
    feed(seg, frames[10:])
    live = seg.finish(tmp_path / "live")
    assert np.array_equal(live.point_instance, offline.point_instance)
    _same_outputs(tmp_path / "offline", tmp_path / "live", "room")
    # On the running votes: the same cloud, instances close to the offline ones.
    seg = Segmenter(
        _config(**{"live.relift": False}), load_frame=scene.load_frame, name="room", root=bare
    )
    feed(seg, frames)
    running = seg.finish(tmp_path / "running")
    assert running.point_instance.shape == offline.point_instance.shape
    overlap = np.mean((running.point_instance > 0) == (offline.point_instance > 0))
    assert overlap > 0.9


def test_revisited_views_are_skipped_so_memory_stays_bounded(room: Path) -> None:
    cfg = _config(**{"live.revisit": [0.05, 5.0]})
    scene = _open(room, cfg)
    frames = list(scene.frames())
    seg = Segmenter(cfg, cloud=scene)
    feed(seg, frames)
    kept = len(seg.lifter.observations)
    assert 0 < kept <= len(frames)
    feed(seg, frames)  # the robot drives the same loop again
    assert len(seg.lifter.observations) == kept
    assert seg.stats.skipped >= len(frames)


def test_live_config_is_checked() -> None:
    with pytest.raises(re0.SceneError, match="live.poll_s"):
        re0.RunConfig().with_values({"live.poll_s": 0})
    with pytest.raises(re0.SceneError, match="revisit"):
        re0.RunConfig().with_values({"live.revisit": [0.1, -1]})
