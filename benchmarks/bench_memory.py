"""Peak memory of ``re0 segment`` on a long scan: 1000 frames at 640 x 480.

    .venv/bin/python benchmarks/bench_memory.py [--frames 1000] [--frame-step 1]

Writes a synthetic 1000-frame scene (colour and depth 640 x 480) once under the
system temp folder, then runs ``re0 segment --masks oracle`` on every frame in a child
process and reports its peak resident memory (ru_maxrss of the child) and the seconds.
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

WORK = Path(tempfile.gettempdir()) / "re0_bench"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--frame-step", type=int, default=1)
    args = ap.parse_args()
    from re0.scene.synth import SynthConfig, write_scene

    scene = WORK / f"long_{args.frames}"
    t0 = time.perf_counter()
    if not (scene / "gt").exists():
        cfg = SynthConfig(seed=7, frames=args.frames, color_size=(480, 640), depth_size=(480, 640))
        write_scene(scene, cfg)
    made = time.perf_counter() - t0
    out = WORK / f"long_{args.frames}_out"
    t0 = time.perf_counter()
    subprocess.run(
        [
            sys.executable,
            "-m",
            "re0.cli",
            "segment",
            str(scene),
            "--out",
            str(out),
            "--masks",
            "oracle",
            "--frame-step",
            str(args.frame_step),
            "--quiet",
        ],  # fmt: skip
        check=True,
    )
    secs = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    counts = json.loads((out / "summary.json").read_text())["counts"]
    print(f"{'scene':<22}{'frames':>7}{'points':>9}{'made s':>8}{'segment s':>10}{'peak MB':>9}")
    print(
        f"{scene.name:<22}{counts['frames']:>7d}{counts['points']:>9d}{made:>8.1f}"
        f"{secs:>10.1f}{peak:>9.0f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
