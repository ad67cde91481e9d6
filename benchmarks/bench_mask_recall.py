"""How well a mask provider recovers ground-truth instance images, per scene.

    .venv/bin/python benchmarks/bench_mask_recall.py [--scenes synth3,scene0470_00]
        [--masks sam] [--frame-step 10] [--set granularity='"best"' ...]

For every frame at the frame step, each ground-truth instance that covers at least 1 %
of the frame counts as recovered when one predicted mask overlaps it with IoU >= 0.5.
Prints, per scene, the share recovered, the median best IoU, and masks per frame, for
the provider's masks and for the masks the 3D stage lifts (after the depth-seam and corner splits of
``re0.masks.hygiene``; ``--hygiene field=value`` overrides its config).
Scenes: synthetic rooms (``synthS``) and ../shared/data scenes with ``gt_masks/``.
Masks come from the on-disk mask cache when present. ``--set field=value`` (JSON value)
overrides a ``SamConfig`` field of the ``sam`` masks, for sweeps.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from bench_quality import mask_provider, parse_sets, scene_dir


def best_ious(gt: np.ndarray, pred: np.ndarray, min_frac: float) -> np.ndarray:
    """Best IoU of each GT instance covering >= ``min_frac`` of the frame (vectorised)."""
    g = gt.ravel().astype(np.int64)
    p = pred.ravel().astype(np.int64)
    ng, npred = int(g.max()) + 1, int(p.max()) + 1
    inter = np.bincount(g * npred + p, minlength=ng * npred).reshape(ng, npred)
    gs, ps = inter.sum(1), inter.sum(0)
    iou = inter / np.maximum(gs[:, None] + ps[None, :] - inter, 1)
    iou[:, 0] = 0.0  # background is no mask
    big = np.flatnonzero(gs >= min_frac * g.size)
    big = big[big > 0]
    return iou[big].max(axis=1) if iou.shape[1] > 1 else np.zeros(big.size)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenes", default="synth3,scene0470_00")
    ap.add_argument("--masks", default="sam")
    ap.add_argument("--frame-step", type=int, default=10)
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    ap.add_argument(
        "--hygiene",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a HygieneConfig field (JSON value) of the split column",
    )
    args = ap.parse_args()
    sam_fields = parse_sets(args.set)

    from re0.masks.hygiene import HygieneConfig, clean_labels
    from re0.masks.providers import OracleProvider
    from re0.pipeline import predict_frames
    from re0.scene.config import ReadConfig, SourceConfig
    from re0.scene.readers import open_scene

    hyg = HygieneConfig(**parse_sets(args.hygiene))
    sets = f", sam overrides {sam_fields}" if sam_fields else ""
    print(f"masks {args.masks}, frame step {args.frame_step}{sets}, GT instances >= 1% of a frame")
    head = (
        f"{'scene':<14}{'frames':>7}{'GT inst':>8}{'IoU>=.5':>9}{'median IoU':>11}{'masks/fr':>9}"
        f"{'split >=.5':>11}{'split med':>10}"
    )
    print(head)
    print("-" * len(head))
    for name in args.scenes.split(","):
        d = scene_dir(name)
        if d is None or not (d / "gt_masks").is_dir():
            print(f"{name}: no gt_masks, skipped")
            continue
        sc = open_scene(d, ReadConfig(frame_step=args.frame_step, min_frames=0), SourceConfig())
        # The mask provider and the hygiene split alone, no segmentation: this scores the
        # 2D masks against gt_masks frame by frame, which a run (re0.run.segment_scene)
        # does not expose; the provider is built as a run builds it (mask cache included).
        oracle = OracleProvider(sc)
        prov = mask_provider(args.masks, sc, sam_fields)
        ious, split_ious, n_masks = [], [], []
        for frame, labels in predict_frames(sc, prov):
            gt = oracle(frame)
            ious.append(best_ious(gt, labels, 0.01))
            split = clean_labels(labels, frame.depth, frame.intrinsics, hyg)
            split_ious.append(best_ious(gt, split, 0.01))
            n_masks.append(len(np.unique(labels[labels > 0])))
        allv = np.concatenate(ious)
        sv = np.concatenate(split_ious)
        print(
            f"{name:<14}{len(n_masks):>7d}{allv.size:>8d}{np.mean(allv >= 0.5):>9.3f}"
            f"{np.median(allv):>11.3f}{np.mean(n_masks):>9.1f}"
            f"{np.mean(sv >= 0.5):>11.3f}{np.median(sv):>10.3f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
