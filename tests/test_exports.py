"""Exports of ``write_segmentation``: the label PLY, the fused cloud, one PLY per instance,
the instance PLY's scalar fields; and ``re0 export --glb``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from plyfile import PlyData

from re0.cli import main
from re0.outputs import Summary, write_segmentation
from re0.pictures import instance_colors, label_colors
from re0.scene.ply import read_ply


def _write(out: Path, **kw: object) -> dict[str, Path]:
    rng = np.random.default_rng(0)
    points = rng.uniform(0, 1, (500, 3)).astype(np.float32)
    inst = np.repeat(np.arange(5, dtype=np.int32), 100)  # 0 (none), then 1..4
    labels = np.array([2, 2, 0, 7])  # two chairs, an unknown, a cabinet
    return write_segmentation(out, "s", points, inst, np.array([0.9, 0.8, 0.7, 0.6]), labels,
                              {}, Summary(scene="s"), **kw)  # type: ignore[arg-type]  # fmt: skip


def test_label_ply_colours_by_class(tmp_path: Path) -> None:
    names = _write(tmp_path)
    _, rgb = read_ply(names["labels_ply"])
    grey = instance_colors(0)[0]
    assert (rgb[:100] == grey).all()  # no instance
    assert (rgb[100:300] == rgb[100]).all()  # both chairs: one colour
    assert (rgb[300:400] == grey).all()  # unknown class
    assert not (rgb[400] == rgb[100]).all()
    # The colour of a class does not depend on the scene's other classes.
    assert (label_colors(np.array([2]))[0] == rgb[100]).all()
    assert "fused_ply" not in names and "instances_dir" not in names


def test_instance_plys_and_fused_cloud(tmp_path: Path) -> None:
    scan_rgb = np.full((500, 3), 77, np.uint8)
    names = _write(tmp_path, fused_colors=scan_rgb, export_instances=True)
    files = sorted((tmp_path / "instances").glob("*.ply"))
    assert [f.name for f in files] == [f"s_{k:03d}.ply" for k in range(1, 5)]
    for f in files:
        pts, rgb = read_ply(f)
        assert pts.shape == (100, 3) and (rgb == 77).all()  # scan colours when known
    pts, rgb = read_ply(names["fused_ply"])
    assert pts.shape == (500, 3) and (rgb == 77).all()
    # A rerun without the export leaves no stale per-instance files behind.
    _write(tmp_path)
    assert not (tmp_path / "instances").exists()


def test_instance_ply_has_instance_and_label_fields(tmp_path: Path) -> None:
    names = _write(tmp_path)
    vertex = PlyData.read(str(names["ply"]))["vertex"]
    props = [(p.name, p.val_dtype) for p in vertex.properties]
    # x y z red green blue as before, then int32 scalar fields for CloudCompare / MeshLab.
    assert [n for n, _ in props] == ["x", "y", "z", "red", "green", "blue", "instance", "label"]
    assert dict(props)["instance"] == dict(props)["label"] == "i4"
    inst = np.asarray(vertex["instance"])
    assert np.array_equal(inst, np.repeat(np.arange(5), 100))
    assert np.array_equal(np.asarray(vertex["label"]), np.repeat([0, 2, 2, 0, 7], 100))
    # re0's own reader (the viewer's) reads the file as before.
    pts, rgb = read_ply(names["ply"])
    assert pts.shape == (500, 3) and np.array_equal(rgb, instance_colors(4)[inst])


def _segmented(tmp_path: Path) -> Path:
    out = tmp_path / "out"
    names = _write(out)
    summary = json.loads(names["summary"].read_text())
    summary["instances"] = [{"name": n} for n in ("chair", "office chair", "", "cabinet")]
    names["summary"].write_text(json.dumps(summary))
    return out


def test_export_glb_one_node_per_instance(tmp_path: Path) -> None:
    out = _segmented(tmp_path)
    glb = tmp_path / "s.glb"
    assert main(["export", str(out), "--glb", str(glb)]) == 0
    scene = trimesh.load(str(glb), file_type="glb")
    assert isinstance(scene, trimesh.Scene)
    want = ["chair_001", "office_chair_002", "instance_003", "cabinet_004"]
    assert sorted(scene.graph.nodes_geometry) == sorted(want)
    assert sorted(scene.geometry) == sorted(want)
    for k, name in enumerate(want, start=1):
        cloud = scene.geometry[name]
        assert isinstance(cloud, trimesh.PointCloud) and len(cloud.vertices) == 100
        assert (np.asarray(cloud.colors)[:, :3] == instance_colors(4)[k]).all()
        # The scan's coordinates, stood upright (+Z to glTF's +Y) by the node's transform.
        transform, _ = scene.graph[name]
        upright = trimesh.transform_points(cloud.vertices, transform)
        assert np.allclose(upright[:, 1], cloud.vertices[:, 2], atol=1e-6)


def test_export_bad_paths_are_one_line_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = _segmented(tmp_path)
    cases = [
        ([str(out), "--glb", str(tmp_path / "nowhere" / "s.glb")], "nowhere not found"),
        ([str(tmp_path), "--glb", str(tmp_path / "s.glb")], "an output folder of re0 segment"),
        ([str(out), "--glb", str(tmp_path)], "is a folder"),
    ]
    for argv, message in cases:
        assert main(["export", *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and "\n" not in err, err
    assert not list(tmp_path.glob("*.glb")) and not list(tmp_path.glob(".s.glb*"))
