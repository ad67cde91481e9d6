"""The ``sam`` provider: preprocessing units, and a real encoder + decoder run on a real frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from re0.masks import sam, sam_decoder, sam_rules, sam_tiles
from re0.scene.types import Frame, Intrinsics, SceneError

SCENE = Path(__file__).resolve().parents[2] / "shared" / "data" / "scene0378_00"


# ------------------------------------------------------------------ preprocessing units


def test_layout_default_tiles_and_sam_resize() -> None:
    origins = sam_tiles.tile_origins((384, 512))
    assert origins == [(0, 0), (0, 512), (384, 0), (384, 512)]
    lay = sam_tiles.layout_for((240, 320), origins[3], (384, 512))
    assert (lay.rh, lay.rw) == (384, 512) and lay.scale_x == pytest.approx(1.6)
    # No tiles: SAM's ResizeLongestSide to 1024, short side rounded.
    full = sam_tiles.layout_for((240, 320), (0, 0), None)
    assert (full.rh, full.rw, full.th, full.tw) == (768, 1024, 1024, 1024)
    odd = sam_tiles.layout_for((100, 300), (0, 0), None)
    assert (odd.rh, odd.rw) == (341, 1024)


def test_preprocess_tile_normalises_and_pads() -> None:
    color = np.zeros((3, 4, 3), np.uint8)
    color[..., 0] = 255
    lay = sam_tiles.layout_for((3, 4), (0, 0), (16, 16))  # scaled x4 to 12 x 16, pad rows 12..15
    x = sam_tiles.preprocess_tile(color, lay)
    assert x.shape == (3, 16, 16) and x.dtype == np.float32
    np.testing.assert_allclose(x[0, :12], (255 - 123.675) / 58.395, rtol=1e-5)
    np.testing.assert_allclose(x[1, :12], (0 - 116.28) / 57.12, rtol=1e-5)
    assert np.all(x[:, 12:] == 0)


def test_coords_and_grid() -> None:
    pts = sam_tiles.grid_points((240, 320), (2, 2))
    assert pts.shape == (4, 2)
    assert {tuple(p) for p in pts.tolist()} == {(80, 60), (240, 60), (80, 180), (240, 180)}
    assert tuple(pts[0]) == (80.0, 60.0)  # level-0 point first
    lay = sam_tiles.layout_for((240, 320), (384, 512), (384, 512))
    np.testing.assert_allclose(sam_tiles.to_input_coords(pts[:1], lay), [[512 + 128, 384 + 96]])
    big = sam_tiles.grid_points((240, 320), (8, 10))
    assert len(np.unique(big, axis=0)) == 80


def test_pe_grid_matches_sam_dense_pe() -> None:
    full = sam_tiles.pe_grid(sam_tiles.TileLayout(0, 0, 1024, 1024, 1024, 1024, 1.0, 1.0))
    assert full.shape == (64, 64, 2)
    np.testing.assert_allclose(full[0, 0], [-63 / 64, -63 / 64])
    np.testing.assert_allclose(full[0, 1], [-61 / 64, -63 / 64])  # x varies along columns
    win = sam_tiles.pe_grid(sam_tiles.TileLayout(384, 512, 384, 512, 384, 512, 1.6, 1.6))
    np.testing.assert_allclose(win, full[24:48, 32:64])


def test_bilinear_matrix_and_upsample() -> None:
    m = sam_tiles.bilinear_matrix(8, 4, 0.5)
    np.testing.assert_allclose(m.sum(axis=1), 1.0)
    ramp = np.arange(4, dtype=np.float32)
    up = m @ ramp
    assert np.all(np.diff(up) >= 0) and up[0] == 0 and up[-1] == 3
    lay = sam_tiles.layout_for((240, 320), (0, 0), (384, 512))
    logits = np.zeros((1, 96, 128), np.float32)
    logits[0, :48, :64] = 5.0  # top-left quarter of the tile = top-left quarter of the frame
    mask = sam_tiles.upsample_logits(logits, (240, 320), lay)[0] > 0
    assert mask.shape == (240, 320)
    assert abs(int(mask.sum()) - 120 * 160) <= 320


def test_stability_clean_paint() -> None:
    lg = np.full((1, 10, 10), -5.0, np.float32)
    lg[0, 2:8, 2:8] = 5.0
    assert sam_rules.stability_scores(lg, 0.0, 1.0)[0] == pytest.approx(1.0)
    m = np.zeros((20, 20), bool)
    m[2:12, 2:12] = True
    m[6, 6] = False  # hole
    m[18, 18] = True  # island
    c = sam_rules.clean_mask(m, 4)
    assert c[6, 6] and not c[18, 18]
    big = np.zeros((2, 20, 20), bool)
    big[0] = True
    big[1, 5:10, 5:10] = True
    lab = sam_rules.paint_labels(big, 1)
    assert lab.dtype == np.int32 and lab[0, 0] == 1 and lab[7, 7] == 2  # small on top


def test_config_validation() -> None:
    with pytest.raises(SceneError):
        sam.SamConfig(tile_size=(100, 512))
    with pytest.raises(SceneError):
        sam.SamConfig(granularity="medium")


# ----------------------------------------------------------------- real model runs


def _models_or_skip() -> None:
    from re0.models import list_models

    if not all(m["sha_ok"] for m in list_models()):
        pytest.skip("SAM models not fetched (run `re0 models --fetch` / scripts/fetch_models.sh)")


def _frame(idx: int) -> Frame:
    from PIL import Image

    path = SCENE / "color" / f"{idx}.jpg"
    if not path.is_file():
        pytest.skip(f"test frame {path} not present")
    color = np.asarray(
        Image.open(path).convert("RGB").resize((320, 240), Image.Resampling.BILINEAR)
    )
    intr = Intrinsics(287.0, 289.0, 161.0, 119.0, 320, 240)
    return Frame(idx, color, np.ones((240, 320), np.float32), np.eye(4), intr, path)


@pytest.fixture(scope="module")
def provider() -> sam.SamProvider:
    _models_or_skip()
    return sam.SamProvider()


def test_window_decoder_matches_stock_decoder() -> None:
    """The edited graph on the full 64 x 64 window reproduces the stock decoder's output."""
    _models_or_skip()
    import onnxruntime as ort

    from re0.models import model_path

    dec_path = model_path("sam-decoder")
    rng = np.random.default_rng(0)
    emb = (rng.standard_normal((1, 256, 64, 64)) * 0.3).astype(np.float32)
    pts = np.array([[[400.0, 300.0], [0.0, 0.0]]], np.float32)
    lbl = np.array([[1.0, -1.0]], np.float32)
    common = {
        "image_embeddings": emb,
        "point_coords": pts,
        "point_labels": lbl,
        "mask_input": np.zeros((1, 1, 256, 256), np.float32),
        "has_mask_input": np.zeros(1, np.float32),
    }
    stock = ort.InferenceSession(str(dec_path), providers=["CPUExecutionProvider"])
    ref = dict(
        zip(
            ["masks", "iou", "low"],
            stock.run(None, {**common, "orig_im_size": np.array([1024.0, 1024.0], np.float32)}),
            strict=True,
        )
    )
    edited = ort.InferenceSession(
        sam_decoder.build_window_decoder(dec_path.read_bytes()), providers=["CPUExecutionProvider"]
    )
    full = sam_tiles.TileLayout(0, 0, 1024, 1024, 1024, 1024, 1.0, 1.0)
    masks, iou = edited.run(
        ["all_masks", "all_iou"], {**common, "pe_grid": sam_tiles.pe_grid(full)}
    )
    assert masks.shape == (1, 4, 256, 256) and iou.shape == (1, 4)
    k = int(np.argmax(iou[0, 1:])) + 1  # the stock export's pick for one point
    np.testing.assert_allclose(iou[0, k], ref["iou"][0, 0], rtol=1e-5)
    np.testing.assert_allclose(masks[0, k], ref["low"][0, 0], atol=1e-4)
    # Prompt batches: two copies give the same answer twice.
    m2, i2 = edited.run(
        ["all_masks", "all_iou"],
        {
            **common,
            "point_coords": np.repeat(pts, 2, 0),
            "point_labels": np.repeat(lbl, 2, 0),
            "pe_grid": sam_tiles.pe_grid(full),
        },
    )
    np.testing.assert_allclose(i2[1], iou[0], rtol=1e-5)


