"""The phone-capture and prepared-dataset layouts (nerfstudio transforms.json, Record3D
.r3d, the 3D Scanner App, Replica): each synthetic scan reads back as the same frames as
its ScanNet copy, segments with oracle masks as the other layouts do (class-agnostic AP
>= 0.97 on a cloud fused from depth), and bad input is one line naming the file."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from conftest import SMALL, SMALL_READ
from PIL import Image
from scipy.spatial import cKDTree

from re0.cli import main
from re0.evaluation.scannet import EvalConfig, evaluate_arrays, read_predictions
from re0.scene.capture import MIN_CONFIDENCE, frame_number
from re0.scene.config import SourceConfig
from re0.scene.layouts import write_layout
from re0.scene.ply import read_mesh, read_ply
from re0.scene.readers import detect_format, open_scene
from re0.scene.synth import SynthScene
from re0.scene.types import Frame, SceneError

FORMATS = ("nerfstudio", "record3d", "3dscanner", "replica")
#: The id each writer gives synthetic frame 0 (ns-process-data numbers images from 1).
FIRST_ID = {"nerfstudio": 1, "record3d": 0, "3dscanner": 0, "replica": 0}


def _write(tmp: Path, scene: SynthScene, fmt: str, cloud: bool = False) -> Path:
    return write_layout(tmp / f"scan_{fmt}", scene, fmt, cloud=cloud)


def _same(frames: list[Frame], ref: list[Frame], first: int) -> None:
    assert [f.index for f in frames] == [first + r.index for r in ref]
    for f, r in zip(frames, ref, strict=True):
        np.testing.assert_allclose(f.pose, r.pose, atol=1e-6)
        # Millimetres everywhere but Replica (1/6553.5 m) and Record3D (float32 metres).
        np.testing.assert_allclose(f.depth, r.depth, atol=1e-3)
        assert np.count_nonzero(f.depth) == np.count_nonzero(r.depth)
        assert f.intrinsics.fx == pytest.approx(r.intrinsics.fx, rel=1e-6)
        assert f.intrinsics.cx == pytest.approx(r.intrinsics.cx, abs=1e-6)
        assert np.abs(f.color.astype(int) - r.color.astype(int)).mean() < 6.0


@pytest.mark.parametrize("fmt", FORMATS)
def test_frames_match_the_scannet_copy(
    small: SynthScene, reference: list[Frame], tmp_path: Path, fmt: str
) -> None:
    root = _write(tmp_path, small, fmt)
    assert detect_format(root) == fmt
    scene = open_scene(root, SMALL_READ, SourceConfig(), cloud=False)
    assert scene.format == fmt
    _same(list(scene.frames()), reference, FIRST_ID[fmt])
    # Masks named by frame number: gt_masks/<id>.png for every frame the reader gives.
    assert {int(p.stem) for p in (root / "gt_masks").glob("*.png")} == set(scene.frame_ids)


def test_paths_of_the_files_themselves_are_detected(small: SynthScene, tmp_path: Path) -> None:
    ns = _write(tmp_path, small, "nerfstudio")
    assert detect_format(ns / "transforms.json") == "nerfstudio"
    r3d = _write(tmp_path, small, "record3d")
    assert detect_format(r3d / f"{r3d.name}.r3d") == "record3d"
    scene = open_scene(r3d / f"{r3d.name}.r3d", SMALL_READ, SourceConfig())
    assert scene.name == r3d.name and scene.fused  # no <stem>.ply beside it
    assert frame_number("images/frame_00012.jpg") == 12 and frame_number("x.jpg") is None


def test_clouds_are_read(small: SynthScene, tmp_path: Path) -> None:
    for fmt in FORMATS:
        root = _write(tmp_path, small, fmt, cloud=True)
        scene = open_scene(root, SMALL_READ, SourceConfig())
        assert not scene.fused and scene.cloud_path == root / f"{root.name}.ply", fmt
        assert scene.n_points == small.points.shape[0]


def test_scanner_app_obj_mesh(small: SynthScene, tmp_path: Path) -> None:
    import trimesh

    root = _write(tmp_path, small, "3dscanner", cloud=True)
    ply = root / f"{root.name}.ply"
    mesh = read_mesh(ply)
    trimesh.Trimesh(vertices=mesh.points, process=False).export(root / "export.obj")
    with pytest.raises(SceneError, match="several meshes.*--ply"):
        open_scene(root, SMALL_READ, SourceConfig())
    ply.unlink()
    scene = open_scene(root, SMALL_READ, SourceConfig())
    assert scene.cloud_path == root / "export.obj"
    np.testing.assert_allclose(scene.points, small.points, atol=1e-5)


def test_replica_dataset_camera_and_mesh(small: SynthScene, tmp_path: Path) -> None:
    """NICE-SLAM's download: cam_params.json and <scene>_mesh.ply beside the scene."""
    root = _write(tmp_path / "Replica", small, "replica", cloud=True)
    (root / "cam_params.json").rename(root.parent / "cam_params.json")
    (root / f"{root.name}.ply").rename(root.parent / f"{root.name}_mesh.ply")
    scene = open_scene(root, SMALL_READ, SourceConfig())
    assert scene.cloud_path == root.parent / f"{root.name}_mesh.ply"
    assert next(scene.frames()).color_intrinsics.fx == pytest.approx(small.color_intrinsics.fx)
    (root.parent / "cam_params.json").unlink()
    with pytest.raises(SceneError, match="--intrinsics"):
        open_scene(root, SMALL_READ, SourceConfig())


