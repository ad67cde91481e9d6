"""PLY input and output.

Reading keeps the vertex positions and, when present, the ``red``/``green``/``blue``
properties, so ScanNet's ``*_vh_clean_2.ply`` meshes read as their vertex clouds;
:func:`read_mesh` also returns a mesh's triangles (for its over-segmentation,
``re0.lift.mesh_segments``). Other properties are ignored. Writing is atomic: the file
appears complete or not at all.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from plyfile import PlyData, PlyElement

from re0.scene.types import SceneError

#: Colour given to every point of a PLY without colour properties.
DEFAULT_GREY = 128

_VERTEX_DTYPE = np.dtype(
    [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
)


class Mesh(NamedTuple):
    """A PLY file's vertices, their colours and its triangles (None for a point cloud)."""

    points: np.ndarray
    """(N, 3) float32 vertex positions."""
    colors: np.ndarray
    """(N, 3) uint8 vertex colours (128 grey without colour properties)."""
    faces: np.ndarray | None
    """(F, 3) int64 vertex indices of the triangles; None when the file has no faces (or
    its faces are not all triangles)."""


#: Names that PLY writers give a face's vertex list.
_FACE_LISTS = ("vertex_indices", "vertex_index")


def _read(path: Path) -> PlyData:
    """Parse a PLY; face lists as fixed triples when they are (plyfile then reads them as one
    array instead of one Python object per face: 0.003 against 0.3 s for scene0470_00's
    127k faces), else as plyfile reads any list."""
    try:
        data = PlyData.read(str(path), known_list_len={"face": dict.fromkeys(_FACE_LISTS, 3)})
    except FileNotFoundError:
        raise
    except Exception:
        # Not triangles (or not a PLY at all): read it the general way, which reports.
        data = PlyData.read(str(path))
    if data.text:
        _check_ascii_rows(path, data)
    return data


def _check_ascii_rows(path: Path, data: PlyData) -> None:
    """An ASCII PLY holds one line per element row: plyfile stops at the header's counts
    and would drop rows beyond them without a word, so more rows than the header says
    is an error (a file edited or concatenated by hand)."""
    raw = path.read_bytes()
    body = raw[raw.index(b"end_header") :].split(b"\n", 1)[-1]
    rows = sum(1 for line in body.splitlines() if line.strip())
    listed = sum(int(e.count) for e in data.elements)
    if rows != listed:
        raise SceneError(f"{path}: the header lists {listed} rows, the file holds {rows}")


def read_mesh(path: Path | str) -> Mesh:
    """Read the vertices and, when there are any, the triangles of a PLY file (binary or
    ASCII).

    Raises
    ------
    SceneError
        One line naming the file when it is missing, not a PLY, has no (or zero)
        vertices, lacks x/y/z, holds non-finite coordinates, or has faces that index
        past its vertices.
    """
    path = Path(path)
    if path.suffix.lower() == ".obj":
        return _read_obj(path)
    try:
        ply = _read(path)
    except FileNotFoundError as err:
        raise SceneError(f"{path}: missing") from err
    except SceneError:
        raise
    except Exception as err:  # plyfile raises several unrelated types on bad input
        msg = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise SceneError(f"{path}: not a readable PLY file ({msg})") from err
    points, colors = _vertices(path, ply)
    return Mesh(points, colors, _faces(path, ply, len(points)))


def _read_obj(path: Path) -> Mesh:
    """A Wavefront ``.obj`` mesh (the 3D Scanner App's export): its vertices, their colours
    where the file has them (else grey) and its triangles, read with trimesh."""
    import trimesh

    if not path.is_file():
        raise SceneError(f"{path}: missing")
    try:
        # No forced type: a vertex-only file loads as a point cloud, several parts as a
        # scene (concatenated), a mesh as itself.
        mesh: Any = trimesh.load(str(path), file_type="obj", process=False)
        if isinstance(mesh, trimesh.Scene):
            mesh = mesh.to_geometry()
    except Exception as err:  # trimesh raises several unrelated types on bad input
        raise SceneError(f"{path}: not a readable OBJ file ({err})") from err
    points = np.asarray(getattr(mesh, "vertices", []), np.float32).reshape(-1, 3)
    if points.shape[0] == 0 or not np.isfinite(points).all():
        raise SceneError(f"{path}: no vertices, or non-finite ones")
    colors = np.full((points.shape[0], 3), DEFAULT_GREY, np.uint8)
    visual: Any = getattr(mesh, "visual", None)
    try:
        if getattr(visual, "kind", None) == "texture":
            visual = visual.to_color()
        if getattr(visual, "kind", None) == "vertex":
            colors = np.asarray(visual.vertex_colors, np.uint8)[:, :3]
    except Exception:  # noqa: BLE001 - a texture that cannot be sampled leaves grey
        pass
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), np.int64).reshape(-1, 3)
    return Mesh(points, colors, faces if faces.size else None)


def _faces(path: Path, ply: PlyData, n_points: int) -> np.ndarray | None:
    if "face" not in ply or ply["face"].count == 0:
        return None
    data = ply["face"].data
    name = next((k for k in _FACE_LISTS if k in (data.dtype.names or ())), None)
    if name is None:
        return None
    lists = data[name]
    if lists.dtype == object:  # read the general way: triangles only, else no faces
        if not all(len(f) == 3 for f in lists):
            return None
        lists = np.stack(lists)
    faces = np.asarray(lists, np.int64).reshape(-1, 3)
    if faces.size and (faces.min() < 0 or faces.max() >= n_points):
        raise SceneError(f"{path}: faces index vertices outside 0..{n_points - 1}")
    return faces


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
        As :func:`read_mesh`.
    """
    mesh = read_mesh(path)
    return mesh.points, mesh.colors


def _vertices(path: Path, ply: PlyData) -> tuple[np.ndarray, np.ndarray]:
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
    fields: Mapping[str, np.ndarray] | None = None,
) -> Path:
    """Write a coloured point cloud as a PLY file (x y z float, red green blue uchar, then
    any per-vertex ``fields``).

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
    fields : mapping of str to (N,) array, optional
        More vertex properties after the colour, in this order, each of its array's
        dtype (e.g. int32 ``instance`` and ``label``, which CloudCompare and MeshLab show
        as scalar fields).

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
    extra = {name: np.asarray(v) for name, v in (fields or {}).items()}
    for name, v in extra.items():
        if v.shape != (points.shape[0],):
            raise ValueError(f"field {name!r} must be ({points.shape[0]},), got {v.shape}")
    dtype = np.dtype(
        [*_VERTEX_DTYPE.descr, *((n, v.dtype.newbyteorder("<")) for n, v in extra.items())]
    )
    vertex = np.empty(points.shape[0], dtype=dtype)
    for i, key in enumerate(("x", "y", "z")):
        vertex[key] = points[:, i]
    for i, key in enumerate(("red", "green", "blue")):
        vertex[key] = colors[:, i]
    for name, v in extra.items():
        vertex[name] = v
    element = PlyElement.describe(vertex, "vertex")
    ply = PlyData([element], text=not binary, byte_order="<", comments=list(comments))
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        ply.write(str(tmp))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
