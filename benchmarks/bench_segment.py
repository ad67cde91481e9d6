"""Where a whole ``re0 segment`` run spends its time, first run against rerun.

    .venv/bin/python benchmarks/bench_segment.py [--scene ../shared/data/scene0378_00]
        [--masks sam] [--runs 2] [--cache DIR]

Runs ``re0 segment SCENE --masks M`` (defaults otherwise, so semantics with the packaged
embedder) ``--runs`` times in child processes, each a fresh interpreter as a user's
command is, all sharing one cache folder (``$RE0_CACHE_DIR``; by default a new
temporary folder, so the first run builds everything: masks, superpoints, the
classifier's ONNX export, the class-name and vocabulary embeddings). Prints the wall
time of each run and the seconds per stage from its ``summary.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scene", default=str(REPO.parent / "shared" / "data" / "scene0378_00"))
    ap.add_argument("--masks", default="sam")
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--cache", default=None, help="cache folder (default: a new temporary one)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="re0-bench-segment-") as tmp:
        env = {**os.environ, "RE0_CACHE_DIR": args.cache or str(Path(tmp) / "cache")}
        runs: list[tuple[float, dict[str, float]]] = []
        for k in range(args.runs):
            out = Path(tmp) / f"out{k}"
            cmd = [sys.executable, "-m", "re0.cli", "segment", args.scene, "--out", str(out)]
            t0 = time.perf_counter()
            subprocess.run(
                [*cmd, "--masks", args.masks, "--quiet"],
                env=env,
                check=True,
                stdout=subprocess.DEVNULL,
            )
            wall = time.perf_counter() - t0
            summary = json.loads((out / "summary.json").read_text())
            runs.append((wall, summary["seconds"]))
            counts = summary["counts"]
    stages = list(runs[0][1])
    print(
        f"re0 segment {Path(args.scene).name} --masks {args.masks}: {counts['frames']} frames, "
        f"{counts['points']} points, {counts['instances']} instances"
    )
    head = f"{'stage':<16}" + "".join(f"{f'run {k + 1} s':>10}" for k in range(len(runs)))
    print(head)
    print("-" * len(head))
    for st in stages:
        print(f"{st:<16}" + "".join(f"{r[1].get(st, 0.0):>10.2f}" for r in runs))
    print(f"{'wall (process)':<16}" + "".join(f"{r[0]:>10.1f}" for r in runs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
