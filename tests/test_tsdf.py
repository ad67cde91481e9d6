"""TSDF superpoints for clouds too rough for the point graph (``re0.lift.tsdf``), on a
floor meeting a wall, ray-cast exactly into a few depth frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from re0.lift.superpoints import SuperpointConfig, cached_fused_segments
from re0.lift.tsdf import fused_segments, tsdf_mesh
from re0.masks.base import ProviderBase
from re0.scene.types import Frame, Intrinsics, Scene

WALL_X = 2.0  # the wall is the plane x = 2, the floor z = 0


def _camera(y: float) -> np.ndarray:
    """Camera-to-world at (0, y, 1.2) looking along +x, tilted 30 degrees down (OpenCV
    axes: x right, y down, z forward)."""
    f = np.array([np.cos(np.pi / 6), 0.0, -np.sin(np.pi / 6)])
    r = np.array([0.0, -1.0, 0.0])
    pose = np.eye(4)
    pose[:3, :3] = np.stack([r, np.cross(f, r), f], axis=1)
    pose[:3, 3] = (0.0, y, 1.2)
    return pose


def _frames(n: int = 5) -> list[Frame]:
    """Exact depth of the floor and the wall (to 1.6 m high) from ``n`` cameras."""
    k = Intrinsics(fx=120.0, fy=120.0, cx=79.5, cy=59.5, width=160, height=120)
    v, u = np.mgrid[0:120, 0:160].astype(np.float64)
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], -1)
    frames = []
    for i, y in enumerate(np.linspace(-0.4, 0.4, n)):
        pose = _camera(float(y))
        d = rays @ pose[:3, :3].T  # world direction per pixel, camera z = 1
        o = pose[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            t_floor = np.where(d[..., 2] < 0, -o[2] / d[..., 2], np.inf)
            t_wall = np.where(d[..., 0] > 0, (WALL_X - o[0]) / d[..., 0], np.inf)
        wall_hit = o[2] + t_wall * d[..., 2]
        t_wall = np.where((wall_hit >= 0) & (wall_hit <= 1.6), t_wall, np.inf)
        depth = np.minimum(t_floor, t_wall)  # along camera z, since rays have z = 1
        depth = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
        color = np.full((120, 160, 3), 128, np.uint8)
        frames.append(Frame(i, color, depth, pose, k))
    return frames


def _rough_cloud(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Floor and wall points 2 cm apart, 1 cm of noise (a fused cloud's thickness), and
    which plane each lies on (0 floor, 1 wall)."""
    rng = np.random.default_rng(seed)
    a, b = np.meshgrid(np.arange(1.0, 1.98, 0.02), np.arange(-0.5, 0.5, 0.02))
    floor = np.stack([a.ravel(), b.ravel(), np.zeros(a.size)], 1)
    h, b2 = np.meshgrid(np.arange(0.02, 1.0, 0.02), np.arange(-0.5, 0.5, 0.02))
    wall = np.stack([np.full(h.size, WALL_X), b2.ravel(), h.ravel()], 1)
    pts = np.concatenate([floor, wall])
    pts = (pts + rng.normal(0, 0.01, pts.shape)).astype(np.float32)
    return pts, np.repeat([0, 1], [len(floor), len(wall)])


def test_tsdf_mesh_lies_on_the_surfaces_the_frames_see() -> None:
    pts, _ = _rough_cloud()
    mesh = tsdf_mesh(pts, _frames(), voxel=0.02, truncation=0.06, band=2, max_cells=1 << 22)
    assert mesh is not None
    verts, faces = mesh
    assert len(faces) > 1000 and faces.max() < len(verts)
    # Every vertex on the floor or on the wall (the cloud's noise is averaged out): the
    # depth is exact, so within a fraction of a cell; no surface behind the wall.
    off = np.minimum(np.abs(verts[:, 2]), np.abs(verts[:, 0] - WALL_X))
    assert np.quantile(off, 0.99) < 0.01
    assert verts[:, 0].max() < WALL_X + 0.02
    # A grid over the cap makes no mesh, and is never allocated (this one would hold
    # 10^11 cells).
    assert tsdf_mesh(pts, _frames(), 0.02, 0.06, 2, max_cells=1000) is None
    far = np.concatenate([pts, [[100.0, 100.0, 100.0]]]).astype(np.float32)
    assert tsdf_mesh(far, _frames(), 0.02, 0.06, 2, max_cells=1 << 25) is None


