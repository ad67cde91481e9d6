"""The figure of docs/quality.md: one scene segmented with and without the superpoint
affinity clustering, seen from two of its own cameras.

    .venv/bin/python benchmarks/figure_affinity.py [--scene dots-scene0470_00]
        [--masks sam] [--out docs/affinity.jpg]

Both runs are ``re0 segment`` with the CLI defaults on the same cached masks, one with
``affinity.enabled = false``. For every frame the script paints the ground truth and
both results into the frame (the points its depth test sees) and scores each painting
by the mean, over the ground-truth objects in view, of the best pixel IoU with any
instance. The first row is the frame where the clustering gains most, the second the
frame where it still does worst; columns: the view the masks saw, the ground truth,
without, with. The numbers printed are those per-frame means.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_quality  # noqa: E402  (the scene builders: dots-, points-, fused-)


def frame_score(gt: np.ndarray, pred: np.ndarray) -> float:
    """Mean over the ground-truth objects in a painted frame of their best IoU."""
    gt, pred = np.maximum(gt, 0), np.maximum(pred, 0)  # painted: -1 = nothing there
    ids = np.unique(gt[gt > 0])
    if ids.size == 0:
        return float("nan")
    on = gt > 0
    span = int(pred.max(initial=0)) + 1
    pairs, inter = np.unique(gt[on].astype(np.int64) * span + pred[on], return_counts=True)
    g, p = pairs // span, pairs % span
    area_g = dict(zip(*np.unique(gt[on], return_counts=True), strict=True))
    area_p = dict(zip(*np.unique(pred, return_counts=True), strict=True))
    best = dict.fromkeys(ids.tolist(), 0.0)
    for gi, pi, n in zip(g.tolist(), p.tolist(), inter.tolist(), strict=True):
        if pi > 0:
            best[gi] = max(best[gi], n / (area_g[gi] + area_p[pi] - n))
    return float(np.mean(list(best.values())))


def titled_row(cells: list[tuple[np.ndarray, str]]) -> np.ndarray:
    """Images of one height side by side, each with its title in its top-left corner."""
    from PIL import Image, ImageDraw

    row = []
    for img, text in cells:
        im = Image.fromarray(img)
        ImageDraw.Draw(im).text((4, 4), text, fill=(255, 255, 255), stroke_width=2,
                                stroke_fill=(0, 0, 0))  # fmt: skip
        row.append(np.asarray(im))
    return np.concatenate(row, axis=1)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="dots-scene0470_00")
    ap.add_argument("--masks", default="sam")
    ap.add_argument("--out", default=str(bench_quality.REPO / "docs" / "affinity.jpg"))
    args = ap.parse_args()

    from PIL import Image

    from re0.config import RunConfig
    from re0.evaluation.scannet import read_gt
    from re0.pictures import frame_instances, overlay
    from re0.run import open_scan, segment_scene

    warnings.simplefilter("ignore")
    root = bench_quality.scene_dir(args.scene)
    if root is None:
        raise SystemExit(f"{args.scene}: no such scene")
    results = {}
    for name, on in (("without", False), ("with", True)):
        cfg = RunConfig(masks=args.masks, embedder="none").with_values({"affinity.enabled": on})
        scan = open_scan(root, cfg)
        with tempfile.TemporaryDirectory() as out:
            results[name] = segment_scene(scan, out, cfg, quiet=True).point_instance
    gt = read_gt(root / "gt" / f"{scan.name}.txt")
    _, gt_ids = np.unique(gt, return_inverse=True)
    gt_ids = np.where(gt > 0, gt_ids.ravel(), 0)
    rows = []
    for fid in scan.frame_ids:
        frame = scan.load_frame(fid)
        paint = {k: frame_instances(scan.points, v, frame) for k, v in results.items()}
        truth = frame_instances(scan.points, gt_ids, frame)
        scores = {k: frame_score(truth, v) for k, v in paint.items()}
        rows.append((fid, scores["without"], scores["with"], frame, truth, paint))
    rows = [r for r in rows if np.isfinite(r[1])]
    gain = max(rows, key=lambda r: r[2] - r[1])
    worst = min(rows, key=lambda r: r[2])
    tiles = []
    for fid, before, after, frame, truth, paint in (gain, worst):
        print(f"frame {fid}: mean best IoU {before:.2f} without, {after:.2f} with")
        cells = [
            (frame.color, f"frame {fid}: the view"),
            (overlay(frame.color, truth), "ground truth"),
            (overlay(frame.color, paint["without"]), f"without: {before:.2f}"),
            (overlay(frame.color, paint["with"]), f"with: {after:.2f}"),
        ]
        tiles.append(titled_row(cells))
    Image.fromarray(np.concatenate(tiles, axis=0)).save(args.out, quality=85)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
