"""Tiny hand-made scans in ScanNet layout for reader and CLI tests, and a fake embedder."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from re0.scene.ply import read_ply, write_ply


def write_intrinsic(path: Path, fx: float, fy: float, cx: float, cy: float) -> None:
    k = np.eye(4)
    k[0, 0], k[1, 1], k[0, 2], k[1, 2] = fx, fy, cx, cy
    np.savetxt(path, k, fmt="%.6f")


def plane_scene(
    root: Path, frames: int = 4, color_hw: tuple[int, int] = (48, 64), depth_hw=(24, 32)
) -> Path:
    """A textured wall 2 m in front of a camera that slides sideways; two "objects"
    (left and right halves of the wall, id 1 and 2) in gt_masks."""
    for sub in ("color", "depth", "pose", "intrinsic", "gt_masks"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    ch, cw = color_hw
    dh, dw = depth_hw
    f_c = 0.8 * cw
    write_intrinsic(
        root / "intrinsic" / "intrinsic_color.txt", f_c, f_c, (cw - 1) / 2, (ch - 1) / 2
    )
    f_d = 0.8 * dw
    write_intrinsic(
        root / "intrinsic" / "intrinsic_depth.txt", f_d, f_d, (dw - 1) / 2, (dh - 1) / 2
    )
    for t in range(frames):
        pose = np.eye(4)
        pose[0, 3] = 0.05 * t
        np.savetxt(root / "pose" / f"{t}.txt", pose, fmt="%.6f")
        yy, xx = np.mgrid[0:ch, 0:cw]
        img = np.stack([(xx * 4) % 256, (yy * 4) % 256, np.full_like(xx, 128)], -1)
        Image.fromarray(img.astype(np.uint8)).save(root / "color" / f"{t}.jpg", quality=95)
        Image.fromarray(np.full((dh, dw), 2000, np.uint16)).save(root / "depth" / f"{t}.png")
        # World x of each depth pixel's ray at z = 2: left half id 1, right half id 2.
        u = np.arange(dw)
        x_world = (u - (dw - 1) / 2) / f_d * 2.0 + 0.05 * t
        row = np.where(x_world < 0.0, 1, 2).astype(np.uint8)
        Image.fromarray(np.tile(row, (dh, 1))).save(root / "gt_masks" / f"{t}.png")
    xs, ys = np.meshgrid(np.linspace(-1.0, 1.0, 80), np.linspace(-0.7, 0.7, 56))
    pts = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, 2.0)], 1).astype(np.float32)
    write_ply(root / f"{root.name}_vh_clean_2.ply", pts, np.full((len(pts), 3), 200, np.uint8))
    return root


class AxisEmbedder:
    """Texts i -> unit axis i (3-d); for labels with a known answer."""

    name = "fake:axes"
    dim = 3
    temperature = 0.1

    def embed_images(self, images):
        raise AssertionError("not used")

    def embed_texts(self, texts):
        return np.eye(3, dtype=np.float32)[: len(texts)]


@contextlib.contextmanager
def sigint_delivered() -> Iterator[None]:
    """Child processes started inside get SIGINT as a shell hands it over (not ignored,
    not blocked), whatever an earlier test left in this pytest worker: an ignored or
    blocked SIGINT is inherited across fork and exec, and a Python child started so
    never raises KeyboardInterrupt."""
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.default_int_handler) if main else None
    mask = signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        if old is not None:
            signal.signal(signal.SIGINT, old)


def fused_ap(synth: Any, out: Path, name: str) -> dict:
    """Class-agnostic AP of the segmentation in ``out`` of a synthetic room's scan
    without a cloud, against the room's ground truth moved onto the fused cloud (each
    fused point takes the label of the nearest true surface point)."""
    from scipy.spatial import cKDTree

    from re0.evaluation.scannet import EvalConfig, evaluate_arrays, read_predictions

    points, _ = read_ply(out / f"{name}_fused.ply")
    dist, idx = cKDTree(synth.points).query(points)
    assert np.quantile(dist, 0.95) < 0.02  # the fused cloud lies on the true surfaces
    gt = synth.point_labels[idx]
    preds = read_predictions(out / f"{name}.txt", points.shape[0])
    return evaluate_arrays({name: (gt, preds)}, EvalConfig(label_mode="agnostic"))
