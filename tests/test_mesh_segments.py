"""ScanNet's mesh segmentation, recomputed from the triangles (re0.lift.mesh_segments)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from plyfile import PlyData, PlyElement

from re0.lift.mesh_segments import edge_weights, mesh_segments, vertex_normals
from re0.scene.ply import read_mesh
from re0.scene.types import SceneError

SCENE = Path(__file__).resolve().parents[2] / "shared" / "data" / "scene0470_00"


def grid(nx: int, ny: int, step: float, to3d) -> tuple[np.ndarray, np.ndarray]:
    """A regular triangulated grid of ``nx x ny`` vertices, mapped to 3D by ``to3d(u, v)``."""
    u, v = np.meshgrid(np.arange(nx) * step, np.arange(ny) * step, indexing="ij")
    pts = np.stack(to3d(u.ravel(), v.ravel()), axis=1).astype(np.float32)
    i = np.arange(nx - 1)[:, None] * ny + np.arange(ny - 1)[None, :]
    i = i.ravel()
    faces = np.concatenate(
        [np.stack([i, i + ny, i + 1], 1), np.stack([i + 1, i + ny, i + ny + 1], 1)]
    )
    return pts, faces


def floor_and_box() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 2 m floor and, standing on it, the four sides and the lid of a 40 cm box
    (separate sheets of triangles, as a scan's mesh is around a box). Returns points,
    faces and the truth (0 floor, 1 box)."""
    parts = [
        grid(41, 41, 0.05, lambda u, v: (u, v, 0 * u)),  # floor
        grid(9, 9, 0.05, lambda u, v: (0.8 + u, 0.8 + v, 0 * u + 0.4)),  # lid
        grid(9, 9, 0.05, lambda u, v: (0.8 + u, 0 * u + 0.8, v)),  # four sides
        grid(9, 9, 0.05, lambda u, v: (0.8 + u, 0 * u + 1.2, v)),
        grid(9, 9, 0.05, lambda u, v: (0 * u + 0.8, 0.8 + u, v)),
        grid(9, 9, 0.05, lambda u, v: (0 * u + 1.2, 0.8 + u, v)),
    ]
    pts, faces, truth, base = [], [], [], 0
    for k, (p, f) in enumerate(parts):
        pts.append(p)
        faces.append(f + base)
        truth.append(np.full(len(p), 0 if k == 0 else 1))
        base += len(p)
    return np.concatenate(pts), np.concatenate(faces), np.concatenate(truth)


def test_flat_sheets_are_one_segment_each_and_never_mixed() -> None:
    pts, faces, truth = floor_and_box()
    seg = mesh_segments(pts, faces)
    assert seg.shape == (len(pts),) and seg.min() == 0
    # The floor is one segment; no segment holds floor and box.
    assert np.unique(seg[truth == 0]).size == 1
    both = np.intersect1d(np.unique(seg[truth == 0]), np.unique(seg[truth == 1]))
    assert both.size == 0
    # A larger scale merges more; tiny segments join a neighbour.
    assert mesh_segments(pts, faces, k=0.0, min_vertices=1).max() + 1 >= seg.max() + 1
    assert np.bincount(mesh_segments(pts, faces, min_vertices=100)).min() >= 81


def test_a_crease_costs_more_when_concave() -> None:
    # An L of two flat sheets meeting at 90 degrees, once convex (a table edge) and once
    # concave (where a wall meets the floor): the Segmentator squares the convex weight.
    flat, faces = grid(5, 5, 0.1, lambda u, v: (u, v, 0 * u))
    up, f2 = grid(5, 5, 0.1, lambda u, v: (u, 0 * u + 0.4, v))
    pts = np.concatenate([flat, up])
    faces = np.concatenate([faces, f2 + len(flat)])
    # Weld the shared row (y = 0.4, z = 0) so the crease is inside the mesh.
    shared = np.flatnonzero(np.isclose(flat[:, 1], 0.4))
    on_up = len(flat) + np.flatnonzero(np.isclose(up[:, 2], 0.0))
    remap = np.arange(len(pts))
    remap[on_up] = shared
    faces = remap[faces]
    weights = {}
    for name, sign in (("concave", 1.0), ("convex", -1.0)):
        p = pts.copy()
        p[len(flat) :, 2] *= sign  # the second sheet up (concave) or down (convex)
        n = vertex_normals(p, faces)
        a, b, w = edge_weights(p, faces, n)
        # Edges from the crease onto the second sheet: in one of their two directions
        # the convex test sees the surface turn away.
        across = np.isin(a, shared) ^ np.isin(b, shared)
        across &= (a >= len(flat)) | (b >= len(flat))
        weights[name] = float(w[across].sum())
    assert weights["concave"] > 0
    assert weights["convex"] < 0.9 * weights["concave"]


@pytest.mark.skipif(not SCENE.is_dir(), reason="needs ../shared/data/scene0470_00")
def test_scannet_mesh_segments_never_straddle_its_labels() -> None:
    # ScanNet's annotations are unions of its Segmentator's segments, and labels.ply is
    # made from them: a faithful reproduction cuts no label region.
    mesh = read_mesh(SCENE / "scene0470_00_vh_clean_2.ply")
    seg = mesh_segments(mesh.points, mesh.faces)
    ply = PlyData.read(
        str(SCENE / "scene0470_00_vh_clean_2.labels.ply"),
        known_list_len={"face": {"vertex_indices": 3}},
    )
    label = np.asarray(ply["vertex"].data["label"], np.int64)
    assert 200 < seg.max() + 1 < 1000
    pairs = np.unique(seg * (label.max() + 1) + label)
    assert np.bincount(pairs // (label.max() + 1)).max() == 1


def _write(path: Path, faces: list[list[int]], text: bool = False) -> Path:
    v = np.array(
        [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1)],
        dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")],
    )
    f = np.empty(len(faces), dtype=[("vertex_indices", "O")])
    f["vertex_indices"] = [np.array(x, np.int32) for x in faces]
    PlyData([PlyElement.describe(v, "vertex"), PlyElement.describe(f, "face")], text=text).write(
        str(path)
    )
    return path


