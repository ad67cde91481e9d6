"""On-disk mask cache: hits avoid recomputation, corrupt entries are recomputed, keys move."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from re0.masks.base import ProviderBase
from re0.masks.cache import CachedProvider, read_label_png, write_label_png
from re0.scene.types import Frame, Intrinsics, SceneError


def make_frame(index: int, seed: int, shape: tuple[int, int] = (24, 32)) -> Frame:
    rng = np.random.default_rng(seed)
    h, w = shape
    return Frame(
        index=index,
        color=rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8),
        depth=np.ones((h, w), np.float32),
        pose=np.eye(4),
        intrinsics=Intrinsics(10.0, 10.0, w / 2, h / 2, w, h),
    )


class CountingProvider(ProviderBase):
    """A tiny fake provider (for the cache only): labels = a threshold of the red channel."""

    name = "fake"

    def __init__(self, tag: str = "a") -> None:
        self.tag = tag
        self.calls = 0
        self.batch_calls = 0

    def cache_key(self) -> str:
        return f"fake-{self.tag}"

    def __call__(self, frame: Frame) -> np.ndarray:
        self.calls += 1
        return (frame.color[..., 0] // 64).astype(np.int32) + 300  # > 255: 16-bit PNG

    def predict_batch(self, frames: list[Frame]) -> list[np.ndarray]:
        self.batch_calls += 1
        return [self(f) for f in frames]


def test_label_png_roundtrip_8_and_16_bit(tmp_path: Path) -> None:
    small = np.array([[0, 1], [2, 255]], dtype=np.int32)
    big = np.array([[0, 1], [2, 65535]], dtype=np.int32)
    write_label_png(tmp_path / "a.png", small)
    write_label_png(tmp_path / "b.png", big)
    np.testing.assert_array_equal(read_label_png(tmp_path / "a.png"), small)
    np.testing.assert_array_equal(read_label_png(tmp_path / "b.png"), big)
    assert read_label_png(tmp_path / "b.png").dtype == np.int32
    with pytest.raises(SceneError):
        write_label_png(tmp_path / "c.png", np.array([[70000]]))
    assert not list(tmp_path.glob(".tmp-*")), "no temporary files left behind"


def test_hit_avoids_recompute(tmp_path: Path) -> None:
    prov = CountingProvider()
    cached = CachedProvider(prov, tmp_path)
    f = make_frame(0, seed=1)
    first = cached(f)
    second = cached(f)
    np.testing.assert_array_equal(first, second)
    assert prov.calls == 1 and cached.hits == 1 and cached.misses == 1
    # A fresh wrapper (a rerun) also hits.
    again = CachedProvider(CountingProvider(), tmp_path)
    np.testing.assert_array_equal(again(f), first)
    assert again.provider.calls == 0  # type: ignore[attr-defined]


def test_batch_computes_only_misses(tmp_path: Path) -> None:
    prov = CountingProvider()
    cached = CachedProvider(prov, tmp_path)
    frames = [make_frame(i, seed=i) for i in range(4)]
    cached(frames[1])
    out = cached.predict_batch(frames)
    assert len(out) == 4
    assert prov.calls == 4  # 1 single + 3 misses in the batch
    assert prov.batch_calls == 1
    for f, lab in zip(frames, out, strict=True):
        np.testing.assert_array_equal(lab, prov(f))


def test_corrupt_entry_is_recomputed(tmp_path: Path) -> None:
    prov = CountingProvider()
    cached = CachedProvider(prov, tmp_path)
    f = make_frame(0, seed=2)
    ref = cached(f)
    path = cached.entry_path(f)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # truncated
    np.testing.assert_array_equal(cached(f), ref)
    assert prov.calls == 2
    np.testing.assert_array_equal(read_label_png(path), ref)  # rewritten
    path.write_bytes(b"not a png")
    cached(f)
    assert prov.calls == 3


def test_key_changes_with_config_and_content(tmp_path: Path) -> None:
    f = make_frame(0, seed=3)
    a = CachedProvider(CountingProvider("a"), tmp_path)
    b = CachedProvider(CountingProvider("b"), tmp_path)
    assert a.entry_path(f) != b.entry_path(f)
    a(f)
    b(f)
    assert b.provider.calls == 1  # type: ignore[attr-defined]
    g = make_frame(0, seed=4)  # same index, other content
    assert a.entry_path(f) != a.entry_path(g)
    small = make_frame(0, seed=3, shape=(12, 16))
    assert a.entry_path(f) != a.entry_path(small)


def test_no_cache_forces_compute(tmp_path: Path) -> None:
    f = make_frame(0, seed=5)
    CachedProvider(CountingProvider(), tmp_path)(f)
    prov = CountingProvider()
    forced = CachedProvider(prov, tmp_path, enabled=False)
    forced(f)
    forced(f)
    assert prov.calls == 2


class MatesProvider(CountingProvider):
    """Like ``sam``'s tiling: a frame's labels depend on the frames computed with it."""

    frames_per_encoder = 3
    batch_dependent = True

    def __call__(self, frame: Frame) -> np.ndarray:
        return self.predict_batch([frame])[0]

    def predict_batch(self, frames: list[Frame]) -> list[np.ndarray]:
        self.batch_calls += 1
        self.calls += len(frames)
        mates = sum(int(f.color[0, 0, 0]) for f in frames)
        return [(f.color[..., 0] // 64).astype(np.int32) + mates for f in frames]


def test_batch_dependent_masks_do_not_depend_on_cache_history(tmp_path: Path) -> None:
    frames = [make_frame(i, seed=i) for i in range(7)]
    fresh = (
        MatesProvider().predict_batch(frames[0:3])
        + MatesProvider().predict_batch(frames[3:6])
        + MatesProvider().predict_batch(frames[6:7])
    )
    # History: one frame cached alone, then a run over every other frame.
    prov = MatesProvider()
    cached = CachedProvider(prov, tmp_path)
    cached(frames[4])
    cached.predict_batch(frames[::2])
    # The full run gives exactly what a fresh run gives, chunk by chunk.
    out = cached.predict_batch(frames)
    for a, b in zip(out, fresh, strict=True):
        np.testing.assert_array_equal(a, b)
    # ...and a rerun is all hits.
    calls = prov.calls
    again = cached.predict_batch(frames)
    assert prov.calls == calls and cached.hits >= len(frames)
    for a, b in zip(again, fresh, strict=True):
        np.testing.assert_array_equal(a, b)
