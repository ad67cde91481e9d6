"""What one scene costs, for planning a large run (docs/scale.md): seconds, peak memory,
output and mask-cache bytes per scene, and how `re0 batch` spreads scenes over workers.

    .venv/bin/python benchmarks/bench_scale.py [--masks sam] [--workers 1,2] [--json F]

1. A warm-up run on a small synthetic room builds what a machine builds once (the
   embedder's ONNX export and class-name embeddings) in a fresh ``RE0_CACHE_DIR``.
2. Each scene is segmented with the CLI defaults (``re0 segment SCENE --masks M``) in a
   child process reading that cache: its masks are new, as every scene's are in a large
   run. Reported: wall seconds, peak resident memory (``os.wait4``'s ru_maxrss of that
   child), frames processed, output folder bytes and the bytes it added to the cache.
   scene0378_00 runs twice, at the default step and with every one of its 190 frames
   (``--frame-step 1 --min-frames 0``), which gives the cost of one more frame.
3. ``re0 batch`` over the two scenes with each ``--workers`` count, each from a copy of
   the cache as the warm-up left it (so the masks are computed again): wall seconds, to
   see what a second worker on the same cores buys.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"


def tree_bytes(root: Path) -> int:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file()) if root.exists() else 0


def run_child(cmd: list[str], env: dict[str, str]) -> tuple[float, float]:
    """Wall seconds and peak resident MiB of one child process (ru_maxrss is KiB)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        err = proc.stderr.read().decode() if proc.stderr else ""
        raise SystemExit(f"{' '.join(cmd)} failed: {err.strip()[-400:]}")
    return wall, usage.ru_maxrss / 1024


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--masks", default="sam")
    ap.add_argument("--workers", default="1,2", help="worker counts for re0 batch")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = ap.parse_args()
    re0 = [sys.executable, "-m", "re0.cli"]
    rows: list[dict[str, Any]] = []
    batch: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="re0-bench-scale-") as tmp_s:
        tmp = Path(tmp_s)
        cache = tmp / "cache"
        env = {**os.environ, "RE0_CACHE_DIR": str(cache)}
        subprocess.run([*re0, "synth", str(tmp / "warm"), "--frames", "30"], env=env,
                       check=True, capture_output=True)  # fmt: skip
        run_child([*re0, "segment", str(tmp / "warm"), "--out", str(tmp / "warm_out"),
                   "--masks", "oracle", "--quiet"], env)  # fmt: skip
        warm = tmp / "cache_warm"  # what every batch below starts from
        shutil.copytree(cache, warm, symlinks=True)
        runs = [
            ("scene0378_00", []),
            ("scene0378_00", ["--frame-step", "1", "--min-frames", "0"]),
            ("scene0470_00", []),
        ]
        for k, (name, extra) in enumerate(runs):
            out = tmp / f"out{k}"
            before = tree_bytes(cache)
            cmd = [*re0, "segment", str(DATA / name), "--out", str(out), "--masks", args.masks]
            wall, peak = run_child([*cmd, *extra, "--quiet"], env)
            summary = json.loads((out / "summary.json").read_text())
            rows.append(
                {
                    "scene": name,
                    "options": " ".join(extra) or "defaults",
                    "frames": summary["counts"]["frames"],
                    "points": summary["counts"]["points"],
                    "instances": summary["counts"]["instances"],
                    "wall_s": round(wall, 1),
                    "masks_s": round(summary["seconds"].get("masks", 0.0), 1),
                    "peak_mb": round(peak),
                    "out_mb": round(tree_bytes(out) / 2**20, 2),
                    "cache_mb": round((tree_bytes(cache) - before) / 2**20, 2),
                }
            )
            print(json.dumps(rows[-1]), flush=True)
        root = tmp / "scenes"
        root.mkdir()
        for name in ("scene0378_00", "scene0470_00"):
            (root / name).symlink_to(DATA / name)
        for workers in [int(w) for w in args.workers.split(",")]:
            wcache = tmp / f"cache_w{workers}"
            shutil.copytree(warm, wcache, symlinks=True)
            wenv = {**env, "RE0_CACHE_DIR": str(wcache)}
            cmd = [*re0, "batch", str(root), "--out", str(tmp / f"batch{workers}"),
                   "--masks", args.masks, "--workers", str(workers), "--quiet"]  # fmt: skip
            wall, _ = run_child(cmd, wenv)
            batch.append({"workers": workers, "scenes": 2, "wall_s": round(wall, 1)})
            print(json.dumps(batch[-1]), flush=True)
    print()
    print(f"{'scene':<14}{'options':<30}{'frames':>7}{'wall s':>8}{'masks s':>8}"
          f"{'peak MB':>8}{'out MB':>8}{'cache MB':>9}")  # fmt: skip
    for r in rows:
        print(f"{r['scene']:<14}{r['options']:<30}{r['frames']:>7}{r['wall_s']:>8}"
              f"{r['masks_s']:>8}{r['peak_mb']:>8}{r['out_mb']:>8}{r['cache_mb']:>9}")  # fmt: skip
    for b in batch:
        print(f"re0 batch, 2 scenes, --workers {b['workers']}: {b['wall_s']} s")
    if args.json:
        args.json.write_text(json.dumps({"segment": rows, "batch": batch}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
