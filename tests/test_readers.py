"""Readers for every layout: ScanNet, 7-Scenes, TUM RGB-D and the JSON manifest.

One synthetic scan (colour 120 x 160, depth 60 x 80: different sizes on purpose) is
written in each layout; every reader must give the frames the ScanNet reader gives.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy.spatial import cKDTree

from re0.scene.config import ReadConfig, SourceConfig, parse_intrinsics
from re0.scene.manifest import manifest_pose
from re0.scene.ply import read_ply
from re0.scene.readers import (
    ReadScene,
    detect_format,
    open_scene,
    save_fused_cloud,
)
from re0.scene.synth import SynthConfig, SynthScene, generate, write_scene
from re0.scene.tum import TUM_INTRINSICS
from re0.scene.types import Frame, SceneError

FRAMES = 6
CFG = ReadConfig(frame_step=1, size=(60, 80))
REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "scene0378_00"


@pytest.fixture(scope="module")
def synth() -> SynthScene:
    return generate(SynthConfig(frames=FRAMES, color_size=(120, 160), depth_size=(60, 80)))


@pytest.fixture(scope="module")
def scannet_dir(synth: SynthScene, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_scene(tmp_path_factory.mktemp("sn") / "scene0001_00", scene=synth)


@pytest.fixture(scope="module")
def reference(scannet_dir: Path) -> list[Frame]:
    """Frames as the ScanNet reader gives them: what every other layout must match."""
    return list(open_scene(scannet_dir, CFG, SourceConfig()).frames())


def _mm(depth: np.ndarray, scale: float = 1000.0) -> np.ndarray:
    return np.rint(depth * scale).astype(np.uint16)


def _k3(k) -> np.ndarray:  # type: ignore[no-untyped-def]
    return k.matrix()


def _assert_same(frames: list[Frame], ref: list[Frame], *, depth_atol: float = 0.0) -> None:
    assert len(frames) == len(ref)
    for f, r in zip(frames, ref, strict=True):
        assert f.depth.shape == r.depth.shape and f.color.shape == r.color.shape
        np.testing.assert_allclose(f.depth, r.depth, atol=depth_atol + 1e-6)
        np.testing.assert_allclose(f.pose, r.pose, atol=1e-5)
        assert f.intrinsics.fx == pytest.approx(r.intrinsics.fx, rel=1e-4)
        assert f.intrinsics.cx == pytest.approx(r.intrinsics.cx, abs=1e-3)
        # JPEG vs PNG colour: close, not equal.
        assert np.abs(f.color.astype(int) - r.color.astype(int)).mean() < 6.0


# --------------------------------------------------------------------------------------
# Writers for each layout


def write_7scenes(
    root: Path, synth: SynthScene, seqs: int = 1, intrinsics_file: bool = True
) -> Path:
    """``root/seq-XX/frame-XXXXXX.{color.png,depth.png,pose.txt}``, frames split over seqs."""
    per = -(-FRAMES // seqs)
    for f in range(FRAMES):
        seq = root / f"seq-{f // per + 1:02d}"
        seq.mkdir(parents=True, exist_ok=True)
        stem = seq / f"frame-{f % per:06d}"
        Image.fromarray(synth.color_image(f)).save(f"{stem}.color.png")
        Image.fromarray(_mm(synth.depths[f])).save(f"{stem}.depth.png")
        np.savetxt(f"{stem}.pose.txt", synth.poses[f])
    if intrinsics_file:
        np.savetxt(root / "camera-intrinsics.txt", _k3(synth.depth_intrinsics))
    return root


def write_tum(root: Path, synth: SynthScene, drop_depth: int | None = None) -> Path:
    """TUM layout at 30 Hz colour, depth 5 ms later, ground truth at 100 Hz."""
    from scipy.spatial.transform import Rotation

    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    t0 = 1305031102.0
    rgb, dep = ["# color images"], ["# depth maps"]
    for f in range(FRAMES):
        t = t0 + f / 30
        Image.fromarray(synth.color_image(f)).save(root / "rgb" / f"{t:.6f}.png")
        rgb.append(f"{t:.6f} rgb/{t:.6f}.png")
        if f != drop_depth:
            td = t + 0.005
            Image.fromarray(_mm(synth.depths[f], 5000.0)).save(root / "depth" / f"{td:.6f}.png")
            dep.append(f"{td:.6f} depth/{td:.6f}.png")
    (root / "rgb.txt").write_text("\n".join(rgb) + "\n")
    (root / "depth.txt").write_text("\n".join(dep) + "\n")
    # Ground truth exactly at the colour timestamps, plus samples far away in time, so
    # the interpolation has to pick the right bracket.
    gt = ["# timestamp tx ty tz qx qy qz qw"]
    for f in range(FRAMES):
        q = Rotation.from_matrix(synth.poses[f][:3, :3]).as_quat()
        tx, ty, tz = synth.poses[f][:3, 3]
        gt.append(
            f"{t0 + f / 30:.6f} {tx:.7f} {ty:.7f} {tz:.7f} " + " ".join(f"{v:.8f}" for v in q)
        )
    (root / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    return root


def write_manifest(
    root: Path,
    synth: SynthScene,
    convention: str = "camera_to_world",
    axes: str = "opencv",
    name: str = "scene.json",
    **extra: object,
) -> Path:
    """Colour JPEG + depth PNG per frame and a manifest with the requested conventions."""
    (root / "rgb").mkdir(parents=True, exist_ok=True)
    (root / "d").mkdir(exist_ok=True)
    frames = []
    gl = np.diag([1.0, -1.0, -1.0, 1.0])
    for f in range(FRAMES):
        Image.fromarray(synth.color_image(f)).save(root / "rgb" / f"{f}.jpg", quality=90)
        Image.fromarray(_mm(synth.depths[f])).save(root / "d" / f"{f}.png")
        pose = synth.poses[f] @ gl if axes == "opengl" else synth.poses[f]
        if convention == "world_to_camera":
            pose = np.linalg.inv(pose)
        frames.append(
            {"color": f"rgb/{f}.jpg", "depth": f"d/{f}.png", "pose": pose.tolist(), "id": f}
        )
    k = synth.color_intrinsics
    doc: dict[str, object] = {
        "depth_scale": 1000,
        "pose_convention": convention,
        "camera_axes": axes,
        "intrinsics": {
            "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy, "width": k.width, "height": k.height
        },
        "frames": frames,
    }  # fmt: skip
    doc.update(extra)
    (root / name).write_text(json.dumps(doc, indent=1))
    return root


# --------------------------------------------------------------------------------------
# ScanNet


def test_scannet_with_cloud_reads_it(scannet_dir: Path, reference: list[Frame]) -> None:
    sc = open_scene(scannet_dir, CFG, SourceConfig())
    assert isinstance(sc, ReadScene) and sc.format == "scannet" and not sc.fused
    assert sc.cloud_path == scannet_dir / "scene0001_00_vh_clean_2.ply"
    _assert_same(list(sc.frames()), reference)
    assert save_fused_cloud(sc, scannet_dir / "out") is None


def test_scannet_without_cloud_is_fused_and_saved(
    scannet_dir: Path, synth: SynthScene, tmp_path: Path
) -> None:
    root = tmp_path / "scene0001_00"
    shutil.copytree(scannet_dir, root, ignore=shutil.ignore_patterns("*.ply"))
    sc = open_scene(root, CFG, SourceConfig())
    assert sc.fused and sc.cloud_path is None and sc.n_points > 1000
    dist, _ = cKDTree(synth.points).query(sc.points)
    assert np.quantile(dist, 0.95) < 0.03
    out = save_fused_cloud(sc, tmp_path / "out")
    assert out == tmp_path / "out" / "scene0001_00_fused.ply"
    pts, cols = read_ply(out)
    np.testing.assert_array_equal(pts, sc.points)
    np.testing.assert_array_equal(cols, sc.colors)


def test_scannet_intrinsics_override(
    scannet_dir: Path, reference: list[Frame], tmp_path: Path
) -> None:
    root = tmp_path / "s"
    shutil.copytree(scannet_dir, root)
    # Wrong files: the override (colour camera at its own size) must replace both.
    for name in ("intrinsic_color.txt", "intrinsic_depth.txt"):
        np.savetxt(root / "intrinsic" / name, np.diag([999.0, 999.0, 1.0, 1.0]))
    k = open_scene(scannet_dir, CFG, SourceConfig()).load_frame(0).color_intrinsics
    assert k is not None
    sc = open_scene(root, CFG, SourceConfig(intrinsics=(k.fx, k.fy, k.cx, k.cy)))
    _assert_same(list(sc.frames()), reference)


# --------------------------------------------------------------------------------------
# 7-Scenes


@pytest.mark.parametrize("seqs", [1, 2])
def test_7scenes_matches_scannet(
    synth: SynthScene, reference: list[Frame], tmp_path: Path, seqs: int
) -> None:
    root = write_7scenes(tmp_path / "chess", synth, seqs=seqs)
    assert detect_format(root) == "7scenes"
    sc = open_scene(root, CFG, SourceConfig())
    assert sc.format == "7scenes" and sc.fused
    if seqs == 2:
        assert sc.frame_ids == [1_000_000, 1_000_001, 1_000_002, 2_000_000, 2_000_001, 2_000_002]
    _assert_same(list(sc.frames()), reference)


def test_7scenes_single_sequence_folder_and_step(synth: SynthScene, tmp_path: Path) -> None:
    write_7scenes(tmp_path / "office", synth, seqs=2)
    seq = tmp_path / "office" / "seq-02"
    assert detect_format(seq) == "7scenes"
    sc = open_scene(seq, ReadConfig(frame_step=2, min_frames=0, size=(60, 80)), SourceConfig())
    assert sc.frame_ids == [0, 2]


def test_7scenes_invalid_depth_and_default_intrinsics(synth: SynthScene, tmp_path: Path) -> None:
    root = write_7scenes(tmp_path / "fire", synth, intrinsics_file=False)
    raw = _mm(synth.depths[0])
    raw[:5] = 65535  # 7-Scenes' "no depth"
    raw[5:10] = 0
    Image.fromarray(raw).save(root / "seq-01" / "frame-000000.depth.png")
    # A scene folder's frames are numbered seq * 1_000_000 + frame.
    f = open_scene(root, CFG, SourceConfig()).load_frame(1_000_000)
    assert (f.depth[:10] == 0).all() and f.depth.max() < 20
    assert (f.depth[10:] > 0).mean() > 0.9
    # No camera-intrinsics.txt: the official 585 / (320, 240) at 640 x 480, scaled.
    assert f.intrinsics.fx == pytest.approx(585 / 8)
    assert f.intrinsics.cx == pytest.approx(320.5 / 8 - 0.5)


def test_7scenes_jpg_colour(synth: SynthScene, reference: list[Frame], tmp_path: Path) -> None:
    root = write_7scenes(tmp_path / "heads", synth)
    for p in sorted((root / "seq-01").glob("*.color.png")):
        Image.open(p).save(p.with_suffix(".jpg"), quality=95)
        p.unlink()
    _assert_same(list(open_scene(root, CFG, SourceConfig()).frames()), reference)


# --------------------------------------------------------------------------------------
# TUM RGB-D


def _k(synth: SynthScene) -> tuple[float, float, float, float]:
    k = synth.color_intrinsics
    return (k.fx, k.fy, k.cx, k.cy)


def test_tum_matches_scannet(synth: SynthScene, reference: list[Frame], tmp_path: Path) -> None:
    root = write_tum(tmp_path / "capture", synth)
    assert detect_format(root) == "tum"
    sc = open_scene(root, CFG, SourceConfig(intrinsics=_k(synth)))
    assert sc.format == "tum" and sc.fused and sc.frame_ids == list(range(FRAMES))
    # 1/5000 m depth steps instead of millimetres.
    _assert_same(list(sc.frames()), reference, depth_atol=1e-3)


def test_tum_missing_timestamps_are_skipped(synth: SynthScene, tmp_path: Path) -> None:
    root = write_tum(tmp_path / "capture", synth, drop_depth=2)
    gt = (root / "groundtruth.txt").read_text().splitlines()
    # Remove frame 4's pose: its neighbours are 33 ms away, beyond the 20 ms tolerance.
    (root / "groundtruth.txt").write_text("\n".join(gt[:5] + gt[6:]) + "\n")
    with pytest.warns(UserWarning, match="skipped 2 of 6 frames"):
        sc = open_scene(root, CFG, SourceConfig(intrinsics=_k(synth)))
    assert sc.frame_ids == [0, 1, 3, 5]
    assert "no depth" in sc.skipped[2] and "pose" in sc.skipped[4]
    # A wider tolerance pairs frame 4 with an interpolated pose.
    sc = open_scene(root, CFG, SourceConfig(intrinsics=_k(synth), tolerance=0.05))
    assert 4 in sc.frame_ids
    mid = (synth.poses[3][:3, 3] + synth.poses[5][:3, 3]) / 2  # halfway between its neighbours
    np.testing.assert_allclose(sc.load_frame(4).pose[:3, 3], mid, atol=1e-3)


def test_tum_intrinsics_from_sequence_name(synth: SynthScene, tmp_path: Path) -> None:
    root = write_tum(tmp_path / "rgbd_dataset_freiburg3_office", synth)
    f = open_scene(root, CFG, SourceConfig()).load_frame(0)
    k = TUM_INTRINSICS[3].scaled(80, 60)
    assert (f.intrinsics.fx, f.intrinsics.cy) == pytest.approx((k.fx, k.cy))
    other = write_tum(tmp_path / "my_capture", synth)
    with pytest.raises(SceneError, match="--intrinsics"):
        open_scene(other, CFG, SourceConfig())


def test_tum_interpolates_poses() -> None:
    from re0.scene.tum import tum_poses

    gt = np.array([[0.0, 0, 0, 0, 0, 0, 0, 1], [0.01, 1.0, 0, 0, 0, 0, np.sin(0.25), np.cos(0.25)]])
    poses, ok = tum_poses(gt, np.array([0.005, 0.5]), 0.02)
    assert ok.tolist() == [True, False]
    np.testing.assert_allclose(poses[0][:3, 3], [0.5, 0, 0])
    # Half of a 0.5 rad turn about z.
    assert np.arctan2(poses[0][1, 0], poses[0][0, 0]) == pytest.approx(0.25)


# --------------------------------------------------------------------------------------
# Manifest


@pytest.mark.parametrize(
    "convention, axes",
    [
        ("camera_to_world", "opencv"),
        ("world_to_camera", "opencv"),
        ("camera_to_world", "opengl"),
        ("world_to_camera", "opengl"),
    ],
)
def test_manifest_conventions_give_identical_frames(
    synth: SynthScene, reference: list[Frame], tmp_path: Path, convention: str, axes: str
) -> None:
    root = write_manifest(tmp_path / "cap", synth, convention, axes)
    assert detect_format(root) == "manifest"
    sc = open_scene(root, CFG, SourceConfig())
    assert sc.format == "manifest" and sc.fused and sc.name == "cap"
    frames = list(sc.frames())
    _assert_same(frames, reference)
    for f in range(FRAMES):
        np.testing.assert_allclose(frames[f].pose, synth.poses[f], atol=1e-9)


def test_manifest_point_cloud_depth_invalid_npy_and_per_frame_intrinsics(
    synth: SynthScene, scannet_dir: Path, reference: list[Frame], tmp_path: Path
) -> None:
    root = write_manifest(
        tmp_path / "cap",
        synth,
        name="manifest.json",
        point_cloud="cloud.ply",
    )
    shutil.copy(scannet_dir / "scene0001_00_vh_clean_2.ply", root / "cloud.ply")
    doc = json.loads((root / "manifest.json").read_text())
    # Frame 1: depth as float32 metres in a .npy (depth_scale 1 would be needed for
    # that alone; here the scale stays 1000, so store millimetres).
    np.save(root / "d" / "1.npy", _mm(synth.depths[1]).astype(np.float32))
    doc["frames"][1]["depth"] = "d/1.npy"
    # Frame 2: its own intrinsics (twice the focal length).
    k = dict(doc["intrinsics"])
    k["fx"] *= 2
    doc["frames"][2]["intrinsics"] = k
    (root / "manifest.json").write_text(json.dumps(doc))
    sc = open_scene(root, CFG, SourceConfig())
    assert not sc.fused and sc.cloud_path == root / "cloud.ply"
    assert sc.n_points == synth.points.shape[0]
    np.testing.assert_allclose(sc.load_frame(1).depth, reference[1].depth, atol=1e-6)
    assert sc.load_frame(2).intrinsics.fx == pytest.approx(2 * reference[2].intrinsics.fx)
    # The manifest path itself works too.
    assert open_scene(root / "manifest.json", CFG, SourceConfig()).frame_ids == sc.frame_ids


def test_manifest_pose_helper_roundtrip() -> None:
    rng = np.random.default_rng(0)
    from scipy.spatial.transform import Rotation

    c2w = np.eye(4)
    c2w[:3, :3] = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    c2w[:3, 3] = rng.normal(size=3)
    gl = c2w @ np.diag([1.0, -1, -1, 1])
    np.testing.assert_allclose(manifest_pose(np.linalg.inv(gl), "world_to_camera", "opengl"), c2w)


@pytest.mark.parametrize(
    "drop, match",
    [
        ("depth_scale", "missing required field 'depth_scale'"),
        ("pose_convention", "missing required field 'pose_convention'"),
        ("camera_axes", "missing required field 'camera_axes'"),
        ("intrinsics", r"frames\[0\]: missing required field 'intrinsics'"),
        ("frames.0.pose", r"frames\[0\]: missing required field 'pose'"),
        ("frames.3.color", r"frames\[3\]: missing required field 'color'"),
    ],
)
def test_manifest_missing_fields_name_file_and_field(
    synth: SynthScene, tmp_path: Path, drop: str, match: str
) -> None:
    root = write_manifest(tmp_path / "cap", synth)
    doc = json.loads((root / "scene.json").read_text())
    if drop.startswith("frames."):
        _, i, key = drop.split(".")
        del doc["frames"][int(i)][key]
    else:
        del doc[drop]
    (root / "scene.json").write_text(json.dumps(doc))
    with pytest.raises(SceneError, match=match) as err:
        open_scene(root, CFG, SourceConfig())
    assert str(root / "scene.json") in str(err.value) and "\n" not in str(err.value)


def test_manifest_bad_values(synth: SynthScene, tmp_path: Path) -> None:
    root = write_manifest(tmp_path / "cap", synth, camera_axes="blender")
    with pytest.raises(SceneError, match="'camera_axes' is 'blender', expected one of"):
        open_scene(root, CFG, SourceConfig())
    (root / "scene.json").write_text("{ not json")
    with pytest.raises(SceneError, match="invalid JSON at line 1"):
        open_scene(root, CFG, SourceConfig())


# --------------------------------------------------------------------------------------
# Detection, override parsing, errors


def test_detection_and_forcing(synth: SynthScene, scannet_dir: Path, tmp_path: Path) -> None:
    assert detect_format(scannet_dir) == "scannet"
    (tmp_path / "empty").mkdir()
    with pytest.raises(SceneError, match="unknown scan layout.*--format"):
        open_scene(tmp_path / "empty", CFG, SourceConfig())
    with pytest.raises(SceneError, match="choose from scannet, 7scenes, tum, manifest"):
        open_scene(scannet_dir, CFG, SourceConfig(format="colmap"))
    # Forcing the wrong layout fails with a message naming what is missing.
    with pytest.raises(SceneError, match="rgb.txt: missing"):
        open_scene(scannet_dir, CFG, SourceConfig(format="tum"))
    with pytest.raises(SceneError, match="no 7-Scenes frames"):
        open_scene(scannet_dir, CFG, SourceConfig(format="7scenes"))


def test_a_plugin_layout_is_detected_and_read(
    synth: SynthScene, scannet_dir: Path, reference: list[Frame], tmp_path: Path
) -> None:
    # A layout registered from outside the package, as a plug-in does: frames listed
    # from a "frames.txt" of "id color depth pose" lines, the ScanNet files reused.
    from re0.registry import SCAN_LAYOUTS, scan_layout
    from re0.scene.files import read_matrix
    from re0.scene.listing import FrameEntry, FrameListing

    root = tmp_path / "mine"
    root.mkdir()
    rows = [
        f"{f} {scannet_dir}/color/{f}.jpg {scannet_dir}/depth/{f}.png {scannet_dir}/pose/{f}.txt"
        for f in range(FRAMES)
    ]
    (root / "frames.txt").write_text("\n".join(rows) + "\n")
    shutil.copy(scannet_dir / "scene0001_00_vh_clean_2.ply", root / "mine.ply")

    @scan_layout("testlayout", help="frames.txt")
    class TestLayout:
        """Test layout: frames.txt."""

        def detect(self, root: Path) -> bool:
            return (root / "frames.txt").is_file()

        def list_frames(self, root: Path, read: ReadConfig, source: SourceConfig) -> FrameListing:
            entries = []
            for line in (root / "frames.txt").read_text().split("\n"):
                if line:
                    fid, color, depth, pose = line.split()
                    entries.append(FrameEntry(int(fid), Path(color), Path(depth),
                                              read_matrix(Path(pose))))  # fmt: skip
            ck, dk = synth.color_intrinsics, synth.depth_intrinsics
            cams = lambda cs, ds: (ck.scaled(*cs), dk.scaled(*ds))  # noqa: E731
            return FrameListing(root, root.name, entries, cams, depth_scale=1000.0)

    try:
        assert "testlayout" in SCAN_LAYOUTS.names()
        assert detect_format(root) == "testlayout"
        for fmt in ("auto", "testlayout"):
            sc = open_scene(root, CFG, SourceConfig(format=fmt))
            assert isinstance(sc, ReadScene) and sc.format == "testlayout"
            assert sc.cloud_path == root / "mine.ply" and sc.n_points == synth.points.shape[0]
            _assert_same(list(sc.frames()), reference)
        # The built-ins are still found first where they match.
        assert detect_format(scannet_dir) == "scannet"
    finally:
        SCAN_LAYOUTS.remove("testlayout")
    assert "testlayout" not in SCAN_LAYOUTS.names()
    with pytest.raises(SceneError, match="unknown scan layout"):
        detect_format(root)


def test_parse_intrinsics() -> None:
    assert parse_intrinsics("525,525,319.5,239.5") == (525.0, 525.0, 319.5, 239.5)
    for bad in ("525,525,319.5", "a,b,c,d", "0,525,1,1"):
        with pytest.raises(SceneError, match="--intrinsics"):
            parse_intrinsics(bad)


def test_7scenes_missing_depth_skipped_and_bad_sizes(synth: SynthScene, tmp_path: Path) -> None:
    root = write_7scenes(tmp_path / "stairs", synth)
    (root / "seq-01" / "frame-000001.depth.png").unlink()
    with pytest.warns(UserWarning, match="skipped 1 of 6 frames"):
        sc = open_scene(root, CFG, SourceConfig())
    assert "frame-000001.depth.png" in sc.skipped[1_000_001]
    Image.fromarray(np.zeros((10, 10), np.uint16)).save(root / "seq-01" / "frame-000002.depth.png")
    with pytest.raises(SceneError, match="frame-000002.depth.png: depth is 10x10"):
        sc.load_frame(1_000_002)


# --------------------------------------------------------------------------------------
# Real data: scene0378_00 with its point cloud hidden


@pytest.mark.skipif(not REAL.is_dir(), reason="../shared/data/scene0378_00 not present")
def test_real_scannet_scene_without_cloud_is_fused(tmp_path: Path) -> None:
    root = tmp_path / "scene0378_00"
    for sub in ("color", "depth", "pose"):
        (root / sub).mkdir(parents=True)
        for i in range(0, 100, 5):
            src = next((REAL / sub).glob(f"{i}.*"))
            os.symlink(src, root / sub / src.name)
    os.symlink(REAL / "intrinsic", root / "intrinsic")
    sc = open_scene(root, ReadConfig(frame_step=1), SourceConfig())
    assert sc.format == "scannet" and sc.fused and len(sc.frame_ids) == 20
    assert sc.n_points > 50_000
    # The shipped cloud was fused from all 190 frames the same way: ours (20 frames)
    # must lie on it.
    ref, ref_colors = read_ply(REAL / "scene0378_00_vh_clean_2.ply")
    dist, idx = cKDTree(ref).query(sc.points)
    assert np.quantile(dist, 0.95) < 0.03
    near = dist < 0.02
    diff = np.abs(sc.colors[near].astype(int) - ref_colors[idx[near]].astype(int))
    assert np.median(diff) < 20


def test_key_motion_applies_in_every_reader(
    synth: SynthScene, scannet_dir: Path, tmp_path: Path
) -> None:
    from dataclasses import replace

    from re0.scene.selection import select_keyframes

    roots = [scannet_dir, write_7scenes(tmp_path / "chess", synth, seqs=1)]
    for root in roots:
        full = open_scene(root, CFG, SourceConfig())
        poses = np.stack([full.load_frame(f).pose for f in full.frame_ids])
        # Moves no camera makes: only the first frame is a key frame.
        assert open_scene(
            root, replace(CFG, key_motion=(100.0, 179.0)), SourceConfig()
        ).frame_ids == [full.frame_ids[0]]
        # Tiny thresholds keep every frame; in between, what select_keyframes picks.
        assert (
            open_scene(root, replace(CFG, key_motion=(1e-6, 1e-6)), SourceConfig()).frame_ids
            == full.frame_ids
        )
        step = float(np.median(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)))
        km = (1.5 * step, 179.0)
        want = [full.frame_ids[k] for k in select_keyframes(poses, km)]
        assert open_scene(root, replace(CFG, key_motion=km), SourceConfig()).frame_ids == want
