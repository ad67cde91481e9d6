"""A layout's frame listing -> a :class:`~re0.scene.types.Scene` whose frames load lazily:
the one place the frame step, skipped frames, key frames and image sizes are settled,
for every layout alike."""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np

from re0.scene.config import ReadConfig
from re0.scene.listing import Cameras, FrameEntry, FrameListing
from re0.scene.pixels import (
    image_size,
    load_color,
    load_depth_any,
    npy_size,
    read_rgb,
    resize_nearest,
)
from re0.scene.point_render import (
    close_depth,
    close_view,
    cloud_colour,
    scaled_radius,
    thin_hole_share,
)
from re0.scene.selection import frame_stride, select_keyframes
from re0.scene.types import Frame, FrameBlob, ImageSource, Scene, SceneError


def build_scene(
    listing: FrameListing,
    cfg: ReadConfig,
    cameras: Cameras,
    depth_scale: float,
    cloud: Callable[[], tuple[np.ndarray, np.ndarray]] | None = None,
) -> Scene:
    """Pick every k-th listed frame, drop those whose files or pose are unusable (one
    warning counts them), keep the key frames, and wrap the rest lazily.

    Colour and depth sizes come from the first used frame's headers; every other frame
    is checked against them when it loads (the error names the file). ``cameras`` is
    called once, for those sizes, unless a frame brings its own. ``cloud`` gives the
    scan's points and colours when a frame is first closed (they are read after the
    frames are listed): views drawn from points whose colour has another size than
    their depth take their colour from it (:func:`re0.scene.point_render.cloud_colour`).

    Raises
    ------
    SceneError
        When no listed frame is usable, with the first reasons.
    """
    root = listing.root
    picked = listing.entries[:: frame_stride(len(listing.entries), cfg, root)]
    skipped: dict[int, str] = {}
    kept: dict[int, tuple[FrameEntry, np.ndarray]] = {}
    for e in picked:
        if e.problem is not None:
            skipped[e.fid] = e.problem
        elif not e.color.is_file():
            skipped[e.fid] = f"missing {e.color}"
        elif not e.depth.is_file():
            skipped[e.fid] = f"missing {e.depth}"
        elif e.pose_file is not None and not e.pose_file.is_file():
            skipped[e.fid] = f"missing {e.pose_file}"
        else:
            pose = e.pose() if callable(e.pose) else e.pose
            if why := pose_problem(pose):
                skipped[e.fid] = f"{e.pose_file or f'frame {e.fid}'}: {why}"
            else:
                kept[e.fid] = (e, pose)
    if not kept:
        reasons = "; ".join(list(skipped.values())[:3]) or "no frames listed"
        raise SceneError(f"{root}: no usable frames ({reasons})")
    warn_skipped(root, skipped, len(picked), stacklevel=4)
    if cfg.key_motion is not None:
        order = list(kept)
        keys = select_keyframes(np.stack([kept[f][1] for f in order]), cfg.key_motion)
        kept = {order[k]: kept[order[k]] for k in keys}
    first = next(iter(kept.values()))[0]
    csize = image_size(first.color)
    dsize = (
        npy_size(first.depth)
        if isinstance(first.depth, Path) and first.depth.suffix.lower() == ".npy"
        else image_size(first.depth)
    )
    # Calibration files are read (and their errors raised) now, not at the first frame.
    shared = cameras(csize, dsize)
    h, w = cfg.size
    native = (dsize[1], dsize[0])

    def native_depth(e: FrameEntry) -> np.ndarray:
        return load_depth_any(e.depth, native, native, depth_scale, cfg.max_depth, listing.invalid)

    def probe_depth(fid: int) -> np.ndarray | None:
        try:
            return native_depth(kept[fid][0])
        except SceneError:  # a damaged frame says so when it is used, not here
            return None

    # The first frame tells how the views were made (its depth is decoded for the sizes
    # already; a container keeps it, so nothing more is read).
    probe = probe_depth(next(iter(kept))) if cfg.point_render == "auto" else None
    # Colour of another size than the depth is closed through the cloud's colours.
    closing = (csize == dsize or cloud is not None) and _point_rendered(cfg, probe, root)
    radius = scaled_radius(cfg.point_render_radius, dsize[0])

    @functools.cache
    def cloud_lookup() -> tuple[Callable[[np.ndarray], np.ndarray], np.ndarray] | None:
        """The cloud's nearest-point search and colours, built at the first use; None
        when the scan has no coloured cloud (then only the depth is closed)."""
        from scipy.spatial import cKDTree

        pts, cols = cloud() if cloud is not None else (np.zeros((0, 3)), np.zeros((0, 3)))
        if len(pts) == 0 or not np.ptp(cols, axis=0).any():
            return None
        tree = cKDTree(pts)
        return lambda q: tree.query(q, workers=-1)[1], np.asarray(cols)

    def load(fid: int) -> Frame:
        e, pose = kept[fid]
        color_k, depth_k = e.cameras(csize, dsize) if e.cameras is not None else shared
        proc_k = depth_k.scaled(w, h)
        color_src: ImageSource = e.color
        source = None
        if closing and csize == dsize:
            color, depth, source = close_view(
                read_rgb(e.color), native_depth(e), radius, cfg.point_render_behind
            )  # fmt: skip
            depth = resize_nearest(depth, (h, w))
            # The crops of later stages (semantics) see the closed view too.
            color_src = FrameBlob(str(e.color), lambda: color)
        elif closing:  # colour of another size: closed through the cloud, if coloured
            raw = native_depth(e)
            depth, source = close_depth(raw, radius, cfg.point_render_behind)
            depth = resize_nearest(depth, (h, w))
            if (found := cloud_lookup()) is not None:
                cloud_rgb = cloud_colour(raw, source, depth_k, pose, *found)
                color_src, color_k = FrameBlob(str(e.color), lambda: cloud_rgb), depth_k
        else:
            depth = load_depth_any(
                e.depth, native, (h, w), depth_scale, cfg.max_depth, listing.invalid
            )
        return Frame(
            index=fid,
            color=load_color(color_src, color_k, proc_k),
            depth=depth,
            pose=pose,
            intrinsics=proc_k,
            color_path=color_src,
            color_intrinsics=color_k,
            closing=source,
        )

    return Scene(
        name=listing.name,
        root=root,
        points=np.zeros((0, 3), np.float32),
        colors=np.zeros((0, 3), np.uint8),
        frame_ids=list(kept),
        load_frame=load,
        skipped=skipped,
        poses={fid: pose for fid, (_, pose) in kept.items()},
    )


