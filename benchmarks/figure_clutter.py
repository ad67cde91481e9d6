"""The cluttered-room figure of docs/quality.md: one small object on a larger one, in
the view where its own mask is cleanest and in the view where a mask joins it most to
its neighbours, with what the 3D stages made of it.

    .venv/bin/python benchmarks/figure_clutter.py [--scene clutter0] [--object pillow]
        [--masks sam] [--out docs/clutter.jpg]

The scene is segmented as ``re0 segment`` does at the CLI defaults (masks from the
cache). Of the ground-truth objects of class ``--object``, the one the views show on a
mask of its own most often is taken; for every view that sees it, the purity of the
mask holding most of its points (the share of that mask's points that are the object)
is counted. Row 1: the purest view, row 2: the least pure. Columns: the view, the
frame's masks as the 3D stages saw them, the instances, the ground truth. The numbers
printed are the purities, per view in frame order.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_affinity  # noqa: E402  (segments a scene and keeps its observations)
import bench_quality  # noqa: E402  (the scene builders: clutterS, dots-, ...)
import figure_affinity  # noqa: E402  (its titled rows of panels)


def purity(gt: np.ndarray, obs: Any, gid: int) -> tuple[float, int]:
    """Of the mask holding most of object ``gid``'s points in one view: the share of
    the mask's points that are the object; and how many of its points the view sees."""
    on = gt[obs.index] == gid
    masks = obs.mask[on]
    masks = masks[masks > 0]
    if masks.size == 0:
        return 0.0, int(on.sum())
    best = np.bincount(masks).argmax()
    return float((masks == best).sum() / (obs.mask == best).sum()), int(on.sum())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="clutter0")
    ap.add_argument("--object", default="pillow", help="ScanNet200 class name")
    ap.add_argument("--masks", default="sam")
    ap.add_argument("--out", default=str(bench_quality.REPO / "docs" / "clutter.jpg"))
    ap.add_argument("--min-points", type=int, default=200, help="object points a view must see")
    args = ap.parse_args()

    from PIL import Image

    from re0.evaluation.scannet import read_gt
    from re0.pictures import overlay, paint_instances
    from re0.run import open_scan

    warnings.simplefilter("ignore")
    root = bench_quality.scene_dir(args.scene)
    if root is None:
        raise SystemExit(f"{args.scene}: no such scene")
    seen = bench_affinity.capture(root, args.masks)
    lifter = seen["lifter"]
    result = seen["result"].point_instance
    scan = open_scan(root)
    gt = read_gt(root / "gt" / f"{scan.name}.txt")
    objects = json.loads((root / "gt" / "objects.json").read_text())
    ids = [o["class_id"] * 1000 + o["instance"] for o in objects if o["class_name"] == args.object]
    if not ids:
        raise SystemExit(f"{args.scene}: no {args.object}")
    views = {g: [(k, *purity(gt, o, g)) for k, o in enumerate(lifter.observations)] for g in ids}
    views = {g: [v for v in vs if v[2] >= args.min_points] for g, vs in views.items()}

    def pure_share(g: int) -> float:
        return float(np.mean([p >= 0.8 for _, p, _ in views[g]])) if views[g] else -1.0

    gid = max(ids, key=pure_share)
    if not views[gid]:
        raise SystemExit(f"{args.scene}: no view sees a {args.object} well")
    print(f"{args.object} {gid % 1000}: purity per view", [round(p, 2) for _, p, _ in views[gid]])
    _, gt_compact = np.unique(gt, return_inverse=True)
    gt_compact = np.where(gt > 0, gt_compact.ravel(), 0)
    rows = []
    for k, p, _ in (max(views[gid], key=lambda v: v[1]), min(views[gid], key=lambda v: v[1])):
        o = lifter.observations[k]
        frame = scan.load_frame(seen["frame_ids"][o.frame])
        masks = np.zeros(gt.shape, np.int32)
        masks[o.index] = o.mask
        cells = [
            (frame.color, f"frame {frame.index}: the view"),
            (overlay(frame.color, paint_instances(masks, o.index, o.pixel, frame.depth)),
             f"its masks: purity {p:.2f}"),
            (overlay(frame.color, paint_instances(result, o.index, o.pixel, frame.depth)),
             "instances"),
            (overlay(frame.color, paint_instances(gt_compact, o.index, o.pixel, frame.depth)),
             "ground truth"),
        ]  # fmt: skip
        rows.append(figure_affinity.titled_row(cells))
    Image.fromarray(np.concatenate(rows, axis=0)).save(args.out, quality=85)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
