"""Embedders (packaged and a tiny random CLIP), vocabularies, labels in the outputs,
and ``re0 query`` end to end on a synthetic scene with oracle masks.

The packaged embedder is real (its weights ship in PyPI packages) and runs on real
photos; CLIP cannot be downloaded here, so a tiny randomly initialised one is built
and saved with ``save_pretrained`` in the test, tokenizer included (a byte-level
vocabulary without merges needs no files from the hub).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scenes import AxisEmbedder

from re0.cli import main
from re0.lift.unions import UnionConfig
from re0.scene.synth import SynthConfig, write_scene
from re0.scene.types import SceneError
from re0.semantics.embedders import ClipEmbedder, PackagedEmbedder, make_embedder
from re0.semantics.labels import make_vocab, read_vocab

SKIMAGE = pytest.importorskip("skimage.data")
#: Why a test that needs PyTorch and transformers skips in a plain install.
NO_CLIP_EXTRA = "needs PyTorch and transformers: the clip extra (pip install '.[clip]')"
SEG = ["--masks", "oracle", "--frame-step", "3", "--size", "60x80", "--quiet"]


@pytest.fixture(scope="module")
def packaged() -> PackagedEmbedder:
    return PackagedEmbedder()


@pytest.fixture(scope="module")
def photos() -> list[np.ndarray]:
    return [SKIMAGE.chelsea(), SKIMAGE.coffee(), SKIMAGE.rocket()]


def _unit_rows(x: np.ndarray) -> bool:
    return bool(np.allclose(np.linalg.norm(x, axis=1), 1.0, atol=1e-5))


# --------------------------------------------------------------------------- packaged


def test_packaged_ranks_the_right_text_first(packaged, photos) -> None:
    img = packaged.embed_images(photos)
    txt = packaged.embed_texts(["a cat", "a cup of coffee", "a rocket"])
    sim = img @ txt.T
    assert (sim.argmax(axis=1) == [0, 1, 2]).all(), sim
    assert (sim.argmax(axis=0) == [0, 1, 2]).all(), sim


def test_packaged_shapes_norms_determinism_batching(packaged, photos) -> None:
    rng = np.random.default_rng(0)
    crops = [
        *photos,
        photos[0][100:140, 50:400],  # a wide strip
        rng.integers(0, 256, (3, 2, 3), dtype=np.uint8),  # a tiny crop
        np.zeros((50, 50, 3), np.uint8),
    ]
    a = packaged.embed_images(crops)
    assert a.shape == (len(crops), packaged.dim) and a.dtype == np.float32
    assert _unit_rows(a)
    assert np.array_equal(a, packaged.embed_images(crops))  # deterministic
    one_by_one = np.concatenate([packaged.embed_images([c]) for c in crops])
    np.testing.assert_allclose(one_by_one, a, atol=1e-5)  # batching does not matter
    t = packaged.embed_texts(["chair", "office chair", "chair"])
    assert t.shape == (3, packaged.dim) and _unit_rows(t) and np.array_equal(t[0], t[2])
    assert packaged.embed_texts([]).shape == (0, packaged.dim)


def test_packaged_warm_load_imports_no_torch(packaged, photos, tmp_path: Path) -> None:
    """With the classifier's ONNX graph and the text embeddings cached (the fixture and
    this test made them), a new process builds the embedder without importing PyTorch,
    sentence-transformers or onnx, and gives the same vectors."""
    names = [f"object number {i}" for i in range(12)]
    want_txt = packaged.embed_texts(names)  # computed by MiniLM here, cached on disk
    np.save(tmp_path / "photos.npy", np.stack([p[:200, :200] for p in photos[:2]]))
    code = f"""
import json, sys
import numpy as np
from re0.semantics.embedders import PackagedEmbedder
e = PackagedEmbedder()
d = {str(tmp_path)!r}
np.save(d + "/txt.npy", e.embed_texts({names!r}))
np.save(d + "/img.npy", e.embed_images(list(np.load(d + "/photos.npy"))))
print(json.dumps([m in sys.modules for m in ("torch", "sentence_transformers", "transformers",
                                            "onnx")]))
