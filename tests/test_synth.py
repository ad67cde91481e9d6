"""Tests of the synthetic scene generator and the PLY reader/writer."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from re0.scene.ply import read_ply, write_ply
from re0.scene.synth import (
    CLASS_NAMES,
    STRUCTURAL_CLASSES,
    SynthConfig,
    SynthScene,
    generate,
    write_scene,
)
from re0.scene.types import SceneError

# Small images keep the suite fast; the trajectory keeps its default 300 frames.
SMALL = {"color_size": (240, 320), "depth_size": (120, 160)}
CLASSES_TSV = Path(__file__).resolve().parents[2] / "shared" / "data" / "scannet200_classes.tsv"


@pytest.fixture(scope="module")
def scene() -> SynthScene:
    return generate(SynthConfig(seed=3, **SMALL))


@pytest.fixture(scope="module")
def tiny() -> SynthScene:
    return generate(SynthConfig(seed=5, frames=6, color_size=(48, 64), depth_size=(24, 32)))


def _project(scene: SynthScene, f: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points that frame ``f`` sees (depth test 5 cm): indices, pixel rows, pixel cols."""
    k = scene.depth_intrinsics
    pose = scene.poses[f]
    cam = (scene.points.astype(np.float64) - pose[:3, 3]) @ pose[:3, :3]
    z = cam[:, 2]
    front = z > 0.05
    u = np.full(z.shape, -1, np.int64)
    v = np.full(z.shape, -1, np.int64)
    u[front] = np.rint(k.fx * cam[front, 0] / z[front] + k.cx).astype(np.int64)
    v[front] = np.rint(k.fy * cam[front, 1] / z[front] + k.cy).astype(np.int64)
    inside = front & (u >= 0) & (u < k.width) & (v >= 0) & (v < k.height)
    idx = np.flatnonzero(inside)
    d = scene.depths[f][v[idx], u[idx]]
    keep = (d > 0) & (np.abs(z[idx] - d) < 0.05)
    return idx[keep], v[idx[keep]], u[idx[keep]]


# ----------------------------------------------------------------------------- generator


