"""Benchmark of the 3D stages against frame decoding, with peak memory.

    .venv/bin/python benchmarks/bench_lift.py [--frame-step 1] [--scenes synth,scene0378_00]
        [--methods re0,paper] [--cold] [--masks classical|sam] [--repeat N]

For each scene: the seconds spent decoding frames (``read``), in projection, in
alignment + votes, in the merge, the ratio of the 3D stages (projection to merge) to
decoding, points x frames per second of the 3D stages, and the peak resident memory
of the process that ran it. Masks come from a cache made once (``classical`` masks for
real scans, ground-truth images for the synthetic scene), so mask time is not in the
3D figures. Each scene runs in its own process so that peak memory is its own.
``--methods`` runs each scene with every listed method (``paper`` = the paper's 3D
core, ``re0+poses`` = re0 with ``--refine-poses``; 3D / paper = the method's 3D seconds
over the paper's); ``--cold`` builds
superpoints without their on-disk cache (a first run on a new cloud). ``--masks sam``
lifts the ``sam`` masks of real scans instead (from the mask cache, made on the first
run, which is not timed: a warm-up run per method precedes the timed ones);
``--repeat N`` times every method N times, alternating, and reports the median run;
the ratios to the paper pipeline are then medians of *paired* ratios (each run over the
paper run of the same round, seconds apart), with their range over the rounds in
``pair range``: this machine's speed drifts by a third over minutes, which a ratio of
two medians taken at different moments carries, and a pair taken together does not.
``3D s`` is projection to unions without the filter stage (as in earlier figures);
``all 3D`` adds the filter stage (small-instance filter, re0's fill of unlabelled points,
scores), and ``all / paper`` is its ratio to the paper pipeline's. The stage times of
work on the second thread (mask hygiene, ``--refine-poses``) are its own time, so they
may add up to more than the wall time. Each run is a whole ``re0 segment`` run
(:func:`re0.run.segment_scene` with ``embedder="none"``, outputs into a temporary
folder): the stage seconds are its ``summary.json``'s (keys ``re0.pipeline.LIFT_STAGES``),
``total s`` is its wall time (reading the scan, the pose check of method re0, frame
decoding, masks from the cache, the 3D stages, pictures and outputs written: with
hundreds of classical-mask instances, one ``pred_mask`` file of every point each, the
writing takes longer than the 3D stages), and the peak memory includes all of it.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
WORK = Path(tempfile.gettempdir()) / "re0_bench"


def make_masks(scene_dir: Path, out: Path, frame_step: int) -> None:
    """Classical masks for every frame, written once as precomputed PNGs (the provider
    alone, on purpose: the timed runs then read masks and do not make them)."""
    from re0.masks.providers import ClassicalProvider, write_label_png
    from re0.scene.config import ReadConfig, SourceConfig
    from re0.scene.readers import open_scene

    sc = open_scene(scene_dir, ReadConfig(frame_step=frame_step, min_frames=0), SourceConfig())
    todo = [f for f in sc.frame_ids if not (out / f"{f}.png").exists()]
    if not todo:
        return
    out.mkdir(parents=True, exist_ok=True)
    prov = ClassicalProvider()
    for fid in todo:
        write_label_png(out / f"{fid}.png", prov(sc.load_frame(fid)))


def run_one(
    scene_dir: Path, masks: str, frame_step: int, method: str = "re0", cold: bool = False
) -> dict[str, float]:
    """Segment one scene in this process as ``re0 segment`` does
    (:func:`re0.run.segment_scene`, no embedder, outputs into a temporary folder); return
    the timings of its ``summary.json`` and the peak memory."""
    from re0.config import RunConfig
    from re0.pipeline import LIFT_STAGES
    from re0.run import segment_scene

    base, _, extra = method.partition("+")
    cfg = RunConfig.preset(base, masks=masks, embedder="none").with_values(
        {
            "read.frame_step": frame_step,
            "read.min_frames": 0,
            # "re0+poses": with the per-frame pose refinement always on (--refine-poses);
            # re0 otherwise runs the pose check first, as re0 segment does.
            "refine_poses": "on" if extra == "poses" else "auto",
            "superpoints.cache": not cold,
        }
    )
    with tempfile.TemporaryDirectory(prefix="re0-bench-lift-") as out:
        if masks == "sam":  # masks into the cache, untimed
            segment_scene(scene_dir, out, cfg, quiet=True)
        t0 = time.perf_counter()
        res = segment_scene(scene_dir, out, cfg, quiet=True)
        total = time.perf_counter() - t0
    s = res.summary.seconds
    counts = res.summary.counts
    all_3d = sum(s.get(k, 0.0) for k in LIFT_STAGES)
    lift = all_3d - s.get("filter", 0.0)  # as in the earlier figures
    return {
        "frames": counts["frames"],
        "points": counts["points"],
        "read": s["read"],
        "masks": s["masks"],
        "project": s["project"],
        "align": s["align"],
        "merge": s["merge"],
        "superpoints": s.get("superpoints", 0.0),
        "lift": lift,
        "all_3d": all_3d,
        "ratio": lift / max(s["read"], 1e-9),
        "pf_per_s": counts["points"] * counts["frames"] / max(lift, 1e-9),
        "total": total,
        "instances": res.n_instances,
        "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--frame-step", type=int, default=1)
    ap.add_argument("--scenes", default="synth,scene0378_00")
    ap.add_argument("--methods", default="re0")
    ap.add_argument("--cold", action="store_true")
    ap.add_argument("--masks", default="classical", choices=("classical", "sam"))
    ap.add_argument("--repeat", type=int, default=1, metavar="N")
    ap.add_argument(
        "--one", nargs=3, metavar=("SCENE_DIR", "MASKS", "METHOD"), help=argparse.SUPPRESS
    )
    args = ap.parse_args()
    if args.one:
        one = args.one
        print(json.dumps(run_one(Path(one[0]), one[1], args.frame_step, one[2], args.cold)))
        return 0

    rows = []
    for name in args.scenes.split(","):
        if name == "synth":
            from re0.scene.synth import SynthConfig, write_scene

            scene_dir = WORK / "synth_000"
            if not (scene_dir / "gt").exists():
                write_scene(scene_dir, SynthConfig(seed=0))
            masks = "oracle"
        else:
            scene_dir = SHARED / name
            if not scene_dir.is_dir():
                print(f"skipping {name}: {scene_dir} not found")
                continue
            if args.masks == "sam":
                masks = "sam"
            else:
                mdir = WORK / f"masks_{name}_classical"
                make_masks(scene_dir, mdir, args.frame_step)
                masks = f"precomputed:{mdir}"
        runs: dict[str, list[dict[str, float]]] = {m: [] for m in args.methods.split(",")}
        for _ in range(max(1, args.repeat)):
            for method in runs:
                cmd = [sys.executable, __file__, "--frame-step", str(args.frame_step)]
                cmd += ["--cold"] * args.cold + ["--one", str(scene_dir), masks, method]
                out = subprocess.run(cmd, check=True, capture_output=True, text=True)
                runs[method].append(json.loads(out.stdout.strip().splitlines()[-1]))
        for method, rs in runs.items():
            row = dict(sorted(rs, key=lambda r: r["all_3d"])[len(rs) // 2])
            if "paper" in runs:
                for key in ("lift", "all_3d"):
                    pair = [r[key] / p[key] for r, p in zip(rs, runs["paper"], strict=True)]
                    row[f"{key}_paired"] = float(np.median(pair))
                    row[f"{key}_range"] = (min(pair), max(pair))
            rows.append((name, method, row))

    head = (
        f"{'scene':<14}{'method':<10}{'frames':>7}{'points':>9}{'read s':>8}{'project':>8}"
        f"{'align':>7}"
        f"{'superpt':>8}{'merge':>7}{'3D s':>7}{'3D/read':>8}{'Mpt*fr/s':>9}{'peak MB':>8}"
        f"{'3D/paper':>9}{'all 3D':>7}{'all/paper':>10}{'pair range':>12}{'total s':>8}"
    )
    cache = "superpoints built (no cache)" if args.cold else "superpoint cache used"
    print(
        f"frame step {args.frame_step}; {args.masks} masks from a cache (not timed in 3D); "
        f"{cache}; median of {max(1, args.repeat)} run(s)"
    )
    print(head)
    print("-" * len(head))
    for name, method, r in rows:
        paired = "all_3d_paired" in r
        rel = f"{r['lift_paired']:>9.2f}" if paired else f"{'-':>9}"
        rel += f"{r['all_3d']:>7.2f}"
        rel += f"{r['all_3d_paired']:>10.2f}" if paired else f"{'-':>10}"
        lo, hi = r.get("all_3d_range", (0.0, 0.0))
        rel += f"{f'{lo:.2f}-{hi:.2f}':>12}" if paired else f"{'-':>12}"
        print(
            f"{name:<14}{method:<10}{r['frames']:>7d}{r['points']:>9d}{r['read']:>8.2f}{r['project']:>8.2f}"
            f"{r['align']:>7.2f}{r['superpoints']:>8.2f}{r['merge']:>7.2f}{r['lift']:>7.2f}{r['ratio']:>8.2f}"
            f"{r['pf_per_s'] / 1e6:>9.1f}{r['peak_mb']:>8.0f}{rel}{r['total']:>8.2f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
