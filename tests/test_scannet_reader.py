"""The ScanNet-layout reader: sizes, intrinsics scaling, lazy frames, skipped frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scenes import plane_scene

from re0.scene.config import ReadConfig, SourceConfig, parse_size
from re0.scene.readers import open_scene
from re0.scene.selection import frame_stride
from re0.scene.types import Intrinsics, SceneError


def test_reads_and_resizes_to_processing_size(tmp_path: Path) -> None:
    root = plane_scene(tmp_path / "sceneA", frames=5)
    sc = open_scene(root, ReadConfig(frame_step=2, min_frames=0, size=(12, 16)), SourceConfig())
    assert sc.name == "sceneA"
    assert sc.frame_ids == [0, 2, 4]
    assert sc.points.shape == (80 * 56, 3) and sc.points.dtype == np.float32
    f = sc.load_frame(2)
    assert f.color.shape == (12, 16, 3) and f.color.dtype == np.uint8
    assert f.depth.shape == (12, 16) and f.depth.dtype == np.float32
    np.testing.assert_allclose(f.depth, 2.0)
    # Depth intrinsics (32 x 24, f = 25.6) scaled by 1/2.
    assert f.intrinsics.width == 16 and f.intrinsics.height == 12
    assert f.intrinsics.fx == pytest.approx(12.8)
    assert f.intrinsics.cx == pytest.approx((15.5 + 0.5) / 2 - 0.5)
    assert f.pose[0, 3] == pytest.approx(0.1)
    assert f.color_intrinsics is not None and f.color_intrinsics.width == 64


def test_colour_resampled_into_depth_camera(tmp_path: Path) -> None:
    # Colour at 2x the depth resolution with the same field of view: the processing
    # colour must equal a plain 2x downsample of the colour image.
    root = plane_scene(tmp_path / "s", frames=1, color_hw=(48, 64), depth_hw=(24, 32))
    f = open_scene(root, ReadConfig(size=(24, 32)), SourceConfig()).load_frame(0)
    full = np.asarray(Image.open(root / "color" / "0.jpg"), dtype=np.float64)
    down = full.reshape(24, 2, 32, 2, 3).mean(axis=(1, 3))
    assert np.abs(f.color.astype(np.float64) - down)[2:-2, 2:-2].mean() < 4.0


def test_scaled_intrinsics_keep_pixel_centres() -> None:
    k = Intrinsics(100.0, 100.0, 31.5, 23.5, 64, 48).scaled(32, 24)
    assert (k.cx, k.cy) == (15.5, 11.5)


def test_non_finite_pose_and_missing_depth_are_skipped(tmp_path: Path) -> None:
    root = plane_scene(tmp_path / "s", frames=4)
    np.savetxt(root / "pose" / "1.txt", np.full((4, 4), -np.inf))
    (root / "depth" / "2.png").unlink()
    with pytest.warns(UserWarning, match="skipped 2 of 4 frames"):
        sc = open_scene(root, ReadConfig(frame_step=1), SourceConfig())
    assert sc.frame_ids == [0, 3]
    assert "non-finite" in sc.skipped[1] and "2.png" in sc.skipped[2]


@pytest.mark.parametrize(
    "breakage, match",
    [
        ("wrong_depth_size", r"depth/1\.png: depth is 10x10"),
        ("corrupt_png", r"depth/1\.png: corrupt or unreadable"),
        ("corrupt_jpg", r"color/1\.jpg: corrupt or unreadable"),
    ],
)
def test_broken_frames_name_the_file(tmp_path: Path, breakage: str, match: str) -> None:
    root = plane_scene(tmp_path / "s", frames=3)
    if breakage == "wrong_depth_size":
        Image.fromarray(np.zeros((10, 10), np.uint16)).save(root / "depth" / "1.png")
    elif breakage == "corrupt_png":
        (root / "depth" / "1.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    else:
        data = (root / "color" / "1.jpg").read_bytes()
        (root / "color" / "1.jpg").write_bytes(data[: len(data) // 3])
    sc = open_scene(root, ReadConfig(frame_step=1, size=(12, 16)), SourceConfig())
    with pytest.raises(SceneError, match=match):
        for _ in sc.frames():
            pass


def test_empty_folder_and_bad_size(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    with pytest.raises(SceneError, match="no frames"):
        open_scene(tmp_path / "empty", ReadConfig(), SourceConfig(format="scannet"))
    with pytest.raises(SceneError, match="HxW"):
        parse_size("240by320")
    assert parse_size("240x320") == (240, 320)


def test_key_frames_by_camera_motion() -> None:
    import argparse

    from re0.cli.options import parse_key_motion
    from re0.scene.selection import select_keyframes

    def pose(x: float, yaw_deg: float) -> np.ndarray:
        a = np.radians(yaw_deg)
        p = np.eye(4)
        p[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
        p[0, 3] = x
        return p

    # 3 cm steps along x, then turning on the spot in 3 degree steps.
    poses = np.stack(
        [pose(0.03 * k, 0) for k in range(8)] + [pose(0.21, 3 * k) for k in range(1, 9)]
    )
    keys = select_keyframes(poses, (0.1, 8.0))
    # 0 -> 4 (12 cm) -> 8 (same place, turned 3 deg: no) ... turns 9 deg at index 10.
    assert list(keys) == [0, 4, 10, 13]
    assert list(select_keyframes(poses, None)) == list(range(len(poses)))
    assert parse_key_motion("0.1,8") == (0.1, 8.0)
    with pytest.raises(argparse.ArgumentTypeError):
        parse_key_motion("0.1")


def test_frame_step_shrinks_to_keep_min_frames(tmp_path: Path) -> None:
    cfg = ReadConfig(frame_step=10, min_frames=50)
    with pytest.warns(UserWarning, match="110 frames: frame step 2 instead of 10, to keep 55"):
        assert frame_stride(110, cfg, "s") == 2
    with pytest.warns(UserWarning, match="300 frames: frame step 6 instead of 10, to keep 50"):
        assert frame_stride(300, cfg) == 6
    assert frame_stride(500, cfg) == 10  # a long video keeps the paper's step
    assert frame_stride(5000, cfg) == 10
    with pytest.warns(UserWarning):
        assert frame_stride(40, cfg) == 1  # fewer frames than asked for: all of them
    assert frame_stride(1, cfg) == 10  # one frame either way: no change, no warning
    assert frame_stride(110, ReadConfig(frame_step=10, min_frames=0)) == 10
    # The reader applies it: 12 frames, step 10, at least 6 -> step 2.
    root = plane_scene(tmp_path / "s", frames=12)
    with pytest.warns(UserWarning, match="frame step 2 instead of 10"):
        sc = open_scene(
            root, ReadConfig(frame_step=10, min_frames=6, size=(12, 16)), SourceConfig()
        )
    assert sc.frame_ids == [0, 2, 4, 6, 8, 10]
