"""Latency and memory of live segmentation (:class:`re0.Segmenter`, ``re0 live``).

    .venv/bin/python benchmarks/bench_live.py [--scene ../shared/data/scene0378_00]
        [--masks sam] [--stream 10000] [--json F]

1. **Latency.** scene0378_00's frames at the CLI default (240x320, its frame step) fed
   one by one to a Segmenter with ``--masks`` (fresh mask cache: every mask computed)
   and its cloud. Per frame: the mask time (a frame's share of its batch: ``sam`` tiles
   several frames into one encoder run, so a frame also waits for its batch-mates; the
   batch's whole time is reported too) and the 3D time (hygiene, projection, alignment,
   votes): median and 95th percentile. Then the cost of ``snapshot()`` halfway and at
   the end, and of ``finish()`` (no semantics).
2. **Memory.** A synthetic 300-frame room streamed ``--stream`` times frame by frame
   (frames read from disk, as a camera would hand them over; oracle masks, a robot
   circling the room) with ``live.revisit`` (5 cm, 5 degrees): resident memory after
   each 1000 frames (``/proc/self/statm``) and the process peak (VmHWM). The same
   stream's first 2000 frames without ``revisit`` show what each lifted frame costs.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def peak_mb() -> float:
    """This process's peak resident memory (VmHWM: unlike ru_maxrss, which Linux keeps
    across exec, it starts afresh in a child)."""
    with open("/proc/self/status") as f:
        line = next(x for x in f if x.startswith("VmHWM:"))
    return int(line.split()[1]) / 1024


def latency(scene_dir: Path, masks: str) -> dict[str, Any]:
    import re0
    from re0.live import Segmenter

    cfg = re0.RunConfig(masks=masks, embedder="none")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = re0.open_scene(scene_dir, cfg)
    seg = Segmenter(cfg, cloud=scene)
    changes = []
    snaps = {}
    half = len(scene.frame_ids) // 2
    t_all = time.perf_counter()
    for k, frame in enumerate(scene.frames()):
        changes += seg.add_frame(frame)
        if k == half:
            t0 = time.perf_counter()
            seg.snapshot()
            snaps["snapshot_half_s"] = time.perf_counter() - t0
    changes += seg.flush()
    feed_s = time.perf_counter() - t_all
    t0 = time.perf_counter()
    snap = seg.snapshot()
    snaps["snapshot_end_s"] = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        seg.finish(Path(tmp) / "out", views=False)
        snaps["finish_s"] = time.perf_counter() - t0
    m = np.array([c.seconds["masks"] for c in changes])
    b = np.array(sorted({c.seconds["batch"] for c in changes}))
    d = np.array([c.seconds["3d"] for c in changes])
    return {
        "scene": scene_dir.name,
        "masks": masks,
        "frames": len(changes),
        "frames_per_batch": int(seg.provider.frames_per_encoder),
        "masks_median_s": float(np.median(m)),
        "masks_p95_s": float(np.quantile(m, 0.95)),
        "batch_median_s": float(np.median(b)),
        "3d_median_ms": float(np.median(d) * 1000),
        "3d_p95_ms": float(np.quantile(d, 0.95) * 1000),
        "feed_s": feed_s,
        "instances": snap.n_instances,
        **snaps,
    }


def memory_phase(n_frames: int, revisit: tuple[float, float] | None) -> dict[str, Any]:
    """One stream in this process: resident MB after every 1000 frames, and the peak."""
    import re0
    from re0.live import Segmenter
    from re0.scene.synth import SynthConfig, write_scene

    room = Path(tempfile.gettempdir()) / "re0_bench_live" / "room300"
    if not (room / "pose").is_dir():
        write_scene(room, SynthConfig(seed=11, frames=300))
    cfg = re0.RunConfig(masks="oracle", embedder="none")
    cfg.read.frame_step, cfg.read.min_frames = 1, 0
    cfg.live.revisit = revisit
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = re0.open_scene(room, cfg)
        seg = Segmenter(cfg, cloud=scene)
    ids = scene.frame_ids
    rss: dict[int, int] = {}
    t0 = time.perf_counter()
    for k in range(n_frames):
        seg.add_frame(scene.load_frame(ids[k % len(ids)]))
        if (k + 1) % 1000 == 0:
            rss[k + 1] = round(rss_mb())
            print(f"  {k + 1} frames, {seg.stats.frames} lifted, {rss[k + 1]} MB",
                  file=sys.stderr, flush=True)  # fmt: skip
    return {
        "revisit": revisit,
        "frames": n_frames,
        "lifted": seg.stats.frames,
        "points": int(scene.n_points),
        "seconds": round(time.perf_counter() - t0, 1),
        "rss_mb": rss,
        "peak_mb": round(peak_mb()),
    }


def memory(stream: int) -> list[dict[str, Any]]:
    """Each stream in a fresh child process (memory freed by one run is not returned to
    the system, so two in one process would read as one)."""
    runs = []
    for frames, revisit in ((stream, "0.05,5"), (2000, "none")):
        cmd = [sys.executable, __file__, "--phase", str(frames), revisit]
        done = subprocess.run(cmd, check=True, stdout=subprocess.PIPE, text=True)
        runs.append(json.loads(done.stdout))
    return runs


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scene", type=Path, default=DATA / "scene0378_00")
    ap.add_argument("--masks", default="sam")
    ap.add_argument("--stream", type=int, default=10_000)
    ap.add_argument("--skip-memory", action="store_true")
    ap.add_argument("--skip-latency", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--phase", nargs=2, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.phase:  # a child of memory()
        frames, rule = args.phase
        revisit = None if rule == "none" else tuple(float(v) for v in rule.split(","))
        print(json.dumps(memory_phase(int(frames), revisit)))  # type: ignore[arg-type]
        return 0
    lat = None
    if not args.skip_latency:
        with tempfile.TemporaryDirectory(prefix="re0-bench-live-") as cache:
            os.environ["RE0_CACHE_DIR"] = cache  # every mask computed, none from a cache
            lat = latency(args.scene, args.masks)
        print(json.dumps(lat, indent=1))
    mem = None if args.skip_memory else memory(args.stream)
    if mem is not None:
        print(json.dumps(mem, indent=1))
    if args.json:
        args.json.write_text(json.dumps({"latency": lat, "memory": mem}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
