"""Every cache is keyed by the bytes of the inputs it reads and the settings that change
it: one input changed at a time gives a recomputation, an unread one does not."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from re0 import filehash
from re0.filehash import HashCache
from re0.lift import superpoints as sp
from re0.lift.superpoints import SuperpointConfig, cached_fused_segments, cached_superpoints
from re0.masks.base import ProviderBase
from re0.masks.cache import CachedProvider, frame_digest
from re0.masks.providers import ClassicalProvider
from re0.scene.types import Frame, Intrinsics


def _frame(seed: int = 0, shape: tuple[int, int] = (24, 32)) -> Frame:
    rng = np.random.default_rng(seed)
    h, w = shape
    depth = rng.uniform(0.5, 3.0, size=(h, w)).astype(np.float32)
    return Frame(
        index=7,
        color=rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8),
        depth=depth,
        pose=np.eye(4),
        intrinsics=Intrinsics(20.0, 20.0, w / 2, h / 2, w, h),
    )


def _restore_time(path: Path, st: os.stat_result) -> None:
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))


@pytest.fixture
def memo_fresh_files(monkeypatch: pytest.MonkeyPatch) -> None:
    """Memoise even files written a moment ago (the tests' own), so the memo is used."""
    monkeypatch.setattr(filehash, "RACY_NS", 0)


# --------------------------------------------------------------------------- masks


class Counting(ProviderBase):
    """Counts its computations; reads the fields its ``frame_inputs`` name (None: all)."""

    name = "counting"

    def __init__(self, frame_inputs: tuple[str, ...] | None) -> None:
        if frame_inputs is not None:
            self.frame_inputs = frame_inputs
        self.calls = 0

    def cache_key(self) -> str:
        return "counting-1"

    def __call__(self, frame: Frame) -> np.ndarray:
        self.calls += 1
        return (frame.color[..., 0] // 64).astype(np.int32) + 1


def _changed(frame: Frame, field: str) -> Frame:
    if field == "color":
        color = frame.color.copy()
        color[0, 0, 0] ^= 1
        return dataclasses.replace(frame, color=color)
    if field == "depth":
        return dataclasses.replace(frame, depth=frame.depth * np.float32(0.5))
    if field == "intrinsics":
        return dataclasses.replace(frame, intrinsics=dataclasses.replace(frame.intrinsics, fx=21.0))
    if field == "pose":
        pose = frame.pose.copy()
        pose[0, 3] = 0.1
        return dataclasses.replace(frame, pose=pose)
    return dataclasses.replace(frame, index=frame.index + 1)


FIELDS = ("color", "depth", "intrinsics", "pose", "index")


@pytest.mark.parametrize(
    "declared",
    [("color",), ("color", "depth"), ("color", "depth", "intrinsics"), None],
    ids=["sam-like", "classical-like", "with-intrinsics", "undeclared"],
)
def test_mask_cache_recomputes_exactly_when_a_read_field_changes(
    tmp_path: Path, declared: tuple[str, ...] | None
) -> None:
    prov = Counting(declared)
    cached = CachedProvider(prov, tmp_path)
    base = _frame()
    cached(base)
    cached(base)
    assert prov.calls == 1
    read = FIELDS if declared is None else declared
    for field in FIELDS:
        before = prov.calls
        cached(_changed(base, field))
        assert prov.calls == before + (field in read), field


def test_colour_only_digest_is_unchanged_so_sam_entries_stay_valid() -> None:
    import hashlib

    f = _frame()
    old = hashlib.sha256(str(f.color.shape).encode())
    old.update(f.color.tobytes())
    assert frame_digest(f) == old.hexdigest() == frame_digest(f, ("color",))
    assert frame_digest(f, ("color", "depth")) != old.hexdigest()


def test_sam_reads_colour_and_classical_colour_and_depth() -> None:
    from re0.masks.sam import SamProvider

    assert SamProvider.frame_inputs == ("color",)
    assert CachedProvider(ClassicalProvider(), "/nonexistent").frame_inputs == ("color", "depth")


def test_classical_cache_follows_depth_files_and_depth_scale(tmp_path: Path) -> None:
    """The stale case of the issue: another depth file or another --depth-scale served
    the old classical masks."""
    from re0.scene.config import ReadConfig, SourceConfig
    from re0.scene.readers import open_scene
    from re0.scene.synth import SynthConfig, write_scene

    root = write_scene(
        tmp_path / "room", SynthConfig(seed=5, frames=30, color_size=(60, 80), depth_size=(30, 40))
    )
    read = ReadConfig(frame_step=10, size=(30, 40), min_frames=0)

    def run(scale: float | None) -> tuple[np.ndarray, int]:
        scene = open_scene(root, read, SourceConfig(depth_scale=scale), cloud=False)
        cached = CachedProvider(ClassicalProvider(), tmp_path / "cache")
        labels = cached(scene.load_frame(scene.frame_ids[0]))
        return labels, cached.misses

    first, misses = run(None)
    assert misses == 1
    assert run(None)[1] == 0  # same inputs: a hit
    assert run(2000.0)[1] == 1  # another scale: depth in metres changed
    f0 = open_scene(root, read, SourceConfig(), cloud=False).frame_ids[0]
    png = root / "depth" / f"{f0}.png"
    mm = np.asarray(Image.open(png)).astype(np.uint16)
    Image.fromarray((mm // 2 * 2 + 1).astype(np.uint16)).save(png)  # other depth, same colour
    again, misses = run(None)
    assert misses == 1
    no_cache = ClassicalProvider()(
        open_scene(root, read, SourceConfig(), cloud=False).load_frame(f0)
    )
    np.testing.assert_array_equal(again, no_cache)  # what --no-cache computes
    del first


# --------------------------------------------------------------------------- superpoints


def _cloud(seed: int = 0, n: int = 400) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, 1, size=(n, 3)).astype(np.float32)
    pts[:, 2] *= 0.01  # a noisy floor
    return pts, rng.integers(0, 256, size=(n, 3), dtype=np.uint8)


def test_superpoint_cache_recomputes_for_points_colours_and_graph_settings(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    builds: list[int] = []
    real = sp.superpoints

    def counting(points: np.ndarray, colors: np.ndarray, config: SuperpointConfig) -> np.ndarray:
        builds.append(1)
        return real(points, colors, config)

    monkeypatch.setattr(sp, "superpoints", counting)
    pts, cols = _cloud()
    cfg = SuperpointConfig(min_flat_frac=0.0)
    cached_superpoints(pts, cols, cfg, tmp_path)
    cached_superpoints(pts, cols, cfg, tmp_path)
    assert len(builds) == 1
    moved = pts.copy()
    moved[0, 0] += 0.001
    cached_superpoints(moved, cols, cfg, tmp_path)
    assert len(builds) == 2
    recoloured = cols.copy()
    recoloured[0] ^= 1
    cached_superpoints(pts, recoloured, cfg, tmp_path)
    assert len(builds) == 3
    graph = ("k", "max_distance", "max_normal_angle", "max_curvature", "max_color_diff")
    for name in (*graph, "min_flat_frac"):
        before = len(builds)
        value = getattr(cfg, name)
        other = value + 2 if isinstance(value, int) else (value * 1.5 or 0.1)
        cached_superpoints(pts, cols, dataclasses.replace(cfg, **{name: other}), tmp_path)
        assert len(builds) == before + 1, name
    flat = dataclasses.replace(cfg, min_flat_frac=0.1)
    cached_superpoints(pts, cols, dataclasses.replace(flat, flat_sample=100), tmp_path)
    assert len(builds) == 10
    # The smoothing runs after the cache: its settings share the entry.
    cached_superpoints(pts, cols, dataclasses.replace(cfg, min_majority=0.9), tmp_path)
    assert len(builds) == 10


def test_mesh_segment_cache_recomputes_for_vertices_faces_and_settings(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import re0.lift.mesh_segments as ms

    builds: list[int] = []
    real = ms.mesh_segments

    def counting(*args: object, **kw: object) -> np.ndarray:
        builds.append(1)
        return real(*args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(ms, "mesh_segments", counting)
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], np.float32)
    faces = np.array([[0, 1, 2], [1, 3, 2]], np.int64)
    cols = np.zeros((4, 3), np.uint8)
    cfg = SuperpointConfig()
    cached_superpoints(pts, cols, cfg, tmp_path, faces=faces)
    cached_superpoints(pts, cols, cfg, tmp_path, faces=faces)
    assert len(builds) == 1
    cached_superpoints(pts + np.float32(0.5), cols, cfg, tmp_path, faces=faces)
    cached_superpoints(pts, cols, cfg, tmp_path, faces=faces[:, [0, 2, 1]])
    cached_superpoints(pts, cols, dataclasses.replace(cfg, mesh_k=0.05), tmp_path, faces=faces)
    fewer = dataclasses.replace(cfg, mesh_min_vertices=2)
    cached_superpoints(pts, cols, fewer, tmp_path, faces=faces)
    assert len(builds) == 5


def test_tsdf_cache_recomputes_for_depth_intrinsics_poses_and_settings(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The TSDF segments were keyed by frame ids and poses only: other depth (a changed
    depth file, another --depth-scale) served the old segments."""
    import re0.lift.tsdf as tsdf

    builds: list[int] = []

    def fake(points: np.ndarray, frames: object, *args: object) -> np.ndarray:
        builds.append(len(list(frames)))  # type: ignore[call-overload]
        return np.arange(len(points), dtype=np.int64)

    monkeypatch.setattr(tsdf, "fused_segments", fake)
    pts, cols = _cloud()
    frames = {i: _frame(seed=i) for i in range(4)}

    def run(view: dict[int, Frame], cfg: SuperpointConfig | None = None) -> None:
        cached_fused_segments(
            pts, cols, sorted(view), view.__getitem__, cfg or SuperpointConfig(), tmp_path
        )

    run(frames)
    run(frames)
    assert builds == [4]
    for field in ("depth", "intrinsics", "pose"):
        before = len(builds)
        run({**frames, 2: _changed(frames[2], field)})
        assert len(builds) == before + 1, field
    before = len(builds)
    run({**frames, 2: _changed(frames[2], "color")})  # the TSDF never reads colour
    assert len(builds) == before
    run(frames, SuperpointConfig(fused_voxel=0.03))
    assert len(builds) == before + 1


def test_tsdf_key_reads_frames_with_the_scans_reader(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``read_frame`` keys the entry; ``load_frame`` (which may wait for refined poses)
    is called only to build it."""
    import re0.lift.tsdf as tsdf

    def fake(points: np.ndarray, frames: object, *args: object) -> np.ndarray:
        list(frames)  # type: ignore[call-overload]
        return np.arange(len(points), dtype=np.int64)

    monkeypatch.setattr(tsdf, "fused_segments", fake)
    pts, cols = _cloud()
    frames = {i: _frame(seed=i) for i in range(3)}
    loads: list[int] = []
    keyed: list[int] = []

    def load(i: int) -> Frame:
        loads.append(i)
        return frames[i]

    def read(i: int) -> Frame:
        keyed.append(i)
        return frames[i]

    cfg = SuperpointConfig()
    for _ in range(2):
        cached_fused_segments(pts, cols, [0, 1, 2], load, cfg, tmp_path, read_frame=read)
    assert keyed == [0, 1, 2, 0, 1, 2]
    assert loads == [0, 1, 2]  # built once


# --------------------------------------------------------------------------- embedders


def _fake_text_model(folder: Path) -> Path:
    from re0.semantics.minilm import FILES

    folder.mkdir(parents=True, exist_ok=True)
    for name in FILES:
        (folder / name).write_bytes(name.encode() * 64)
    return folder


def _text_path(text_dir: Path, templates: tuple[str, ...] = ("a photo of a {}.",)) -> Path:
    from re0.semantics.embedders import PackagedEmbedder

    emb = object.__new__(PackagedEmbedder)  # the key alone: no weights loaded
    emb._text_dir = text_dir
    emb._text_hash = None
    emb.templates = templates
    return emb._text_path(["chair", "table"])


@pytest.mark.parametrize("name", ["config.json", "model.safetensors", "tokenizer.json"])
def test_text_embedding_key_hashes_each_model_file(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    memo_fresh_files: None,
    name: str,
) -> None:
    """Keyed by the text model's size only, a same-size model served old embeddings."""
    monkeypatch.setenv("RE0_CACHE_DIR", str(tmp_path / "cache"))
    folder = _fake_text_model(tmp_path / "minilm")
    key = _text_path(folder)
    assert _text_path(folder) == key
    path = folder / name
    st = path.stat()
    data = bytearray(path.read_bytes())
    data[0] ^= 1
    path.write_bytes(bytes(data))  # same size, same mtime: only the bytes differ
    _restore_time(path, st)
    assert path.stat().st_size == st.st_size and path.stat().st_mtime_ns == st.st_mtime_ns
    assert _text_path(folder) != key
    assert _text_path(folder, ("{}",)) != _text_path(folder)  # templates are in the key


def test_classifier_graph_key_is_the_weight_files_hash(
    tmp_path: Path, memo_fresh_files: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    from re0.filehash import sha256_file as file_digest
    from re0.semantics.effnet_onnx import cached_graph_path

    monkeypatch.setenv("RE0_CACHE_DIR", str(tmp_path / "cache"))
    weights = tmp_path / "lite0.pth"
    weights.write_bytes(b"w" * 1000)
    first = cached_graph_path(weights, tmp_path)
    assert file_digest(weights)[:16] in first.name
    assert cached_graph_path(weights, tmp_path) == first
    st = weights.stat()
    weights.write_bytes(b"v" * 1000)
    _restore_time(weights, st)
    assert cached_graph_path(weights, tmp_path) != first


# --------------------------------------------------------------------------- file hashes


def test_hash_memo_is_used_and_an_in_place_rewrite_is_seen(
    tmp_path: Path, memo_fresh_files: None
) -> None:
    f = tmp_path / "data" / "a.bin"
    f.parent.mkdir()
    f.write_bytes(b"a" * 100)
    memo = HashCache(tmp_path / "memo")
    first = memo.digests([f])[0]
    again = HashCache(tmp_path / "memo")
    assert again.digests([f]) == [first] and again.memo_hits == 1 and again.hashed == 0
    st = f.stat()
    with open(f, "r+b") as fh:  # in place: same inode, same size
        fh.write(b"b")
    _restore_time(f, st)
    assert (f.stat().st_ino, f.stat().st_size, f.stat().st_mtime_ns) == (
        st.st_ino,
        st.st_size,
        st.st_mtime_ns,
    )
    third = HashCache(tmp_path / "memo")
    assert third.digests([f]) != [first] and third.hashed == 1


def test_fresh_files_are_not_memoised(tmp_path: Path) -> None:
    f = tmp_path / "a.bin"
    f.write_bytes(b"x")
    HashCache(tmp_path / "memo").digests([f])
    again = HashCache(tmp_path / "memo")
    again.digests([f])
    assert again.hashed == 1  # written just now: hashed afresh (coarse timestamps)


def test_a_corrupt_or_unwritable_memo_only_costs_time(tmp_path: Path) -> None:
    f = tmp_path / "a.bin"
    f.write_bytes(b"x")
    memo_dir = tmp_path / "memo"
    memo_dir.mkdir()
    memo = HashCache(memo_dir)
    (memo_dir / memo._table_file(tmp_path).name).write_text("{not json")
    assert memo.digests([f]) == [filehash.sha256_file(f)]
    blocked = tmp_path / "blocked"
    blocked.write_text("a file where the folder should be")
    assert HashCache(blocked).digests([f]) == [filehash.sha256_file(f)]


def test_batch_fingerprint_follows_contents_not_stats(
    tmp_path: Path, memo_fresh_files: None
) -> None:
    from re0.batch import fingerprint
    from re0.config import RunConfig
    from re0.scene.synth import SynthConfig, write_scene

    root = write_scene(
        tmp_path / "room", SynthConfig(seed=2, frames=12, color_size=(30, 40), depth_size=(15, 20))
    )
    cfg = RunConfig(masks="oracle", embedder="none")
    memo = HashCache(tmp_path / "memo")
    fp = fingerprint(root, cfg, memo)
    n_files = sum(len(files) for _, _, files in os.walk(root))
    rerun = HashCache(tmp_path / "memo")
    assert fingerprint(root, cfg, rerun) == fp
    assert rerun.hashed == 0 and rerun.memo_hits == n_files  # a rerun reads no contents
    pose = root / "pose" / "3.txt"
    st = pose.stat()
    text = pose.read_text()
    digit = next(i for i, c in enumerate(text) if c.isdigit() and c != "9")
    pose.write_text(text[:digit] + str(int(text[digit]) + 1) + text[digit + 1 :])
    _restore_time(pose, st)
    assert pose.stat().st_size == st.st_size and pose.stat().st_mtime_ns == st.st_mtime_ns
    assert fingerprint(root, cfg, HashCache(tmp_path / "memo")) != fp


def test_batch_recomputes_a_scene_whose_file_was_rewritten_in_place(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, memo_fresh_files: None,
    capsys: pytest.CaptureFixture,
) -> None:  # fmt: skip
    """The stale case of the issue: same size, same mtime, other bytes: was 'cached'."""
    from re0.cli import main
    from re0.scene.synth import SynthConfig, write_scene

    monkeypatch.setenv("RE0_CACHE_DIR", str(tmp_path / "cache"))
    scans = tmp_path / "scans"
    root = write_scene(
        scans / "room", SynthConfig(seed=1, frames=30, color_size=(60, 80), depth_size=(30, 40))
    )
    argv = ["batch", str(scans), "--out", str(tmp_path / "out"), "--workers", "1",
            "--masks", "oracle", "--embedder", "none", "--frame-step", "3",
            "--size", "30x40", "--quiet"]  # fmt: skip
    assert main(argv) == 0
    assert "1 computed" in capsys.readouterr().out
    assert main(argv) == 0
    assert "0 computed, 1 cached" in capsys.readouterr().out
    other = root / "pose" / "0.txt"
    ost = other.stat()
    text = other.read_text()
    i = next(j for j, c in enumerate(text) if c.isdigit() and c != "9")
    other.write_text(text[:i] + str(int(text[i]) + 1) + text[i + 1 :])
    _restore_time(other, ost)
    assert (other.stat().st_size, other.stat().st_mtime_ns) == (ost.st_size, ost.st_mtime_ns)
    assert main(argv) == 0
    assert "1 computed, 0 cached" in capsys.readouterr().out