def test_real_frames_give_label_images(provider: sam.SamProvider) -> None:
    frames = [_frame(i) for i in (0, 30, 60, 100)]
    out = provider.predict_batch(frames)
    assert provider.frames_per_encoder == 6
    assert provider.stats.encoder_runs == 1  # four frames share one encoder input
    assert len(out) == 4
    for lab in out:
        assert lab.shape == (240, 320) and lab.dtype == np.int32
        ids = np.unique(lab)
        assert ids[0] >= 0
        fg = ids[ids > 0]
        assert len(fg) >= 3, "several masks per office frame"
        np.testing.assert_array_equal(fg, np.arange(1, len(fg) + 1))  # contiguous ids
        assert (lab > 0).mean() > 0.1
    # Deterministic for the same batch.
    again = provider.predict_batch(frames)
    for a, b in zip(out, again, strict=True):
        np.testing.assert_array_equal(a, b)


def test_single_frame_call_and_cache_key(provider: sam.SamProvider) -> None:
    lab = provider(_frame(0))
    assert lab.shape == (240, 320) and lab.max() >= 3
    key = provider.cache_key()
    assert key.startswith("sam-")
    other = sam.SamProvider(sam.SamConfig(pred_iou_thresh=0.9))
    assert other.cache_key() != key


def test_shared_prompt_independent_part_gives_identical_outputs() -> None:
    """The once-per-call transformer start changes no bit of the decoder's outputs, for
    any window and prompt batch, and it really removed the per-prompt projections."""
    _models_or_skip()
    import onnx
    import onnxruntime as ort

    from re0.models import model_path

    raw = model_path("sam-decoder").read_bytes()
    plain = sam_decoder.build_window_decoder(raw, share=False)
    shared = sam_decoder.build_window_decoder(raw)
    names = {n.name for n in onnx.load_from_string(shared).graph.node}
    assert "/transformer/layers.0/cross_attn_token_to_image/k_proj/MatMul__b1" in names
    assert "/transformer/layers.0/cross_attn_token_to_image/k_proj/MatMul" not in names
    cpu = ["CPUExecutionProvider"]
    sessions = [ort.InferenceSession(m, providers=cpu) for m in (plain, shared)]
    rng = np.random.default_rng(3)
    for (h, w), n in (((21, 28), 1), ((21, 28), 7), ((16, 24), 20)):
        lay = sam_tiles.TileLayout(0, 0, 16 * h, 16 * w, 16 * h, 16 * w, 1.0, 1.0)
        feeds = {
            "image_embeddings": (0.3 * rng.standard_normal((1, 256, h, w))).astype(np.float32),
            "point_coords": np.concatenate(
                [rng.uniform(0, 16 * w, (n, 1, 2)), np.zeros((n, 1, 2))], axis=1
            ).astype(np.float32),
            "point_labels": np.tile(np.array([[1.0, -1.0]], np.float32), (n, 1)),
            "mask_input": np.zeros((1, 1, 4 * h, 4 * w), np.float32),
            "has_mask_input": np.zeros(1, np.float32),
            "pe_grid": sam_tiles.pe_grid(lay),
        }
        a, b = (s.run(["all_masks", "all_iou"], feeds) for s in sessions)
        assert a[0].shape == (n, 4, 4 * h, 4 * w)
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)


