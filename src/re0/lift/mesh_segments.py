"""ScanNet's mesh over-segmentation, recomputed: the superpoints its annotations are made of.

ScanNet's annotators did not paint vertices: they grouped *segments*. Every scan ships
``<scene>_vh_clean_2.0.010000.segs.json``, made by ScanNet's Segmentator, and every
ground-truth instance is a union of those segments. Superpoints from the same
segmentation therefore never straddle two annotated objects, which no point-graph
heuristic can promise. When a mesh comes without its ``segs.json``, re0 recomputes it
here from the mesh's triangles, the way the Segmentator does:

1. vertex normals: the running mean of the unit normals of the faces around a vertex
   (not renormalised, as there: at a crease the mean is shorter, which raises the
   weights below);
2. one edge per face side, weight ``1 - n_a . n_b``, squared where the surface is
   convex there (``n_b . (p_b - p_a) > 0``), so convex creases (a table's edge) cost
   less than concave ones (where the table meets the floor);
3. Felzenszwalb and Huttenlocher's graph segmentation with ``k`` (0.01): edges in order
   of weight join two components when the weight is at most each component's largest
   internal weight plus ``k / size``;
4. components under ``min_vertices`` (20) then join a neighbour, again in edge order.

On scene0470_00's mesh this gives 371 segments of which none holds two of the scan's
NYU40 labels (``labels.ply``, made from ScanNet's annotation): purity 1.000, against
0.971 for re0's point graph (``superpoints.py``).
"""

from __future__ import annotations

import numpy as np

from re0.arrays import label_sums

#: Edges converted to Python lists at a time in the segmentation loop.
_CHUNK = 1 << 18


def vertex_normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N, 3) float32: per vertex, the mean of the unit normals of its faces (zero for a
    vertex in no face; degenerate faces count with a zero normal)."""
    p = np.asarray(points, np.float32)
    f = np.asarray(faces, np.int64)
    fn = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
    length = np.linalg.norm(fn, axis=1, keepdims=True)
    fn = np.divide(fn, length, out=np.zeros_like(fn), where=length > 0)
    n = len(p)
    corners = f.ravel()  # vertex of each face corner, faces in order
    count = np.bincount(corners, minlength=n).astype(np.float32)
    per_corner = np.repeat(fn, 3, axis=0)  # each face's normal at its three corners
    sums = label_sums(corners, per_corner, n)
    return (sums / np.maximum(count, 1.0)[:, None]).astype(np.float32)


def edge_weights(
    points: np.ndarray, faces: np.ndarray, normals: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Segmentator's graph: the three sides of every face (a-b, a-c, c-b; a side two
    faces share appears once for each) and their weights. Returns (a, b, w) as int64,
    int64, float32."""
    f = np.asarray(faces, np.int64)
    a = np.concatenate([f[:, 0], f[:, 0], f[:, 2]])
    b = np.concatenate([f[:, 1], f[:, 2], f[:, 1]])
    p = np.asarray(points, np.float32)
    d = p[b] - p[a]
    length = np.linalg.norm(d, axis=1, keepdims=True)
    d = np.divide(d, length, out=np.zeros_like(d), where=length > 0)
    w = 1.0 - np.einsum("ij,ij->i", normals[a], normals[b])
    convex = np.einsum("ij,ij->i", normals[b], d) > 0
    w = np.where(convex, w * w, w).astype(np.float32)
    return a, b, w


def mesh_segments(
    points: np.ndarray,
    faces: np.ndarray,
    k: float = 0.01,
    min_vertices: int = 20,
    colors: np.ndarray | None = None,
    max_color_diff: float = np.inf,
) -> np.ndarray:
    """ScanNet's over-segmentation of a triangle mesh: (N,) int64 segment ids 0..S-1.

    Parameters
    ----------
    points : (N, 3) float
        Vertices.
    faces : (F, 3) int
        Triangles (vertex indices).
    k : float
        Felzenszwalb's scale (ScanNet: 0.01; larger gives larger segments).
    min_vertices : int
        Segments with fewer vertices join a neighbour (ScanNet: 20).
    colors : (N, 3) uint8, optional
        Vertex colours: an edge whose ends differ by more than ``max_color_diff`` (RGB
        distance in [0, 1] units) never joins two segments in the first pass (re0's TSDF
        meshes; ScanNet's Segmentator looks at normals only).
    """
    n = int(len(points))
    if n == 0:
        return np.zeros(0, np.int64)
    if len(faces) == 0:
        return np.arange(n, dtype=np.int64)
    normals = vertex_normals(points, faces)
    a, b, w = edge_weights(points, faces, normals)
    if colors is not None and np.isfinite(max_color_diff):
        rgb = np.asarray(colors, np.float32) / 255.0
        w[np.linalg.norm(rgb[a] - rgb[b], axis=1) > max_color_diff] = np.inf
    # Equal weights (flat, regularly meshed walls) keep their face order: the
    # Segmentator's std::sort leaves ties in no defined order, a stable sort in one.
    order = np.argsort(w, kind="stable")
    root = _felzenszwalb(n, a[order], b[order], w[order], float(k), int(min_vertices))
    return np.unique(root, return_inverse=True)[1].astype(np.int64)


def _felzenszwalb(
    n: int, a: np.ndarray, b: np.ndarray, w: np.ndarray, k: float, min_vertices: int
) -> np.ndarray:
    """Root of each vertex after the two passes over the sorted edges.

    The one loop over graph elements in the 3D stages: whether an edge joins depends on
    the components the lighter edges before it made, so the edges are taken one at a time
    (0.5 s for scene0470_00's 381k edges; once per mesh, on the superpoint thread beside the
    frame loop, and cached on disk with the other superpoints). Plain lists: indexing them
    is several times faster than indexing NumPy arrays element by element.
    """
    parent = list(range(n))
    size = [1] * n
    limit = [k] * n  # per root: largest internal weight + k / size

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]  # path halving
            x = parent[x]
        return x

    # Edges as lists a chunk at a time: a Python int costs 28 bytes, so a whole large
    # mesh's edges at once would hold hundreds of MB.
    for lo in range(0, len(a), _CHUNK):
        hi = lo + _CHUNK
        for x, y, wt in zip(a[lo:hi].tolist(), b[lo:hi].tolist(), w[lo:hi].tolist(), strict=True):
            x, y = find(x), find(y)
            if x != y and wt <= limit[x] and wt <= limit[y]:
                if size[x] < size[y]:
                    x, y = y, x
                parent[y] = x
                size[x] += size[y]
                limit[x] = wt + k / size[x]
    for lo in range(0, len(a), _CHUNK):
        hi = lo + _CHUNK
        for x, y in zip(a[lo:hi].tolist(), b[lo:hi].tolist(), strict=True):
            x, y = find(x), find(y)
            if x != y and (size[x] < min_vertices or size[y] < min_vertices):
                if size[x] < size[y]:
                    x, y = y, x
                parent[y] = x
                size[x] += size[y]
    # Every vertex to its root by pointer jumping (a few whole-array passes).
    root = np.asarray(parent, np.int64)
    while True:
        up = root[root]
        if np.array_equal(up, root):
            return root
        root = up
