"""The peers' ScanNet preparations read as they lie: SAI3D's ``posed_images/``, Open3DIS's
2D folders and MaskClustering's ``color_640/``: detected without ``--format`` (never
taken for the ScanNet export, nor it for them), segmented with oracle masks, and their
clouds found where each project keeps them."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from scenes import fused_ap

from re0.cli import main
from re0.scene.config import ReadConfig, SourceConfig
from re0.scene.layouts import write_layout
from re0.scene.ply import write_ply
from re0.scene.readers import detect_format, open_scene
from re0.scene.synth import SynthScene, write_scene

FRAMES = 60  # of the shared synth fixture (conftest.py)
STEP = ["--frame-step", "5", "--min-frames", "0"]
VARIANTS = ("sai3d", "open3dis", "maskclustering")


@pytest.fixture(scope="module")
def scans(synth: SynthScene, tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("variants")
    for fmt in VARIANTS:
        write_layout(root / fmt, synth, fmt, cloud=False)
    return root


@pytest.mark.parametrize("fmt", VARIANTS)
def test_round_trip(synth: SynthScene, scans: Path, tmp_path: Path, fmt: str) -> None:
    out = tmp_path / "out"
    argv = ["segment", str(scans / fmt), "--out", str(out), "--masks", "oracle", "--quiet"]
    assert main([*argv, "--embedder", "none", *STEP]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["format"] == fmt and summary["point_cloud"] == "fused from depth"
    res = fused_ap(synth, out, fmt)
    # The same frames as the ScanNet layout gives: AP 0.973, AP50 0.973 (re0 0.14.0).
    assert res["AP"] >= 0.97, res


def test_detection_is_unambiguous(synth: SynthScene, scans: Path, tmp_path: Path) -> None:
    for fmt in VARIANTS:
        assert detect_format(scans / fmt) == fmt
    sn = write_scene(tmp_path / "scene0003_00", scene=synth)
    assert detect_format(sn) == "scannet"
    # A stray intrinsic.txt in a ScanNet export (intrinsic/intrinsic_color.txt) stays ScanNet.
    shutil.copy(sn / "intrinsic" / "intrinsic_color.txt", sn / "intrinsic.txt")
    assert detect_format(sn) == "scannet"
    # MaskClustering keeps the full-size color/ beside color_640/: still MaskClustering.
    mc = tmp_path / "mc"
    shutil.copytree(scans / "maskclustering", mc)
    (mc / "color").mkdir()
    assert detect_format(mc) == "maskclustering"
    # mmdetection3d's posed_images (one intrinsic.txt, the colour camera) reads as SAI3D's.
    mm = tmp_path / "mm"
    write_layout(mm, synth, "sai3d", cloud=False, single_intrinsic=True)
    assert detect_format(mm) == "sai3d"
    scene = open_scene(mm, ReadConfig(frame_step=20, min_frames=0), SourceConfig(), cloud=False)
    frame = scene.load_frame(20)
    assert frame.color_intrinsics is not None
    np.testing.assert_allclose(frame.color_intrinsics.matrix(), synth.color_intrinsics.matrix(),
                               atol=1e-5)  # fmt: skip
    np.testing.assert_allclose(frame.intrinsics.matrix(), synth.depth_intrinsics.matrix(),
                               atol=1e-3)  # fmt: skip


def test_frame_ids_and_cameras(synth: SynthScene, scans: Path) -> None:
    read = ReadConfig(frame_step=10, min_frames=0)
    mc = open_scene(scans / "maskclustering", read, SourceConfig(), cloud=False)
    # MaskClustering exports every 10th frame under its number in the capture.
    assert mc.frame_ids == list(range(0, FRAMES * 10, 100))
    frame = mc.load_frame(100)
    np.testing.assert_allclose(frame.pose, synth.poses[10], atol=1e-5)
    np.testing.assert_allclose(frame.intrinsics.matrix(), synth.depth_intrinsics.matrix(),
                               atol=1e-3)  # fmt: skip
    for fmt in ("sai3d", "open3dis"):
        scene = open_scene(scans / fmt, read, SourceConfig(), cloud=False)
        assert scene.frame_ids == list(range(0, FRAMES, 10))  # 00000.jpg is frame 0
        f = scene.load_frame(30)
        assert np.abs(f.depth - synth.depths[30]).max() < 1e-3


def test_clouds_where_the_peers_keep_them(synth: SynthScene, tmp_path: Path) -> None:
    """SAI3D: data/ScanNet/scans/<scene>/<scene>_vh_clean_2.ply beside posed_images/;
    Open3DIS: <X>_3D/<split>/original_ply_files/<scene>.ply beside <X>_2D_5interval/, and
    the split's intrinsic_depth.txt as the depth camera."""
    name = "scene0011_00"
    sai = write_layout(tmp_path / "ScanNet" / "posed_images" / name, synth, "sai3d", cloud=False)
    mesh = tmp_path / "ScanNet" / "scans" / name / f"{name}_vh_clean_2.ply"
    mesh.parent.mkdir(parents=True)
    write_ply(mesh, synth.points, synth.point_colors)
    read = ReadConfig(frame_step=20, min_frames=0)
    scene = open_scene(sai, read, SourceConfig())
    assert scene.cloud_path == mesh and not scene.fused

    split = tmp_path / "Scannet200" / "Scannet200_2D_5interval" / "val"
    o3 = write_layout(split / name, synth, "open3dis", cloud=False)
    ply = tmp_path / "Scannet200" / "Scannet200_3D" / "val" / "original_ply_files" / f"{name}.ply"
    ply.parent.mkdir(parents=True)
    write_ply(ply, synth.points, synth.point_colors)
    k = synth.depth_intrinsics
    depth_k = np.eye(4)
    depth_k[:3, :3] = k.matrix()
    depth_k[0, 0] *= 1.01  # a depth camera of its own, to see that it is the one read
    np.savetxt(split / "intrinsic_depth.txt", depth_k, fmt="%f")
    scene = open_scene(o3, read, SourceConfig())
    assert scene.cloud_path == ply and not scene.fused
    assert scene.load_frame(0).intrinsics.fx == pytest.approx(k.fx * 1.01, rel=1e-5)