def test_share_pass_leaves_a_graph_without_repeats_alone() -> None:
    from onnx import TensorProto, helper

    from re0.masks.sam_decoder import share_prompt_independent

    g = helper.make_graph(
        [helper.make_node("Relu", ["point_coords"], ["y"])],
        "plain",
        [helper.make_tensor_value_info("point_coords", TensorProto.FLOAT, [1, 2])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 2])],
    )
    m = helper.make_model(g)
    assert share_prompt_independent(m) == 0
    assert [n.op_type for n in m.graph.node] == ["Relu"]


def test_load_time_check_keeps_the_shared_graph_only_when_outputs_agree() -> None:
    """For decoders other than the registry's, the shared graph is verified once."""
    _models_or_skip()
    import onnx
    from onnx import numpy_helper

    from re0.models import model_path

    raw = model_path("sam-decoder").read_bytes()
    checked = sam_decoder.build_window_decoder(raw, check=True)
    plain = sam_decoder.build_window_decoder(raw, share=False)
    assert any(n.name.endswith("__b1") for n in onnx.load_from_string(checked).graph.node)
    assert sam_decoder.outputs_agree(plain, checked)
    # A decoder with one weight changed gives other outputs: not accepted as the same.
    m = onnx.load_from_string(plain)
    w = next(i for i in m.graph.initializer if numpy_helper.to_array(i).size > 1000)
    w.CopyFrom(numpy_helper.from_array(numpy_helper.to_array(w) * 1.5, w.name))
    assert not sam_decoder.outputs_agree(plain, m.SerializeToString())
    assert not sam_decoder.outputs_agree(plain, b"not a model")