def test_fused_segments_cut_floor_from_wall() -> None:
    pts, plane = _rough_cloud()
    seg = fused_segments(pts, _frames())
    assert seg is not None and seg.shape == (len(pts),)
    # Each segment lies on one plane (the crease cuts the graph), and the segments are
    # patches, not points.
    pairs = np.unique(np.stack([seg, plane], 1), axis=0)
    mixed = np.bincount(pairs[:, 0]) > 1
    assert np.isin(seg, np.flatnonzero(mixed)).mean() < 0.02
    assert np.unique(seg).size < len(pts) / 50


def test_rough_cloud_with_frames_gets_tsdf_segments(tmp_path: Path) -> None:
    from re0.pipeline import _smoothing, scene_superpoints

    pts, _ = _rough_cloud()
    cols = np.full((len(pts), 3), 128, np.uint8)
    frames = {f.index: f for f in _frames()}
    scene = Scene("s", tmp_path, pts, cols, sorted(frames), frames.__getitem__)
    cfg = SuperpointConfig(cache=False, flat_sample=2000)
    seg, source = scene_superpoints(scene, pts, cfg)
    assert source == "tsdf segments" and seg is not None
    assert np.unique(seg).size < len(pts) / 50
    assert _smoothing(cfg, source).keep_votes == cfg.fused_keep_votes
    assert _smoothing(cfg, "point graph") is cfg
    off = SuperpointConfig(cache=False, flat_sample=2000, fused_segments=False)
    graph, source = scene_superpoints(scene, pts, off)
    assert source == "point graph" and graph is not None
    assert np.unique(graph).size == len(pts)  # too rough: every point its own
    # Without frames there is nothing to fuse.
    bare = Scene("s", tmp_path, pts, cols, [], frames.__getitem__)
    assert scene_superpoints(bare, pts, cfg)[1] == "point graph"


def test_fused_segments_are_cached_without_reading_frames_again(tmp_path: Path) -> None:
    pts, _ = _rough_cloud()
    cols = np.full((len(pts), 3), 128, np.uint8)
    frames = _frames()
    reads: list[int] = []

    def load(i: int) -> Frame:
        reads.append(i)
        return frames[i]

    def key(i: int) -> Frame:  # the scan's reader, for the key (depth, intrinsics, pose)
        return frames[i]

    cfg = SuperpointConfig()
    first = cached_fused_segments(pts, cols, [0, 1, 2, 3, 4], load, cfg, tmp_path, read_frame=key)
    again = cached_fused_segments(pts, cols, [0, 1, 2, 3, 4], load, cfg, tmp_path, read_frame=key)
    assert first is not None and again is not None and reads == [0, 1, 2, 3, 4]
    np.testing.assert_array_equal(first, again)
    # Other frames: another entry; a frame cap reads that many, spread over the scan.
    cached_fused_segments(pts, cols, [0, 1, 2], load, cfg, tmp_path, read_frame=key)
    assert reads[5:] == [0, 1, 2]
    capped = SuperpointConfig(fused_max_frames=3)
    cached_fused_segments(pts, cols, [0, 1, 2, 3, 4], load, capped, tmp_path, read_frame=key)
    assert reads[8:] == [0, 2, 4]


@pytest.mark.parametrize("n_points", [0, 1])
def test_tiny_clouds_make_no_mesh(n_points: int) -> None:
    pts = np.zeros((n_points, 3), np.float32)
    assert fused_segments(pts, _frames(2)) is None


def _shifted(frame: Frame, dx: float) -> Frame:
    pose = frame.pose.copy()
    pose[0, 3] += dx
    return Frame(frame.index, frame.color, frame.depth, pose, frame.intrinsics)


