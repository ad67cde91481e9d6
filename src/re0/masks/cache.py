"""On-disk mask cache and the label-PNG format shared with ``precomputed:DIR``.

A cache entry is one label PNG, named by a key over

- the provider's :meth:`cache_key` (for ``sam``: the hash of the ONNX files plus every
  config field), and
- the frame's content: the sha256 of each frame field the provider reads, as it declares
  in ``frame_inputs`` (:data:`FRAME_FIELDS`; a provider that declares nothing is taken
  to read them all): the colour at the processing resolution with its shape (so the same
  image at another ``--size`` is another entry), the depth in metres at that resolution
  (so another depth file or ``--depth-scale`` is another entry), the intrinsics, the
  pose, the frame number. ``sam`` reads the colour only, ``classical`` colour and depth.

So rerunning segmentation (or changing 3D settings) never recomputes masks, while any
change to the model, the provider config or the frame invalidates exactly its entries.
Writes are atomic (temporary file + :func:`os.replace`), and reads are validated: an
entry that fails to decode or has the wrong shape is recomputed and rewritten.

Label PNGs: uint16 (``I;16``) label images, 0 = background; uint8 when every id is
below 256. :func:`read_label_png` reads either back as int32.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from re0.masks.base import MaskProvider
from re0.scene.types import Frame, SceneError


def default_cache_dir() -> Path:
    """``$RE0_CACHE_DIR`` or ``~/.cache/re0/masks``."""
    env = os.environ.get("RE0_CACHE_DIR")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "re0" / "masks"


def write_label_png(path: str | os.PathLike[str], labels: np.ndarray) -> None:
    """Write an ``(H, W)`` label image as a PNG, atomically.

    Parameters
    ----------
    path : path-like
        Destination; parent folders are created.
    labels : (H, W) integer array
        Ids in 0..65535 (0 = background).

    Raises
    ------
    SceneError
        If ids are negative or above 65535 (not representable in a 16-bit PNG).
    """
    lab = np.asarray(labels)
    if lab.ndim != 2:
        raise SceneError(f"label image for {path} must be 2-D, got shape {lab.shape}")
    lo, hi = (int(lab.min()), int(lab.max())) if lab.size else (0, 0)
    if lo < 0 or hi > 65535:
        raise SceneError(f"label ids {lo}..{hi} for {path} do not fit a 16-bit PNG")
    img = (
        Image.fromarray(lab.astype(np.uint8))
        if hi < 256
        else Image.fromarray(lab.astype(np.uint16))
    )
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".png", dir=dest.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            img.save(f, format="PNG")
        # Readers never see a partial file: the rename is atomic on one filesystem.
        os.replace(tmp, dest)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_label_png(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a label PNG (8- or 16-bit greyscale) as an ``(H, W)`` int32 array.

    Raises
    ------
    SceneError
        If the file is missing, truncated, or not a single-channel image.
    """
    try:
        with Image.open(path) as img:
            img.load()
            arr = np.asarray(img)
    except (OSError, ValueError, SyntaxError) as e:
        raise SceneError(f"cannot read label image {path}: {e}") from e
    if arr.ndim != 2:
        raise SceneError(f"label image {path} has shape {arr.shape}, expected (H, W)")
    return arr.astype(np.int32)


#: The frame fields a provider may declare in ``frame_inputs``, in hashing order.
FRAME_FIELDS = ("color", "depth", "intrinsics", "pose", "index")


def frame_inputs(provider: object) -> tuple[str, ...]:
    """The frame fields ``provider`` declares it reads (``frame_inputs``), in
    :data:`FRAME_FIELDS` order; all of them when it declares none (never too few)."""
    declared = getattr(provider, "frame_inputs", None)
    if declared is None:
        return FRAME_FIELDS
    unknown = set(declared) - set(FRAME_FIELDS)
    if unknown:
        raise ValueError(
            f"mask provider {getattr(provider, 'name', provider)!r}: frame_inputs "
            f"{sorted(unknown)} not among {FRAME_FIELDS}"
        )
    return tuple(f for f in FRAME_FIELDS if f in declared)


def _array(h: Any, tag: str, arr: np.ndarray) -> None:
    a = np.ascontiguousarray(arr)
    h.update(f"|{tag}:{a.dtype.str}{a.shape}|".encode())
    h.update(a.tobytes())


def frame_digest(frame: Frame, fields: Sequence[str] = ("color",)) -> str:
    """sha256 of the frame's ``fields`` (:data:`FRAME_FIELDS`) at the processing
    resolution, shapes included. The colour alone hashes as it always has (entries of
    colour-only providers made before depth was keyed stay valid); every other field
    adds its dtype, shape and bytes (depth in metres: a scale change shows)."""
    color = np.ascontiguousarray(frame.color, dtype=np.uint8)
    h = hashlib.sha256(str(color.shape).encode())
    if "color" in fields:
        h.update(color.tobytes())
    else:
        h.update(b"|no-color|")
    if "depth" in fields:
        _array(h, "depth", frame.depth)
    if "intrinsics" in fields:
        k = frame.intrinsics
        vals = (float(k.fx), float(k.fy), float(k.cx), float(k.cy), int(k.width), int(k.height))
        h.update(f"|intrinsics:{vals!r}|".encode())
    if "pose" in fields:
        _array(h, "pose", np.asarray(frame.pose, np.float64))
    if "index" in fields:
        h.update(f"|index:{int(frame.index)}|".encode())
    return h.hexdigest()


