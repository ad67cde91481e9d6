"""Open-vocabulary quality of an embedder on scenes with ground truth.

    .venv/bin/python benchmarks/bench_semantics.py [SCENE ...] [--masks oracle]
        [--frame-step 10] [--embedder packaged] [--out /tmp/re0-bench-sem]

For each scene (default: a synthetic room, seed 0, written first, and
../shared/data/scene0470_00): ``re0 segment`` with the given masks and embedder, then

- the ScanNet AP with predicted labels (the paper's mAP), with each instance's label
  taken from its ground-truth points (mAP_GT) and class-agnostic;
- top-1 / top-3 label accuracy: an instance is right when its predicted label (or one
  of its three best) is the most frequent ground-truth class of its points; counted
  over all instances and without walls and floors (which a classifier of objects cannot
  name), and weighted by points;
- query retrieval: for each ground-truth class present, ``re0 query`` its name; right
  when the top hit's points are mostly of that class.

With ``--masks oracle`` the instances are the ground truth's own, so the numbers measure
the labels alone.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"


def gt_majority(gt: np.ndarray, point_instance: np.ndarray, k: int) -> np.ndarray:
    """(k,) most frequent ground-truth class of each instance's points (0 = none)."""
    cls = gt // 1000
    sel = (point_instance > 0) & (cls > 0)
    n_cls = int(cls.max(initial=0)) + 1
    table = np.zeros((k + 1, n_cls), dtype=np.int64)
    np.add.at(table, (point_instance[sel], cls[sel]), 1)
    major = table.argmax(axis=1)
    major[table.max(axis=1) == 0] = 0
    return np.asarray(major[1:])


def accuracy(out: Path, gt_file: Path) -> dict[str, float]:
    from re0.evaluation.scannet import read_gt

    z = np.load(out / "instances.npz")
    k = int(z["labels"].shape[0])
    major = gt_majority(read_gt(gt_file), z["point_instance"].astype(np.int64), k)
    points = np.bincount(z["point_instance"], minlength=k + 1)[1:]
    have = major > 0
    obj = have & ~np.isin(major, (1, 3))  # not wall, not floor
    top1 = z["labels"] == major
    top3 = (z["top_labels"] == major[:, None]).any(axis=1)
    return {
        "instances": float(k),
        "objects": float(obj.sum()),
        "top1": float(top1[have].mean()) if have.any() else float("nan"),
        "top3": float(top3[have].mean()) if have.any() else float("nan"),
        "top1_objects": float(top1[obj].mean()) if obj.any() else float("nan"),
        "top3_objects": float(top3[obj].mean()) if obj.any() else float("nan"),
        "top1_points": float(points[top1 & have].sum() / max(points[have].sum(), 1)),
    }


def retrieval(out: Path, gt_file: Path, embedder: object) -> tuple[int, int]:
    """For each ground-truth class present, query its name: is the top hit's majority
    ground-truth class that class? Returns (right, classes)."""
    from re0.evaluation.classes import SCANNET200_CLASSES
    from re0.evaluation.scannet import read_gt
    from re0.semantics import search

    names = dict(SCANNET200_CLASSES)
    seg = search.load_output(out)
    pi = seg.arrays["point_instance"].astype(np.int64)
    major = gt_majority(read_gt(gt_file), pi, int(seg.arrays["labels"].shape[0]))
    present = sorted({int(c) for c in major if c > 0})
    right = 0
    for c in present:
        hits = search.rank_instances(seg, names[c], embedder, 1)
        right += bool(hits) and int(major[hits[0].instance - 1]) == c
    return right, len(present)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenes", nargs="*", type=Path)
    ap.add_argument("--masks", default="oracle")
    ap.add_argument("--frame-step", type=int, default=10)
    ap.add_argument("--embedder", default="packaged")
    ap.add_argument("--out", type=Path, default=Path("/tmp/re0-bench-sem"))
    ap.add_argument(
        "--segment-flag",
        action="append",
        default=[],
        metavar="FLAG",
        help="pass a flag to re0 segment (e.g. --segment-flag=--no-structure-labels)",
    )
    args = ap.parse_args(argv)

    from re0.cli import main as re0
    from re0.evaluation.scannet import EvalConfig, evaluate_dirs
    from re0.scene.synth import SynthConfig, write_scene

    scenes = list(args.scenes)
    if not scenes:
        synth = args.out / "synth_000"
        if not (synth / "gt").is_dir():
            write_scene(synth, SynthConfig(seed=0))
        scenes = [synth, SHARED / "scene0470_00"]
    rows = []
    for scene in scenes:
        out = args.out / f"out_{scene.name}"
        t0 = time.perf_counter()
        argv_seg = ["segment", str(scene), "--out", str(out), "--masks", args.masks,
                    "--frame-step", str(args.frame_step), "--min-frames", "0",
                    "--embedder", args.embedder, "--quiet", *args.segment_flag]  # fmt: skip
        if re0(argv_seg) != 0:
            return 1
        wall = time.perf_counter() - t0
        gt_dir = scene / "gt"
        ap_modes = {
            m: evaluate_dirs(out, gt_dir, EvalConfig(label_mode=m))
            for m in ("pred", "gt", "agnostic")
        }
        acc = accuracy(out, gt_dir / f"{scene.name}.txt")
        from re0.run import load_embedder

        right, n_cls = retrieval(out, gt_dir / f"{scene.name}.txt", load_embedder(args.embedder))
        acc["query_right"], acc["query_classes"] = float(right), float(n_cls)
        summary = json.loads((out / "summary.json").read_text())
        rows.append((scene.name, ap_modes, acc, summary["seconds"], wall))

    print(f"embedder {args.embedder}, masks {args.masks}, frame step {args.frame_step}\n")
    print(f"{'scene':<14}{'mode':<10}{'AP':>7}{'AP50':>7}{'AP25':>7}")
    for name, modes, _, _, _ in rows:
        for m, r in modes.items():
            label = {"pred": "mAP", "gt": "mAP_GT", "agnostic": "agnostic"}[m]
            print(f"{name:<14}{label:<10}{r['AP']:>7.3f}{r['AP50']:>7.3f}{r['AP25']:>7.3f}")
    print(f"\n{'scene':<14}{'inst':>5}{'obj':>5}{'top1':>7}{'top3':>7}{'top1 obj':>9}"
          f"{'top3 obj':>9}{'top1 pts':>9}{'query':>7}{'features s':>11}"
          f"{'labels s':>9}")  # fmt: skip
    for name, _, a, sec, _ in rows:
        print(f"{name:<14}{int(a['instances']):>5}{int(a['objects']):>5}{a['top1']:>7.3f}"
              f"{a['top3']:>7.3f}{a['top1_objects']:>9.3f}{a['top3_objects']:>9.3f}"
              f"{a['top1_points']:>9.3f}"
              f"{int(a['query_right']):>4}/{int(a['query_classes']):<2}"
              f"{sec.get('features', 0):>11.2f}"
              f"{sec.get('labels', 0):>9.2f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
