"""Superpoints: a geometric over-segmentation of the point cloud, and label smoothing on it.

Real and noisy 2D masks bleed across object borders (a mask that also covers a strip of
floor, points behind a thin edge that pass the depth test) and leave holes (eroded
borders, dropped masks). Both errors are small compared with the smooth surface patch a
point lies on, so re0 lets each patch of locally flat, similarly coloured surface vote
for one label: points of a patch take its clear majority label.

The patches are connected components of a k-nearest-neighbour graph whose edges join
points that are close, whose normals agree and whose colours agree. That is the same
criterion ScanNet's mesh segmentator uses (normal and colour similarity over a graph), in
a form that is one vectorised pass instead of a sequential union over sorted edges: an
edge either passes the thresholds or not. Strong object borders (a table top meeting its
legs, a box meeting the floor) cut the graph; a picture on a wall is cut by colour.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from re0.cachefiles import load_npy, save_npy
from re0.checks import check_ranges
from re0.lift.merge import group_max
from re0.scene.types import Frame


@dataclass
class SuperpointConfig:
    """Geometric over-segmentation and superpoint label smoothing (re0; the paper has none)."""

    enabled: bool = True
    """Build superpoints and smooth labels on them (where the two switches below say)."""

    before_merge: bool = True
    """Smooth the voted labels before the merge compares instances."""

    after_fill: bool = True
    """Smooth the final labels after small instances are dropped and holes filled."""

    k: int = 10
    """Neighbours per point in the graph (and for the normal estimate). Range: >= 1."""

    max_distance: float = 0.05
    """Metres: neighbours further apart are not joined (so separate objects that merely
    come close are never one patch). Range: > 0."""

    max_normal_angle: float = 20.0
    """Degrees: neighbours whose normals differ more are not joined (object borders are
    creases). Normals are unsigned, from the local covariance. Range: >= 0."""

    max_curvature: float = 0.02
    """Surface variation (smallest covariance eigenvalue over their sum, 0 = flat, 1/3 =
    isotropic) above which a point joins no edge. PCA normals turn gradually across a
    crease, so without this a chain of small normal steps would join a table top to its
    legs and the floor; crease points stay single and keep their own labels. Range: >= 0."""

    max_color_diff: float = 0.08
    """RGB distance in [0, 1] units (Euclidean over the three channels): neighbours whose
    colours differ more are not joined (a picture on a wall, a rug on the floor). Low
    enough to part objects of different colour, high enough that a textured surface
    (wood grain, fabric, a printed pattern) stays in patches: neighbouring points of one
    texture differ by more than a few per cent, and a point that joins nothing keeps its
    own label, so at an object's border the snapping to superpoints then does nothing.
    Range: >= 0."""

    min_flat_frac: float = 0.1
    """Build the graph only when at least this share of the cloud passes the flatness
    test (``max_curvature``), estimated on ``flat_sample`` points; otherwise every point
    is its own superpoint (smoothing then changes nothing). On a cloud fused from depth
    frames, registration error leaves surfaces centimetres thick and few points pass
    (2.5 % on scene0378_00, against 66 % on scene0470_00's mesh and 84-87 % on the
    synthetic rooms): the graph would join almost nothing, and cost 2.3 s there. 0 always
    builds. Such a cloud gets ``fused_segments`` instead, when its scan has frames.
    Range: in [0, 1]."""

    flat_sample: int = 20000
    """Points (a fixed random sample) on which ``min_flat_frac`` is estimated. Range: >= 1."""

    keep_votes: int = 0
    """Points whose label won at least this many votes (frames that showed them on one
    consistent mask) keep it: smoothing then only decides for thinly observed points.
    0 = every point of a clear superpoint takes its majority. Range: >= 0."""

    min_majority: float = 0.6
    """A superpoint takes a label only when at least this fraction of its labelled points
    carry it; mixed patches (an under-segmented border) keep their per-point labels.
    Range: in [0, 1]."""

    min_labelled: float = 0.3
    """Unlabelled points of a superpoint take its label only when at least this fraction
    of the superpoint is labelled. Range: in [0, 1]."""

    use_segs_json: bool = True
    """Use the scene's own ScanNet over-segmentation (``<scene>_vh_clean_2*.segs.json``,
    ``segIndices``, as ScanNet ships with every scan) instead of building the graph, when
    the file is there and has one entry per point of the cloud being segmented."""

    mesh_segments: bool = True
    """On a mesh without its ``segs.json`` (a cloud read with its triangles, as ScanNet's
    ``*_vh_clean_2.ply``), compute ScanNet's segmentation from the triangles as its
    Segmentator does (``re0.lift.mesh_segments``) instead of building the point graph.
    ScanNet's annotations are unions of those segments, so they never straddle two
    annotated objects (docs/quality.md, "Mesh segments")."""

    mesh_k: float = 0.01
    """Felzenszwalb's scale for ``mesh_segments`` (ScanNet's ``kThresh``; larger values
    give larger segments). Range: >= 0."""

    mesh_min_vertices: int = 20
    """Mesh segments with fewer vertices join a neighbour (ScanNet's ``segMinVerts``).
    Range: >= 0."""

    fused_segments: bool = True
    """On a cloud too rough for the point graph (it fails ``min_flat_frac``: a cloud
    fused from depth frames) whose scan has frames, fuse a TSDF mesh from the frames and
    take ScanNet's segmentation of it (``re0.lift.tsdf``), each point the segment of its
    nearest vertex: up on every fused scan measured (docs/quality.md, "Mesh-free
    scans"). Costs a few seconds per scan on the superpoint thread beside the frame loop
    (cached)."""

    fused_voxel: float = 0.02
    """Metres: the TSDF's cell for ``fused_segments``. Range: > 0."""

    fused_truncation: float = 0.06
    """Metres: the TSDF's truncation distance. Range: > 0."""

    fused_band: int = 2
    """Cells around the cloud's points that are integrated (the rest is never meshed).
    Range: >= 0."""

    fused_k: float = 0.005
    """Felzenszwalb's scale on the TSDF mesh (``mesh_k`` is ScanNet's 0.01 for its own
    meshes; this one's vertices are noisier, and finer segments lost less on the fused
    scans). Range: >= 0."""

    fused_max_frames: int = 24
    """Integrate at most this many of the segmented frames into the TSDF, spread evenly
    over them (0 = all). All frames were no better than 24, which cut the reading and
    integration on the superpoint thread (it shares the two cores with the frames'
    ``sam`` masks; docs/quality.md, "Mesh-free scans"). Range: >= 0."""

    fused_max_distance: float = 0.05
    """Metres: points farther than this from the TSDF mesh stay superpoints of their own.
    Range: > 0."""

    fused_max_color_diff: float = 0.15
    """RGB distance in [0, 1] units: TSDF mesh edges whose ends (each the colour of its
    nearest cloud point) differ more never join two segments, so a blackboard flush with
    its wall stays apart from it (scene0378_00: on normals alone the board's instance took
    10k points of the wall). inf = normals only, as ScanNet's Segmentator. Range: >= 0 or inf."""

    fused_max_cells: int = 1 << 25
    """Largest TSDF grid (cells; marching cubes holds it densely, about 6 bytes a cell):
    a room up to about 8 x 8 x 3 m at 2 cm. A larger scan gets no superpoints. Range: >= 1."""

    fused_keep_votes: int = 3
    """``keep_votes`` on the TSDF segments: a point whose label won this many votes keeps
    it through the smoothing, which then mostly fills gaps: the TSDF segments are less
    pure than a mesh's, and without it the fused real scan lost AP (docs/quality.md,
    "Mesh-free scans"). Range: >= 0."""

    cache: bool = True
    """Keep each cloud's superpoints on disk (``$RE0_CACHE_DIR/superpoints``, keyed by the
    cloud's bytes and the graph settings), so a rerun of a scene does not rebuild them;
    ``--no-cache`` rebuilds."""

    def __post_init__(self) -> None:
        check_ranges(
            self,
            {
                "k": ">= 1",
                "max_distance": "> 0",
                "max_normal_angle": ">= 0",
                "max_curvature": ">= 0",
                "max_color_diff": ">= 0",
                "min_flat_frac": "in [0, 1]",
                "flat_sample": ">= 1",
                "keep_votes": ">= 0",
                "min_majority": "in [0, 1]",
                "min_labelled": "in [0, 1]",
                "mesh_k": ">= 0",
                "mesh_min_vertices": ">= 0",
                "fused_voxel": "> 0",
                "fused_truncation": "> 0",
                "fused_band": ">= 0",
                "fused_k": ">= 0",
                "fused_max_frames": ">= 0",
                "fused_max_distance": "> 0",
                "fused_max_color_diff": ">= 0 or inf",
                "fused_max_cells": ">= 1",
                "fused_keep_votes": ">= 0",
            },
        )


# Bump when the graph construction changes, so old cache entries are not reused.
_GRAPH_VERSION = 1


def estimate_normals(points: np.ndarray, neighbours: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (N, 3) float32 and surface variation (N,) from each neighbourhood.

    ``neighbours`` is (N, k) indices (a point may list itself). The normal is the
    eigenvector of the smallest eigenvalue (sign arbitrary); the surface variation is that
    eigenvalue over the sum of all three.
    """
    # float32 for the gather and the products (memory-bound), float64 for the solver.
    nb = np.asarray(points, np.float32)[neighbours]  # (N, k, 3)
    nb -= nb.mean(axis=1, keepdims=True)
    cov = np.matmul(nb.transpose(0, 2, 1), nb).astype(np.float64)
    vals, vecs = np.linalg.eigh(cov)  # ascending eigenvalues
    variation = vals[:, 0] / np.maximum(vals.sum(axis=1), 1e-12)
    return vecs[:, :, 0].astype(np.float32), variation.astype(np.float32)


def flat_share(points: np.ndarray, tree: Any, config: SuperpointConfig) -> float:
    """Share of the cloud that passes the flatness test, on a fixed random sample.

    Parameters
    ----------
    points : (N, 3) float32
    tree : scipy.spatial.cKDTree
        Built on ``points`` (reused for the graph when it is built).
    config : SuperpointConfig
        ``k``, ``max_curvature`` and ``flat_sample``.
    """
    n = int(points.shape[0])
    k = int(min(config.k + 1, n))
    # Seeded: the same cloud always gets the same decision (and cache entry).
    sample = np.random.default_rng(0).choice(n, min(n, config.flat_sample), replace=False)
    _, idx = tree.query(points[sample], k=k, workers=-1)
    _, variation = estimate_normals(points, np.asarray(idx).reshape(len(sample), k))
    return float(np.mean(variation <= config.max_curvature))


def superpoints(points: np.ndarray, colors: np.ndarray, config: SuperpointConfig) -> np.ndarray:
    """Superpoint id per point, (N,) int64, ids 0..S-1.

    Parameters
    ----------
    points : (N, 3) float
    colors : (N, 3) uint8
    config : SuperpointConfig
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = int(points.shape[0])
    if n < 2:
        return np.arange(n, dtype=np.int64)
    k = int(min(config.k + 1, n))
    pts = np.asarray(points, np.float32)
    tree = cKDTree(pts)
    if config.min_flat_frac > 0 and flat_share(pts, tree, config) < config.min_flat_frac:
        return np.arange(n, dtype=np.int64)
    dist, idx = tree.query(pts, k=k, workers=-1)
    dist = dist.reshape(n, k)
    idx = idx.reshape(n, k)
    normals, variation = estimate_normals(pts, idx)
    flat = variation <= config.max_curvature
    rows = np.repeat(np.arange(n), k - 1)
    cols = idx[:, 1:].ravel()
    d = dist[:, 1:].ravel()
    cos = np.abs(np.einsum("ij,ij->i", normals[rows], normals[cols]))
    rgb = np.asarray(colors, np.float32) / 255.0
    dc = np.linalg.norm(rgb[rows] - rgb[cols], axis=1)
    keep = (
        flat[rows]
        & flat[cols]
        & (d <= config.max_distance)
        & (cos >= np.cos(np.deg2rad(config.max_normal_angle)))
        & (dc <= config.max_color_diff)
    )
    graph = coo_matrix((np.ones(int(keep.sum()), np.int8), (rows[keep], cols[keep])), (n, n))
    _, comp = connected_components(graph, directed=False)
    # Crease points joined nothing; each adopts the patch of its nearest flat, similarly
    # coloured neighbour. That attaches them without ever joining two patches.
    cand = (flat[idx[:, 1:]] & (dist[:, 1:] <= config.max_distance)).reshape(n, k - 1)
    cand &= (dc <= config.max_color_diff).reshape(n, k - 1)
    cand &= ~flat[:, None]
    has = cand.any(axis=1)
    first = np.argmax(cand, axis=1)  # neighbours come sorted by distance
    comp = comp.astype(np.int64)
    comp[has] = comp[idx[has, 1 + first[has]]]
    return comp


def smooth_labels(
    labels: np.ndarray,
    segments: np.ndarray,
    config: SuperpointConfig,
    votes: np.ndarray | None = None,
) -> np.ndarray:
    """Points of a superpoint take its majority label where that majority is clear.

    Parameters
    ----------
    labels : (N,) int, 0 = unlabelled
    segments : (N,) int superpoint ids
    config : SuperpointConfig
        ``min_majority`` and ``min_labelled`` decide which superpoints are rewritten.
    votes : (N,) int, optional
        Votes each point's label won (``VoteTable.best``), for ``keep_votes``.

    Returns
    -------
    (N,) int32
    """
    labels = np.asarray(labels)
    out = labels.astype(np.int32, copy=True)
    has = labels > 0
    if not has.any():
        return out
    n_seg = int(segments.max()) + 1
    size = np.bincount(segments, minlength=n_seg)
    if size.max() <= 1:
        # Single-point superpoints (a cloud too noisy for the graph): nothing to smooth.
        return out
    labelled = np.bincount(segments[has], minlength=n_seg)
    # Count (segment, label) pairs, then take each segment's most frequent label (ties:
    # the lower label), as the merge's frame table does for masks.
    span = int(labels.max()) + 1
    pairs, counts = np.unique(
        segments[has].astype(np.int64) * span + labels[has], return_counts=True
    )
    seg_ids, seg_best, seg_count = group_max(pairs // span, pairs % span, counts)
    seg_label = np.zeros(n_seg, np.int32)
    seg_frac = np.zeros(n_seg)
    seg_label[seg_ids] = seg_best
    seg_frac[seg_ids] = seg_count / labelled[seg_ids]
    clear = seg_frac >= config.min_majority
    relabel_labelled = clear[segments] & has
    if votes is not None and config.keep_votes > 0:
        relabel_labelled &= votes < config.keep_votes
    relabel_empty = (clear & (labelled >= config.min_labelled * size))[segments] & ~has
    target = relabel_labelled | relabel_empty
    out[target] = seg_label[segments[target]]
    return out


def _content_hash(*arrays: np.ndarray) -> Any:
    """A sha256 fed with each array's shape and bytes (cache keys of clouds and meshes)."""
    h = hashlib.sha256()
    for arr in arrays:
        h.update(str(arr.shape).encode())
        h.update(np.ascontiguousarray(arr).tobytes())
    return h


def superpoint_key(points: np.ndarray, colors: np.ndarray, config: SuperpointConfig) -> str:
    """Content hash of a cloud and the settings that shape its graph (not the smoothing)."""
    h = _content_hash(np.asarray(points, np.float32), np.asarray(colors, np.uint8))
    c = config
    graph: tuple[float, ...] = (
        c.k,
        c.max_distance,
        c.max_normal_angle,
        c.max_curvature,
        c.max_color_diff,
    )
    if c.min_flat_frac > 0:  # keys of clouds built before this setting stay valid at 0
        graph += (c.min_flat_frac, c.flat_sample)
    h.update(repr((_GRAPH_VERSION, graph)).encode())
    return h.hexdigest()


def fused_key(
    points: np.ndarray,
    colors: np.ndarray,
    frame_ids: list[int],
    config: SuperpointConfig,
    poses: dict[int, np.ndarray] | None = None,
    refined: str = "",
    read_frame: Callable[[int], Frame] | None = None,
) -> str:
    """Content hash of a cloud, the frames its TSDF is fused from, the TSDF settings, the
    scan's ``poses`` of those frames (:attr:`Scene.poses`; None = unknown, the frame ids
    alone then stand for them), ``refined`` ("" = the scan's poses are fused, else the
    settings of the refinement that moved them) and, with ``read_frame`` (the scan's
    :attr:`Scene.load_frame`), what the TSDF reads of each of those frames: its depth in
    metres at the processing resolution (another depth file or ``--depth-scale`` is
    another entry), its intrinsics and its pose."""
    h = _content_hash(np.asarray(points, np.float32), np.asarray(colors, np.uint8))
    c = config
    settings: tuple[float, ...] = (c.fused_voxel, c.fused_truncation, c.fused_band, c.fused_k)
    settings += (c.fused_max_distance, c.fused_max_color_diff)
    frames = tsdf_frames(frame_ids, c)
    h.update(repr(("tsdf", _TSDF_VERSION, frames, settings, refined)).encode())
    if poses is not None:  # edited pose files, a benchmark's perturbation: a new entry
        h.update(np.stack([np.asarray(poses[f], np.float64) for f in frames]).tobytes())
    if read_frame is not None:
        for fid in frames:  # one frame at a time: never all held
            fr = read_frame(fid)
            k = fr.intrinsics
            depth = np.ascontiguousarray(fr.depth)
            vals = (float(k.fx), float(k.fy), float(k.cx), float(k.cy), k.width, k.height)
            h.update(f"|frame {fid}:{depth.dtype.str}{depth.shape}{vals!r}|".encode())
            h.update(depth.tobytes())
            h.update(np.ascontiguousarray(fr.pose, np.float64).tobytes())
    return h.hexdigest()


def tsdf_frames(frame_ids: list[int], config: SuperpointConfig) -> list[int]:
    """The frames a TSDF is fused from: ``frame_ids``, or ``fused_max_frames`` of them
    spread evenly."""
    ids = list(frame_ids)
    cap = config.fused_max_frames
    if cap <= 0 or len(ids) <= cap:
        return ids
    return [ids[int(i)] for i in np.unique(np.round(np.linspace(0, len(ids) - 1, cap)))]


def cached_fused_segments(
    points: np.ndarray,
    colors: np.ndarray,
    frame_ids: list[int],
    load_frame: Callable[[int], Frame],
    config: SuperpointConfig,
    cache_dir: Path | str | None = None,
    poses: dict[int, np.ndarray] | None = None,
    refined: str = "",
    read_frame: Callable[[int], Frame] | None = None,
) -> np.ndarray | None:
    """:func:`re0.lift.tsdf.fused_segments` of the cloud and the frames
    :func:`tsdf_frames` picks from ``frame_ids`` (read with ``load_frame`` only on a cache
    miss), through the on-disk cache when ``config.cache``; None when no mesh can be made
    (not cached: that test is quick). ``poses``, ``refined``: see :func:`fused_key`.
    The key hashes the depth, intrinsics and pose of those frames as ``read_frame``
    gives them (default ``load_frame``; pass the scan's own reader when ``load_frame``
    waits for refined poses): at most ``fused_max_frames`` frames read on a hit."""
    from re0.lift.tsdf import fused_segments

    def build() -> np.ndarray | None:
        c = config
        frames = map(load_frame, tsdf_frames(frame_ids, c))
        return fused_segments(
            points, frames, c.fused_voxel, c.fused_truncation, c.fused_band, c.fused_k,
            c.fused_max_distance, c.fused_max_cells, colors, c.fused_max_color_diff,
        )  # fmt: skip

    if not config.cache:
        return build()
    return _through_cache(
        fused_key(points, colors, frame_ids, config, poses, refined, read_frame or load_frame),
        len(points),
        build,
        cache_dir,
    )


def mesh_key(points: np.ndarray, faces: np.ndarray, config: SuperpointConfig) -> str:
    """Content hash of a mesh and the settings of its segmentation."""
    h = _content_hash(np.asarray(points, np.float32), np.asarray(faces, np.int64))
    h.update(repr(("mesh", _MESH_VERSION, config.mesh_k, config.mesh_min_vertices)).encode())
    return h.hexdigest()


# Bump when the mesh segmentation changes, so old cache entries are not reused.
_MESH_VERSION = 1
# Bump when the TSDF segmentation changes.
_TSDF_VERSION = 1


def cached_superpoints(
    points: np.ndarray,
    colors: np.ndarray,
    config: SuperpointConfig,
    cache_dir: Path | str | None = None,
    faces: np.ndarray | None = None,
) -> np.ndarray:
    """:func:`superpoints` (or, for a mesh's ``faces`` with ``config.mesh_segments``,
    :func:`re0.lift.mesh_segments.mesh_segments`), read from / written to the on-disk
    cache when ``config.cache``.

    Entries are ``.npy`` files written atomically; one that does not load, or whose length
    is not the cloud's, is rebuilt and overwritten (never trusted).
    """
    mesh = faces if config.mesh_segments else None

    def build() -> np.ndarray:
        if mesh is not None:
            from re0.lift.mesh_segments import mesh_segments

            return mesh_segments(points, mesh, config.mesh_k, config.mesh_min_vertices)
        return superpoints(points, colors, config)

    if not config.cache:
        return build()
    key = (
        mesh_key(points, mesh, config)
        if mesh is not None
        else superpoint_key(points, colors, config)
    )
    seg = _through_cache(key, len(points), build, cache_dir)
    assert seg is not None  # build() always gives segments
    return seg


def _through_cache(
    key: str,
    n_points: int,
    build: Callable[[], np.ndarray | None],
    cache_dir: Path | str | None,
) -> np.ndarray | None:
    """The entry ``key`` of the superpoint cache, else ``build()`` (stored unless None)."""
    from re0.masks.cache import default_cache_dir

    folder = Path(cache_dir) if cache_dir is not None else default_cache_dir() / "superpoints"
    path = folder / f"{key}.npy"
    seg = load_npy(path, (n_points,))
    if seg is not None and seg.dtype == np.int64:
        return seg
    seg = build()
    if seg is not None:
        save_npy(path, seg)
    return seg


def read_segs_json(root: Path | str, name: str, n_points: int) -> np.ndarray | None:
    """ScanNet's own superpoints for a scene: (N,) int64 ids 0..S-1, or None.

    Looks for ``<name>_vh_clean_2.0.010000.segs.json``, else the one ``*.segs.json`` in
    ``root``. A file for another cloud (other length) or one that does not parse is
    skipped with a warning naming it; the caller then builds superpoints itself.
    """
    root = Path(root)
    exact = root / f"{name}_vh_clean_2.0.010000.segs.json"
    found = [exact] if exact.is_file() else sorted(root.glob("*.segs.json"))
    if len(found) != 1:
        return None
    path = found[0]
    try:
        seg = np.asarray(json.loads(path.read_text())["segIndices"], dtype=np.int64)
    except (OSError, ValueError, KeyError, TypeError) as err:
        warnings.warn(
            f"{path}: unreadable ScanNet segments ({err}); building superpoints", stacklevel=2
        )
        return None
    if seg.shape != (n_points,):
        warnings.warn(
            f"{path}: {seg.size} segment ids for a cloud of {n_points} points; "
            "building superpoints",
            stacklevel=2,
        )
        return None
    return np.unique(seg, return_inverse=True)[1].astype(np.int64)