def _rewrite_r3d(path: Path, changes: dict[str, bytes]) -> None:
    """Replace members of a .r3d zip."""
    with zipfile.ZipFile(path) as z:
        members = {n: z.read(n) for n in z.namelist()}
    members.update(changes)
    with zipfile.ZipFile(path, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)


def test_record3d_low_confidence_depth_is_dropped(small: SynthScene, tmp_path: Path) -> None:
    import liblzfse

    root = _write(tmp_path, small, "record3d")
    h, w = small.depths.shape[1:]
    conf = np.full((h, w), MIN_CONFIDENCE, np.uint8)
    conf[:, : w // 2] = MIN_CONFIDENCE - 1
    _rewrite_r3d(root / f"{root.name}.r3d", {"rgbd/0.conf": liblzfse.compress(conf.tobytes())})
    frame = next(open_scene(root, SMALL_READ, SourceConfig(), cloud=False).frames())
    assert not frame.depth[:, : frame.depth.shape[1] // 2].any()
    assert frame.depth[:, frame.depth.shape[1] // 2 :].any()


def test_scanner_app_low_confidence_depth_is_dropped(small: SynthScene, tmp_path: Path) -> None:
    root = _write(tmp_path, small, "3dscanner")
    conf = np.asarray(Image.open(root / "conf_00000.png")).copy()
    conf[: conf.shape[0] // 2] = MIN_CONFIDENCE - 1
    Image.fromarray(conf).save(root / "conf_00000.png")
    frame = next(open_scene(root, SMALL_READ, SourceConfig(), cloud=False).frames())
    assert not frame.depth[: frame.depth.shape[0] // 2].any()
    assert frame.depth[frame.depth.shape[0] // 2 :].any()


# ----------------------------------------------------------------------------- bad input


def _transforms(root: Path) -> dict:
    return json.loads((root / "transforms.json").read_text())


def _save(root: Path, doc: dict) -> None:
    (root / "transforms.json").write_text(json.dumps(doc))


def test_truncated_r3d(small: SynthScene, tmp_path: Path) -> None:
    root = _write(tmp_path, small, "record3d")
    path = root / f"{root.name}.r3d"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(SceneError, match=r"\.r3d: not a readable \.r3d \(zip\) file, truncated"):
        open_scene(root, SMALL_READ, SourceConfig())
    # Through the CLI: one line, exit status 2 (bad input), no output folder written.
    out = tmp_path / "out"
    assert main(["segment", str(root), "--out", str(out), "--masks", "oracle", "--quiet"]) == 2
    assert not (out / "summary.json").exists()


def test_r3d_member_of_the_wrong_size(small: SynthScene, tmp_path: Path) -> None:
    import liblzfse

    root = _write(tmp_path, small, "record3d")
    bad = liblzfse.compress(np.zeros(10, np.float32).tobytes())
    _rewrite_r3d(root / f"{root.name}.r3d", {"rgbd/0.depth": bad})
    with pytest.raises(SceneError, match=r"rgbd/0\.depth holds 40 bytes, expected"):
        open_scene(root, SMALL_READ, SourceConfig(), cloud=False)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda d: d.pop("fl_x"), "transforms.json: frames\\[0\\]: missing intrinsics fl_x"),
        (lambda d: d.update(k1=0.1), "non-zero lens distortion \\(k1=0.1\\)"),
        (lambda d: d["frames"][2].update(p2=0.01), "frames\\[2\\]: non-zero lens distortion"),
        (lambda d: d.update(camera_model="OPENCV_FISHEYE"), "'OPENCV_FISHEYE' is not a pinhole"),
        (lambda d: d.update(applied_scale=0.5), "applied_scale 0.5"),
        (lambda d: d.update(frames=[]), "'frames' must be a non-empty list"),
        (lambda d: [f.pop("depth_file_path") for f in d["frames"]], "no frame has a 'depth_"),
        (lambda d: d["frames"][1].update(transform_matrix=[1, 2]), "must be 16 numbers"),
    ],
)
def test_nerfstudio_bad_transforms(
    small: SynthScene, tmp_path: Path, edit: object, match: str
) -> None:
    root = _write(tmp_path, small, "nerfstudio")
    doc = _transforms(root)
    edit(doc)  # type: ignore[operator]
    _save(root, doc)
    with pytest.raises(SceneError, match=match) as err:
        open_scene(root, SMALL_READ, SourceConfig())
    assert "\n" not in str(err.value) and str(root / "transforms.json") in str(err.value)


def test_nerfstudio_missing_files(small: SynthScene, tmp_path: Path) -> None:
    root = _write(tmp_path, small, "nerfstudio")
    (root / "images" / "frame_00002.jpg").unlink()
    (root / "depths" / "frame_00004.png").unlink()
    with pytest.warns(UserWarning, match="skipped 2 of 6 frames.*frame_00002.jpg"):
        scene = open_scene(root, SMALL_READ, SourceConfig(), cloud=False)
    assert scene.frame_ids == [1, 3, 5, 6]
    for p in (root / "images").glob("*.jpg"):
        p.unlink()
    with pytest.raises(SceneError, match="no usable frames \\(missing .*frame_00001.jpg"):
        open_scene(root, SMALL_READ, SourceConfig(), cloud=False)


def _scale_pose(m: np.ndarray) -> np.ndarray:
    out = np.array(m, dtype=np.float64)
    out[:3, :3] *= 2.0
    return out


def test_a_pose_that_is_not_rigid_is_skipped(small: SynthScene, tmp_path: Path) -> None:
    import liblzfse  # noqa: F401 - the r3d writer needs it

    ns = _write(tmp_path, small, "nerfstudio")
    doc = _transforms(ns)
    doc["frames"][1]["transform_matrix"] = _scale_pose(
        doc["frames"][1]["transform_matrix"]
    ).tolist()
    _save(ns, doc)

    r3d = _write(tmp_path, small, "record3d")
    path = r3d / f"{r3d.name}.r3d"
    with zipfile.ZipFile(path) as z:
        meta = json.loads(z.read("metadata"))
    meta["poses"][1][:4] = [0.0, 0.0, 0.0, 2.0]
    _rewrite_r3d(path, {"metadata": json.dumps(meta).encode()})

    app = _write(tmp_path, small, "3dscanner")
    fj = json.loads((app / "frame_00001.json").read_text())
    pose = np.array(fj["cameraPoseARFrame"]).reshape(4, 4)
    fj["cameraPoseARFrame"] = _scale_pose(pose).ravel().tolist()
    (app / "frame_00001.json").write_text(json.dumps(fj))

    rep = _write(tmp_path, small, "replica")
    traj = np.loadtxt(rep / "traj.txt")
    traj[1] = _scale_pose(traj[1].reshape(4, 4)).ravel()
    np.savetxt(rep / "traj.txt", traj)

    for root, second, why in [
        (ns, 2, "pose is not a rotation"),
        (r3d, 1, "not a unit quaternion"),
        (app, 1, "pose is not a rotation"),
        (rep, 1, "pose is not a rotation"),
    ]:
        with pytest.warns(UserWarning, match=f"skipped 1 of 6 frames.*{why}"):
            scene = open_scene(root, SMALL_READ, SourceConfig(), cloud=False)
        assert second not in scene.frame_ids and len(scene.frame_ids) == SMALL - 1


def test_scanner_app_and_replica_bad_files(small: SynthScene, tmp_path: Path) -> None:
    app = _write(tmp_path, small, "3dscanner")
    fj = json.loads((app / "frame_00000.json").read_text())
    del fj["intrinsics"]
    (app / "frame_00000.json").write_text(json.dumps(fj))
    with pytest.raises(SceneError, match="frame_00000.json: missing 'intrinsics'"):
        open_scene(app, SMALL_READ, SourceConfig(), cloud=False)
    rep = _write(tmp_path, small, "replica")
    (rep / "traj.txt").write_text("1 2 3\n")
    with pytest.raises(SceneError, match="traj.txt:1: expected 16 numbers"):
        open_scene(rep, SMALL_READ, SourceConfig(), cloud=False)


# ------------------------------------------------------------------- segmentation round trip

STEP = ["--frame-step", "5", "--min-frames", "0"]


def _ap(synth: SynthScene, out: Path, name: str) -> dict:
    """Class-agnostic AP of ``out`` against the synthetic ground truth moved onto the
    fused cloud (each fused point takes the label of the nearest true surface point)."""
    points, _ = read_ply(out / f"{name}_fused.ply")
    dist, idx = cKDTree(synth.points).query(points)
    assert np.quantile(dist, 0.95) < 0.02  # the fused cloud lies on the true surfaces
    preds = read_predictions(out / f"{name}.txt", points.shape[0])
    gt = synth.point_labels[idx]
    return evaluate_arrays({name: (gt, preds)}, EvalConfig(label_mode="agnostic"))


@pytest.mark.parametrize("fmt", FORMATS)
def test_mesh_free_capture_is_segmented(synth: SynthScene, tmp_path: Path, fmt: str) -> None:
    root = write_layout(tmp_path / "cap", synth, fmt, cloud=False)
    out = tmp_path / "out"
    argv = ["segment", str(root), "--out", str(out), "--masks", "oracle", "--embedder", "none"]
    assert main([*argv, "--quiet", *STEP]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["format"] == fmt and summary["point_cloud"] == "fused from depth"
    res = _ap(synth, out, root.name)
    # As the other layouts (tests/test_formats_e2e.py): the same 12 frames at 240 x 320.
    assert res["AP"] >= 0.97 and res["AP50"] >= 0.95, res
