"""Every scan layout through the CLI, mesh-free: one synthetic room (seed 3) written as
7-Scenes, TUM RGB-D, a world-to-camera OpenGL manifest and ScanNet without its PLY; each
is segmented with ``--masks oracle`` from a cloud fused from depth, and evaluated against
the exact ground truth carried over to the fused points."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from scenes import fused_ap

from re0.batch import find_scenes
from re0.cli import main
from re0.scene.layouts import write_layout
from re0.scene.ply import read_ply
from re0.scene.synth import SynthScene, write_scene

FRAMES = 60  # of the shared synth fixture (conftest.py)
STEP = ["--frame-step", "5", "--min-frames", "0"]


@pytest.fixture(scope="module")
def scans(synth: SynthScene, tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("scans")
    write_layout(root / "kitchen7", synth, "7scenes", cloud=False)
    write_layout(root / "captum", synth, "tum", cloud=False)
    write_layout(root / "phone", synth, "manifest", cloud=False)
    sn = write_scene(root / "scene0003_00", scene=synth)
    (sn / "scene0003_00_vh_clean_2.ply").unlink()
    shutil.rmtree(sn / "gt")
    (root / "notes").mkdir()  # not a scan: batch must pass over it
    return root


def _intrinsics(synth: SynthScene) -> str:
    k = synth.color_intrinsics
    return f"{k.fx!r},{k.fy!r},{k.cx!r},{k.cy!r}"


@pytest.mark.parametrize(
    ("scan", "fmt", "extra"),
    [
        ("kitchen7", "7scenes", []),
        ("captum", "tum", ["--intrinsics", "K"]),
        ("phone", "manifest", []),
        ("scene0003_00", "scannet", []),
    ],
)
def test_mesh_free_scan_is_fused_and_segmented(
    synth: SynthScene, scans: Path, tmp_path: Path, scan: str, fmt: str, extra: list[str]
) -> None:
    out = tmp_path / "out"
    extra = [_intrinsics(synth) if a == "K" else a for a in extra]
    argv = ["segment", str(scans / scan), "--out", str(out), "--masks", "oracle", "--quiet"]
    assert main([*argv, *STEP, *extra]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["format"] == fmt and summary["point_cloud"] == "fused from depth"
    assert Path(summary["outputs"]["fused_ply"]).is_file()
    npz = np.load(out / "instances.npz")
    points, _ = read_ply(out / f"{scan}_fused.ply")
    assert npz["point_instance"].shape == (points.shape[0],)
    res = fused_ap(synth, out, scan)
    # Oracle masks on the synthetic cloud give AP50 >= 0.95 (test_end_to_end); the fused
    # cloud is coarser (12 frames at 240 x 320): measured AP 0.978, AP50 0.994 in
    # every layout (the same frames, so the same result).
    assert res["AP50"] >= 0.95, res["AP50"]


def test_format_forced_and_wrong(scans: Path, tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "out"
    code = main(["segment", str(scans / "phone"), "--out", str(out), "--format", "tum",
                 "--masks", "oracle", "--quiet"])  # fmt: skip
    assert code == 2
    assert "rgb.txt: missing" in capsys.readouterr().err
    assert main(["segment", str(scans / "captum"), "--out", str(out), "--masks", "oracle"]) == 2
    assert "--intrinsics FX,FY,CX,CY" in capsys.readouterr().err
    assert main(["segment", str(scans / "phone"), "--out", str(out), "--intrinsics", "1,2"]) == 2
    assert "--intrinsics '1,2'" in capsys.readouterr().err


def test_batch_finds_every_layout(synth: SynthScene, scans: Path, tmp_path: Path) -> None:
    names = [p.name for p in find_scenes(scans)]
    assert names == ["captum", "kitchen7", "phone", "scene0003_00"]
    assert [p.name for p in find_scenes(scans, "7scenes")] == ["kitchen7"]
    # Two layouts at once through re0 batch (in-process, one worker); --intrinsics is
    # the synthetic camera, which every scan of this root shares.
    sub = tmp_path / "root"
    sub.mkdir()
    for name in ("kitchen7", "phone"):
        (sub / name).symlink_to(scans / name, target_is_directory=True)
    argv = ["batch", str(sub), "--out", str(tmp_path / "o"), "--masks", "oracle", "--quiet"]
    assert main([*argv, "--workers", "1", *STEP]) == 0
    for name in ("kitchen7", "phone"):
        assert (tmp_path / "o" / name / f"{name}_fused.ply").is_file()


def test_masks_command_reads_any_layout(synth: SynthScene, scans: Path, tmp_path: Path) -> None:
    """``re0 masks`` on a TUM scan writes label PNGs under the reader's frame ids, and
    ``--masks precomputed:`` reads them back (no cloud is fused for masks alone)."""
    k = ["--intrinsics", _intrinsics(synth)]
    masks = tmp_path / "m"
    assert main(["masks", str(scans / "captum"), "--out", str(masks), "--masks", "oracle",
                 "--quiet", *STEP, *k]) == 0  # fmt: skip
    assert sorted(int(p.stem) for p in masks.glob("*.png")) == list(range(0, FRAMES, 5))
    out = tmp_path / "out"
    assert main(["segment", str(scans / "captum"), "--out", str(out), "--masks",
                 f"precomputed:{masks}", "--quiet", *STEP, *k]) == 0  # fmt: skip
    assert fused_ap(synth, out, "captum")["AP50"] >= 0.95


def test_query_reopens_the_scan_in_its_layout(
    synth: SynthScene, scans: Path, tmp_path: Path
) -> None:
    """``re0 query --save-crops`` re-reads the frames: a TUM scan needs the layout and the
    ``--intrinsics`` the segmentation was given, which summary.json records."""
    from re0.outputs import read_result
    from re0.semantics.search import open_scene

    out = tmp_path / "out"
    argv = ["segment", str(scans / "captum"), "--out", str(out), "--masks", "oracle",
            "--embedder", "none", "--quiet", *STEP, "--intrinsics", _intrinsics(synth)]  # fmt: skip
    assert main(argv) == 0
    scene = open_scene(read_result(out))
    assert scene.frame_ids == list(np.load(out / "instances.npz")["frame_ids"])
    assert scene.n_points == 0  # frames only: the cloud is not fused again
    frame = next(scene.frames())
    assert frame.color_intrinsics.fx == pytest.approx(synth.color_intrinsics.fx)
