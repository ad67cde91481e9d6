"""Benchmark of the aligned feature fusion (Eq. 6-7) with the packaged embedder.

    .venv/bin/python benchmarks/bench_fusion.py [--scene ../shared/data/scene0378_00]
        [--frame-step 10] [--masks auto|sam|classical] [--save-crops DIR] [--query TEXT ...]

Segments the scene once (masks through the on-disk cache, so a rerun does not recompute
them; ``auto`` = ``sam`` when ``re0 models`` has the ONNX files, else ``classical``),
then times the fusion stage: view selection and boxes, colour decoding, embedding, in
seconds per scene and crops per second, plus the embedder's load time. Target: fusion
at most 30 s on two cores. ``--save-crops`` writes the crops of the top hit of each
``--query`` (default: office chair, bookshelf, monitor, file cabinet, blackboard) to look
at.
"""

from __future__ import annotations

import argparse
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

    from PIL import Image

    from re0.masks.cache import CachedProvider
    from re0.masks.providers import make_provider
    from re0.pipeline import segment
    from re0.scene.config import ReadConfig, SourceConfig
    from re0.scene.readers import open_scene
    from re0.semantics.embedders import PackagedEmbedder
    from re0.semantics.fusion import FusionConfig, fuse_features, instance_crops
    from re0.semantics.labels import label_instances, query, scannet200_vocab

    masks = args.masks
    if masks == "auto":
        masks = "sam" if sam_available() else "classical"
    scene = open_scene(
        args.scene, ReadConfig(frame_step=args.frame_step, min_frames=0), SourceConfig()
    )
    provider = CachedProvider(make_provider(masks, scene))
    t0 = time.perf_counter()
    result = segment(scene, provider, progress=False)
    t_seg = time.perf_counter() - t0

    t0 = time.perf_counter()
    embedder = PackagedEmbedder()
    t_load = time.perf_counter() - t0
    cfg = FusionConfig()
    fusion = fuse_features(scene, result, embedder, cfg)
    t0 = time.perf_counter()
    vocab = scannet200_vocab()
    labels = label_instances(fusion.features, embedder, vocab, fusion.crop_features)
    t_labels = time.perf_counter() - t0

    s = fusion.seconds
    crops = fusion.counts["crops"]
    rows = [
        ("scene", scene.name),
        ("masks", f"{masks} (cache hits {provider.hits}, misses {provider.misses})"),
        ("frames", str(len(scene.frame_ids))),
        ("instances", str(result.n_instances)),
        ("segment s", f"{t_seg:.1f}"),
        ("embedder load s", f"{t_load:.1f}"),
        ("fusion select s", f"{s['select']:.2f}"),
        ("fusion read s", f"{s['read']:.2f}"),
        ("fusion embed s", f"{s['embed']:.2f}"),
        ("fusion total s", f"{s['total']:.2f}"),
        ("crops", str(crops)),
        ("crops / s (embed)", f"{crops / max(s['embed'], 1e-9):.1f}"),
        ("crops / s (fusion)", f"{crops / max(s['total'], 1e-9):.1f}"),
        ("frames read", str(fusion.counts["frames_read"])),
        ("instances without view", str(fusion.counts["instances_without_view"])),
        ("labels s (200 names)", f"{t_labels:.2f}"),
        ("target fusion <= 30 s", "ok" if s["total"] <= 30 else "MISSED"),
    ]
    width = max(len(k) for k, _ in rows)
    print(f"{'metric':<{width}}  value")
    for k, v in rows:
        print(f"{k:<{width}}  {v}")

    print("\nlabel histogram (top 10):")
    ids, counts = np.unique(labels.labels, return_counts=True)
    for i in np.argsort(-counts)[:10]:
        print(f"  {vocab.name_of(int(ids[i])):<20} {int(counts[i])}")
    print("\nqueries (top hit: instance, cosine, points, top-3 labels):")
    n_points = np.bincount(result.point_instance, minlength=result.n_instances + 1)[1:]
    for q in args.query:
        hits = query(fusion.features, embedder, q, top=3)
        if not hits:
            print(f"  {q!r}: no instance has a feature")
            continue
        k, score = hits[0]
        print(f"  {q!r}: #{k + 1} {score:.3f} {int(n_points[k])} pts {labels.top3(k)}")
        if args.save_crops is not None:
            out = args.save_crops / q.replace(" ", "_")
            out.mkdir(parents=True, exist_ok=True)
            for j, crop in enumerate(instance_crops(scene, fusion, k)):
                Image.fromarray(crop).save(out / f"inst{k + 1}_crop{j}.jpg", quality=90)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