def test_same_seed_same_scene() -> None:
    cfg = SynthConfig(seed=11, frames=8, color_size=(60, 80), depth_size=(30, 40))
    a, b = generate(cfg), generate(cfg)
    for name in ("poses", "colors", "depths", "masks", "points", "point_colors"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert np.array_equal(a.point_labels, b.point_labels)
    c = generate(SynthConfig(seed=12, frames=8, color_size=(60, 80), depth_size=(30, 40)))
    assert not np.array_equal(a.poses, c.poses)


def test_objects_and_classes(scene: SynthScene) -> None:
    ids = [o.instance for o in scene.objects]
    assert ids == list(range(1, len(ids) + 1))
    furniture = [o for o in scene.objects if o.class_id not in STRUCTURAL_CLASSES]
    assert len(furniture) >= 12
    assert sum(o.class_id == 1 for o in scene.objects) == 4
    assert sum(o.class_id == 3 for o in scene.objects) == 1
    assert len({o.class_id for o in furniture}) >= 10
    for o in scene.objects:
        assert CLASS_NAMES[o.class_id] == o.class_name


def test_clutter_adds_small_objects_to_the_same_room() -> None:
    """``clutter``: two pillows on the couch, a book on the coffee table and a pair of
    shoes on the floor, each seen, and the seed's furniture where it was."""
    small = {"frames": 60, "color_size": (48, 64), "depth_size": (48, 64)}
    plain = generate(SynthConfig(seed=2, **small))
    busy = generate(SynthConfig(seed=2, clutter=True, **small))
    added = Counter(o.class_name for o in busy.objects)
    added.subtract(o.class_name for o in plain.objects)
    assert +added == Counter({"pillow": 2, "book": 1, "shoe": 2})
    small_things = ("pillow", "book", "shoe")
    assert all(o.n_points > 0 for o in busy.objects if o.class_name in small_things)
    np.testing.assert_array_equal(busy.room, plain.room)

    def centres(sc: SynthScene) -> list[tuple[str, np.ndarray]]:
        return [
            (o.class_name, sc.points[sc.point_instance == o.instance].mean(axis=0))
            for o in sc.objects
            if o.class_name not in small_things and o.class_id not in STRUCTURAL_CLASSES
        ]

    for (name_a, c_a), (name_b, c_b) in zip(centres(plain), centres(busy), strict=True):
        assert name_a == name_b
        # Seen from another path, a surface's points differ a little.
        assert np.linalg.norm(c_a[:2] - c_b[:2]) < 0.15, name_a
    # The couch's pillows lie on its seat, inside its footprint.
    couch_id = next(o.instance for o in busy.objects if o.class_id == 6)
    couch = busy.points[busy.point_instance == couch_id]
    lo, hi = couch.min(axis=0), couch.max(axis=0)
    on_couch = 0
    for o in busy.objects:
        pts = busy.points[busy.point_instance == o.instance]
        if o.class_name == "pillow" and pts[:, 2].min() > 0.38:
            on_couch += bool(
                np.all(pts[:, :2] >= lo[:2] - 0.02) & np.all(pts[:, :2] <= hi[:2] + 0.02)
            )
    assert on_couch == 2


@pytest.mark.skipif(not CLASSES_TSV.exists(), reason="ScanNet200 class list not present")
def test_class_ids_match_scannet200() -> None:
    rows = [line.split("\t") for line in CLASSES_TSV.read_text().splitlines()[1:] if line]
    names = {int(i): n for i, n in rows}
    for cid, name in CLASS_NAMES.items():
        assert names[cid] == name


def test_every_object_seen_in_several_frames(scene: SynthScene) -> None:
    n = len(scene.objects) + 1
    pixels = np.stack([np.bincount(m.ravel(), minlength=n) for m in scene.masks])
    frames_seen = (pixels >= 20).sum(axis=0)
    for o in scene.objects:
        assert frames_seen[o.instance] >= 3, o
    # A closed room: every pixel sees some surface, with a valid exact depth.
    assert pixels[:, 0].sum() == 0
    assert (scene.depths_clean > 0).all()


JUMP = 10  # the segmenter's default frame step


@pytest.mark.xfail(strict=True, reason="seed 3: a picture and a lamp are in < 3 key frames")
def test_key_frames_see_every_object(scene: SynthScene) -> None:
    n = len(scene.objects) + 1
    pixels = np.stack([np.bincount(m.ravel(), minlength=n) for m in scene.masks[::JUMP]])
    frames_seen = (pixels >= 20).sum(axis=0)
    for o in scene.objects:
        assert frames_seen[o.instance] >= 3, o


def test_key_frames_see_the_cloud(scene: SynthScene) -> None:
    seen = np.zeros(scene.points.shape[0], bool)
    for f in range(0, len(scene.poses), JUMP):
        seen[_project(scene, f)[0]] = True
    assert seen.mean() >= 0.95


def test_trajectory_is_a_smooth_video(scene: SynthScene) -> None:
    poses = scene.poses
    assert poses.shape[0] == 300
    step = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    rel = np.einsum("tji,tjk->tik", poses[:-1, :3, :3], poses[1:, :3, :3])
    cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)
    assert step.mean() < 0.08 and step.max() < 0.25
    assert np.degrees(np.arccos(cos)).max() < 8.0