"""
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(run.stdout.strip().splitlines()[-1]) == [False] * 4, run.stderr
    assert np.array_equal(np.load(tmp_path / "txt.npy"), want_txt)
    want_crops = packaged.embed_images([p[:200, :200] for p in photos[:2]])
    np.testing.assert_allclose(np.load(tmp_path / "img.npy"), want_crops, atol=1e-6)


def test_minilm_in_numpy_matches_sentence_transformers(packaged) -> None:
    """The NumPy forward pass of MiniLM against sentence-transformers' own, on texts of
    very different lengths in one batch (padding) and one past 256 tokens (truncation)."""
    st = pytest.importorskip("sentence_transformers", reason=NO_CLIP_EXTRA)
    from re0.semantics.embedders import _quiet_transformers

    _quiet_transformers()
    model = st.SentenceTransformer(str(packaged._text_dir), device="cpu")  # the same folder
    texts = ["chair", "a photo of an office chair.", "Ünïcödé café, 3 cups", "table " * 300]
    want = np.asarray(model.encode(texts, normalize_embeddings=True))
    got = packaged._encode(texts)
    assert got.shape == want.shape == (4, 384) and _unit_rows(got)
    np.testing.assert_allclose(got, want, atol=1e-5)
    assert not np.allclose(got[0], got[1], atol=1e-2)  # different texts, different vectors


def test_packaged_announces_one_off_embedding(
    packaged, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A vocabulary that is not cached yet is announced once (the CLI prints it); the
    second time it comes from the cache, silently and identical."""
    said: list[str] = []
    emb = PackagedEmbedder(notify=said.append)  # the fixture cached graph and class names
    assert said == []
    monkeypatch.setenv("RE0_CACHE_DIR", str(tmp_path))  # an empty text cache from here on
    names = [f"object {i}" for i in range(120)]
    first = emb.embed_texts(names)
    assert len(said) == 1 and "120 names" in said[0] and "once" in said[0]
    assert np.array_equal(emb.embed_texts(names), first) and len(said) == 1


def test_packaged_on_crops_of_a_real_scan(packaged) -> None:
    color = Path(__file__).resolve().parents[2] / "shared" / "data" / "scene0470_00" / "color"
    files = sorted(color.glob("*.jpg"))[:2] if color.is_dir() else []
    if not files:
        pytest.skip("shared scan not present")
    crops = [np.asarray(Image.open(f).convert("RGB"))[200:700, 300:900] for f in files]
    emb = packaged.embed_images(crops)
    assert emb.shape == (2, packaged.dim) and _unit_rows(emb) and np.isfinite(emb).all()


# --------------------------------------------------------------------------- tiny CLIP


@pytest.fixture(scope="module")
def tiny_clip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch = pytest.importorskip("torch", reason=NO_CLIP_EXTRA)
    pytest.importorskip("transformers", reason=NO_CLIP_EXTRA)
    from tokenizers import pre_tokenizers
    from transformers import CLIPConfig, CLIPModel, CLIPTokenizer

    out = tmp_path_factory.mktemp("tiny-clip")
    vocab = {"<|startoftext|>": 0, "<|endoftext|>": 1}
    for ch in sorted(pre_tokenizers.ByteLevel.alphabet()):
        vocab[ch] = len(vocab)
        vocab[ch + "</w>"] = len(vocab)
    tok = CLIPTokenizer(vocab=vocab, merges=[])
    text = {"vocab_size": len(vocab), "hidden_size": 32, "intermediate_size": 64,
            "num_hidden_layers": 2, "num_attention_heads": 2, "max_position_embeddings": 77,
            "bos_token_id": 0, "eos_token_id": 1, "pad_token_id": 1}  # fmt: skip
    vision = {"hidden_size": 32, "intermediate_size": 64, "num_hidden_layers": 2,
              "num_attention_heads": 2, "image_size": 32, "patch_size": 8}  # fmt: skip
    torch.manual_seed(0)
    model = CLIPModel(CLIPConfig(text_config=text, vision_config=vision, projection_dim=16))
    model.save_pretrained(out)
    tok.save_pretrained(out)
    # The crop preprocessing comes from here: shortest side 40, centre crop 32.
    (out / "preprocessor_config.json").write_text(
        json.dumps({"size": {"shortest_edge": 40}, "crop_size": {"height": 32, "width": 32},
                    "image_mean": [0.5, 0.5, 0.5], "image_std": [0.25, 0.25, 0.25]})
    )  # fmt: skip
    return out


