"""End to end on a tiny hand-made scan: reader -> oracle masks -> 3D core -> outputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scenes import plane_scene

from re0.cli import main
from re0.config import RunConfig
from re0.masks.providers import (
    NoiseConfig,
    OracleProvider,
    PrecomputedProvider,
    perturb_labels,
    write_label_png,
)
from re0.pipeline import segment
from re0.scene.config import ReadConfig, SourceConfig
from re0.scene.readers import open_scene
from re0.scene.types import SceneError


def test_oracle_on_plane_splits_at_the_mask_border(tmp_path: Path) -> None:
    root = plane_scene(tmp_path / "p", frames=4)
    sc = open_scene(root, ReadConfig(frame_step=1, size=(24, 32)), SourceConfig())
    res = segment(sc, OracleProvider(sc), RunConfig(), progress=False)
    assert res.n_instances == 2
    x = sc.points[:, 0]
    left = np.bincount(res.point_instance[x < -0.1]).argmax()
    right = np.bincount(res.point_instance[x > 0.1]).argmax()
    assert left != right and {left, right} == {1, 2}
    # Away from the border (one pixel = 8 cm here) every point has its half's label.
    assert (res.point_instance[x < -0.1] == left).all()
    assert (res.point_instance[x > 0.1] == right).all()
    assert ((res.scores > 0) & (res.scores <= 1)).all()
    assert set(res.seconds) >= {"read", "masks", "project", "align", "merge"}


def test_precomputed_masks_any_size_nearest(tmp_path: Path) -> None:
    root = plane_scene(tmp_path / "p", frames=2)
    mdir = tmp_path / "masks"
    mdir.mkdir()
    for t in range(2):
        lab = np.zeros((48, 64), np.int32)
        lab[:, 32:] = 300  # uint16 ids survive
        write_label_png(mdir / f"{t}.png", lab)
    sc = open_scene(root, ReadConfig(frame_step=1, size=(24, 32)), SourceConfig())
    lab = PrecomputedProvider(mdir, sc)(sc.load_frame(0))
    assert lab.shape == (24, 32) and set(np.unique(lab)) == {0, 300}
    (mdir / "1.png").unlink()
    with pytest.raises(SceneError, match=r"no mask for 1 of 2 frames"):
        PrecomputedProvider(mdir, sc)


def test_perturbation_splits_merges_drops() -> None:
    lab = np.zeros((40, 60), np.int32)
    lab[:, :20], lab[:, 20:40], lab[:, 40:] = 1, 2, 3
    rng = np.random.default_rng(0)
    split = perturb_labels(lab, rng, NoiseConfig(p_split=1, p_merge=0, p_drop=0, erode=0))
    assert len(np.unique(split)) == 6  # three masks, each in two
    merged = perturb_labels(lab, rng, NoiseConfig(p_split=0, p_merge=1, p_drop=0, erode=0))
    assert len(np.unique(merged)) == 1
    dropped = perturb_labels(lab, rng, NoiseConfig(p_split=0, p_merge=0, p_drop=1, erode=0))
    assert (dropped == 0).all()
    eroded = perturb_labels(lab, rng, NoiseConfig(p_split=0, p_merge=0, p_drop=0, erode=1))
    assert (eroded[:, 19:21] == 0).all() and (eroded[5, 5] == 1)


def test_cli_segment_writes_all_outputs(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    root = plane_scene(tmp_path / "p", frames=3)
    out = tmp_path / "out"
    rc = main(["segment", str(root), "--out", str(out), "--masks", "oracle",
               "--frame-step", "1", "--size", "24x32", "--quiet",
               "--embedder", "none"])  # fmt: skip
    assert rc == 0
    npz = np.load(out / "instances.npz")
    assert npz["point_instance"].shape == (80 * 56,)
    lines = (out / "p.txt").read_text().splitlines()
    assert len(lines) == 2 and lines[0].startswith("pred_mask/p_001.txt 0 ")
    mask = np.loadtxt(out / "pred_mask" / "p_001.txt", dtype=int)
    assert mask.shape == (80 * 56,) and set(np.unique(mask)) == {0, 1}
    summary = json.loads((out / "summary.json").read_text())
    assert {"read", "masks", "project", "align", "merge"} <= set(summary["seconds"])
    assert summary["config"]["merge"]["k_proj"] == 0.4
    # plane_scene writes a point cloud (no triangles, no segs.json): the point graph.
    assert summary["superpoints"] == "point graph" and summary["counts"]["superpoints"] > 0
    assert (out / "p_instances.ply").stat().st_size > 0
    from PIL import Image

    look = np.asarray(Image.open(out / "p_topdown.png"))
    assert look.ndim == 3 and len(np.unique(look.reshape(-1, 3), axis=0)) >= 3  # 2 + bg
    assert not [p for p in out.iterdir() if p.name.startswith(".re0")]


@pytest.mark.parametrize(
    "breakage, match",
    [
        ("wrong_depth_size", "depth/1.png: depth is"),
        ("corrupt_png", "depth/1.png: corrupt"),
        ("truncated_png", "depth/1.png: corrupt"),
        ("rgb_depth", "depth/1.png: depth must be a single-channel"),
        ("empty", "unknown scan layout"),
        ("out_is_file", "not a folder"),
    ],
)
def test_cli_fatal_inputs_one_line_no_outputs(
    tmp_path: Path, capsys: pytest.CaptureFixture, breakage: str, match: str
) -> None:
    from PIL import Image

    root = plane_scene(tmp_path / "p", frames=3)
    out = tmp_path / "out"
    if breakage == "wrong_depth_size":
        Image.fromarray(np.zeros((10, 10), np.uint16)).save(root / "depth" / "1.png")
    elif breakage == "corrupt_png":
        (root / "depth" / "1.png").write_bytes(b"not a png at all")
    elif breakage == "truncated_png":
        data = (root / "depth" / "1.png").read_bytes()
        (root / "depth" / "1.png").write_bytes(data[: len(data) // 2])
    elif breakage == "rgb_depth":
        Image.fromarray(np.zeros((24, 32, 3), np.uint8)).save(root / "depth" / "1.png")
    elif breakage == "empty":
        root = tmp_path / "empty"
        root.mkdir()
    else:
        out.write_text("I am a file")
    rc = main(["segment", str(root), "--out", str(out), "--masks", "oracle",
               "--frame-step", "1", "--size", "24x32", "--quiet"])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("re0: error: ") and match in err[0]
    if out.is_dir():
        assert list(out.iterdir()) == []


def test_cli_skippable_frames_warn_and_count(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    root = plane_scene(tmp_path / "p", frames=5)
    np.savetxt(root / "pose" / "2.txt", np.full((4, 4), -np.inf))
    (root / "depth" / "3.png").unlink()
    np.savetxt(root / "pose" / "4.txt", np.diag([2.0, 2.0, 2.0, 1.0]))  # scaled: not rigid
    # Extra depth and pose without a colour frame are not frames at all.
    (root / "depth" / "9.png").write_bytes((root / "depth" / "0.png").read_bytes())
    np.savetxt(root / "pose" / "9.txt", np.eye(4))
    out = tmp_path / "out"
    rc = main(["segment", str(root), "--out", str(out), "--masks", "oracle",
               "--frame-step", "1", "--size", "24x32", "--quiet"])  # fmt: skip
    assert rc == 0
    err = capsys.readouterr().err
    assert "re0: warning:" in err and "skipped 3 of 5 frames" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["counts"]["frames"] == 2 and summary["counts"]["frames_skipped"] == 3


@pytest.mark.parametrize("command", ["synth", "segment", "masks", "models", "eval", "demo"])
def test_every_help_renders(command: str, capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    assert "usage: re0 " + command in capsys.readouterr().out


@pytest.mark.parametrize(
    "code, text", [(28, "No space left on device"), (13, "Permission denied")]
)  # ENOSPC, EACCES: simulated, since tests run as root where chmod does not stop writes
def test_full_disk_leaves_previous_outputs_intact(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture,
    code: int,
    text: str,
) -> None:
    import re0.outputs as outputs

    root = plane_scene(tmp_path / "p", frames=3)
    out = tmp_path / "out"
    argv = ["segment", str(root), "--out", str(out), "--masks", "oracle", "--frame-step", "1",
            "--size", "24x32", "--quiet"]  # fmt: skip
    assert main(argv) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    real = outputs._write_bytes
    calls = {"n": 0}

    def failing(path: Path, data: bytes) -> None:
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError(code, text)
        real(path, data)

    monkeypatch.setattr(outputs, "_write_bytes", failing)
    assert main([*argv[:-1], "--min-points", "1", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and text in err[-1] and str(out) in err[-1]
    after = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert after == before  # the old set, untouched; no staging folder left
    assert not [p for p in out.iterdir() if p.name.startswith(".re0-")]


def test_point_cloud_with_nans_or_no_points(tmp_path: Path) -> None:
    from re0.scene.ply import write_ply

    root = plane_scene(tmp_path / "p", frames=2)
    ply = root / "p_vh_clean_2.ply"
    write_ply(ply, np.array([[0, 0, np.nan]], np.float32), np.zeros((1, 3), np.uint8))
    exact = ReadConfig(frame_step=1, min_frames=0)  # two frames: no step warning
    with pytest.raises(SceneError, match=r"p_vh_clean_2\.ply"):
        open_scene(root, exact, SourceConfig())
    write_ply(ply, np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8))
    with pytest.raises(SceneError, match=r"p_vh_clean_2\.ply"):
        open_scene(root, exact, SourceConfig())


def test_no_instance_left_writes_empty_outputs(tmp_path: Path) -> None:
    root = plane_scene(tmp_path / "p", frames=3)
    out = tmp_path / "out"
    rc = main(["segment", str(root), "--out", str(out), "--masks", "oracle", "--frame-step",
               "1", "--size", "24x32", "--min-points", "100000", "--embedder", "none",
               "--quiet"])  # fmt: skip
    assert rc == 0
    z = np.load(out / "instances.npz")
    assert (z["point_instance"] == 0).all() and z["scores"].shape == (0,)
    assert (out / "p.txt").read_text() == ""
