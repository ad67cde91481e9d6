"""Benchmark of the aligned feature fusion (Eq. 6-7) with the packaged embedder.

    .venv/bin/python benchmarks/bench_fusion.py [--scene ../shared/data/scene0378_00]
        [--frame-step 10] [--masks auto|sam|classical] [--save-crops DIR] [--query TEXT ...]

Segments the scene once as ``re0 segment`` does (:func:`re0.run.segment_scene` with the
packaged embedder, into a temporary folder; masks through the on-disk cache, so a rerun
does not recompute them; ``auto`` = ``sam`` when ``re0 models`` has the ONNX files, else
``classical``) and reports the fusion stage from its ``summary.json``: view selection and
boxes, colour decoding, embedding, in seconds per scene and crops per second, plus the
embedder's load time. Target: fusion
at most 30 s on two cores. ``--save-crops`` writes the crops of the top hit of each
``--query`` (default: office chair, bookshelf, monitor, file cabinet, blackboard) to look
at.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
QUERIES = ("office chair", "bookshelf", "monitor", "file cabinet", "blackboard")


def sam_available() -> bool:
    from re0.models import list_models

    return all(bool(m["present"]) and bool(m["sha_ok"]) for m in list_models())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, default=SHARED / "scene0378_00")
    ap.add_argument("--frame-step", type=int, default=10)
    ap.add_argument("--masks", default="auto", choices=("auto", "sam", "classical"))
    ap.add_argument("--save-crops", type=Path, default=None)
    ap.add_argument("--query", nargs="*", default=list(QUERIES))
    args = ap.parse_args(argv)

    from re0.config import RunConfig
    from re0.run import load_embedder, segment_scene
    from re0.semantics import search

    masks = args.masks
    if masks == "auto":
        masks = "sam" if sam_available() else "classical"
    cfg = RunConfig(masks=masks, embedder="packaged").with_values(
        {"read.frame_step": args.frame_step, "read.min_frames": 0}
    )
    # A whole re0 segment run (masks through the on-disk cache); the fusion's own
    # seconds and counts are in its summary.json.
    with tempfile.TemporaryDirectory(prefix="re0-bench-fusion-") as out:
        t0 = time.perf_counter()
        result = segment_scene(args.scene, out, cfg, quiet=True)
        t_run = time.perf_counter() - t0
        if args.save_crops is not None:
            embedder = load_embedder(cfg.embedder, True)  # the run's, built once
            for q in args.query:
                hits = search.rank_instances(result, q, embedder, 1)
                search.save_crops(result, hits, args.save_crops / q.replace(" ", "_"))
    summary = result.summary
    sem = summary.semantics or {}
    s, c = sem.get("seconds", {}), sem.get("counts", {})
    sec = summary.seconds
    t_seg = sum(v for k, v in sec.items() if k not in ("features", "labels", "embedder_load"))
    crops = int(c.get("crops", 0))
    rows = [
        ("scene", summary.scene),
        ("masks", f"{summary.masks} ({sec.get('masks', 0.0):.1f} s)"),
        ("frames", str(summary.counts["frames"])),
        ("instances", str(result.n_instances)),
        ("segment s", f"{t_seg:.1f}"),
        ("embedder load s", f"{sec.get('embedder_load', 0.0):.1f}"),
        ("fusion select s", f"{s['select']:.2f}"),
        ("fusion read s", f"{s['read']:.2f}"),
        ("fusion embed s", f"{s['embed']:.2f}"),
        ("fusion total s", f"{s['total']:.2f}"),
        ("crops", str(crops)),
        ("crops / s (embed)", f"{crops / max(s['embed'], 1e-9):.1f}"),
        ("crops / s (fusion)", f"{crops / max(s['total'], 1e-9):.1f}"),
        ("frames read", str(c["frames_read"])),
        ("instances without view", str(c["instances_without_view"])),
        ("labels s (200 names)", f"{sec.get('labels', 0.0):.2f}"),
        ("whole run s", f"{t_run:.1f}"),
        ("target fusion <= 30 s", "ok" if s["total"] <= 30 else "MISSED"),
    ]
    width = max(len(k) for k, _ in rows)
    print(f"{'metric':<{width}}  value")
    for k, v in rows:
        print(f"{k:<{width}}  {v}")

    print("\nlabel histogram (top 10):")
    names = {int(i["label"]): str(i["name"]) for i in summary.instances}
    ids, counts = np.unique(result.labels, return_counts=True)
    for i in np.argsort(-counts)[:10]:
        print(f"  {names.get(int(ids[i]), ''):<20} {int(counts[i])}")
    print("\nqueries (top hit: instance, cosine, points, top-3 labels):")
    embedder = load_embedder(cfg.embedder, True)
    for q in args.query:
        hits = search.rank_instances(result, q, embedder, 1)
        if not hits:
            print(f"  {q!r}: no instance has a feature")
            continue
        h = hits[0]
        top3 = [tuple(t) for t in summary.instances[h.instance - 1]["top3"]]
        print(f"  {q!r}: #{h.instance} {h.score:.3f} {h.points} pts {top3}")
    if args.save_crops is not None:
        print(f"\ncrops of each query's top hit under {args.save_crops}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