def test_every_instance_has_points(scene: SynthScene) -> None:
    counts = np.bincount(scene.point_instance, minlength=len(scene.objects) + 1)
    assert counts[0] == 0
    assert [o.n_points for o in scene.objects] == counts[1:].tolist()
    assert all(o.n_points > 0 for o in scene.objects)
    assert 30_000 < scene.points.shape[0] < 300_000
    labels = scene.point_labels
    assert np.array_equal(labels % 1000, scene.point_instance)
    assert set(np.unique(labels // 1000)) <= set(CLASS_NAMES)


def test_points_lie_in_room(scene: SynthScene) -> None:
    lo, hi = scene.points.min(axis=0), scene.points.max(axis=0)
    assert (lo > -0.01).all() and (hi < scene.room + 0.01).all()
    assert scene.points.dtype == np.float32 and scene.point_colors.dtype == np.uint8


def test_projected_points_agree_with_masks(scene: SynthScene) -> None:
    agree = total = 0
    for f in range(0, len(scene.poses), 15):
        idx, v, u = _project(scene, f)
        assert idx.shape[0] > 1000
        hits = scene.masks[f][v, u] == scene.point_instance[idx]
        assert hits.mean() > 0.9, f
        agree += int(hits.sum())
        total += idx.shape[0]
    assert agree / total > 0.95


def test_cameras_are_plausible(scene: SynthScene) -> None:
    poses = scene.poses
    r = poses[:, :3, :3]
    assert np.allclose(r @ r.transpose(0, 2, 1), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(r), 1.0)
    assert np.allclose(poses[:, 3], [0, 0, 0, 1])
    centres = poses[:, :3, 3]
    assert (centres[:, :2] > 0.3).all() and (centres[:, :2] < scene.room[:2] - 0.3).all()
    assert (centres[:, 2] > 1.3).all() and (centres[:, 2] < 1.7).all()
    # Cameras look down (camera z has a negative world z component), never at the ceiling.
    assert (r[:, 2, 2] < -0.2).all()
    # Nothing is closer than 20 cm to a camera in any frame.
    assert scene.depths_clean.min() > 0.2


def test_intrinsics_are_one_camera(scene: SynthScene) -> None:
    kc, kd = scene.color_intrinsics, scene.depth_intrinsics
    assert (kc.height, kc.width) == SMALL["color_size"]
    assert (kd.height, kd.width) == SMALL["depth_size"]
    assert kc.scaled(kd.width, kd.height) == kd
    fov = 2 * np.degrees(np.arctan(kc.width / 2 / kc.fx))
    assert 55 < fov < 75


def test_depth_noise_and_holes() -> None:
    cfg = SynthConfig(seed=2, frames=6, depth_noise=0.01, hole_fraction=0.1, **SMALL)
    s = generate(cfg)
    holes = s.depths == 0
    assert 0.08 < holes.mean() < 0.12
    err = (s.depths - s.depths_clean)[~holes]
    assert abs(err.std() - 0.01) < 0.002 and abs(err.mean()) < 0.001
    clean = generate(SynthConfig(seed=2, frames=6, depth_noise=0.0, hole_fraction=0.0, **SMALL))
    assert (clean.depths > 0).all()
    assert np.abs(clean.depths - clean.depths_clean).max() <= 0.0005 + 1e-6
    # Sensor noise never leaks into the ground truth.
    assert np.array_equal(s.points, clean.points)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"frames": 0},
        {"depth_size": (4, 4)},
        {"hole_fraction": 0.7},
        {"depth_noise": -1.0},
        {"voxel": 0.0},
        {"camera_height": 3.0},
    ],
)
def test_config_rejects_bad_values(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        SynthConfig(**kwargs)


# ----------------------------------------------------------------------------- layout


def test_write_scene_layout(tiny: SynthScene, tmp_path: Path) -> None:
    out = write_scene(tmp_path / "scene_synth_00", scene=tiny)
    name = out.name
    t = tiny.poses.shape[0]
    for sub, ext in (("color", "jpg"), ("depth", "png"), ("pose", "txt"), ("gt_masks", "png")):
        assert sorted(p.name for p in (out / sub).iterdir()) == sorted(
            f"{i}.{ext}" for i in range(t)
        )
    for f in range(t):
        with Image.open(out / "color" / f"{f}.jpg") as im:
            assert im.size == (64, 48) and im.mode == "RGB"
        depth = np.asarray(Image.open(out / "depth" / f"{f}.png"))
        assert depth.dtype == np.uint16 and depth.shape == (24, 32)
        assert np.array_equal(depth, np.rint(tiny.depths[f] * 1000).astype(np.uint16))
        mask = np.asarray(Image.open(out / "gt_masks" / f"{f}.png"))
        assert np.array_equal(mask.astype(np.uint16), tiny.masks[f])
        pose = np.loadtxt(out / "pose" / f"{f}.txt")
        assert np.allclose(pose, tiny.poses[f], atol=1e-6)
    k = np.loadtxt(out / "intrinsic" / "intrinsic_depth.txt")
    kd = tiny.depth_intrinsics
    assert k.shape == (4, 4)
    assert np.allclose(k[:3, :3], kd.matrix(), atol=1e-5)
    assert np.allclose(k[:, 3], [0, 0, 0, 1]) and np.allclose(k[3], [0, 0, 0, 1])
    kc = np.loadtxt(out / "intrinsic" / "intrinsic_color.txt")
    assert np.allclose(kc[:3, :3], tiny.color_intrinsics.matrix(), atol=1e-5)
    for ext in ("extrinsic_color.txt", "extrinsic_depth.txt"):
        assert np.array_equal(np.loadtxt(out / "intrinsic" / ext), np.eye(4))
    points, colors = read_ply(out / f"{name}_vh_clean_2.ply")
    assert np.array_equal(points, tiny.points) and np.array_equal(colors, tiny.point_colors)
    gt = np.loadtxt(out / "gt" / f"{name}.txt", dtype=np.int64)
    assert gt.shape[0] == points.shape[0]
    assert np.array_equal(gt, tiny.point_labels)
    objects = json.loads((out / "gt" / "objects.json").read_text())
    assert [o["instance"] for o in objects] == [o.instance for o in tiny.objects]
    assert sum(o["n_points"] for o in objects) == points.shape[0]
    assert {"instance", "class_id", "class_name", "n_points"} == set(objects[0])


def test_write_scene_is_byte_identical(tiny: SynthScene, tmp_path: Path) -> None:
    a = write_scene(tmp_path / "a" / "scene_x", scene=tiny)
    b = write_scene(tmp_path / "b" / "scene_x", scene=tiny)
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    for rel in files:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel


def test_scannet_reader_opens_written_scene(tiny: SynthScene, tmp_path: Path) -> None:
    readers = pytest.importorskip("re0.scene.readers")
    config = pytest.importorskip("re0.scene.config")
    out = write_scene(tmp_path / "scene_synth_01", scene=tiny)
    read = readers.open_scene(
        out, config.ReadConfig(frame_step=1, size=(24, 32)), config.SourceConfig()
    )
    assert read.n_points == tiny.points.shape[0]
    assert len(read.frame_ids) == tiny.poses.shape[0]
    frame = read.load_frame(read.frame_ids[0])
    assert np.allclose(frame.depth, tiny.depths[0], atol=1e-3)


# ----------------------------------------------------------------------------- PLY


@pytest.mark.parametrize("binary", [True, False])
def test_ply_round_trip(tmp_path: Path, binary: bool) -> None:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(500, 3)).astype(np.float32)
    cols = rng.integers(0, 256, (500, 3), dtype=np.uint8)
    path = write_ply(tmp_path / "cloud.ply", pts, cols, binary=binary, comments=["hello"])
    p2, c2 = read_ply(path)
    assert p2.dtype == np.float32 and c2.dtype == np.uint8
    assert np.array_equal(c2, cols)
    assert np.allclose(p2, pts, atol=0 if binary else 1e-5)
    assert [q.name for q in tmp_path.iterdir()] == ["cloud.ply"]  # no temporary left


