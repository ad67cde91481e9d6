"""Peak memory of depth fusion (mesh-free scenes): 1000 frames of 640 x 480 depth.

    .venv/bin/python benchmarks/bench_fuse.py [--frames 1000]

A camera circles inside a 6 x 5 x 3 m box room; depth is ray-cast with Kinect-like noise
and holes, so the voxel accumulator sees as many distinct surface samples as a real scan.
Prints the fused point count, seconds and this process's peak resident memory.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from collections.abc import Iterator

import numpy as np

from re0.scene.fuse import fuse_point_cloud
from re0.scene.types import Frame, Intrinsics


def _room_frames(n: int, size: tuple[int, int] = (480, 640)) -> Iterator[Frame]:
    """A camera circling inside a box room; depth ray-cast to the walls with Kinect-like
    noise (sigma = 2.5 mm * z^2) and 2% random holes; colours from a 10 cm checker."""
    h, w = size
    k = Intrinsics(525.0 * w / 640, 525.0 * h / 480, (w - 1) / 2, (h - 1) / 2, w, h)
    lo, hi = np.zeros(3), np.array([6.0, 5.0, 3.0])
    v, u = np.mgrid[0:h, 0:w]
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u, float)], -1)
    rng = np.random.default_rng(0)
    for i in range(n):
        a = 2 * np.pi * i / n * 3
        c = np.array([3 + 1.5 * np.cos(a), 2.5 + 1.2 * np.sin(a), 1.4 + 0.2 * np.sin(5 * a)])
        yaw, pitch = a + np.pi / 2 + 0.5 * np.sin(7 * a), -0.3 + 0.2 * np.cos(3 * a)
        # Camera looks along +x of its yaw, OpenCV axes: z forward, y down.
        fwd = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), np.sin(pitch)])
        right = np.cross(fwd, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)
        pose = np.eye(4)
        pose[:3, :3] = np.stack([right, down, fwd], 1)
        pose[:3, 3] = c
        d = rays @ pose[:3, :3].T
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(d > 0, (hi - c) / d, (lo - c) / d)
        z = np.nanmin(np.where(np.isfinite(t) & (t > 0), t, np.inf), -1).astype(np.float32)
        z += rng.standard_normal(z.shape, np.float32) * np.float32(0.0025) * z * z
        z[rng.random(z.shape) < 0.02] = 0
        p = c + d * z[..., None]
        check = (np.floor(p * 10).astype(np.int64).sum(-1) % 2).astype(np.uint8)
        color = np.stack([check * 200 + 30, 120 - check * 60, np.full_like(check, 90)], -1)
        yield Frame(i, color, z, pose, k)


def bench(n: int = 1000) -> dict[str, float]:
    """Fuse ``n`` synthetic 640 x 480 frames; peak RSS (MiB) and seconds."""
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t0 = time.perf_counter()
    # The depth fusion alone, no segmentation: its peak memory on 1000 synthetic frames
    # (a whole mesh-free run is bench_memory's, through re0 segment).
    points, _ = fuse_point_cloud(_room_frames(n))
    secs = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {
        "frames": n,
        "points": int(points.shape[0]),
        "seconds": round(secs, 1),
        "rss_before_mib": round(base),
        "peak_rss_mib": round(peak),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--frames", type=int, default=1000)
    args = ap.parse_args()
    r = bench(args.frames)
    print(f"{'frames':>7}{'points':>9}{'seconds':>9}{'RSS before MB':>15}{'peak MB':>9}")
    print(
        f"{r['frames']:>7d}{r['points']:>9d}{r['seconds']:>9.1f}{r['rss_before_mib']:>15.0f}"
        f"{r['peak_rss_mib']:>9.0f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
