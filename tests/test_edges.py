"""Inputs at the edges: names with spaces and non-ASCII letters, 8-bit depth, non-finite
confidences, an empty query."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from re0.cli import main
from re0.evaluation.scannet import read_predictions
from re0.scene.synth import SynthConfig, write_scene
from re0.scene.types import SceneError

SEG = ["--masks", "oracle", "--embedder", "none", "--quiet", "--views", "0"]


@pytest.fixture(scope="module")
def room(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg = SynthConfig(seed=0, frames=20, color_size=(60, 80), depth_size=(60, 80))
    return write_scene(tmp_path_factory.mktemp("edges") / "room", cfg)


def test_scene_name_with_spaces_and_accents(
    room: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """re0 eval reads back what re0 segment wrote for any scene name."""
    name = "salle à manger 2"
    scan = tmp_path / name
    shutil.copytree(room, scan)
    (scan / "room_vh_clean_2.ply").rename(scan / f"{name}_vh_clean_2.ply")
    (scan / "gt" / "room.txt").rename(scan / "gt" / f"{name}.txt")
    out = tmp_path / "out put"
    assert main(["segment", str(scan), "--out", str(out), *SEG, "--size", "60x80"]) == 0
    lines = (out / f"{name}.txt").read_text().splitlines()
    assert lines and all(len(line.split()) == 3 for line in lines)
    assert len(read_predictions(out / f"{name}.txt")) == len(lines)
    capsys.readouterr()
    assert main(["eval", "--pred", str(out), "--gt", str(scan / "gt"), "--agnostic"]) == 0
    assert "AP" in capsys.readouterr().out


def test_eight_bit_depth_is_refused(room: Path, tmp_path: Path) -> None:
    scan = tmp_path / "room"
    shutil.copytree(room, scan)
    for p in (scan / "depth").glob("*.png"):
        depth = np.asarray(Image.open(p))
        Image.fromarray(np.clip(depth // 20, 0, 255).astype(np.uint8)).save(p)
    from re0.scene.config import ReadConfig, SourceConfig
    from re0.scene.readers import open_scene

    scene = open_scene(scan, ReadConfig(frame_step=1, min_frames=0), SourceConfig())
    with pytest.raises(SceneError, match="16-bit single-channel"):
        scene.load_frame(scene.frame_ids[0])


def test_non_finite_confidence_is_refused(tmp_path: Path) -> None:
    (tmp_path / "pred_mask").mkdir()
    (tmp_path / "pred_mask" / "a.txt").write_text("1\n0\n")
    for bad in ("nan", "inf", "-inf"):
        (tmp_path / "s.txt").write_text(f"pred_mask/a.txt 5 {bad}\n")
        with pytest.raises(SceneError, match="confidence must be finite"):
            read_predictions(tmp_path / "s.txt")


def test_empty_query_is_an_error() -> None:
    from re0.outputs import Result, Summary
    from re0.semantics.search import rank_instances

    res = Result(np.zeros(3, np.int32), np.zeros(0, np.float32), np.zeros(0, np.int32),
                 np.zeros((0, 4), np.float32), Summary(scene="s"), {}, Path("."))  # fmt: skip
    for text in ("", "   "):
        with pytest.raises(SceneError, match="text is empty"):
            rank_instances(res, text, embedder=None)


def test_bad_destinations_and_sizes_are_one_line(
    room: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "o"
    assert main(["segment", str(room), "--out", str(out), *SEG, "--size", "60x80"]) == 0
    capsys.readouterr()
    cases = [
        (["eval", "--pred", str(out), "--gt", str(room / "gt"), "--json",
          str(tmp_path / "missing" / "e.json")], "does not exist"),
        (["segment", str(room), "--out", str(tmp_path / "big"), *SEG, "--size", "100000x100000"],
         "GiB of memory"),
        (["view", str(out), "--port", "70000"], "in [1, 65535]"),
    ]  # fmt: skip
    for argv, says in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.startswith("re0: error:") and says in err and "\n" not in err
    assert not (tmp_path / "big").exists() and not (tmp_path / "missing").exists()


def test_ascii_ply_with_more_rows_than_its_header(tmp_path: Path) -> None:
    from re0.scene.ply import read_ply

    header = "ply\nformat ascii 1.0\nelement vertex {n}\nproperty float x\nproperty float y\n"
    header += "property float z\nend_header\n"
    ply = tmp_path / "c.ply"
    ply.write_text(header.format(n=3) + "0 0 0\n1 1 1\n2 2 2\n")
    assert read_ply(ply)[0].shape == (3, 3)
    ply.write_text(header.format(n=2) + "0 0 0\n1 1 1\n2 2 2\n")
    with pytest.raises(SceneError, match="header lists 2 rows, the file holds 3"):
        read_ply(ply)
