"""Speed and memory of the ScanNet ``.sens`` reader: open (index), read every 10th frame
against every frame, peak memory at two file lengths.

    .venv/bin/python benchmarks/bench_sens.py [--frames 1500,3000] [--steps 1,10]

Writes synthetic ``.sens`` files under the system temp folder (once; kept for reruns):
a 60-frame synthetic room (seed 7) with colour 320 x 240 (JPEG) and depth 160 x 120
(zlib uint16, depth at half the colour size as in ScanNet), its frames repeated to each
length with their own poses. Each (length, step) is measured in a fresh child process:
the header pass alone (``read_sens_index``: the offset index), ``open_scene`` (that pass
again, the frame step, each used frame's pose checked, the first frame's image sizes),
then loading every used frame through ``Scene.frames()`` (read the bytes
at the offset, JPEG decode, zlib inflate, resample to the 240 x 320 processing size),
and the child's peak resident memory (ru_maxrss). The file is in the page cache (warm
reads: it was just written), so the figures are the reader's cost, not the disk's.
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

WORK = Path(tempfile.gettempdir()) / "re0_bench" / "sens"


def write(path: Path, frames: int) -> None:
    """Child: the synthetic room's frames, encoded once, repeated to ``frames``."""
    import io

    import numpy as np
    from PIL import Image

    from re0.scene.sens import encode_depth, write_sens
    from re0.scene.synth import SynthConfig, generate

    room = generate(SynthConfig(seed=7, frames=60, color_size=(240, 320), depth_size=(120, 160)))
    encoded = []
    for f in range(room.poses.shape[0]):
        buf = io.BytesIO()
        Image.fromarray(room.color_image(f)).save(buf, format="JPEG", quality=90)
        depth = np.clip(np.rint(room.depths[f] * 1000), 0, 65535).astype(np.uint16)
        encoded.append((room.poses[f], buf.getvalue(), encode_depth(depth)))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".part")
    write_sens(tmp, (encoded[i % len(encoded)] for i in range(frames)),
               color_k=room.color_intrinsics, depth_k=room.depth_intrinsics)  # fmt: skip
    tmp.replace(path)


def measure(path: Path, step: int) -> None:
    """Child: open, read every ``step``-th frame, print the figures as JSON."""
    from re0.scene.config import ReadConfig, SourceConfig
    from re0.scene.readers import open_scene
    from re0.scene.sens import read_sens_index

    t0 = time.perf_counter()
    read_sens_index(path)
    index = time.perf_counter() - t0
    t0 = time.perf_counter()
    scene = open_scene(path, ReadConfig(frame_step=step, min_frames=0), SourceConfig(), cloud=False)
    opened = time.perf_counter() - t0
    t0 = time.perf_counter()
    n = sum(1 for _ in scene.frames())
    read = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    print(json.dumps({"index": index, "open": opened, "read": read, "frames": n, "peak": peak}))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--frames", default="1500,3000", help="file lengths, frames")
    ap.add_argument("--steps", default="1,10", help="frame steps to read at")
    ap.add_argument("--child", nargs=2, metavar=("MODE", "ARG"), help=argparse.SUPPRESS)
    ap.add_argument("--path", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        mode, arg = args.child
        (write if mode == "write" else measure)(args.path, int(arg))
        return 0
    me = [sys.executable, __file__]
    print(f"{'frames':>7}{'file MB':>9}{'step':>6}{'read':>6}{'index s':>8}{'open s':>8}"
          f"{'read s':>8}{'ms/frame':>10}{'peak MB':>9}")  # fmt: skip
    for frames in (int(v) for v in args.frames.split(",")):
        path = WORK / f"synth_{frames}.sens"
        if not path.is_file():
            # In a child: the parent stays small, so no measured child inherits a peak.
            subprocess.run([*me, "--child", "write", str(frames), "--path", str(path)], check=True)
        mb = path.stat().st_size / 1e6
        for step in (int(v) for v in args.steps.split(",")):
            cmd = [*me, "--child", "measure", str(step), "--path", str(path)]
            proc = subprocess.run(cmd, capture_output=True, text=True, check=True)
            r = json.loads(proc.stdout.strip().splitlines()[-1])
            print(f"{frames:>7d}{mb:>9.0f}{step:>6d}{r['frames']:>6d}{r['index']:>8.3f}{r['open']:>8.3f}"
                  f"{r['read']:>8.2f}{1000 * r['read'] / r['frames']:>10.2f}{r['peak']:>9.0f}",
                  flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