def test_distinct_part_tokens_split_touching_objects_of_other_colours() -> None:
    """The largest token is "left object + right object"; the smaller token is the left
    one. Different colours: the smaller token is taken; one colour: the largest stays."""
    a, b = 8, 10
    left = np.zeros((a, b), bool)
    left[:, :5] = True
    whole = np.ones((a, b), bool)
    tiny = np.zeros((a, b), bool)
    tiny[:2, :2] = True
    masks = np.stack([tiny, left, whole])[None].repeat(2, axis=0)  # two prompts
    ok = np.array([[False, True, True], [False, True, True]])
    largest = np.array([2, 2])
    two = np.zeros((a, b, 3), np.float32)
    two[:, :5] = (0.8, 0.1, 0.1)
    two[:, 5:] = (0.1, 0.7, 0.2)
    one = np.full((a, b, 3), 0.5, np.float32)
    assert sam_rules.distinct_part_tokens(masks, ok, largest, two, 0.13).tolist() == [1, 1]
    assert sam_rules.distinct_part_tokens(masks, ok, largest, one, 0.13).tolist() == [2, 2]
    # A smaller token that fails the thresholds, or is nearly the same mask, is no part.
    only_whole = np.array([[False, False, True], [False, False, True]])
    assert sam_rules.distinct_part_tokens(masks, only_whole, largest, two, 0.13).tolist() == [2, 2]
    same = masks.copy()
    same[:, 1] = whole
    same[:, 1, 0, 0] = False
    assert sam_rules.distinct_part_tokens(same, ok, largest, two, 0.13).tolist() == [2, 2]


def test_resolve_keeps_an_object_on_a_surface_but_drops_a_part() -> None:
    """A grey table mask holds a red box and a grey patch (both wholly inside it).
    The part rule drops both; the colour rule keeps the box, painted over the table, and
    still drops the patch (same colour) and a big red region (a large share of the table:
    a part of other colour, like bedding on a bed)."""
    h, w = 60, 80
    color = np.full((h, w, 3), 120, np.uint8)
    table = np.zeros((h, w), bool)
    table[5:30, 5:45] = True  # 1000 px, < part_max_frac of the frame
    box = np.zeros((h, w), bool)
    box[10:16, 10:18] = True  # 48 px, red
    color[box] = (200, 30, 30)
    patch = np.zeros((h, w), bool)
    patch[20:26, 30:38] = True  # 48 px, table-coloured
    big = np.zeros((h, w), bool)
    big[5:30, 5:25] = True  # half the table
    masks = [table, box, patch]
    scores = [0.9, 0.9, 0.9]
    off = sam.SamConfig(part_keep_color_dist=0.0)
    on = sam.SamConfig(part_keep_color_dist=0.13, part_keep_max_share=0.3)
    lab_off = sam_rules.resolve_masks(masks, scores, color, off, 10)
    assert np.unique(lab_off).tolist() == [0, 1]  # box and patch are parts of the table
    lab_on = sam_rules.resolve_masks(masks, scores, color, on, 10)
    assert np.unique(lab_on).tolist() == [0, 1, 2]
    assert (lab_on[box] == 2).all() and (lab_on[table & ~box] == 1).all()
    # A large differently coloured region of the table stays a part.
    color_big = color.copy()
    color_big[big] = (200, 30, 30)
    lab_big = sam_rules.resolve_masks([table, big], [0.9, 0.9], color_big, on, 10)
    assert np.unique(lab_big).tolist() == [0, 1]
    wide = sam.SamConfig(part_keep_color_dist=0.13, part_keep_max_share=0.6)
    assert (
        np.unique(sam_rules.resolve_masks([table, big], [0.9, 0.9], color_big, wide, 10)).size == 3
    )
    # Per candidate pair (inner, host): the box differs from the rest of the table, the
    # patch does not. (The table is no candidate inside the box: resolve_masks only asks
    # about masks lying inside a larger one.)
    stack = np.stack(masks)
    area = sam_rules.mask_overlaps(stack)[1]
    d = sam_rules.colour_distinct(stack, np.array([[1, 0], [2, 0]]), area, color, 0.13)
    assert d.tolist() == [True, False]
    assert sam_rules.colour_distinct(stack, np.zeros((0, 2), int), area, color, 0.13).size == 0


