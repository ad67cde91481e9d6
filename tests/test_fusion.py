"""Aligned feature fusion (Eq. 6-7) on a small synthetic scan with known answers.

The views and boxes are recomputed here with plain loops over the observations (the
reference), and compared with the vectorised implementation. A fake embedder records the
crops it is given (the model is not under test here).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from re0.masks.providers import OracleProvider
from re0.pipeline import segment
from re0.scene.config import ReadConfig, SourceConfig
from re0.scene.readers import open_scene
from re0.scene.synth import SynthConfig, write_scene
from re0.scene.types import Intrinsics
from re0.semantics.fusion import (
    FusionConfig,
    fuse_features,
    instance_crops,
    scale_boxes,
    softmax_by_group,
    to_color_boxes,
)


class RecordingEmbedder:
    """Mean colour of a crop (3-d, unit), recording every call's crops."""

    name = "fake:mean-colour"
    dim = 3
    temperature = 0.1

    def __init__(self) -> None:
        self.calls: list[list[tuple[int, int]]] = []

    def embed_images(self, images):
        self.calls.append([im.shape[:2] for im in images])
        v = np.stack([im.reshape(-1, 3).mean(0) + 1.0 for im in images]).astype(np.float32)
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    def embed_texts(self, texts):
        return np.eye(3, dtype=np.float32)[: len(texts)]


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    root = write_scene(
        tmp_path_factory.mktemp("fusion") / "synth0",
        SynthConfig(frames=12, color_size=(120, 160), depth_size=(60, 80)),
    )
    scene = open_scene(root, ReadConfig(frame_step=1, size=(60, 80)), SourceConfig())
    result = segment(scene, OracleProvider(scene), progress=False)
    assert result.n_instances >= 5
    return scene, result


def reference_views(result, k_proj: float, k_scale: int):
    """Per instance row: [(pos, beta, alpha, weight)] of the top views, by loops."""
    labels = result.point_instance
    n_points = np.bincount(labels, minlength=result.n_instances + 1)
    per: dict[int, list[tuple[int, float, float]]] = {}
    for o in result.observations:
        inst = labels[o.index]
        for i in np.unique(inst[inst > 0]).tolist():
            sel = inst == i
            visible = int(sel.sum())
            masks = o.mask[sel]
            counts = np.bincount(masks[masks > 0]) if (masks > 0).any() else np.zeros(1)
            beta = float(counts.max()) / visible
            alpha = visible / n_points[i]
            if alpha > k_proj:
                per.setdefault(i - 1, []).append((o.frame, beta, alpha))
    out = {}
    for k, views in per.items():
        betas = np.array([b for _, b, _ in views])
        w = np.exp(betas - betas.max())
        w /= w.sum()
        ranked = sorted(
            zip(views, w.tolist(), strict=True), key=lambda v: (-v[0][1], -v[0][2], v[0][0])
        )
        out[k] = [(p, b, a, wt) for (p, b, a), wt in ranked[:k_scale]]
    return out


def test_fusion_picks_highest_beta_frames(synth):
    scene, result = synth
    cfg = FusionConfig(fallback=False, min_box_pixels=1)
    emb = RecordingEmbedder()
    fusion = fuse_features(scene, result, emb, cfg)
    ref = reference_views(result, cfg.k_proj, cfg.k_scale)
    assert fusion.features.shape == (result.n_instances, 3)
    assert fusion.frames.shape == (result.n_instances, 3)
    assert fusion.boxes.shape == (result.n_instances, 3, 3, 4)
    checked = 0
    for k in range(result.n_instances):
        views = ref.get(k, [])
        want = [result.frame_ids[p] for p, *_ in views]
        got = [f for f in fusion.frames[k].tolist() if f >= 0]
        assert got == want, k
        np.testing.assert_allclose(fusion.beta[k, : len(views)], [v[1] for v in views])
        np.testing.assert_allclose(fusion.weights[k, : len(views)], [v[3] for v in views])
        assert fusion.n_crops[k] == 3 * len(views)
        checked += len(views)
    assert checked >= 2 * result.n_instances  # most instances have several valid views
    # Unit features exactly where there were crops.
    norms = np.linalg.norm(fusion.features, axis=1)
    np.testing.assert_allclose(norms[fusion.n_crops > 0], 1.0, rtol=1e-5)
    assert np.all(norms[fusion.n_crops == 0] == 0)