def test_tsdf_fuses_the_frames_with_the_refined_poses(tmp_path: Path) -> None:
    """With the pose refinement on, the frame loop posts each refined pose and the TSDF
    (on the superpoint thread) waits for it: its mesh lies where the votes land, not
    where the scan's poses (here 5 cm off) would put it."""
    import threading

    from re0.pipeline import PoseBoard, scene_superpoints

    pts, _ = _rough_cloud()
    cols = np.full((len(pts), 3), 128, np.uint8)
    exact = {f.index: f for f in _frames()}
    off = {i: _shifted(f, 0.05) for i, f in exact.items()}
    cfg = SuperpointConfig(cache=False, flat_sample=2000)
    want, _ = scene_superpoints(Scene("s", tmp_path, pts, cols, sorted(exact), exact.get), pts, cfg)
    scene = Scene("s", tmp_path, pts, cols, sorted(off), off.__getitem__)
    raw, _ = scene_superpoints(scene, pts, cfg)
    assert want is not None and raw is not None and not np.array_equal(raw, want)

    board = PoseBoard(sorted(off), "refined")
    # Posted from another thread after the reader has started waiting.
    poster = threading.Timer(0.2, lambda: [board.post(i, f.pose) for i, f in exact.items()])
    poster.start()
    got, source = scene_superpoints(scene, pts, cfg, board)
    poster.join()
    assert source == "tsdf segments" and got is not None
    np.testing.assert_array_equal(got, want)
    # A board closed before anything was posted releases its readers with the scan's
    # poses (the frame loop stopped).
    closed = PoseBoard(sorted(off), "refined")
    closed.close()
    np.testing.assert_array_equal(scene_superpoints(scene, pts, cfg, closed)[0], raw)
    # The refined poses have their own cache entry.
    cached = SuperpointConfig(flat_sample=2000)
    from re0.lift.superpoints import fused_key

    assert fused_key(pts, cols, sorted(off), cached) != fused_key(
        pts, cols, sorted(off), cached, refined="refined"
    )


def test_fused_key_follows_the_scan_poses(tmp_path: Path) -> None:
    """A scan's listed poses enter the TSDF's cache key: edited pose files (or a
    benchmark's perturbation) with the same cloud get a new entry, not stale segments."""
    from re0.lift.registration import perturb_poses
    from re0.lift.superpoints import fused_key

    pts, _ = _rough_cloud()
    cols = np.full((len(pts), 3), 128, np.uint8)
    frames = {f.index: f for f in _frames()}
    poses = {i: f.pose for i, f in frames.items()}
    scene = Scene("s", tmp_path, pts, cols, sorted(frames), frames.__getitem__, poses=poses)
    cfg = SuperpointConfig()
    key = fused_key(pts, cols, scene.frame_ids, cfg, scene.poses)
    assert key == fused_key(pts, cols, scene.frame_ids, cfg, dict(poses))
    moved = perturb_poses(scene, 0.5, 0.01)
    assert moved.poses is not None
    for fid in scene.frame_ids:  # the listed poses move as the frames' do
        np.testing.assert_array_equal(moved.poses[fid], moved.load_frame(fid).pose)
    assert fused_key(pts, cols, scene.frame_ids, cfg, moved.poses) != key


class _FailsOnThirdFrame(ProviderBase):
    """A mask provider that stops the frame loop part-way (a corrupt frame, Ctrl-C)."""

    name = "fails"

    def __init__(self) -> None:
        self.calls = 0

    def __call__(self, frame: Frame) -> np.ndarray:
        self.calls += 1
        if self.calls == 3:
            raise RuntimeError("frame 2 is broken")
        return np.ones(frame.depth.shape, np.int32)

    def cache_key(self) -> str:
        return "fails"


def test_a_failing_frame_loop_does_not_leave_the_tsdf_waiting(tmp_path: Path) -> None:
    """With the refinement on, the TSDF thread waits for poses the loop posts; the loop's
    error must come back instead of a hang."""
    import threading

    from re0.config import RunConfig
    from re0.pipeline import segment

    pts, _ = _rough_cloud()
    cols = np.full((len(pts), 3), 128, np.uint8)
    frames = {f.index: f for f in _frames()}
    scene = Scene("s", tmp_path, pts, cols, sorted(frames), frames.__getitem__)
    cfg = RunConfig.preset("re0")
    cfg.registration.enabled = True
    cfg.superpoints.cache = False
    cfg.superpoints.flat_sample = 2000
    errors: list[BaseException] = []

    def run() -> None:
        try:
            segment(scene, _FailsOnThirdFrame(), cfg, progress=False)
        except BaseException as e:  # noqa: BLE001 - handed to the test's thread
            errors.append(e)

    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    worker.join(120)
    assert not worker.is_alive(), "segment() hung after the frame loop failed"
    assert len(errors) == 1 and "frame 2 is broken" in str(errors[0])
