"""Exports of ``write_segmentation``: the label PLY, the fused cloud, one PLY per instance."""

from __future__ import annotations

from pathlib import Path

import numpy as np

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