def test_tiny_clip_loads_and_embeds(tiny_clip: Path, photos) -> None:
    emb = make_embedder(f"clip:{tiny_clip}")
    assert isinstance(emb, ClipEmbedder)
    assert (emb.dim, emb.image_size, emb.resize_to) == (16, 32, 40)
    assert emb.mean == (0.5, 0.5, 0.5) and emb.std == (0.25, 0.25, 0.25)
    # Temperature is 1 / the model's logit scale (its initial value, exp(2.6592)).
    assert emb.temperature == pytest.approx(1 / np.exp(2.6592), rel=1e-3)
    crops = [*photos, photos[1][:30, :90]]
    a = emb.embed_images(crops)
    assert a.shape == (4, 16) and a.dtype == np.float32 and _unit_rows(a)
    emb.batch_size = 1
    np.testing.assert_allclose(emb.embed_images(crops), a, atol=1e-5)
    assert np.array_equal(emb.embed_images(crops), emb.embed_images(crops))
    t = emb.embed_texts(["a chair", "a much longer description of a wooden table", "x"])
    assert t.shape == (3, 16) and _unit_rows(t)
    np.testing.assert_allclose(emb.embed_texts(["a chair"]), t[:1], atol=1e-5)  # padding
    assert not np.allclose(t[0], t[1])


def test_clip_offline_failure_is_one_fast_line(monkeypatch: pytest.MonkeyPatch) -> None:
    # Without the extra it is another one line (tests/test_packaged_onnx.py checks it).
    pytest.importorskip("torch", reason=NO_CLIP_EXTRA)
    pytest.importorskip("transformers", reason=NO_CLIP_EXTRA)
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    t0 = time.perf_counter()
    with pytest.raises(SceneError) as err:
        make_embedder("clip:openai/clip-vit-large-patch14-336")
    # A generous bound on a loaded machine: what it guards against is a hub download
    # retried with back-off for minutes, not a slow import of transformers.
    assert time.perf_counter() - t0 < 90
    msg = str(err.value)
    assert "\n" not in msg and "--embedder clip:/path/to/DIR" in msg and "save_pretrained" in msg
    with pytest.raises(SceneError, match="no CLIP weights at"):
        make_embedder("clip:/nonexistent/clip-dir")
    with pytest.raises(SceneError, match="choose from"):
        make_embedder("word2vec")
    assert make_embedder("none") is None


# --------------------------------------------------------------------------- vocabularies


def test_vocab_files(tmp_path: Path) -> None:
    for text in ("", "\n\n# only a comment\n"):
        f = tmp_path / "empty.txt"
        f.write_text(text)
        with pytest.raises(SceneError) as err:
            read_vocab(f)
        assert str(f) in str(err.value) and "empty vocabulary" in str(err.value)
        assert "\n" not in str(err.value)
    f = tmp_path / "names.txt"
    f.write_text("office chair\n\nbookshelf\n# skipped\nmonitor\n")
    v = read_vocab(f)
    assert v.names == ("office chair", "bookshelf", "monitor") and v.ids.tolist() == [1, 2, 3]
    f.write_text("id\tname\n5\tchair\n40\tdesk\n")
    assert read_vocab(f).ids.tolist() == [5, 40]
    f.write_text("5\tchair\ndesk\n")
    with pytest.raises(SceneError, match="mixes"):
        read_vocab(f)
    f.write_text("5\tchair\n5\tdesk\n")
    with pytest.raises(SceneError, match="appears twice"):
        read_vocab(f)
    with pytest.raises(SceneError, match="cannot read"):
        read_vocab(tmp_path / "missing.txt")
    assert len(make_vocab(None)) == 200


