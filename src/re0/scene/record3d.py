"""Record3D's ``.r3d`` export, read from the zip without unpacking it
(``docs/formats.md``).

::

    SCENE.r3d (a zip)   metadata       JSON: K, w, h, dw, dh, poses, perFrameIntrinsicCoeffs
                        rgbd/N.jpg     colour frame N (w x h)
                        rgbd/N.depth   LZFSE-compressed float32 metres, dh x dw (NaN: none)
                        rgbd/N.conf    LZFSE-compressed uint8 ARKit confidence 0/1/2

Conventions, as Record3D's readers have them (nerfstudio's ``record3d_utils.py``, viser's
``Record3dLoader``): ``K`` is the colour camera at ``w`` x ``h``, stored column-major
(``[fx, 0, 0, 0, fy, 0, cx, cy, 1]``); ``perFrameIntrinsicCoeffs`` (``[fx, fy, cx, cy]``
per frame), where present, replaces it frame by frame. ``poses`` are ``[qx, qy, qz, qw,
tx, ty, tz]`` camera-to-world in ARKit (OpenGL) camera axes. Depth shares the colour
camera's field of view at its lower resolution. Depth whose confidence is below
:data:`re0.scene.capture.MIN_CONFIDENCE` is dropped. Frame N is ``rgbd/N.jpg`` with pose
``poses[N]``.

A folder holding one ``.r3d`` or the ``.r3d`` path itself; a cloud beside it (the
folder's one ``.ply``, or ``<stem>.ply`` beside a named ``.r3d``) is used, else one is
fused from depth.
"""

from __future__ import annotations

import os
import threading
import zipfile
import zlib
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from re0.scene.capture import confident, frame_number, numbers, opengl_pose, parse_json, pinhole
from re0.scene.config import ReadConfig, SourceConfig
from re0.scene.listing import FrameEntry, FrameListing, shared_fov
from re0.scene.types import FrameBlob, Intrinsics, SceneError


def r3d_file(root: Path) -> Path | None:
    """The ``.r3d`` a path names: itself, or the only one in a folder."""
    if root.is_file():
        return root if root.suffix.lower() == ".r3d" else None
    if not root.is_dir():
        return None
    found = [p for p in root.glob("*.r3d") if p.is_file()] + [
        p for p in root.glob("*.R3D") if p.is_file()
    ]
    return found[0] if len(set(found)) == 1 else None