def test_gap_points_at_the_heart_of_uncovered_regions() -> None:
    painted = np.ones((40, 60), bool)
    painted[5:25, 5:25] = False  # a 20 x 20 hole: centre (15, 15)
    painted[30:34, 40:44] = False  # 16 px: under 1 % of 2400 px
    pts = sam_rules.gap_points(painted, 0.01, 8)
    assert pts.shape == (1, 2)
    assert abs(pts[0, 0] - 15) <= 1 and abs(pts[0, 1] - 15) <= 1
    # Largest first; at most max_n; a region at the frame's edge gets a point inside.
    painted[:, 50:] = False
    pts = sam_rules.gap_points(painted, 0.0001, 2)
    assert len(pts) == 2 and 50 <= pts[0, 0] < 60 and 4 <= pts[0, 1] < 36
    assert sam_rules.gap_points(np.ones((10, 10), bool), 0.01, 8).shape == (0, 2)


def test_extra_prompts_on_real_frames(provider: sam.SamProvider) -> None:
    """Gap prompts add prompts to the same grid pass, and a key of their own."""
    frames = [_frame(i) for i in (0, 60)]
    no_gaps = sam.SamProvider(sam.SamConfig(gap_prompts=0))
    no_gaps.predict_batch(frames)
    base = sam.SamProvider()
    out = base.predict_batch(frames)
    assert base.stats.prompts > no_gaps.stats.prompts  # office frames have gaps
    assert base.cache_key() != no_gaps.cache_key()
    for lab in out:
        assert lab.shape == (240, 320) and len(np.unique(lab)) >= 4


def test_scene_prompts_are_the_cloud_points_a_frame_sees() -> None:
    """3D prompts: the cloud's cell means, projected where the depth test passes, none
    behind a nearer surface; they key the cache, and a frame seeing none has the grid."""
    _models_or_skip()
    cfg = sam.SamConfig(prompts="scene", prompt_voxel=0.2, max_prompts=500)
    prov = sam.SamProvider(cfg)
    g = np.linspace(-0.99, 0.99, 41)
    x, y = np.meshgrid(g, g)
    wall = np.stack([x.ravel(), y.ravel(), np.full(x.size, 2.0)], 1)  # 2 m ahead
    prov.use_scene(wall)
    assert prov.scene_prompts is not None and len(prov.scene_prompts) == 100  # 10 x 10 cells
    assert prov.frame_inputs == ("color", "depth", "intrinsics", "pose")
    intr = Intrinsics(160.0, 160.0, 160.0, 120.0, 320, 240)
    color = np.full((240, 320, 3), 128, np.uint8)
    seen = Frame(0, color, np.full((240, 320), 2.0, np.float32), np.eye(4), intr)
    xy = prov.frame_prompts(seen)
    assert xy is not None
    # The wall spans +-1 m at 2 m: +-80 px around the centre; every cell is in view.
    assert len(xy) == 100
    assert (np.abs(xy[:, 0] - 160) <= 81).all() and (np.abs(xy[:, 1] - 120) <= 81).all()
    hidden = Frame(0, color, np.full((240, 320), 1.0, np.float32), np.eye(4), intr)
    hid = prov.frame_prompts(hidden)
    assert hid is not None and len(hid) == 0  # a nearer surface hides them all
    assert prov.cache_key() != sam.SamProvider(sam.SamConfig(prompts="scene")).cache_key()
    grid_only = sam.SamProvider()
    assert grid_only.frame_prompts(seen) is None  # the grid: nothing per frame to draw
    assert grid_only.cache_key() == sam.SamProvider(sam.SamConfig()).cache_key()
    with pytest.raises(SceneError, match="prompts"):
        sam.SamConfig(prompts="everywhere")
