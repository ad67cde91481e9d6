"""Benchmark of the 3D stages against frame decoding, with peak memory.

    .venv/bin/python benchmarks/bench_lift.py [--frame-step 1] [--scenes synth,scene0378_00]

For each scene: the seconds spent decoding frames (``read``), in projection, in
alignment + votes, in the merge, the ratio of the 3D stages (projection to merge) to
decoding, points x frames per second of the 3D stages, and the peak resident memory
of the process that ran it. Masks come from a cache made once (``classical`` masks for
real scans, ground-truth images for the synthetic scene), so mask time is not in the
3D figures. Each scene runs in its own process so that peak memory is its own.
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

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
WORK = Path(tempfile.gettempdir()) / "re0_bench"


def make_masks(scene_dir: Path, out: Path, frame_step: int) -> None:
    """Classical masks for every frame, written once as precomputed PNGs."""
    from re0.masks.providers import ClassicalProvider, write_label_png
    from re0.scene.scannet import ReadConfig, read_scannet

    sc = read_scannet(scene_dir, ReadConfig(frame_step=frame_step))
    todo = [f for f in sc.frame_ids if not (out / f"{f}.png").exists()]
    if not todo:
        return
    out.mkdir(parents=True, exist_ok=True)
    prov = ClassicalProvider()
    for fid in todo:
        write_label_png(out / f"{fid}.png", prov(sc.load_frame(fid)))


def run_one(scene_dir: Path, masks: str, frame_step: int) -> dict[str, float]:
    """Segment one scene in this process; return timings and peak memory."""
    from re0.masks.providers import make_provider
    from re0.pipeline import SegmentConfig, segment
    from re0.scene.scannet import ReadConfig, read_scannet

    cfg = SegmentConfig()
    cfg.read = ReadConfig(frame_step=frame_step)
    sc = read_scannet(scene_dir, cfg.read)
    t0 = time.perf_counter()
    res = segment(sc, make_provider(masks, sc), cfg, progress=False)
    total = time.perf_counter() - t0
    s = res.seconds
    lift = s["project"] + s["align"] + s.get("superpoints", 0.0) + s["merge"]
    return {
        "frames": len(sc.frame_ids),
        "points": sc.n_points,
        "read": s["read"],
        "masks": s["masks"],
        "project": s["project"],
        "align": s["align"],
        "merge": s["merge"],
        "superpoints": s.get("superpoints", 0.0),
        "lift": lift,
        "ratio": lift / max(s["read"], 1e-9),
        "pf_per_s": sc.n_points * len(sc.frame_ids) / max(lift, 1e-9),
        "total": total,
        "instances": res.n_instances,
        "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--frame-step", type=int, default=1)
    ap.add_argument("--scenes", default="synth,scene0378_00")
    ap.add_argument("--one", nargs=2, metavar=("SCENE_DIR", "MASKS"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(run_one(Path(args.one[0]), args.one[1], args.frame_step)))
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
            mdir = WORK / f"masks_{name}_classical"
            make_masks(scene_dir, mdir, args.frame_step)
            masks = f"precomputed:{mdir}"
        out = subprocess.run(
            [
                sys.executable,
                __file__,
                "--frame-step",
                str(args.frame_step),
                "--one",
                str(scene_dir),
                masks,
            ],  # fmt: skip
            check=True,
            capture_output=True,
            text=True,
        )
        rows.append((name, json.loads(out.stdout.strip().splitlines()[-1])))

    head = (
        f"{'scene':<14}{'frames':>7}{'points':>9}{'read s':>8}{'project':>8}{'align':>7}"
        f"{'superpt':>8}{'merge':>7}{'3D s':>7}{'3D/read':>8}{'Mpt*fr/s':>9}{'peak MB':>8}"
    )
    print(f"frame step {args.frame_step}; masks from a cache (not timed in 3D)")
    print(head)
    print("-" * len(head))
    for name, r in rows:
        print(
            f"{name:<14}{r['frames']:>7d}{r['points']:>9d}{r['read']:>8.2f}{r['project']:>8.2f}"
            f"{r['align']:>7.2f}{r['superpoints']:>8.2f}{r['merge']:>7.2f}{r['lift']:>7.2f}{r['ratio']:>8.2f}"
            f"{r['pf_per_s'] / 1e6:>9.1f}{r['peak_mb']:>8.0f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
