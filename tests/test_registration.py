"""Per-frame pose refinement (``re0.lift.registration``) on a synthetic room."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from re0.cli import main
from re0.config import RunConfig
from re0.lift.registration import (
    RegistrationConfig,
    check_poses,
    perturb_poses,
    pose_change,
    refine_pose,
    rigid_motion,
)
from re0.masks.providers import OracleProvider
from re0.pipeline import segment
from re0.scene.config import ReadConfig, SourceConfig
from re0.scene.readers import open_scene
from re0.scene.synth import SynthConfig, write_scene
from re0.scene.types import Scene


@pytest.fixture(scope="module")
def room_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("reg") / "room"
    write_scene(root, SynthConfig(seed=3, frames=24))
    return root


@pytest.fixture(scope="module")
def room(room_dir: Path) -> Scene:
    return open_scene(room_dir, ReadConfig(frame_step=3, min_frames=0), SourceConfig())


def test_rigid_motion_is_a_rotation_by_the_vector() -> None:
    m = rigid_motion(np.array([0.0, 0.0, np.pi / 2, 1.0, 2.0, 3.0]))
    np.testing.assert_allclose(m[:3, :3] @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(m[:3, 3], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(rigid_motion(np.zeros(6)), np.eye(4))


def test_refine_pose_undoes_a_perturbation(room: Scene) -> None:
    noisy = perturb_poses(room, 1.0, 0.02, draw=0)
    cloud = np.asarray(room.points, np.float64)
    tree = cKDTree(cloud)
    before, after = [], []
    for fid in room.frame_ids:
        true = room.load_frame(fid).pose
        frame = noisy.load_frame(fid)
        refined = refine_pose(frame.pose, frame.depth, frame.intrinsics, tree, cloud,
                              RegistrationConfig())  # fmt: skip
        before.append(pose_change(frame.pose, true))
        after.append(pose_change(refined, true))
    b, a = np.median(before, axis=0), np.median(after, axis=0)
    # The perturbation is about a degree and 3 cm; the refined poses are within the
    # cloud's own noise (5 mm depth noise, 2 cm voxels).
    assert b[0] > 0.4 and b[1] > 0.015
    assert a[0] < 0.15 and a[1] < 0.008
    assert a[0] < b[0] / 4 and a[1] < b[1] / 4


def test_refine_pose_gives_up_without_evidence(room: Scene) -> None:
    frame = perturb_poses(room, 1.0, 0.02).load_frame(room.frame_ids[0])
    cloud = np.asarray(room.points, np.float64)
    tree = cKDTree(cloud)
    empty = np.zeros_like(frame.depth)
    cfg = RegistrationConfig()
    assert refine_pose(frame.pose, empty, frame.intrinsics, tree, cloud, cfg) is frame.pose
    # A correction beyond the allowed one is a failed alignment: the pose stays.
    tight = dataclasses.replace(cfg, max_rotation=0.01, max_translation=0.001)
    kept = refine_pose(frame.pose, frame.depth, frame.intrinsics, tree, cloud, tight)
    assert kept is frame.pose
    moved = refine_pose(frame.pose, frame.depth, frame.intrinsics, tree, cloud, cfg)
    assert pose_change(moved, frame.pose)[1] > 0.005


def test_segment_projects_with_the_refined_poses(room: Scene, tmp_path: Path) -> None:
    noisy = perturb_poses(room, 1.0, 0.02, draw=1)
    true = np.array([room.load_frame(f).pose[:3, 3] for f in room.frame_ids])
    cams = {}
    for on in (False, True):
        cfg = RunConfig.preset("re0")
        cfg.read = ReadConfig(frame_step=3, min_frames=0)
        cfg.registration.enabled = on
        res = segment(noisy, OracleProvider(noisy), cfg, progress=False)
        cams[on] = np.array([o.camera for o in res.observations])
        assert res.seconds["register"] > 0 if on else "register" not in res.seconds
    off = np.linalg.norm(cams[False] - true, axis=1)
    refined = np.linalg.norm(cams[True] - true, axis=1)
    assert np.median(refined) < np.median(off) / 3


def test_check_poses_measures_the_offset(room: Scene) -> None:
    cfg = RegistrationConfig()
    exact = check_poses(room, cfg)
    off = check_poses(perturb_poses(room, 1.0, 0.02), cfg)
    assert exact is not None and off is not None
    assert exact[2] == off[2] == 4
    assert exact[0] < 0.1 and exact[1] < 0.005
    assert off[0] > cfg.warn_rotation or off[1] > cfg.warn_translation
    assert check_poses(room, dataclasses.replace(cfg, check_frames=0)) is None


def test_segment_refines_poses_found_off_the_cloud(
    room_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    noisy = tmp_path / "noisy"
    shutil.copytree(room_dir, noisy)
    # The same perturbation as perturb_poses, written into the scan's pose files.
    moved = perturb_poses(
        open_scene(noisy, ReadConfig(frame_step=1, min_frames=0), SourceConfig()), 1.0, 0.02
    )
    for fid in moved.frame_ids:
        np.savetxt(noisy / "pose" / f"{fid}.txt", moved.load_frame(fid).pose)
    base = ["--quiet", "--embedder", "none", "--masks", "oracle", "--frame-step", "3"]

    def run(scan: Path, *extra: str) -> tuple[dict, str]:
        out = tmp_path / f"out_{scan.name}_{len(extra)}{''.join(extra)}"
        capsys.readouterr()
        assert main(["segment", str(scan), "--out", str(out), *base, *extra]) == 0
        return json.loads((out / "summary.json").read_text()), capsys.readouterr().err

    # Exact poses: checked, left alone.
    summary, err = run(room_dir)
    assert "refining" not in err and not summary["pose_offset"]["refined"]
    assert "register" not in summary["seconds"] and summary["pose_offset"]["frames"] == 4
    # Poses 1 degree / 2 cm off: found and refined, with a warning.
    summary, err = run(noisy)
    assert "refining every frame" in err and summary["pose_offset"]["refined"]
    assert summary["pose_offset"]["metres"] > 0.015
    # The config recorded is the one given (the check decides again on a replay).
    assert summary["seconds"]["register"] > 0 and summary["config"]["refine_poses"] == "auto"
    # Kept as given on request; forced without a check.
    summary, err = run(noisy, "--no-refine-poses")
    assert "pose_offset" not in summary and "register" not in summary["seconds"]
    summary, err = run(room_dir, "--refine-poses")
    assert "pose_offset" not in summary and summary["seconds"]["register"] > 0


def test_refine_pose_on_one_wall_fixes_only_what_it_sees() -> None:
    """A frame that sees a single plane pins the distance to it, not the slide along it."""
    from re0.scene.types import Intrinsics

    k = Intrinsics(fx=250.0, fy=250.0, cx=159.5, cy=119.5, width=320, height=240)
    g = np.linspace(-3.0, 3.0, 301)
    gx, gy = np.meshgrid(g, g)
    wall = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, 2.0)], axis=1)  # z = 2 m
    depth = np.full((240, 320), 2.0, np.float32)  # the camera at the origin, facing it
    start = rigid_motion(np.array([0.0, 0.0, 0.0, 0.02, 0.01, 0.03]))  # 2 / 1 cm along, 3 off
    refined = refine_pose(start, depth, k, cKDTree(wall), wall, RegistrationConfig())
    assert abs(refined[2, 3]) < 0.002  # the distance to the wall is put right
    np.testing.assert_allclose(refined[:2, 3], [0.02, 0.01], atol=0.002)  # the slide stays
    assert pose_change(refined, np.eye(4))[0] < 0.05