# --------------------------------------------------------------------------- end to end


@pytest.fixture(scope="module")
def room(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg = SynthConfig(seed=1, frames=60, color_size=(240, 320), depth_size=(60, 80))
    return write_scene(tmp_path_factory.mktemp("sem") / "room1", cfg)


@pytest.fixture(scope="module")
def segmented(room: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sem-out") / "out"
    assert main(["segment", str(room), "--out", str(out), *SEG]) == 0
    return out


def test_vocab_error_from_the_cli_names_the_file(
    room: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    vocab = tmp_path / "v.txt"
    vocab.write_text("")
    out = tmp_path / "out"
    assert main(["segment", str(room), "--out", str(out), *SEG, "--vocab", str(vocab)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(vocab) in err[0] and "empty vocabulary" in err[0]
    assert not (out / "summary.json").exists()


def test_labels_and_confidences_reach_the_submission(segmented: Path, room: Path) -> None:
    z = np.load(segmented / "instances.npz")
    k = z["scores"].shape[0]
    assert z["features"].shape == (k, 384) and z["features"].dtype == np.float32
    assert _unit_rows(z["features"])
    assert z["labels"].dtype == np.int32 and z["view_frames"].shape == (k, 3)
    assert z["view_boxes"].shape == (k, 3, 3, 4)
    # Default --confidence instance: the 3D score ranks; the label score is kept beside it.
    np.testing.assert_allclose(z["scores"], z["instance_scores"], rtol=1e-6)
    assert (z["label_scores"] > 0).any() and (z["label_scores"] <= 1).all()
    assert len(np.unique(z["scores"])) > k // 2  # real confidences, not a constant
    lines = (segmented / "room1.txt").read_text().splitlines()
    ids = [int(line.split()[1]) for line in lines]
    conf = [float(line.split()[2]) for line in lines]
    assert ids[:k] == z["labels"].tolist()
    np.testing.assert_allclose(conf[:k], z["scores"], atol=1e-6)
    # Then the union proposals: ranked from the same confidences.
    pairs = z["unions"]
    assert len(lines) == k + len(pairs) and all("_u" in line for line in lines[k:])
    low = np.minimum(z["scores"][pairs[:, 0] - 1], z["scores"][pairs[:, 1] - 1])
    # A tenth of the lower part's confidence, times the pair's weight: its view share in
    # (0, 1) times its colour boost in [1, 1 + colour_boost] (the room's objects are of
    # many colours, so some unions are boosted and some not).
    np.testing.assert_allclose(conf[k:], z["union_scores"], atol=1e-6)
    weight = np.asarray(conf[k:]) / (0.1 * low)
    boost = UnionConfig().colour_boost
    assert ((weight > 0) & (weight <= 1 + boost + 1e-5)).all() and weight.min() < 0.99
    assert weight.max() > 1
    assert set(ids[k:]) <= set(z["labels"].tolist())
    summary = json.loads((segmented / "summary.json").read_text())
    assert summary["seconds"]["features"] > 0 and summary["semantics"]["embedder"] == "packaged"
    inst = summary["instances"]
    assert [i["id"] for i in inst] == list(range(1, k + 1))
    assert all(len(i["top3"]) == 3 and i["top3"][0][0] == i["name"] for i in inst)
    # Predicted labels feed the class-aware evaluation (the paper's mAP).
    assert main(["eval", "--pred", str(segmented), "--gt", str(room / "gt")]) == 0


def test_custom_vocab_and_tiny_clip_end_to_end(
    room: Path, tiny_clip: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    vocab = tmp_path / "v.txt"
    vocab.write_text("couch\nbookshelf\ntable\n")
    out = tmp_path / "out"
    argv = ["segment", str(room), "--out", str(out), *SEG, "--vocab", str(vocab),
            "--embedder", f"clip:{tiny_clip}", "--k-scale", "2"]  # fmt: skip
    assert main(argv) == 0
    z = np.load(out / "instances.npz")
    assert z["features"].shape[1] == 16 and set(z["labels"].tolist()) <= {1, 2, 3}
    assert z["view_frames"].shape[1] == 2
    capsys.readouterr()
    assert main(["query", str(out), "table", "--json", "--top", "3"]) == 0
    hits = json.loads(capsys.readouterr().out)["hits"]
    assert len(hits) == 3 and hits[0]["label"] in {"couch", "bookshelf", "table"}


def test_query_end_to_end(
    segmented: Path, packaged, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    z = np.load(segmented / "instances.npz")
    crops, ply = tmp_path / "crops", tmp_path / "hits.ply"
    capsys.readouterr()
    argv = ["query", str(segmented), "couch", "--top", "3", "--json",
            "--save-crops", str(crops), "--ply", str(ply)]  # fmt: skip
    assert main(argv) == 0
    hits = json.loads(capsys.readouterr().out)["hits"]
    # The ranking is the cosine order of the stored features.
    sim = z["features"] @ packaged.embed_texts(["couch"])[0]
    expect = np.argsort(-sim, kind="stable")[:3] + 1
    assert [h["instance"] for h in hits] == expect.tolist()
    np.testing.assert_allclose([h["score"] for h in hits], np.sort(sim)[::-1][:3], atol=1e-5)
    counts = np.bincount(z["point_instance"], minlength=z["scores"].size + 1)
    for h in hits:
        row = h["instance"] - 1
        assert h["points"] == counts[h["instance"]]
        assert h["best_frame"] == z["view_frames"][row, 0]
        n_views = int((z["view_frames"][row] >= 0).sum())
        files = sorted(crops.glob(f"rank{h['rank']:02d}_*.png"))
        assert len(files) == 3 * n_views
        x0, y0, x1, y1 = z["view_boxes"][row, 0, 0]
        first = Image.open(crops / f"rank{h['rank']:02d}_inst{h['instance']:03d}_view1_scale0.png")
        assert first.size == (x1 - x0, y1 - y0)
    from re0.scene.ply import read_ply

    pts, col = read_ply(ply)
    assert pts.shape[0] == z["point_instance"].shape[0]
    best = z["point_instance"] == hits[0]["instance"]
    assert (col[best] == [255, 0, 0]).all() and not (
        col[z["point_instance"] == 0] == [255, 0, 0]
    ).all(1).any()
    assert main(["query", str(segmented), "couch"]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split()[:3] == ["rank", "instance", "score"] and len(table) == 6


def test_floor_and_walls_named_from_geometry(
    segmented: Path, room: Path, capsys: pytest.CaptureFixture
) -> None:
    # ImageNet has no floor or wall: the room's surfaces are named from their geometry,
    # and every instance so named holds mostly that ground-truth class.
    z = np.load(segmented / "instances.npz")
    summary = json.loads((segmented / "summary.json").read_text())
    named = summary["semantics"]["structure"]
    assert named.get("floor", 0) >= 1 and named.get("wall", 0) >= 2
    cls = np.loadtxt(room / "gt" / "room1.txt", dtype=np.int64) // 1000
    by_geometry = [i for i in summary["instances"] if i["top3"][0] == [i["name"], 0.9]]
    assert len(by_geometry) == sum(named.values())
    for inst in by_geometry:
        sel = z["point_instance"] == inst["id"]
        assert np.bincount(cls[sel]).argmax() == inst["label"]
    capsys.readouterr()
    assert main(["query", str(segmented), "floor", "--json", "--top", "1"]) == 0
    hit = json.loads(capsys.readouterr().out)["hits"][0]
    assert summary["instances"][hit["instance"] - 1]["name"] == "floor"


def test_query_without_features_is_one_line(
    room: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "out"
    assert main(["segment", str(room), "--out", str(out), *SEG, "--embedder", "none"]) == 0
    assert "features" not in np.load(out / "instances.npz").files
    assert set(np.load(out / "instances.npz")["labels"].tolist()) == {0}
    capsys.readouterr()
    assert main(["query", str(out), "chair"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--embedder none" in err[0]
    assert main(["query", str(tmp_path / "nowhere"), "chair"]) == 2


def test_batch_fingerprint_follows_semantics_options(room: Path, tmp_path: Path) -> None:
    from re0.batch import fingerprint
    from re0.config import RunConfig

    vocab = tmp_path / "v.txt"
    vocab.write_text("chair\n")
    base = RunConfig(masks="oracle")
    fp = fingerprint(room, base)
    assert fingerprint(room, RunConfig(masks="oracle", embedder="none")) != fp
    with_vocab = fingerprint(room, RunConfig(masks="oracle", vocab=str(vocab)))
    assert with_vocab != fp
    vocab.write_text("table\n")  # same path, other contents
    assert fingerprint(room, RunConfig(masks="oracle", vocab=str(vocab))) != with_vocab


def test_labels_known_answer() -> None:
    from re0.semantics.labels import Vocabulary, label_instances

    vocab = Vocabulary(ids=np.array([7, 8, 9]), names=("a", "b", "c"), source="test")
    feats = np.array([[1, 0, 0], [0, 0.6, 0.8], [0, 0, 0]], dtype=np.float32)
    # Instance 0: two crops agree with "a", one says "b"; instance 1 has one crop.
    crops = np.zeros((3, 3, 3), np.float32)
    crops[0, 0], crops[0, 1], crops[0, 2] = [1, 0, 0], [1, 0, 0], [0, 1, 0]
    crops[1, 0] = [0, 0.6, 0.8]
    lab = label_instances(feats, AxisEmbedder(), vocab, crops)
    assert lab.labels.tolist() == [7, 9, 0]  # no view: label 0
    p0 = np.exp(10) / (np.exp(10) + 2)  # softmax of cosines / 0.1
    assert lab.scores[0] == pytest.approx(p0 * 2 / 3)
    assert lab.scores[2] == 0 and lab.top_ids[2].tolist() == [-1, -1, -1]
    assert lab.top_ids[1].tolist() == [9, 8, 7] and lab.agreement[1] == 1.0


def test_semantics_of_no_instances() -> None:
    from re0.lift.merge import FrameObservation
    from re0.pipeline import SegmentResult
    from re0.semantics.labels import scannet200_vocab
    from re0.semantics.stage import run_semantics, semantic_arrays

    obs = FrameObservation(0, np.arange(3), np.ones(3, np.int32), np.zeros((3, 2), np.int16))
    result = SegmentResult(np.zeros(10, np.int32), np.zeros(0), [obs], [0], {}, {})
    emb = AxisEmbedder()
    emb.embed_images = lambda images: np.zeros((len(images), 3), np.float32)  # type: ignore[method-assign]
    sem = run_semantics(None, result, emb, scannet200_vocab())  # type: ignore[arg-type]
    arrays = semantic_arrays(sem, result.scores)
    assert arrays["features"].shape == (0, 3) and arrays["view_boxes"].shape == (0, 3, 3, 4)
    assert sem.confidence.shape == (0,)


def test_query_destinations_checked_first(
    segmented: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "afile").write_text("")
    cases = [
        (["--save-crops", str(tmp_path / "afile")], "not a folder"),
        (["--ply", str(tmp_path / "no" / "x.ply")], "existing folder"),
    ]
    for extra, says in cases:
        assert main(["query", str(segmented), "chair", *extra]) == 2
        assert says in capsys.readouterr().err