class CachedProvider:
    """Wrap any :class:`~re0.masks.base.MaskProvider` with the on-disk mask cache.

    Parameters
    ----------
    provider : MaskProvider
        The provider; its ``cache_key()`` must change whenever its output would.
    cache_dir : path-like, optional
        Cache root (default :func:`default_cache_dir`). Entries live in
        ``cache_dir / <sanitised cache_key> / <first 2 hex> / <digest>.png``.
    enabled : bool
        ``False`` (``--no-cache``): always compute, and overwrite the entries.

    Attributes
    ----------
    hits, misses : int
        Counters, for reports and tests.
    """

    def __init__(
        self,
        provider: MaskProvider,
        cache_dir: str | os.PathLike[str] | None = None,
        enabled: bool = True,
    ) -> None:
        self.provider = provider
        self.name = provider.name
        self.cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        self.enabled = enabled
        self.hits = 0
        self.misses = 0
        self.frame_inputs = frame_inputs(provider)
        key = provider.cache_key()
        # The key becomes a folder name: keep it readable but filesystem-safe.
        safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in key)[:80]
        self._dir = self.cache_dir / f"{safe}-{hashlib.sha256(key.encode()).hexdigest()[:12]}"

    def cache_key(self) -> str:
        """The wrapped provider's key (the cache is transparent)."""
        return self.provider.cache_key()

    def frame_prompts(self, frame: Frame) -> np.ndarray | None:
        """The wrapped provider's point prompts of ``frame`` (None when it has none of
        its own to show: see :class:`~re0.masks.base.MaskProvider`)."""
        fn = getattr(self.provider, "frame_prompts", None)
        return None if fn is None else fn(frame)

    @property
    def frames_per_encoder(self) -> int:
        """Passthrough of the wrapped provider's natural batch size (1 if it has none)."""
        return int(self.provider.frames_per_encoder)

    @property
    def batch_dependent(self) -> bool:
        """The wrapped provider's masks of a frame depend on the frames computed with it
        (``sam`` tiles several frames into one encoder input, and the encoder sees across
        tile borders)."""
        return bool(self.provider.batch_dependent)

    def digest(self, frame: Frame) -> str:
        """The frame's content hash over the fields the provider reads."""
        return frame_digest(frame, self.frame_inputs)

    def entry_path(self, frame: Frame, batch: Sequence[Frame] | None = None) -> Path:
        """Where the frame's label image is cached. For a batch-dependent provider the
        entry also names the batch the frame was computed in (``[frame]`` when None), so
        a cache hit always returns what a fresh run of the same frame selection would."""
        d = self.digest(frame)
        mates = [self.digest(f) for f in batch] if batch is not None else [d]
        return self._path(d, mates)

    def _path(self, digest: str, mates: Sequence[str]) -> Path:
        """Entry for a frame digest; ``mates``: the digests of its batch (used only when
        the provider is batch-dependent)."""
        if self.batch_dependent:
            digest = hashlib.sha256(f"{digest}@{'|'.join(mates)}".encode()).hexdigest()
        return self._dir / digest[:2] / f"{digest}.png"

    def _load(self, frame: Frame, path: Path | None = None) -> np.ndarray | None:
        if not self.enabled:
            return None
        path = path or self.entry_path(frame)
        if not path.is_file():
            return None
        try:
            labels = read_label_png(path)
        except SceneError:
            return None  # truncated / corrupt: recompute and overwrite
        if labels.shape != frame.color.shape[:2]:
            return None
        return labels

    def _store(self, frame: Frame, labels: np.ndarray, path: Path | None = None) -> None:
        write_label_png(path or self.entry_path(frame), labels)

    def __call__(self, frame: Frame) -> np.ndarray:
        """Cached label image of one frame."""
        hit = self._load(frame)
        if hit is not None:
            self.hits += 1
            return hit
        self.misses += 1
        labels = np.asarray(self.provider(frame), dtype=np.int32)
        self._store(frame, labels)
        return labels

    def predict_batch(self, frames: Sequence[Frame]) -> list[np.ndarray]:
        """Cached label images of several frames; only the misses are computed.

        Misses go to the provider's ``predict_batch`` in one call when it has one (so
        ``sam`` still tiles them into shared encoder runs), else frame by frame. For a
        batch-dependent provider the frames are taken in chunks of its natural batch
        size, and a chunk with any miss is computed whole: the masks then never depend
        on what the cache happened to hold.
        """
        if self.batch_dependent:
            size = max(1, self.frames_per_encoder)
            out_b: list[np.ndarray] = []
            for start in range(0, len(frames), size):
                out_b.extend(self._chunk(list(frames[start : start + size])))
            return out_b
        out: list[np.ndarray | None] = [self._load(f) for f in frames]
        miss = [i for i, o in enumerate(out) if o is None]
        self.hits += len(frames) - len(miss)
        self.misses += len(miss)
        if miss:
            results = self.provider.predict_batch([frames[i] for i in miss])
            for i, lab in zip(miss, results, strict=True):
                lab = np.asarray(lab, dtype=np.int32)
                self._store(frames[i], lab)
                out[i] = lab
        return [o for o in out if o is not None]

    def _chunk(self, chunk: list[Frame]) -> list[np.ndarray]:
        """One encoder batch of a batch-dependent provider: all hits, or computed whole."""
        digests = [self.digest(f) for f in chunk]  # hashed once, not once per batch-mate
        paths = [self._path(d, digests) for d in digests]
        got = [self._load(f, p) for f, p in zip(chunk, paths, strict=True)]
        if all(g is not None for g in got):
            self.hits += len(chunk)
            return [g for g in got if g is not None]
        self.misses += len(chunk)
        results = self.provider.predict_batch(chunk)
        labels = [np.asarray(lab, dtype=np.int32) for lab in results]
        for f, lab, p in zip(chunk, labels, paths, strict=True):
            self._store(f, lab, p)
        return labels
