"""ScanNet's raw ``.sens`` container (SensReader version 4), read in place and written.

::

    SCENE/SCENE.sens                 header + every frame (pose, timestamps, JPEG, zlib)
    SCENE/SCENE_vh_clean_2.ply       the point cloud (or the one .ply present)

Layout of the file (little-endian, as ScanNet's SensReader writes it on x86)::

    header  version uint32 (4), strlen uint64, sensor name (strlen bytes),
            intrinsic_color, extrinsic_color, intrinsic_depth, extrinsic_depth
            (each 4 x 4 float32, row-major), colour compression int32 (0 raw,
            1 png, 2 jpeg), depth compression int32 (0 raw_ushort, 1 zlib_ushort,
            2 occi_ushort), colour width, height, depth width, height (uint32),
            depth shift float32 (units per metre, 1000), frame count uint64
    frame   camera_to_world 4 x 4 float32, timestamp_color uint64,
            timestamp_depth uint64, colour byte count uint64, depth byte count
            uint64, the colour bytes, the depth bytes

Opening a scan makes one pass over the frame headers (each read with a seek over the
payloads, so a 4 GB scan costs a few thousand 96-byte reads and no decoding) and keeps
an offset index; the poses come with it. A frame's colour and depth are
:class:`~re0.scene.types.FrameBlob` objects that read their bytes at the recorded offset
and decompress only when the frame is loaded, so the frame step decides what is
decoded, and memory does not grow with the file.
"""

from __future__ import annotations

import struct
import threading
import zlib
from collections.abc import Iterable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from re0.scene.config import ReadConfig, SourceConfig
from re0.scene.listing import FrameEntry, FrameListing
from re0.scene.types import FrameBlob, Intrinsics, SceneError

SENS_VERSION = 4

COLOR_COMPRESSION = {0: "raw", 1: "png", 2: "jpeg"}
DEPTH_COMPRESSION = {0: "raw_ushort", 1: "zlib_ushort", 2: "occi_ushort"}
#: Depth codecs this reader decodes (OCCI is a Kinect SDK codec with no open decoder).
DEPTH_DECODED = (0, 1)

_MATRICES = struct.Struct("<64f")
_TAIL = struct.Struct("<iiIIIIfQ")
_FRAME = struct.Struct("<16fQQQQ")
#: Longest sensor name accepted: a longer one means the header is not a .sens header.
_MAX_NAME = 1 << 16


@dataclass(frozen=True)
class SensIndex:
    """A ``.sens`` file's header and where each frame's bytes lie (no pixels)."""

    path: Path
    sensor: str
    color_k: np.ndarray
    """(4, 4) float32 colour intrinsics at ``color_size``."""
    depth_k: np.ndarray
    """(4, 4) float32 depth intrinsics at ``depth_size``."""
    color_compression: int
    depth_compression: int
    color_size: tuple[int, int]
    """(width, height)."""
    depth_size: tuple[int, int]
    depth_shift: float
    """Depth units per metre."""
    poses: np.ndarray
    """(F, 4, 4) float32 camera-to-world as stored (ScanNet marks lost tracking -inf)."""
    color_at: np.ndarray
    """(F,) int64 file offset of each frame's colour bytes."""
    color_bytes: np.ndarray
    depth_at: np.ndarray
    depth_bytes: np.ndarray

    @property
    def frames(self) -> int:
        return int(self.poses.shape[0])


def _read_exact(f: object, n: int, path: Path, what: str) -> bytes:
    data = f.read(n)  # type: ignore[attr-defined]
    if len(data) != n:
        raise SceneError(f"{path}: truncated .sens file ({what}: {len(data)} of {n} bytes)")
    return bytes(data)


