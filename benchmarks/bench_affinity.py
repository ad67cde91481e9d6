"""Seconds of the superpoint affinity clustering (``re0/lift/affinity.py``) on real scans.

    .venv/bin/python benchmarks/bench_affinity.py [--scenes scene0378_00,scene0470_00]
        [--masks sam] [--repeat 3]

Each scene is segmented once as ``re0 segment`` does at the CLI defaults (masks from the
cache after the first run); then its end stages are run again on the same observations
and superpoints with the clustering off, from the merge's instances (the default) and
from single superpoints, and the clustering's own seconds (neighbour pairs included) are
reported, the median of ``--repeat`` runs. scene0378_00's superpoints are TSDF segments,
which the default leaves out (``affinity.sources``): here they are let in, to time it.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"


def capture(scene: Path, masks: str) -> dict[str, Any]:
    """Segment ``scene`` and keep what its end stages were given."""
    import re0.pipeline as pipeline
    from re0.config import RunConfig
    from re0.run import open_scan, segment_scene

    seen: dict[str, Any] = {}
    end_stages = pipeline.end_stages

    def keep(lifter: Any, superpoints: Any, grids: Any, frame_ids: Any, counts: Any) -> Any:
        seen.update(lifter=lifter, superpoints=superpoints, grids=grids, frame_ids=frame_ids,
                    counts=counts)  # fmt: skip
        seen["result"] = end_stages(lifter, superpoints, grids, frame_ids, counts)
        return seen["result"]

    cfg = RunConfig(masks=masks, embedder="none")
    scan = open_scan(scene, cfg)
    pipeline.end_stages = keep
    try:
        with tempfile.TemporaryDirectory() as out:
            segment_scene(scan, out, cfg, quiet=True)
    finally:
        pipeline.end_stages = end_stages
    return seen


def run_end(seen: dict[str, Any], values: dict[str, object]) -> tuple[float, float, int]:
    """The end stages under ``values``: their seconds, the merge stage's (the mask-based
    merge and the clustering) and the instances."""
    import re0.pipeline as pipeline

    lifter = seen["lifter"]
    cfg = lifter.cfg.with_values(values)
    again = pipeline.FrameLifter(lifter.points, cfg, dict(lifter.seconds))
    again.votes, again.observations, again.next_id = (
        lifter.votes, lifter.observations, lifter.next_id,
    )  # fmt: skip
    t0 = time.perf_counter()
    res = pipeline.end_stages(
        again, seen["superpoints"], seen["grids"], seen["frame_ids"], dict(seen["counts"])
    )
    return time.perf_counter() - t0, res.seconds["merge"], res.n_instances


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default="scene0378_00,scene0470_00")
    ap.add_argument("--masks", default="sam")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    import re0

    print(f"re0 {re0.__version__}, masks {args.masks}, median of {args.repeat}")
    print(f"{'scene':14s} {'superpoints':>18s} {'variant':>12s} {'end stages s':>13s} "
          f"{'clustering s':>13s} {'instances':>9s}")  # fmt: skip
    sources = ["segs.json", "mesh segments", "point graph", "tsdf segments"]
    for name in args.scenes.split(","):
        seen = capture(SHARED / name, args.masks)
        segments, source = seen["superpoints"]
        n_sp = int((np.bincount(segments) > 1).sum()) if segments is not None else 0
        off = [run_end(seen, {"affinity.enabled": False}) for _ in range(args.repeat)]
        base, base_merge = (statistics.median(r[k] for r in off) for k in (0, 1))
        print(f"{name:14s} {f'{source} ({n_sp})':>18s} {'off':>12s} {base:13.2f} {'':>13s} "
              f"{off[0][2]:9d}")  # fmt: skip
        for start in ("merged", "superpoints"):
            values = {"affinity.sources": sources, "affinity.start": start}
            runs = [run_end(seen, values) for _ in range(args.repeat)]
            secs, merge = (statistics.median(r[k] for r in runs) for k in (0, 1))
            # From the merge's instances the clustering comes after the mask-based
            # merge (its seconds are the difference); from single superpoints it
            # replaces the merge.
            own = merge - base_merge if start == "merged" else merge
            print(f"{'':14s} {'':>18s} {start:>12s} {secs:13.2f} {own:13.2f} "
                  f"{runs[0][2]:9d}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