class R3dArchive:
    """Members of one ``.r3d`` zip, read on demand. The zip is opened once per process
    (a forked worker opens its own: a shared file offset would interleave reads) and
    read under a lock, so frames may load from threads."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._zip: zipfile.ZipFile | None = None
        self._pid = -1
        self._lock = threading.Lock()

    def _open(self) -> zipfile.ZipFile:
        if self._zip is None or self._pid != os.getpid():
            try:
                self._zip = zipfile.ZipFile(self.path)
            except FileNotFoundError as err:
                raise SceneError(f"{self.path}: missing") from err
            except (zipfile.BadZipFile, OSError, EOFError) as err:
                raise SceneError(
                    f"{self.path}: not a readable .r3d (zip) file, truncated? ({err})"
                ) from err
            self._pid = os.getpid()
        return self._zip

    def names(self) -> list[str]:
        with self._lock:
            return self._open().namelist()

    def read(self, member: str) -> bytes:
        with self._lock:
            z = self._open()
            try:
                return z.read(member)
            except KeyError as err:
                raise SceneError(f"{self.path}: no member {member!r}") from err
            except (zipfile.BadZipFile, OSError, EOFError, zlib.error) as err:
                raise SceneError(
                    f"{self.path}: {member} is unreadable, truncated? ({err})"
                ) from err


def _lzfse(archive: R3dArchive, member: str, dtype: type, shape: tuple[int, int]) -> np.ndarray:
    """A member decompressed with LZFSE into a (h, w) array of ``dtype``."""
    import liblzfse  # pyliblzfse: imported here, so only .r3d reading needs it

    raw = archive.read(member)
    try:
        data = liblzfse.decompress(raw)
    except Exception as err:  # noqa: BLE001 - the binding raises its own error types
        raise SceneError(f"{archive.path}: {member} is not LZFSE data ({err})") from err
    want = shape[0] * shape[1] * np.dtype(dtype).itemsize
    if len(data) != want:
        raise SceneError(
            f"{archive.path}: {member} holds {len(data)} bytes, expected {want} for "
            f"{shape[1]}x{shape[0]} {np.dtype(dtype).name} (metadata dw, dh)"
        )
    return np.frombuffer(data, dtype=dtype).reshape(shape)


class _Depth:
    """Frame N's depth in metres, low-confidence pixels set to 0 (a FrameBlob's read)."""

    def __init__(self, archive: R3dArchive, n: int, shape: tuple[int, int], conf: bool):
        self.archive, self.n, self.shape, self.conf = archive, n, shape, conf

    def __call__(self) -> np.ndarray:
        depth = _lzfse(self.archive, f"rgbd/{self.n}.depth", np.float32, self.shape)
        depth = np.nan_to_num(depth, nan=0.0, posinf=0.0, neginf=0.0)
        if self.conf:
            conf = _lzfse(self.archive, f"rgbd/{self.n}.conf", np.uint8, self.shape)
            depth = confident(depth, conf, f"{self.archive.path}: rgbd/{self.n}.conf")
        return depth


def _int(meta: dict[str, Any], key: str, path: Path) -> int:
    val = meta.get(key)
    if not isinstance(val, int) or val <= 0:
        raise SceneError(f"{path}: metadata {key!r} must be a positive integer, got {val!r}")
    return val


def _poses(meta: dict[str, Any], path: Path) -> tuple[np.ndarray, list[str | None]]:
    """Camera-to-world poses (OpenCV axes) and why each is unusable (None when fine)."""
    raw = meta.get("poses")
    if not isinstance(raw, list) or not raw:
        raise SceneError(f"{path}: metadata 'poses' must be a non-empty list")
    q = numbers(raw, 7 * len(raw), "metadata 'poses' (qx qy qz qw tx ty tz rows)", path)
    q = q.reshape(-1, 7)
    norm = np.linalg.norm(q[:, :4], axis=1)
    # A quaternion far from unit length is a broken pose, not one to normalise.
    ok = np.isfinite(q).all(axis=1) & (np.abs(norm - 1.0) < 1e-2)
    problems = [
        None if good else f"{path}: metadata poses[{i}] is not a unit quaternion and position"
        for i, good in enumerate(ok)
    ]
    from scipy.spatial.transform import Rotation

    poses = np.full((len(q), 4, 4), np.nan)
    if ok.any():
        m = np.zeros((int(ok.sum()), 4, 4))
        m[:, :3, :3] = Rotation.from_quat(q[ok, :4] / norm[ok, None]).as_matrix()
        m[:, :3, 3] = q[ok, 4:]
        m[:, 3, 3] = 1.0
        poses[ok] = m
    return np.stack([opengl_pose(p) for p in poses]), problems


def _k(meta: dict[str, Any], w: int, h: int, path: Path) -> Intrinsics:
    k = numbers(meta.get("K"), 9, "metadata 'K'", path).reshape(3, 3).T  # column-major
    fx, fy, cx, cy = float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])
    pinhole(fx, fy, cx, cy, "metadata 'K': ", path)
    return Intrinsics(fx, fy, cx, cy, w, h)


class Record3dLayout:
    """Record3D .r3d zip (metadata + rgbd/N.jpg, N.depth, N.conf)."""

    def detect(self, root: Path) -> bool:
        return r3d_file(root) is not None

    def list_frames(self, root: Path, read: ReadConfig, source: SourceConfig) -> FrameListing:
        path = r3d_file(root)
        if path is None:
            raise SceneError(f"{root}: no .r3d file (or several)")
        archive = R3dArchive(path)
        names = set(archive.names())
        meta = parse_json(archive.read("metadata"), f"{path}: metadata")
        if not isinstance(meta, dict):
            raise SceneError(f"{path}: metadata must be a JSON object")
        w, h = _int(meta, "w", path), _int(meta, "h", path)
        shape = (_int(meta, "dh", path), _int(meta, "dw", path))
        k = _k(meta, w, h, path)
        poses, problems = _poses(meta, path)
        per_frame = meta.get("perFrameIntrinsicCoeffs")
        coeffs = None
        if per_frame is not None:
            coeffs = numbers(per_frame, 4 * len(per_frame), "perFrameIntrinsicCoeffs", path)
            coeffs = coeffs.reshape(-1, 4)
        frames = sorted(
            n for name in names
            if name.startswith("rgbd/") and name.lower().endswith(".jpg")
            and (n := frame_number(name)) is not None
        )  # fmt: skip
        if not frames:
            raise SceneError(
                f"{path}: no rgbd/N.jpg frames (a .r3d that packs colour as a video is not read)"
            )
        entries = []
        for n in frames:
            problem = problems[n] if n < len(problems) else f"no pose for frame {n} in metadata"
            if f"rgbd/{n}.depth" not in names:
                problem = f"{path}: no rgbd/{n}.depth"
            depth = FrameBlob(
                f"{path}: rgbd/{n}.depth",
                _Depth(archive, n, shape, f"rgbd/{n}.conf" in names),
            )
            color = FrameBlob(f"{path}: rgbd/{n}.jpg", partial(archive.read, f"rgbd/{n}.jpg"))
            cams = None
            if coeffs is not None and n < len(coeffs):
                fx, fy, cx, cy = (float(v) for v in coeffs[n])
                pinhole(fx, fy, cx, cy, f"perFrameIntrinsicCoeffs[{n}]: ", path)
                cams = shared_fov(Intrinsics(fx, fy, cx, cy, w, h))
            pose = poses[n] if n < len(poses) else np.full((4, 4), np.nan)
            entries.append(FrameEntry(n, color, depth, pose, cameras=cams, problem=problem))
        named = root.is_file()
        cloud = path.with_suffix(".ply") if named else None
        return FrameListing(
            root=path.parent,
            name=path.stem if named else root.name,
            entries=entries,
            cameras=shared_fov(k),
            depth_scale=1.0,
            cloud=cloud if cloud is not None and cloud.is_file() else None,
            find_cloud=not named,
        )