def read_sens_index(path: Path) -> SensIndex:
    """Read the header and every frame header of a ``.sens`` file (no payload).

    Raises
    ------
    SceneError
        One line naming the file: not a version-4 ``.sens``, an unknown or unsupported
        compression type, impossible sizes, or a file shorter than its frames claim.
    """
    try:
        size = path.stat().st_size
        # Unbuffered: every read below is one header, so a buffer would only read
        # payload bytes that are skipped anyway.
        f = path.open("rb", buffering=0)
    except OSError as err:
        raise SceneError(f"{path}: cannot read ({err.strerror or err})") from err
    with f:
        (version,) = struct.unpack("<I", _read_exact(f, 4, path, "version"))
        if version != SENS_VERSION:
            raise SceneError(
                f"{path}: .sens version {version}, expected {SENS_VERSION} (ScanNet SensReader)"
            )
        (strlen,) = struct.unpack("<Q", _read_exact(f, 8, path, "sensor name length"))
        if strlen > _MAX_NAME:
            raise SceneError(f"{path}: corrupt .sens header (sensor name of {strlen} bytes)")
        sensor = _read_exact(f, strlen, path, "sensor name").decode("utf-8", "replace")
        mats = np.array(_MATRICES.unpack(_read_exact(f, _MATRICES.size, path, "header")))
        mats = mats.astype(np.float32).reshape(4, 4, 4)
        ccomp, dcomp, cw, ch, dw, dh, shift, n = _TAIL.unpack(
            _read_exact(f, _TAIL.size, path, "header")
        )
        if ccomp not in COLOR_COMPRESSION:
            raise SceneError(
                f"{path}: unknown colour compression type {ccomp} (expected 0 raw, 1 png, 2 jpeg)"
            )
        if dcomp not in DEPTH_DECODED:
            known = (
                f" ({DEPTH_COMPRESSION[dcomp]}) is not supported"
                if dcomp in DEPTH_COMPRESSION
                else " is unknown"
            )
            raise SceneError(
                f"{path}: depth compression type {dcomp}{known} (expected 0 raw_ushort or "
                "1 zlib_ushort)"
            )
        if min(cw, ch, dw, dh) == 0:
            raise SceneError(f"{path}: image size {cw}x{ch} colour, {dw}x{dh} depth in the header")
        if not (np.isfinite(shift) and shift > 0):
            raise SceneError(f"{path}: depth shift {shift} in the header, must be positive")
        pos = f.tell()
        if n == 0:
            raise SceneError(f"{path}: no frames")
        if n > (size - pos) // _FRAME.size:
            raise SceneError(
                f"{path}: truncated .sens file (header says {n} frames, the file holds at "
                f"most {(size - pos) // _FRAME.size})"
            )
        poses = np.empty((n, 16), np.float32)
        offsets = np.empty((n, 4), np.int64)
        for i in range(n):  # one small read per frame: the payloads are seeked over
            f.seek(pos)
            raw = f.read(_FRAME.size)
            if len(raw) != _FRAME.size:
                raise SceneError(f"{path}: truncated .sens file (frame {i} of {n}: no header)")
            vals = _FRAME.unpack(raw)
            poses[i] = vals[:16]
            nc, nd = vals[18], vals[19]
            at = pos + _FRAME.size
            end = at + nc + nd
            if end > size:
                raise SceneError(
                    f"{path}: truncated .sens file (frame {i} of {n} needs bytes up to {end}, "
                    f"the file has {size})"
                )
            offsets[i] = (at, nc, at + nc, nd)
            pos = end
    return SensIndex(
        path=path,
        sensor=sensor,
        color_k=mats[0],
        depth_k=mats[2],
        color_compression=int(ccomp),
        depth_compression=int(dcomp),
        color_size=(int(cw), int(ch)),
        depth_size=(int(dw), int(dh)),
        depth_shift=float(shift),
        poses=poses.reshape(n, 4, 4),
        color_at=offsets[:, 0],
        color_bytes=offsets[:, 1],
        depth_at=offsets[:, 2],
        depth_bytes=offsets[:, 3],
    )


def _read_at(path: Path, offset: int, size: int) -> bytes:
    """``size`` bytes of ``path`` at ``offset`` (each call opens the file, so loaders in
    several threads never share a file position)."""
    with path.open("rb", buffering=0) as f:
        f.seek(offset)
        data = f.read(size)
    if len(data) != size:
        raise SceneError(f"{path}: truncated .sens file ({len(data)} of {size} bytes at {offset})")
    return bytes(data)


def _inflate(data: bytes) -> bytes:
    """zlib-decompress one depth frame (a function of its own so tests can count calls)."""
    return zlib.decompress(data)


class SensFrames:
    """Reads one frame's colour or depth from an indexed ``.sens`` on demand."""

    def __init__(self, index: SensIndex) -> None:
        self.index = index
        # The first used frame's depth is decoded for its size and again when it loads;
        # keeping the last one decoded makes that one decode.
        self._last: tuple[int, np.ndarray] | None = None
        self._lock = threading.Lock()

    def color(self, i: int) -> bytes | np.ndarray:
        ix = self.index
        data = _read_at(ix.path, int(ix.color_at[i]), int(ix.color_bytes[i]))
        if ix.color_compression != 0:
            return data  # JPEG or PNG bytes: decoded by the image reader, drafted to size
        w, h = ix.color_size
        if len(data) != w * h * 3:
            raise SceneError(
                f"{ix.path}: frame {i} colour: {len(data)} bytes, a raw {w}x{h} RGB image "
                f"has {w * h * 3}"
            )
        return np.frombuffer(data, np.uint8).reshape(h, w, 3)

    def depth(self, i: int) -> np.ndarray:
        with self._lock:
            if self._last is not None and self._last[0] == i:
                return self._last[1]
        ix = self.index
        data = _read_at(ix.path, int(ix.depth_at[i]), int(ix.depth_bytes[i]))
        if ix.depth_compression == 1:
            try:
                data = _inflate(data)
            except zlib.error as err:
                raise SceneError(f"{ix.path}: frame {i} depth: corrupt zlib data ({err})") from err
        w, h = ix.depth_size
        if len(data) != w * h * 2:
            raise SceneError(
                f"{ix.path}: frame {i} depth: {len(data)} bytes, a {w}x{h} uint16 image has "
                f"{w * h * 2}"
            )
        arr = np.frombuffer(data, "<u2").reshape(h, w)
        with self._lock:
            self._last = (i, arr)
        return arr


