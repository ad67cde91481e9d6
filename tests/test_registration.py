"""Per-frame pose refinement (``re0.lift.registration``) on a synthetic room."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

import re0
from re0.cli import main
from re0.config import RunConfig
from re0.lift.registration import (
    RegistrationConfig,
    check_poses,
    offset_poses,
    perturb_poses,
    pose_change,
    refine_pose,
    rigid_motion,
    start_pose,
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
    assert exact.frames == off.frames == 4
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


def _yaw_about(degrees: float, centre: np.ndarray) -> np.ndarray:
    """A world-frame rotation about the vertical axis through ``centre``."""
    m = rigid_motion(np.array([0.0, 0.0, np.deg2rad(degrees), 0.0, 0.0, 0.0]))
    m[:3, 3] = centre - m[:3, :3] @ centre
    return m


def _offset(room: Scene, case: str) -> np.ndarray:
    """The scan-wide offsets of the tests: every pose moved by the same world motion."""
    centre = np.asarray(room.points, np.float64).mean(axis=0)
    if "+" in case:  # 30 degrees about the room's centre and 20 cm
        return rigid_motion(np.array([0.0, 0.0, 0.0, 0.12, 0.16, 0.0])) @ _yaw_about(30, centre)
    if case.endswith("cm"):
        m = float(case[:-2]) / 100  # along a horizontal diagonal, 0.8 / 0.6 of it
        return rigid_motion(np.array([0.0, 0.0, 0.0, 0.8 * m, -0.6 * m, 0.0]))
    return _yaw_about(float(case[:-3]), centre)


@pytest.mark.parametrize("case", ["5cm", "20cm", "50cm", "2deg", "10deg", "30deg+20cm"])
def test_check_poses_finds_large_offsets(room: Scene, case: str) -> None:
    """Offsets beyond the ICP's match radius (20 cm read 0.9 cm before 0.15) are found
    by the search; the small ones by the ICP alone, as before."""
    motion = _offset(room, case)
    truth = [pose_change(motion @ room.load_frame(f).pose, room.load_frame(f).pose)
             for f in room.frame_ids]  # fmt: skip
    found = check_poses(offset_poses(room, motion), RegistrationConfig())
    assert found is not None and found.registered and found.inliers_after > 0.95
    deg, metres = np.median(truth, axis=0)
    assert abs(found.degrees - deg) < 0.2 and abs(found.metres - metres) < 0.01
    # 5 cm and 2 degrees: about half the depth points off the cloud, fixed by the ICP.
    assert found.inliers_before < 0.75
    if case in ("5cm", "2deg"):
        assert found.correction is None
    else:
        assert found.correction is not None
        left = pose_change(found.correction @ motion, np.eye(4))
        assert left[0] < 0.1 and left[1] < 0.01


def test_check_poses_leaves_exact_poses_alone(room: Scene) -> None:
    found = check_poses(room, RegistrationConfig())
    assert found is not None and found.correction is None and found.registered
    assert found.inliers_before > 0.95 and found.inliers_after > 0.95
    assert start_pose(np.eye(4), RegistrationConfig()) is not None


@pytest.fixture(scope="module")
def exact_ap(room: Scene, room_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> float:
    out = tmp_path_factory.mktemp("exact")
    re0.segment_scene(room, out, _oracle_config(), quiet=True)
    return float(re0.evaluate(out, room_dir / "gt", agnostic=True)["AP"])


def _oracle_config() -> RunConfig:
    cfg = re0.RunConfig(masks="oracle", embedder="none")
    cfg.read = ReadConfig(frame_step=3, min_frames=0)
    return cfg


@pytest.mark.parametrize("case", ["20cm", "50cm", "10deg", "30deg+20cm"])
def test_segment_recovers_from_a_scan_wide_offset(
    room: Scene, room_dir: Path, tmp_path: Path, exact_ap: float, case: str
) -> None:
    """Every pose off by the same large motion: a warning naming the offset, and the
    refinement from it brings AP back to the exact poses' (0.896 here; 0.014-0.218 with
    the poses kept)."""
    motion = _offset(room, case)
    with pytest.warns(UserWarning, match="scan-wide offset") as caught:
        re0.segment_scene(offset_poses(room, motion), tmp_path, _oracle_config(), quiet=True)
    assert sum("refining every frame" in str(w.message) for w in caught) == 1
    summary = json.loads((tmp_path / "summary.json").read_text())
    entry = summary["pose_offset"]
    assert entry["refined"] and entry["registered"] and entry["scan_offset"] is not None
    matrix = np.asarray(entry["scan_offset"]["matrix"]).reshape(4, 4)
    assert pose_change(matrix @ motion, np.eye(4))[1] < 0.01
    assert summary["seconds"]["register"] > 0
    ap = re0.evaluate(tmp_path, room_dir / "gt", agnostic=True)["AP"]
    assert ap > exact_ap - 0.05


def test_pose_check_warns_when_the_frames_cannot_be_registered(room: Scene) -> None:
    """3 m off, beyond the search: one warning, the poses kept, nothing refined."""
    from re0.run import pose_check

    far = offset_poses(room, rigid_motion(np.array([0.0, 0.0, 0.0, 3.0, 0.0, 0.0])))
    cfg = _oracle_config()
    with pytest.warns(UserWarning, match="cannot be registered") as caught:
        entry, seconds = pose_check(far, cfg)
    assert len(caught) == 1 and "\n" not in str(caught[0].message)
    assert entry is not None and not entry["registered"] and not entry["refined"]
    assert entry["inliers_after"] < cfg.registration.min_inliers
    assert not cfg.registration.enabled and cfg.registration.correction == ()
    assert seconds["pose_check"] > 0