def test_boxes_enclose_projected_points_in_full_res(synth):
    scene, result = synth
    cfg = FusionConfig(lambdas=(0.0, 0.1, 0.3), fallback=False, min_box_pixels=1)
    emb = RecordingEmbedder()
    fusion = fuse_features(scene, result, emb, cfg)
    assert fusion.full_res
    frame0 = scene.load_frame(scene.frame_ids[0])
    proc, color = frame0.intrinsics, frame0.color_intrinsics
    assert color is not None and color.width == 2 * proc.width
    ax, ay = color.fx / proc.fx, color.fy / proc.fy
    pos_of = {fid: p for p, fid in enumerate(result.frame_ids)}
    n = 0
    for k in range(result.n_instances):
        for r, fid in enumerate(fusion.frames[k].tolist()):
            if fid < 0:
                continue
            o = result.observations[pos_of[fid]]
            pts = o.pixel[result.point_instance[o.index] == k + 1].astype(np.float64)
            # Pixel centres of the points in full-res colour slice coordinates.
            u = ax * (pts[:, 1] - proc.cx) + color.cx + 0.5
            v = ay * (pts[:, 0] - proc.cy) + color.cy + 0.5
            x0, y0, x1, y1 = fusion.boxes[k, r, 0].tolist()
            assert x0 <= u.min() and u.max() <= x1 and y0 <= v.min() and v.max() <= y1
            # Tight: within one processing pixel (two colour pixels) of the points.
            assert u.min() - x0 <= ax and x1 - u.max() <= ax + 1
            assert v.min() - y0 <= ay and y1 - v.max() <= ay + 1
            w0, h0 = x1 - x0, y1 - y0
            for s, lam in enumerate(cfg.lambdas[1:], start=1):
                bx0, by0, bx1, by1 = fusion.boxes[k, r, s].tolist()
                # Positive lambda enlarges by lambda * size per side (up to clipping).
                assert bx0 <= x0 and by0 <= y0 and bx1 >= x1 and by1 >= y1
                assert bx0 >= max(0, x0 - lam * w0 - 1) and bx1 <= min(160, x1 + lam * w0 + 1)
                assert by0 >= max(0, y0 - lam * h0 - 1) and by1 <= min(120, y1 + lam * h0 + 1)
            n += 1
    assert n > 10
    # The crops handed to the embedder are those boxes of the full-res image.
    shapes = sorted(s for call in emb.calls for s in call)
    used = fusion.frames >= 0
    b = fusion.boxes[used].reshape(-1, 4)
    assert shapes == sorted(
        zip((b[:, 3] - b[:, 1]).tolist(), (b[:, 2] - b[:, 0]).tolist(), strict=False)
    )


def test_crops_are_batched_across_frames(synth):
    scene, result = synth
    emb = RecordingEmbedder()
    fusion = fuse_features(scene, result, emb, FusionConfig(batch_size=16))
    sizes = [len(c) for c in emb.calls]
    assert sum(sizes) == fusion.counts["crops"]
    # Batches fill across frames: fewer calls than frames read.
    assert len(sizes) < fusion.counts["frames_read"]
    # instance_crops gives back exactly the crops of an instance.
    k = int(np.argmax(fusion.n_crops))
    crops = instance_crops(scene, fusion, k)
    assert len(crops) == fusion.n_crops[k]
    again = RecordingEmbedder().embed_images(crops)
    used = np.linalg.norm(fusion.crop_features[k], axis=1) > 0
    np.testing.assert_allclose(again, fusion.crop_features[k][used], rtol=1e-5)


def test_processing_resolution_fallback(synth):
    scene, result = synth
    fusion = fuse_features(scene, result, RecordingEmbedder(), FusionConfig(use_full_res=False))
    assert not fusion.full_res
    used = fusion.frames >= 0
    assert fusion.boxes[used][..., 2].max() <= 80 and fusion.boxes[used][..., 3].max() <= 60


def test_softmax_by_group():
    v = np.array([1.0, 0.5, 0.9, 0.2])
    g = np.array([0, 0, 1, 1])
    w = softmax_by_group(v, g, 2)
    np.testing.assert_allclose(w[:2], np.exp([1.0, 0.5]) / np.exp([1.0, 0.5]).sum())
    np.testing.assert_allclose(np.bincount(g, weights=w), [1.0, 1.0])


def test_box_mapping_and_lambda_units():
    proc = Intrinsics(fx=100.0, fy=100.0, cx=39.5, cy=29.5, width=80, height=60)
    color = Intrinsics(fx=200.0, fy=200.0, cx=79.5, cy=59.5, width=160, height=120)
    # Processing pixels 10..19 (cols) x 20..29 (rows) cover colour pixels 20..39 x 40..59.
    edges = to_color_boxes(np.array([[10, 20, 19, 29]]), proc, color)
    np.testing.assert_allclose(edges, [[20.0, 40.0, 40.0, 60.0]])
    assert to_color_boxes(np.array([[10, 20, 19, 29]]), proc, None).tolist() == [
        [10.0, 20.0, 20.0, 30.0]
    ]
    b = scale_boxes(edges, (0.0, 0.1, 0.5, -0.25), 160, 120)
    assert b[0, 0].tolist() == [20, 40, 40, 60]
    assert b[0, 1].tolist() == [18, 38, 42, 62]  # 10 % of 20 px on each side
    assert b[0, 2].tolist() == [10, 30, 50, 70]
    assert b[0, 3].tolist() == [25, 45, 35, 55]  # negative lambda shrinks
    # Clipped to the image.
    big = scale_boxes(np.array([[0.0, 0.0, 160.0, 120.0]]), (0.3,), 160, 120)
    assert big[0, 0].tolist() == [0, 0, 160, 120]


def test_fallback_gives_large_instances_a_view(synth):
    scene, result = synth
    strict = fuse_features(
        scene, result, RecordingEmbedder(), FusionConfig(k_proj=0.99, fallback=False)
    )
    loose = fuse_features(scene, result, RecordingEmbedder(), FusionConfig(k_proj=0.99))
    assert strict.counts["instances_without_view"] > loose.counts["instances_without_view"]
    assert loose.counts["instances_without_view"] == 0


def test_benchmark_script_imports():
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_fusion.py"
    spec = importlib.util.spec_from_file_location("bench_fusion", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert callable(mod.main)