def _camera(path: Path, k: np.ndarray, size: tuple[int, int], what: str) -> Intrinsics:
    fx, fy, cx, cy = (float(v) for v in (k[0, 0], k[1, 1], k[0, 2], k[1, 2]))
    if not (np.isfinite([fx, fy, cx, cy]).all() and fx > 0 and fy > 0):
        raise SceneError(f"{path}: {what} intrinsics in the header: focal lengths must be positive")
    return Intrinsics(fx, fy, cx, cy, size[0], size[1])


def find_sens(root: Path) -> Path | None:
    """The ``.sens`` a path names: itself, ``<folder>/<folder>.sens``, or the only
    ``.sens`` in the folder (None when there is none)."""
    if root.suffix.lower() == ".sens":
        return root if root.is_file() else None
    if not root.is_dir():
        return None
    own = root / f"{root.name}.sens"
    if own.is_file():
        return own
    cands = sorted(root.glob("*.sens"))
    if len(cands) > 1:
        names = ", ".join(p.name for p in cands)
        raise SceneError(f"{root}: several .sens files ({names}); give the one to read")
    return cands[0] if cands else None


class SensLayout:
    """ScanNet .sens: SCENE/SCENE.sens (+ SCENE_vh_clean_2.ply), or the .sens path."""

    def detect(self, root: Path) -> bool:
        try:
            return find_sens(root) is not None
        except SceneError:
            return True  # several: list_frames says which

    def list_frames(self, root: Path, read: ReadConfig, source: SourceConfig) -> FrameListing:
        path = find_sens(root)
        if path is None:
            raise SceneError(f"{root}: no .sens file (expected {root.name}.sens)")
        index = read_sens_index(path)
        frames = SensFrames(index)
        color_k = _camera(path, index.color_k, index.color_size, "colour")
        depth_k = _camera(path, index.depth_k, index.depth_size, "depth")
        poses = index.poses.astype(np.float64)
        name = path.name
        entries = [
            FrameEntry(
                i,
                FrameBlob(f"{name}: frame {i} colour", partial(frames.color, i)),
                FrameBlob(f"{name}: frame {i} depth", partial(frames.depth, i)),
                poses[i],
            )
            for i in range(index.frames)
        ]

        def cams(csize: tuple[int, int], dsize: tuple[int, int]) -> tuple[Intrinsics, Intrinsics]:
            # The header's sizes are those of the stored images; scaling is the identity
            # unless a frame disagrees, which the loader then reports.
            return color_k.scaled(*csize), depth_k.scaled(*dsize)

        return FrameListing(
            root=path.parent,
            name=path.stem,
            entries=entries,
            cameras=cams,
            depth_scale=index.depth_shift,
        )


# --------------------------------------------------------------------------- writing


def _k4(k: Intrinsics) -> np.ndarray:
    m = np.eye(4, dtype=np.float32)
    m[:3, :3] = k.matrix()
    return m


def encode_depth(depth: np.ndarray, level: int = 1) -> bytes:
    """(h, w) uint16 depth -> ``zlib_ushort`` bytes (level 1: noisy depth barely
    compresses better at higher levels, and it is several times faster)."""
    return zlib.compress(np.ascontiguousarray(depth, "<u2").tobytes(), level)


def write_sens(
    path: Path | str,
    frames: Iterable[tuple[np.ndarray, bytes, bytes]],
    *,
    color_k: Intrinsics,
    depth_k: Intrinsics,
    depth_shift: float = 1000.0,
    sensor: str = "re0 synthetic",
    color_compression: int = 2,
    depth_compression: int = 1,
) -> int:
    """Write a version-4 ``.sens`` of already encoded frames.

    Parameters
    ----------
    frames : iterable of (pose, colour bytes, depth bytes)
        Camera-to-world 4 x 4 (stored float32), the colour as ``color_compression``
        says (JPEG bytes by default) and the depth as ``depth_compression`` says
        (:func:`encode_depth` by default).
    color_k, depth_k : Intrinsics
        The cameras; their sizes are the header's image sizes.

    Returns
    -------
    int
        The number of frames written (the header's count is patched in at the end, so
        ``frames`` may be a generator).
    """
    path = Path(path)
    name = sensor.encode()
    eye = np.eye(4, dtype=np.float32)
    mats = np.stack([_k4(color_k), eye, _k4(depth_k), eye]).astype("<f4")
    n = 0
    with path.open("wb") as f:
        f.write(struct.pack("<IQ", SENS_VERSION, len(name)) + name + mats.tobytes())
        tail = (color_compression, depth_compression, color_k.width, color_k.height,
                depth_k.width, depth_k.height, depth_shift)  # fmt: skip
        count_at = f.tell() + _TAIL.size - 8
        f.write(_TAIL.pack(*tail, 0))
        for pose, color, depth in frames:
            stamp = n * 33_333  # microseconds at 30 Hz, as the Structure sensor logs
            head = _FRAME.pack(*np.asarray(pose, np.float32).ravel(), stamp, stamp,
                               len(color), len(depth))  # fmt: skip
            f.write(head + color + depth)
            n += 1
        f.seek(count_at)
        f.write(struct.pack("<Q", n))
    return n