def _point_rendered(cfg: ReadConfig, first: np.ndarray | None, root: Path) -> bool:
    """Whether the scan's views are closed as drawn from points (``cfg.point_render``;
    ``auto`` judges by ``first``, the first frame's depth); says so when ``auto`` finds
    they are."""
    if cfg.point_render != "auto":
        return cfg.point_render == "on"
    if first is None:
        return False
    share = thin_hole_share(first)
    if share <= cfg.point_render_share:
        return False
    warnings.warn(
        f"{root}: the views look drawn from points ({share:.0%} of the pixels are "
        "pinholes); closing each from its nearest dots (read.point_render = off to keep them)",
        stacklevel=5,
    )
    return True


def pose_problem(pose: np.ndarray) -> str | None:
    """Why a camera-to-world pose is unusable, or None if it is a rigid transform."""
    if not np.isfinite(pose).all():
        return "non-finite pose"
    r = pose[:3, :3]
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-2) or np.linalg.det(r) <= 0:
        return "pose is not a rotation"
    if not np.allclose(pose[3], [0, 0, 0, 1], atol=1e-6):
        return "pose's last row is not 0 0 0 1"
    return None


def warn_skipped(root: Path, skipped: dict[int, str], total: int, stacklevel: int = 3) -> None:
    """One warning counting the frames dropped while listing (nothing if none were)."""
    if skipped:
        first = next(iter(skipped.values()))
        warnings.warn(
            f"{root}: skipped {len(skipped)} of {total} frames (first: {first})",
            stacklevel=stacklevel,
        )