def test_ply_overwrite_and_grey_default(tmp_path: Path) -> None:
    from plyfile import PlyData, PlyElement

    path = tmp_path / "nocolor.ply"
    v = np.zeros(3, dtype=[("x", "f8"), ("y", "f8"), ("z", "f8")])
    v["x"] = [1, 2, 3]
    PlyData([PlyElement.describe(v, "vertex")]).write(str(path))
    pts, cols = read_ply(path)
    assert pts.dtype == np.float32 and np.array_equal(pts[:, 0], [1, 2, 3])
    assert (cols == 128).all() and cols.shape == (3, 3)
    write_ply(path, pts, cols)  # atomically replaces the existing file
    assert read_ply(path)[0].shape == (3, 3)


def test_ply_errors(tmp_path: Path) -> None:
    from plyfile import PlyData, PlyElement

    missing = tmp_path / "missing.ply"
    with pytest.raises(SceneError, match="missing.ply"):
        read_ply(missing)
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"not a ply at all\n\x00\x01")
    with pytest.raises(SceneError, match="garbage.ply"):
        read_ply(garbage)
    empty = tmp_path / "empty.ply"
    write_ply(empty, np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8))
    with pytest.raises(SceneError, match="no vertices"):
        read_ply(empty)
    nan = tmp_path / "nan.ply"
    write_ply(nan, np.array([[0, 0, 0], [np.nan, 1, 2]], np.float32), np.zeros((2, 3), np.uint8))
    with pytest.raises(SceneError, match="non-finite"):
        read_ply(nan)
    faces = tmp_path / "faces.ply"
    f = np.zeros(1, dtype=[("vertex_indices", "i4", (3,))])
    PlyData([PlyElement.describe(f, "face")]).write(str(faces))
    with pytest.raises(SceneError, match="no vertex element"):
        read_ply(faces)
    for err_path in (missing, garbage, empty, nan, faces):
        with pytest.raises(SceneError) as info:
            read_ply(err_path)
        assert "\n" not in str(info.value)
    with pytest.raises(ValueError):
        write_ply(tmp_path / "bad.ply", np.zeros((3, 3)), np.zeros((2, 3), np.uint8))
