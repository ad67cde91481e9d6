"""Point-cloud PLY input and output (vertices only).

Reading keeps only the vertex positions and, when present, the ``red``/``green``/``blue``
properties; faces and other properties of a mesh are ignored, so ScanNet's
``*_vh_clean_2.ply`` meshes read as their vertex clouds. Writing is atomic: the file
appears complete or not at all.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElement

from re0.scene.types import SceneError

#: Colour given to every point of a PLY without colour properties.
DEFAULT_GREY = 128

_VERTEX_DTYPE = np.dtype(
    [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
)


def read_ply(path: Path | str) -> tuple[np.ndarray, np.ndarray]:
    """Read the vertices of a PLY file (binary or ASCII).

    Parameters
    ----------
    path : Path or str
        The PLY file.

    Returns
    -------
    points : (N, 3) float32
        Vertex positions.
    colors : (N, 3) uint8
        Vertex colours; 128 grey for every point when the file has no
        ``red``/``green``/``blue`` properties.

    Raises
    ------
    SceneError
        One line naming the file when it is missing, not a PLY, has no (or zero)
        vertices, lacks x/y/z, or holds non-finite coordinates.
    """
    path = Path(path)
    try:
        ply = PlyData.read(str(path))
    except FileNotFoundError as err:
        raise SceneError(f"{path}: missing") from err
    except Exception as err:  # plyfile raises several unrelated types on bad input
        msg = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise SceneError(f"{path}: not a readable PLY file ({msg})") from err
    if "vertex" not in ply:
        raise SceneError(f"{path}: no vertex element")
    data = ply["vertex"].data
    names = data.dtype.names or ()
    if not {"x", "y", "z"} <= set(names):
        raise SceneError(f"{path}: vertices lack x, y, z properties")
    n = len(data)
    if n == 0:
        raise SceneError(f"{path}: no vertices")
    points = np.empty((n, 3), dtype=np.float32)
    for i, key in enumerate(("x", "y", "z")):
        points[:, i] = data[key]
    if not np.isfinite(points).all():
        bad = int((~np.isfinite(points).all(axis=1)).sum())
        raise SceneError(f"{path}: {bad} of {n} vertices have non-finite coordinates")
    colors = np.full((n, 3), DEFAULT_GREY, dtype=np.uint8)
    if {"red", "green", "blue"} <= set(names):
        for i, key in enumerate(("red", "green", "blue")):
            channel = np.asarray(data[key])
            if channel.dtype != np.uint8:
                # Some writers store colour as float 0..1 or wider ints; bring it to 0..255.
                channel = channel.astype(np.float64)
                if np.issubdtype(data.dtype[key], np.floating) and channel.max(initial=0) <= 1.0:
                    channel = channel * 255.0
                channel = np.clip(np.nan_to_num(channel), 0, 255).round()
            colors[:, i] = channel
    return points, colors


def write_ply(
    path: Path | str,
    points: np.ndarray,
    colors: np.ndarray,
    binary: bool = True,
    comments: Sequence[str] = (),
) -> Path:
    """Write a coloured point cloud as a PLY file (x y z float, red green blue uchar).

    The file is written to a temporary name in the same folder and renamed over
    ``path``, so readers never see a half-written file.

    Parameters
    ----------
    path : Path or str
        Output file; its folder must exist.
    points : (N, 3) float array
        Positions (stored as float32).
    colors : (N, 3) uint8
        Colours.
    binary : bool
        Binary little-endian (default) or ASCII.
    comments : sequence of str
        Header comment lines.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    points = np.asarray(points)
    colors = np.asarray(colors)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {points.shape}")
    if colors.shape != points.shape:
        raise ValueError(f"colors must be {points.shape}, got {colors.shape}")
    vertex = np.empty(points.shape[0], dtype=_VERTEX_DTYPE)
    for i, key in enumerate(("x", "y", "z")):
        vertex[key] = points[:, i]
    for i, key in enumerate(("red", "green", "blue")):
        vertex[key] = colors[:, i]
    element = PlyElement.describe(vertex, "vertex")
    ply = PlyData([element], text=not binary, byte_order="<", comments=list(comments))
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        ply.write(str(tmp))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
