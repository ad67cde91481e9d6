"""``re0 live``: a folder filled frame by frame (files written in halves), stopped with
SIGINT, ends with ``re0 segment``'s outputs; a bag streams like its ScanNet copy; an
unreadable frame is skipped with a warning."""

from __future__ import annotations

import filecmp
import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scenes import sigint_delivered

from re0.cli import main
from re0.evaluation.scannet import EvalConfig, evaluate_dirs
from re0.scene.synth import SynthConfig, write_scene

SMALL = SynthConfig(seed=7, frames=30, color_size=(120, 160), depth_size=(90, 120))
RUN = ["--masks", "oracle", "--embedder", "none", "--size", "90x120", "--quiet"]
STEP = ["--frame-step", "2", "--min-frames", "0"]


@pytest.fixture(scope="module")
def room(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_scene(tmp_path_factory.mktemp("live_cli") / "room", SMALL)


def _fill(src: Path, dst: Path, delay: float, ply_last: bool = False) -> None:
    """Copy a ScanNet-layout scan frame by frame, each file written in two halves with a
    pause between (not atomically, as a careless capture script would); its point cloud
    first, or after the last frame."""
    for sub in ("intrinsic", "gt_masks"):
        shutil.copytree(src / sub, dst / sub)
    if not ply_last:
        for ply in src.glob("*.ply"):
            shutil.copy(ply, dst / ply.name)
    for d in ("color", "depth", "pose"):
        (dst / d).mkdir()
    for i in sorted(int(p.stem) for p in (src / "color").iterdir()):
        for d, ext in (("color", "jpg"), ("depth", "png"), ("pose", "txt")):
            data = (src / d / f"{i}.{ext}").read_bytes()
            with open(dst / d / f"{i}.{ext}", "wb") as f:
                f.write(data[: len(data) // 2])
                f.flush()
                time.sleep(delay)
                f.write(data[len(data) // 2 :])
    if ply_last:
        for ply in src.glob("*.ply"):
            shutil.copy(ply, dst / ply.name)


def _ap(out: Path, gt: Path) -> float:
    result = evaluate_dirs(out, gt, EvalConfig(label_mode="agnostic"))
    return float(result["AP"])


def test_a_folder_filled_frame_by_frame_then_sigint(room: Path, tmp_path: Path) -> None:
    scan, out = tmp_path / "scan", tmp_path / "live"
    scan.mkdir()
    (scan / "gt").mkdir()
    shutil.copy(room / "gt" / "room.txt", scan / "gt" / "scan.txt")
    cmd = [sys.executable, "-m", "re0.cli", "live", str(scan), "--out", str(out), *RUN, *STEP]
    with sigint_delivered():
        proc = subprocess.Popen([*cmd, "--every", "1"], stderr=subprocess.PIPE, text=True)
    try:
        # The cloud comes last, as a capture app writes it: the live run grows its own,
        # and the final outputs index the file's, as re0 segment's do.
        _fill(room, scan, delay=0.05, ply_last=True)
        # A refresh with every frame in it, then Ctrl-C.
        deadline = time.monotonic() + 120
        want = len(list((scan / "color").iterdir())) // 2
        while time.monotonic() < deadline:
            try:
                counts = json.loads((out / "summary.json").read_text())["counts"]
                if counts["frames"] >= want:
                    break
            except (OSError, ValueError, KeyError):
                pass
            time.sleep(0.2)
        else:
            pytest.fail("re0 live never refreshed OUT with every frame")
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "skipped" not in err  # no half-written file was read
    ref = tmp_path / "segment"
    assert main(["segment", str(scan), "--out", str(ref), *RUN, *STEP]) == 0
    assert abs(_ap(out, scan / "gt") - _ap(ref, scan / "gt")) <= 0.02
    summary = json.loads((out / "summary.json").read_text())
    assert summary["point_cloud"].endswith(".ply")  # the file's cloud, not the grown one
    assert filecmp.cmp(out / "instances.npz", ref / "instances.npz", shallow=False)
    assert not [p for p in out.iterdir() if p.name.startswith(".re0-")]


def test_a_short_folder_ends_as_re0_segment_with_its_own_frame_step(
    room: Path, tmp_path: Path
) -> None:
    # Without --min-frames 0 the complete scan lowers the frame step (30 frames < 50):
    # the live run lifted every 10th, the final outputs are re0 segment's.
    scan = tmp_path / "scan"
    scan.mkdir()
    _fill(room, scan, delay=0)
    out, ref = tmp_path / "live", tmp_path / "segment"
    assert main(["live", str(scan), "--out", str(out), "--idle", "1", *RUN]) == 0
    assert main(["segment", str(scan), "--out", str(ref), *RUN]) == 0
    assert filecmp.cmp(out / "instances.npz", ref / "instances.npz", shallow=False)


def test_an_unreadable_frame_is_skipped_with_a_warning(
    room: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scan = tmp_path / "scan"
    shutil.copytree(room, scan)
    (scan / "depth" / "4.png").write_bytes(b"not a png")
    out = tmp_path / "live"
    assert main(["live", str(scan), "--out", str(out), "--idle", "1", *RUN, *STEP]) == 0
    err = capsys.readouterr().err
    assert "frame 4 skipped" in err and "4.png" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["counts"]["frames"] == 14  # 15 picked, one unreadable


def test_a_bag_streams_as_its_scannet_copy(room: Path, tmp_path: Path) -> None:
    bag = tmp_path / "room_bag"
    assert main(["synth", str(bag), "--format", "rosbag", "--seed", "7", "--frames", "30"]) == 0
    out_live, out_seg = tmp_path / "live", tmp_path / "segment"
    assert main(["live", str(bag), "--out", str(out_live), *RUN, *STEP]) == 0
    assert main(["segment", str(bag), "--out", str(out_seg), *RUN, *STEP]) == 0
    live = np.load(out_live / "instances.npz")["point_instance"]
    assert live.max() > 3
    # The bag has no cloud: both fuse the same one from its depth; the live run
    # re-lifts its frames onto it at the end (live.relift), so the outputs are the same
    # (and re0 segment BAG's match the ScanNet copy's: tests/test_rosbag.py).
    assert filecmp.cmp(out_live / "instances.npz", out_seg / "instances.npz", shallow=False)


def test_a_frame_counts_only_once_its_files_stop_changing(room: Path, tmp_path: Path) -> None:
    from re0.config import RunConfig
    from re0.live_source import GrowingFolder

    scan = tmp_path / "scan"
    shutil.copytree(room, scan)
    last = max(int(p.stem) for p in (scan / "depth").iterdir())
    depth = scan / "depth" / f"{last}.png"
    data = depth.read_bytes()
    cfg = RunConfig(masks="oracle", embedder="none")
    cfg.read.frame_step, cfg.live.poll_s = 1, 0.2
    folder = GrowingFolder(scan, cfg)
    assert folder.poll() == []  # first sight: nothing has been seen to stay put yet
    time.sleep(0.3)
    depth.write_bytes(data[: len(data) // 2])  # the last frame's depth: half written
    ready = folder.poll()
    assert ready == sorted(ready) and len(ready) == last  # every frame before it
    assert folder.poll() == []  # unchanged since, but written less than a poll ago
    with open(depth, "ab") as f:
        f.write(data[len(data) // 2 :])
    assert folder.poll() == []  # changed since the last poll
    time.sleep(0.3)
    assert folder.poll() == [last]
    assert folder.load(last).depth.shape == (240, 320)  # read whole: the default size
