"""What a scan layout reader hands back: its frames' files and poses, its cameras, its
depth units and its point cloud (:class:`FrameListing`).

A layout (``@re0.registry.scan_layout``) only lists; :func:`re0.scene.build.build_scene`
does the rest the same way for every layout: the frame step and ``min_frames``, the
skipped frames and their one warning, key frames, image sizes and the lazy loader.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from re0.scene.types import FrameBlob, ImageSource, Intrinsics

Cameras = Callable[[tuple[int, int], tuple[int, int]], tuple[Intrinsics, Intrinsics]]
"""(colour (w, h), depth (w, h)) -> (colour intrinsics, depth intrinsics) at those sizes."""


@dataclass(frozen=True)
class FrameEntry:
    """One frame of the scan, as listed (before the frame step picks it or not)."""

    fid: int
    """The frame's id (``Frame.index``): unique, and what ``gt_masks/<id>.png`` is named."""

    color: ImageSource
    """The colour image (any size; JPEG or PNG), or a :class:`FrameBlob` inside a
    container."""

    depth: ImageSource
    """The depth image: an integer PNG, a ``.npy`` array of any numeric type, or a
    :class:`FrameBlob` (PNG bytes or a numeric array)."""

    pose: np.ndarray | Callable[[], np.ndarray]
    """Camera-to-world, 4 x 4, OpenCV camera axes; or a function that reads it, called
    only for frames the step picks (a long scan's pose files are not all read). It may
    be non-finite or not rigid: the frame is then skipped, with the reason."""

    cameras: Cameras | None = None
    """This frame's cameras when they differ from the scan's (:attr:`FrameListing.cameras`)."""

    pose_file: Path | None = None
    """The file the pose is read from, when it may be missing (ScanNet ``pose/N.txt``): a
    missing one skips the frame, and a bad pose's reason names it."""

    problem: str | None = None
    """Why the layout already knows the frame is unusable (TUM: no depth within the
    tolerance); the frame is then counted as skipped with this reason."""


@dataclass
class FrameListing:
    """Every frame of a scan, in order, with what the frames share."""

    root: Path
    """The scan folder (``Scene.root``; warnings name it)."""

    name: str
    """The scene id (``Scene.name``, the output files' stem)."""

    entries: list[FrameEntry]
    """All frames, in capture order; the frame step is applied to this list."""

    cameras: Cameras | None
    """The scan's cameras, called once with the first used frame's image sizes (so it
    may read calibration files); None when the data holds none (``--intrinsics`` then
    gives them)."""

    depth_scale: float
    """Depth units per metre (``--depth-scale`` replaces it)."""

    invalid: float | None = None
    """A raw depth value that means "no depth" besides 0 (7-Scenes: 65535)."""

    cloud: Path | None = None
    """The point cloud the layout names (a manifest's ``point_cloud``), None if none."""

    find_cloud: bool = True
    """Without a named cloud, look in :attr:`root` for ``<name>_vh_clean_2.ply`` or its
    only ``.ply``; False for a layout that names its cloud explicitly (the manifest), so
    a stray file is never taken for it. With neither, a cloud is fused from depth."""


def shared_fov(k: Intrinsics) -> Cameras:
    """Both images share the field of view of ``k``; scale it to each image's size."""
    return lambda csize, dsize: (k.scaled(*csize), k.scaled(*dsize))


def depth_camera(fx: float, fy: float, cx: float, cy: float) -> Cameras:
    """Intrinsics given for the depth image at its own size; colour shares its view."""

    def cams(csize: tuple[int, int], dsize: tuple[int, int]) -> tuple[Intrinsics, Intrinsics]:
        dk = Intrinsics(fx, fy, cx, cy, dsize[0], dsize[1])
        return dk.scaled(*csize), dk

    return cams


def colour_camera(intrinsics: tuple[float, float, float, float]) -> Cameras:
    """``--intrinsics``: the colour camera at its own size, depth scaled from it."""

    def cams(csize: tuple[int, int], dsize: tuple[int, int]) -> tuple[Intrinsics, Intrinsics]:
        fx, fy, cx, cy = (float(v) for v in intrinsics)
        ck = Intrinsics(fx, fy, cx, cy, csize[0], csize[1])
        return ck, ck.scaled(*dsize)

    return cams


__all__ = ["Cameras", "FrameBlob", "FrameEntry", "FrameListing", "ImageSource"]
