"""Which of a scan's frames are used: every k-th (:func:`frame_stride`), then key frames
by camera motion (:func:`select_keyframes`)."""

from __future__ import annotations

import warnings

import numpy as np

from re0.scene.config import ReadConfig


def frame_stride(n_frames: int, cfg: ReadConfig, where: object = None) -> int:
    """The step between used frames: ``cfg.frame_step``, or smaller so that at least
    ``cfg.min_frames`` of ``n_frames`` are used (one line of warning says so, naming
    ``where``)."""

    def views(step: int) -> int:
        return -(-n_frames // step)

    step = cfg.frame_step
    if cfg.min_frames <= 0 or views(step) >= cfg.min_frames:
        return step
    smaller = max(1, n_frames // cfg.min_frames)
    if views(smaller) == views(step):
        return step  # no more views either way (a scan of a few frames)
    warnings.warn(
        f"{where or 'scan'}: {n_frames} frames: frame step {smaller} instead of {step}, to "
        f"keep {views(smaller)} views (--min-frames {cfg.min_frames}; 0 keeps the step)",
        stacklevel=3,
    )
    return smaller


def select_keyframes(poses: np.ndarray, key_motion: tuple[float, float] | None) -> np.ndarray:
    """Indices of the key frames among camera-to-world ``poses`` (F, 4, 4), in order: the
    first frame, then each frame that moved ``key_motion[0]`` metres or turned
    ``key_motion[1]`` degrees from the last kept one. All frames when ``key_motion`` is None.

    The choice is sequential (each depends on the last kept frame), so it loops over kept
    frames; the next one is searched in a window ahead that doubles until it is found, so
    the work follows the frames scanned, not (kept x all) frames.
    """
    n = len(poses)
    if key_motion is None or n == 0:
        return np.arange(n)
    move, turn = key_motion
    cos_turn = np.cos(np.radians(turn))
    t = poses[:, :3, 3]
    r = poses[:, :3, :3]
    kept = [0]
    lo, width = 1, 16
    while lo < n:
        last = kept[-1]
        rest = np.arange(lo, min(n, lo + width))
        dist = np.linalg.norm(t[rest] - t[last], axis=1)
        # cos of the relative rotation angle: (trace(R_last^T R_i) - 1) / 2.
        cos = (np.einsum("ij,kij->k", r[last], r[rest]) - 1.0) / 2.0
        far = np.flatnonzero((dist >= move) | (cos <= cos_turn))
        if far.size:
            kept.append(int(rest[far[0]]))
            lo, width = kept[-1] + 1, 16
        else:
            lo, width = int(rest[-1]) + 1, width * 2
    return np.asarray(kept)
