"""Peak memory of ``re0 segment`` on a long scan: 1000 frames at 640 x 480.

    .venv/bin/python benchmarks/bench_memory.py [--frames 1000] [--frame-step 1]
        [--sizes 240x320,480x640]

Writes a synthetic 1000-frame scene (colour and depth 640 x 480) once under the
system temp folder, then runs ``re0 segment --masks oracle`` on every frame in a child
process per processing size (``--size``: the default 240x320, and the full 480x640) and
reports its peak resident memory (ru_maxrss of that child) and the seconds.
"""

from __future__ import annotations

import argparse
import json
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
    ap.add_argument("--sizes", default="240x320,480x640")
    args = ap.parse_args()
    scene = WORK / f"long_{args.frames}"
    t0 = time.perf_counter()
    if not (scene / "gt").exists():
        # In a child process: Linux carries a process's peak RSS across fork and exec, so
        # a parent that grew while writing the scene would inflate every later child's
        # figure. This parent stays small; each measured child starts fresh.
        make = (
            "import sys; from re0.scene.synth import SynthConfig, write_scene; "
            "write_scene(sys.argv[1], SynthConfig(seed=7, frames=int(sys.argv[2]), "
            "color_size=(480, 640), depth_size=(480, 640)))"
        )
        subprocess.run([sys.executable, "-c", make, str(scene), str(args.frames)], check=True)
    made = time.perf_counter() - t0
    print(f"scene made in {made:.1f} s")
    print(f"{'scene':<22}{'frames':>7}{'points':>9}{'size':>9}{'segment s':>10}{'peak MB':>9}")
    for size in args.sizes.split(","):
        out = WORK / f"long_{args.frames}_out_{size}"
        code = (
            "import resource, sys; from re0.cli import main; rc = main(sys.argv[1:]); "
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr); "
            "sys.exit(rc)"
        )
        cmd = [sys.executable, "-c", code, "segment", str(scene), "--out", str(out)]
        cmd += ["--masks", "oracle", "--frame-step", str(args.frame_step), "--min-frames", "0"]
        cmd += ["--size", size]
        t0 = time.perf_counter()
        proc = subprocess.run([*cmd, "--quiet"], capture_output=True, text=True)
        if proc.returncode:
            sys.exit(f"{size}: re0 segment failed:\n{proc.stderr}")
        secs = time.perf_counter() - t0
        # ru_maxrss of the child itself (KiB on Linux), not of every child so far.
        peak = int(proc.stderr.strip().splitlines()[-1]) / 1024
        counts = json.loads((out / "summary.json").read_text())["counts"]
        print(
            f"{scene.name:<22}{counts['frames']:>7d}{counts['points']:>9d}{size:>9}"
            f"{secs:>10.1f}{peak:>9.0f}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