def test_read_mesh_gives_triangles_only(tmp_path: Path) -> None:
    for text in (False, True):
        tri = read_mesh(_write(tmp_path / f"t{text}.ply", [[0, 1, 2], [0, 2, 3]], text))
        assert tri.faces is not None and tri.faces.tolist() == [[0, 1, 2], [0, 2, 3]]
        assert tri.points.shape == (5, 3)
        quad = read_mesh(_write(tmp_path / f"q{text}.ply", [[0, 1, 2, 3], [0, 1, 4]], text))
        assert quad.faces is None and quad.points.shape == (5, 3)
    with pytest.raises(SceneError, match=r"bad\.ply: faces index vertices outside 0\.\.4"):
        read_mesh(_write(tmp_path / "bad.ply", [[0, 1, 7]]))


def test_pipeline_takes_mesh_segments_unless_segs_json_or_switched_off(tmp_path: Path) -> None:
    import json

    from re0.lift.superpoints import SuperpointConfig
    from re0.pipeline import scene_superpoints
    from re0.scene.types import Scene

    pts, faces, _ = floor_and_box()
    cols = np.full((len(pts), 3), 128, np.uint8)

    def scene(f: np.ndarray | None) -> Scene:
        return Scene("s", tmp_path, pts, cols, [], lambda i: None, faces=f)  # type: ignore[arg-type,return-value]

    cfg = SuperpointConfig(cache=False)
    want = mesh_segments(pts, faces)
    assert np.array_equal(scene_superpoints(scene(faces), pts, cfg)[0], want)
    assert scene_superpoints(scene(faces), pts, cfg)[1] == "mesh segments"
    off = SuperpointConfig(cache=False, mesh_segments=False)
    graph, source = scene_superpoints(scene(faces), pts, off)
    assert source == "point graph"
    assert np.array_equal(graph, scene_superpoints(scene(None), pts, cfg)[0])
    assert not np.array_equal(graph, want)
    (tmp_path / "s_vh_clean_2.0.010000.segs.json").write_text(
        json.dumps({"segIndices": [5] * len(pts)})
    )
    given, source = scene_superpoints(scene(faces), pts, cfg)
    assert source == "segs.json" and given is not None and (given == 0).all()
    assert scene_superpoints(scene(faces), pts, SuperpointConfig(enabled=False)) == (None, "off")


def test_mesh_segments_are_cached_by_mesh(tmp_path: Path) -> None:
    from re0.lift.superpoints import SuperpointConfig, cached_superpoints, mesh_key

    pts, faces, _ = floor_and_box()
    cols = np.zeros((len(pts), 3), np.uint8)
    cfg = SuperpointConfig()
    seg = cached_superpoints(pts, cols, cfg, tmp_path, faces=faces)
    entry = tmp_path / f"{mesh_key(pts, faces, cfg)}.npy"
    assert entry.is_file() and np.array_equal(np.load(entry), seg)
    assert mesh_key(pts, faces[::-1], cfg) != entry.stem
    assert mesh_key(pts, faces, SuperpointConfig(mesh_k=0.05)) != entry.stem


@pytest.mark.parametrize(
    ("flag", "field"),
    [("--no-mesh-segments", "mesh_segments"), ("--no-fused-segments", "fused_segments")],
)
def test_cli_switches_turn_mesh_and_tsdf_segments_off(flag: str, field: str) -> None:
    from re0.cli import build_parser
    from re0.cli.options import run_config

    on = run_config(build_parser().parse_args(["segment", "s", "--out", "o"]))
    off = run_config(build_parser().parse_args(["segment", "s", "--out", "o", flag]))
    assert getattr(on.superpoints, field) and not getattr(off.superpoints, field)


def test_a_colour_edge_cuts_a_flat_mesh_only_when_asked() -> None:
    """A flat grid, left half dark, right half light: one plane, so the normals keep it
    one segment; with colours and a colour limit (re0's TSDF meshes) it is two."""
    n = 30
    yy, xx = np.mgrid[0:n, 0:n]
    pts = np.stack([xx.ravel() * 0.02, yy.ravel() * 0.02, np.zeros(n * n)], 1).astype(np.float32)
    idx = (yy * n + xx)[:-1, :-1].ravel()
    faces = np.concatenate(
        [np.stack([idx, idx + 1, idx + n], 1), np.stack([idx + 1, idx + n + 1, idx + n], 1)]
    )
    cols = np.where((xx.ravel() < n // 2)[:, None], 30, 220).astype(np.uint8).repeat(3, 1)
    assert np.unique(mesh_segments(pts, faces)).size == 1
    seg = mesh_segments(pts, faces, colors=cols, max_color_diff=0.15)
    assert np.unique(seg).size == 2
    left = xx.ravel() < n // 2
    assert np.unique(seg[left]).size == 1 and np.unique(seg[~left]).size == 1
