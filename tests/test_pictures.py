"""The pictures of a result: the camera-view sheet (instances seen from the scan's own
cameras) checked against a synthetic room's exact instance images, and through the CLI."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from re0.cli import main
from re0.pictures import (
    ViewsConfig,
    camera_views,
    frame_instances,
    overlay,
    pick_frames,
    region_marks,
)
from re0.scene.config import ReadConfig, SourceConfig
from re0.scene.readers import open_scene
from re0.scene.synth import SynthConfig, generate, write_scene
from re0.scene.types import Frame, Intrinsics

SIZE = (60, 80)


@pytest.fixture(scope="module")
def room(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray]:
    root = tmp_path_factory.mktemp("pictures") / "room5"
    scene = generate(SynthConfig(seed=5, frames=12, color_size=(60, 80), depth_size=(60, 80)))
    write_scene(root, scene=scene)
    return root, scene.point_instance


def test_frame_instances_match_the_exact_instance_images(room: tuple[Path, np.ndarray]) -> None:
    root, gt_points = room
    sc = open_scene(root, ReadConfig(frame_step=1, min_frames=0, size=SIZE), SourceConfig())
    agree, total = 0, 0
    for fid in sc.frame_ids[::3]:
        frame = sc.load_frame(fid)
        seen = frame_instances(sc.points, gt_points, frame)
        truth = np.asarray(Image.open(root / "gt_masks" / f"{fid}.png")).astype(np.int64)
        both = (seen > 0) & (truth > 0)
        assert both.mean() > 0.5  # most pixels show a projected, labelled point
        agree += int((seen[both] == truth[both]).sum())
        total += int(both.sum())
        # Pixels without depth show nothing rather than a guess.
        assert (seen[frame.depth <= 0] == -1).all()
    # Only borders may disagree (a point a few millimetres across an object's edge).
    assert agree / total > 0.95


def test_fill_closes_the_gaps_between_sparse_points(room: tuple[Path, np.ndarray]) -> None:
    root, gt_points = room
    sc = open_scene(root, ReadConfig(frame_step=1, min_frames=0, size=SIZE), SourceConfig())
    frame = sc.load_frame(sc.frame_ids[0])
    sparse = sc.points[::4]
    dots = frame_instances(sparse, gt_points[::4], frame, fill_px=0)
    filled = frame_instances(sparse, gt_points[::4], frame, fill_px=3)
    assert (filled >= 0).sum() > (dots >= 0).sum()
    assert (filled[dots >= 0] == dots[dots >= 0]).all()  # hit pixels keep their label


def test_fill_stays_on_its_surface() -> None:
    """Points cover the left half of a frame at 1 m; the right half's depth decides
    whether the gaps next to the edge are filled (same surface) or not (background)."""
    k = Intrinsics(40.0, 40.0, 19.5, 14.5, 40, 30)
    cols = np.arange(20)
    rows = np.arange(30)
    c, r = (g.ravel() for g in np.meshgrid(cols, rows))
    # One point at the centre of every left-half pixel, at z = 1 (identity pose).
    pts = np.stack([(c - k.cx) / k.fx, (r - k.cy) / k.fy, np.ones(c.size)], 1).astype(np.float32)
    inst = np.ones(c.size, np.int32)
    for far, filled in ((3.0, False), (1.0, True)):
        depth = np.ones((30, 40), np.float32)
        depth[:, 20:] = far
        frame = Frame(0, np.zeros((30, 40, 3), np.uint8), depth, np.eye(4), k)
        img = frame_instances(pts, inst, frame, fill_px=6)
        assert (img[:, :20] == 1).all()
        assert (img[:, 20:26] == 1).all() == filled
        assert (img[:, 20:26] == -1).all() != filled
        assert (img[:, 27:] == -1).all()  # beyond fill_px: nothing


def test_pick_frames_spreads_evenly() -> None:
    assert pick_frames([0, 10, 20, 30, 40, 50, 60], 3) == [0, 30, 60]
    assert pick_frames([5, 7], 6) == [5, 7]
    assert pick_frames([1, 2, 3], 0) == []


def test_region_marks_lie_inside_their_region() -> None:
    lab = np.zeros((40, 40), np.int32)
    lab[:, :8] = 1  # an L: its mean pixel (about row 26, col 13) lies outside it
    lab[32:, :] = 1
    lab[10:14, 20:24] = 2  # 16 pixels: 1 % of 1600, marked; below 0.02 not
    marks = region_marks(lab, ["sofa", "cup"], 0.01)
    assert [m[2] for m in marks] == ["1 sofa", "2 cup"]
    for row, col, text in marks:
        assert lab[row, col] == int(text.split()[0])
    assert [m[2] for m in region_marks(lab, ["sofa", "cup"], 0.02)] == ["1 sofa"]


def test_overlay_tells_apart_labelled_unlabelled_and_empty() -> None:
    color = np.full((4, 9, 3), 200, np.uint8)
    lab = np.array([[3] * 3 + [0] * 3 + [-1] * 3] * 4, np.int32)
    out = overlay(color, lab).astype(int)
    inst, none, empty = out[1, 1], out[1, 4], out[1, 7]
    assert np.ptp(inst) > 30  # saturated colour
    assert np.ptp(none) == 0 and np.ptp(empty) == 0  # greys
    assert empty[0] < none[0] < 200


def test_camera_views_sheet_size(room: tuple[Path, np.ndarray]) -> None:
    root, gt_points = room
    sc = open_scene(root, ReadConfig(frame_step=1, min_frames=0, size=SIZE), SourceConfig())
    names = [""] * int(gt_points.max())
    jpg = camera_views(sc, gt_points, sc.frame_ids, names, config=ViewsConfig(frames=5))
    assert jpg is not None
    img = Image.open(io.BytesIO(jpg))
    assert img.format == "JPEG"
    # 5 panels in rows of 2: three rows of (title + frame), two photo | instances pairs.
    assert img.size == (2 * 2 * SIZE[1] + 8, 3 * (SIZE[0] + 16))
    assert camera_views(sc, gt_points, [], names) is None


def test_cli_writes_the_sheet_and_views_0_removes_it(
    room: tuple[Path, np.ndarray], tmp_path: Path
) -> None:
    root, _ = room
    out = tmp_path / "out"
    argv = ["segment", str(root), "--out", str(out), "--masks", "oracle", "--quiet",
            "--embedder", "none", "--size", "60x80", "--frame-step", "2"]  # fmt: skip
    assert main(argv) == 0
    sheet = out / "room5_views.jpg"
    img = np.asarray(Image.open(sheet))
    assert img.shape == (3 * (60 + 16), 2 * 2 * 80 + 8, 3)
    # The instances half of the first panel is coloured (segmented), not grey.
    right = img[16:76, 80:160].astype(int)
    assert (np.ptp(right, axis=2) > 40).mean() > 0.3
    assert main([*argv, "--views", "0"]) == 0
    assert not sheet.exists()


def test_sheet_from_the_segmentations_own_projections(room: tuple[Path, np.ndarray]) -> None:
    """With the segmentation's observations nothing is projected again, and with exact
    poses the sheet is the same as one projected afresh."""
    from re0.config import RunConfig
    from re0.masks.providers import make_provider
    from re0.pipeline import segment

    root, _ = room
    cfg = RunConfig()
    cfg.read = ReadConfig(frame_step=2, min_frames=0, size=SIZE)
    sc = open_scene(root, cfg.read, SourceConfig())
    res = segment(sc, make_provider("oracle", sc), cfg, progress=False)
    names = [""] * res.n_instances
    own = camera_views(sc, res.point_instance, res.frame_ids, names, cfg.projection,
                       cfg.views, res.observations)  # fmt: skip
    fresh = camera_views(sc, res.point_instance, res.frame_ids, names, cfg.projection, cfg.views)
    assert own is not None and own == fresh


def test_sheet_draws_the_prompts_a_frame_was_asked_with(
    room: tuple[Path, np.ndarray], tmp_path: Path
) -> None:
    """A provider's ``frame_prompts`` are drawn as yellow dots on each panel's photo (the
    instances half is the same), and the mask cache passes them through."""
    from re0.masks.cache import CachedProvider

    root, gt_points = room
    sc = open_scene(root, ReadConfig(frame_step=1, min_frames=0, size=SIZE), SourceConfig())
    names = [""] * int(gt_points.max())
    xy = np.array([[20.0, 30.0], [60.0, 12.0]], np.float32)
    asked: list[int] = []

    def prompts(frame: Frame) -> np.ndarray:
        asked.append(frame.index)
        return xy

    cfg = ViewsConfig(frames=2)
    dotted = camera_views(sc, gt_points, sc.frame_ids, names, config=cfg, prompts=prompts)
    plain = camera_views(sc, gt_points, sc.frame_ids, names, config=cfg)
    assert dotted is not None and plain is not None and len(asked) == 2
    a = np.asarray(Image.open(io.BytesIO(dotted))).astype(int)
    b = np.asarray(Image.open(io.BytesIO(plain))).astype(int)
    for x, y in xy.astype(int).tolist():
        r, g, bl = a[16 + y, x]
        assert r > 180 and g > 160 and bl < 110  # yellow on the photo
        assert np.abs(a[16 + y, x] - b[16 + y, x]).max() > 40  # and not there before
    # Away from the dots, and on the instances half, the sheets agree (up to JPEG).
    assert np.abs(a[16:, 80:160] - b[16:, 80:160]).mean() < 2

    class WithPrompts:
        name = "fake"
        frames_per_encoder = 1
        batch_dependent = False

        def cache_key(self) -> str:
            return "fake"

        def frame_prompts(self, frame: Frame) -> np.ndarray:
            return xy

    frame = sc.load_frame(sc.frame_ids[0])
    got = CachedProvider(WithPrompts(), tmp_path).frame_prompts(frame)  # type: ignore[arg-type]
    assert got is not None and np.array_equal(got, xy)
    del WithPrompts.frame_prompts
    assert CachedProvider(WithPrompts(), tmp_path).frame_prompts(frame) is None  # type: ignore[arg-type]
