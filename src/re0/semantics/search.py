"""``re0 query``: rank the instances of a finished segmentation by a text.

Reads ``instances.npz`` (``features``, ``view_frames``, ``view_boxes``) and
``summary.json`` (which embedder made the features, where the scene is) from an output
folder; the text is embedded by the same embedder, instances rank by cosine similarity.
The crops of a hit are cut again from the scene's colour images at the stored boxes, so
they are exactly what the embedder saw.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from re0.outputs import Result, read_result
from re0.scene.types import Scene, SceneError


@dataclass
class Hit:
    """One ranked instance.

    Attributes
    ----------
    rank : int
        1 = best.
    instance : int
        Instance id (1..K, as in ``point_instance``).
    score : float
        Cosine similarity of its feature to the text.
    points : int
        Its point count.
    label : str
        Its vocabulary label (``''`` when unknown).
    best_frame : int
        Scene frame id of its best view (-1 when none).
    best_box : list of int
        ``(x0, y0, x1, y1)`` of the best view's smallest crop.
    """

    rank: int
    instance: int
    score: float
    points: int
    label: str
    best_frame: int
    best_box: list[int]


def load_output(out: Path) -> Result:
    """:func:`re0.outputs.read_result`, which must have instance features."""
    res = read_result(out)
    if res.features is None:
        raise SceneError(
            f"{out / 'instances.npz'}: no instance features (segmented with --embedder "
            "none); rerun re0 segment with --embedder packaged or clip:NAME"
        )
    return res


def embedder_spec(seg: Result) -> str:
    """The embedder that made the features."""
    return seg.summary.embedder or "packaged"


def rank_instances(seg: Result, text: str, embedder: Any, top: int = 10) -> list[Hit]:
    """The ``top`` instances most similar to ``text`` (all for ``top <= 0``)."""
    from re0.semantics.labels import query

    if not text.strip():
        raise SceneError('query: the text is empty (say what to look for, e.g. "chair")')
    feats = seg.arrays["features"]
    if feats.shape[1] != embedder.dim:
        raise SceneError(
            f"{seg.out}: features are {feats.shape[1]}-d but {embedder.name} gives "
            f"{embedder.dim}-d vectors; query with the embedder that made them "
            f"(--embedder {embedder_spec(seg)})"
        )
    k = feats.shape[0]
    points = np.bincount(seg.arrays["point_instance"].astype(np.int64), minlength=k + 1)[1:]
    names = {int(i["id"]): str(i.get("name", "")) for i in seg.summary.instances}
    frames, boxes = seg.arrays["view_frames"], seg.arrays["view_boxes"]
    return [
        Hit(
            rank=r + 1,
            instance=row + 1,
            score=round(score, 6),
            points=int(points[row]),
            label=names.get(row + 1, ""),
            best_frame=int(frames[row, 0]),
            best_box=[int(v) for v in boxes[row, 0, 0]],
        )
        for r, (row, score) in enumerate(query(feats, embedder, text, top))
    ]


def open_scene(seg: Result, cloud: bool = False) -> Scene:
    """The segmented scene, read in its layout with the frame and source settings the
    segmentation used (``summary.json``'s config). ``cloud=False``: frames only, which
    is all the crops need (a mesh-free scan is not fused again)."""
    from re0.scene.readers import open_scene as open_scan

    cfg = seg.summary.run_config()
    scene_dir = Path(seg.summary.scene_dir)
    if not scene_dir.exists():
        raise SceneError(f"{scene_dir}: scene folder of {seg.out} not found (was it moved?)")
    return open_scan(scene_dir, cfg.read, cfg.source, cloud=cloud)


def save_crops(seg: Result, hits: list[Hit], folder: Path) -> list[Path]:
    """Write each hit's crops as ``rank01_inst005_view1_scale0.png`` (view 1 = best).

    Returns
    -------
    list of Path
        The files written.
    """
    from PIL import Image

    from re0.semantics.fusion import view_crops

    scene = open_scene(seg)
    full_res = bool((seg.summary.semantics or {}).get("full_res_crops", True))
    n_lam = int(seg.arrays["view_boxes"].shape[2])
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for h in hits:
        row = h.instance - 1
        frames = seg.arrays["view_frames"][row]
        crops = view_crops(scene, frames, seg.arrays["view_boxes"][row], full_res)
        views = [v for v, f in enumerate(frames.tolist()) if f >= 0]
        for j, crop in enumerate(crops):
            view, scale = views[j // n_lam] + 1, j % n_lam
            path = folder / f"rank{h.rank:02d}_inst{h.instance:03d}_view{view}_scale{scale}.png"
            Image.fromarray(crop).save(path)
            written.append(path)
    return written


def highlight_colors(
    colors: np.ndarray, point_instance: np.ndarray, instances: list[int]
) -> np.ndarray:
    """Scene colours dimmed to grey, the hits' points painted red (best) to yellow.

    Parameters
    ----------
    colors : (N, 3) uint8
    point_instance : (N,) int
    instances : list of int
        Instance ids, best first.

    Returns
    -------
    (N, 3) uint8
    """
    grey = colors.astype(np.float32).mean(axis=1, keepdims=True)
    out = np.repeat(0.35 * grey + 90.0, 3, axis=1)
    n = len(instances)
    # A table from instance id to the hit's colour: one lookup instead of a loop over hits.
    table = np.full((int(point_instance.max(initial=0)) + 2, 3), -1.0, dtype=np.float32)
    for r, inst in enumerate(instances):
        g = 0.0 if n == 1 else 220.0 * r / (n - 1)
        table[inst] = (255.0, g, 0.0)
    paint = table[np.clip(point_instance, 0, table.shape[0] - 1)]
    hit = paint[:, 0] >= 0
    out[hit] = paint[hit]
    return np.clip(out, 0, 255).astype(np.uint8)


def write_hits_ply(seg: Result, hits: list[Hit], path: Path) -> Path:
    """The scene's points with the hits highlighted (:func:`highlight_colors`)."""
    from re0.scene.ply import read_ply, write_ply

    scene_name = seg.summary.scene
    # The scan's own colours: the fused cloud beside the outputs (mesh-free scans), else
    # the scan's cloud; if the scan moved, the instance PLY has the same points.
    fused = seg.out / f"{scene_name}_fused.ply"
    if fused.is_file():
        points, colors = read_ply(fused)
    else:
        try:
            scene = open_scene(seg, cloud=True)
            points, colors = scene.points, scene.colors
        except SceneError:
            points, colors = read_ply(seg.out / f"{scene_name}_instances.ply")
    pi = seg.arrays["point_instance"]
    if points.shape[0] != pi.shape[0]:
        raise SceneError(f"{seg.out}: scene has {points.shape[0]} points, outputs {pi.shape[0]}")
    write_ply(path, points, highlight_colors(colors, pi, [h.instance for h in hits]))
    return path


def hits_json(text: str, hits: list[Hit], seg: Result) -> dict[str, Any]:
    """``re0 query --json`` output."""
    return {
        "query": text,
        "scene": seg.summary.scene,
        "embedder": embedder_spec(seg),
        "hits": [asdict(h) for h in hits],
    }
