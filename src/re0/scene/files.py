"""The small files of a scan folder: text matrices, numbered frame files, the point cloud."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from re0.scene.types import SceneError


def scan_folder(root: Path) -> Path:
    """``root`` if it is a folder, else the one-line error every folder layout gives."""
    if not root.is_dir():
        raise SceneError(f"{root}: not a folder")
    return root


def read_matrix(path: Path, shape: tuple[int, int] = (4, 4)) -> np.ndarray:
    """Read a whitespace-separated matrix (ScanNet pose / intrinsic files), float64."""
    try:
        values = np.array(path.read_text().split(), dtype=np.float64)
    except FileNotFoundError as err:
        raise SceneError(f"{path}: missing") from err
    except (ValueError, UnicodeDecodeError) as err:
        raise SceneError(f"{path}: not a whitespace-separated matrix of numbers") from err
    if values.size != shape[0] * shape[1]:
        raise SceneError(f"{path}: expected {shape[0]}x{shape[1]} numbers, found {values.size}")
    return values.reshape(shape)


def numeric_stems(folder: Path, suffixes: tuple[str, ...]) -> dict[int, Path]:
    """Files named ``<integer><suffix>`` in a folder, by integer."""
    out: dict[int, Path] = {}
    if not folder.is_dir():
        return out
    for p in folder.iterdir():
        if p.suffix.lower() in suffixes and p.stem.isdigit():
            out[int(p.stem)] = p
    return out


def find_point_cloud(root: Path, name: str, ply: str | None = None) -> Path:
    """The scene's point cloud: ``ply`` if given, else ``<name>_vh_clean_2.ply``, else the
    only ``.ply`` in the folder (ignoring ``*.labels.ply``)."""
    if ply is not None:
        p = root / ply
        if not p.is_file():
            raise SceneError(f"{p}: point cloud not found")
        return p
    p = root / f"{name}_vh_clean_2.ply"
    if p.is_file():
        return p
    cands = sorted(q for q in root.glob("*.ply") if not q.name.endswith(".labels.ply"))
    if len(cands) == 1:
        return cands[0]
    if not cands:
        raise SceneError(f"{root}: no .ply point cloud in the scene folder")
    names = ", ".join(q.name for q in cands)
    raise SceneError(f"{root}: several .ply files ({names}); say which with --ply")


def point_cloud_or_none(root: Path, name: str, ply: str | None = None) -> Path | None:
    """Like :func:`find_point_cloud`, but None when the folder simply has no cloud.

    A named ``ply`` that is missing, or several candidates, are still errors: only the
    mesh-free case (nothing to pick from) is left for the caller to fuse.
    """
    if ply is None and not any(not q.name.endswith(".labels.ply") for q in root.glob("*.ply")):
        return None
    return find_point_cloud(root, name, ply)
