"""Typed scene model: cameras, frames and scenes.

Conventions (fixed for the whole package):

- World and camera frames are right-handed, OpenCV camera axes (x right, y down,
  z forward), as ScanNet exports them.
- ``pose`` is camera-to-world, 4 x 4 float64.
- Depth is float32 metres, 0 = invalid.
- Images are indexed ``[row, col]`` = ``[v, u]``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


class SceneError(Exception):
    """A problem with user input, reported as one line naming the file."""


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of one image (pixels). ScanNet frames are undistorted."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def scaled(self, width: int, height: int) -> Intrinsics:
        """Intrinsics of the same camera resized to ``width`` x ``height``.

        Pixel centres map as ``u' = (u + 0.5) * sx - 0.5``, so the principal point
        shifts by the half-pixel term as well as scaling.
        """
        sx = width / self.width
        sy = height / self.height
        return Intrinsics(
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
            width=width,
            height=height,
        )

    def matrix(self) -> np.ndarray:
        """The 3 x 3 camera matrix K (float64)."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]],
            dtype=np.float64,
        )


class FrameBlob:
    """A frame's colour or depth image held inside a container (a ScanNet ``.sens``, a
    Record3D ``.r3d`` zip), listed where a layout would list a file.

    ``read()`` returns the encoded image (JPEG or PNG bytes, decoded with PIL) or the
    decoded array: colour (h, w, 3) uint8, depth (h, w) of any numeric type in the
    layout's units. It is called only for the frames that are used, and may be called
    more than once (the first frame's is read for the image sizes). ``label`` names the
    image in messages (``scene0000_00.sens: frame 120 depth``).
    """

    suffix = ""

    def __init__(self, label: str, read: Callable[[], bytes | np.ndarray]) -> None:
        self.label = label
        self.read = read

    def __str__(self) -> str:
        return self.label

    def __repr__(self) -> str:
        return f"FrameBlob({self.label!r})"

    def is_file(self) -> bool:
        """Present by construction: a container lists only what it holds."""
        return True


#: What a frame's image comes from: a file, or an image inside a container.
ImageSource = Path | FrameBlob


@dataclass
class Frame:
    """One posed RGB-D frame at the processing resolution.

    Attributes
    ----------
    index : int
        The frame's number in the scan (the ``N`` of ``color/N.jpg``).
    color : (H, W, 3) uint8
        Colour resized to the processing resolution.
    depth : (H, W) float32
        Depth in metres at the processing resolution, 0 = invalid.
    pose : (4, 4) float64
        Camera-to-world.
    intrinsics : Intrinsics
        Intrinsics at the processing resolution (shared by colour and depth).
    color_path : Path, FrameBlob or None
        The full-resolution colour image, for crops in later stages
        (:func:`re0.scene.pixels.open_image` opens either).
    color_intrinsics : Intrinsics or None
        Intrinsics of the full-resolution colour image.
    closing : (h, w) int32 or None
        For a view drawn from points and closed (:mod:`re0.scene.point_render`): the
        flat index of the depth-image pixel each pixel took its colour and depth from,
        at the depth image's own size, so masks drawn on the raw view (a scan's own
        ground truth) can be closed the same way. None for every other view.
    """

    index: int
    color: np.ndarray
    depth: np.ndarray
    pose: np.ndarray
    intrinsics: Intrinsics
    color_path: Path | FrameBlob | None = None
    color_intrinsics: Intrinsics | None = None
    closing: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.depth.shape[0]), int(self.depth.shape[1]))


@dataclass
class Scene:
    """A scan: a point cloud plus lazily read frames.

    Attributes
    ----------
    name : str
        Scene id (the folder name for ScanNet layout).
    root : Path
        The scan folder.
    points : (N, 3) float32
        Point positions in world coordinates.
    colors : (N, 3) uint8
        Point colours.
    frame_ids : list of int
        The frames that :meth:`frames` yields, in order (after the frame step and
        after skipping frames with unusable poses).
    load_frame : callable
        Reads one frame by id; frames are never all held in memory.
    skipped : dict
        Frame id -> reason, for frames dropped while listing (non-finite pose...).
    faces : (F, 3) int64 or None
        The triangles when the cloud is a mesh's vertices (ScanNet's
        ``*_vh_clean_2.ply``): its superpoints are then ScanNet's own segmentation
        (``re0.lift.mesh_segments``). None for a point cloud.
    poses : dict or None
        Frame id -> the camera-to-world pose ``load_frame`` gives that frame, for the
        readers that list the poses up front (so caches can key on them without reading
        a frame); None when unknown.
    """

    name: str
    root: Path
    points: np.ndarray
    colors: np.ndarray
    frame_ids: list[int]
    load_frame: Callable[[int], Frame]
    skipped: dict[int, str] = field(default_factory=dict)
    faces: np.ndarray | None = None
    poses: dict[int, np.ndarray] | None = None

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])

    def frames(self) -> Iterator[Frame]:
        """Yield the frames one at a time, in numeric order."""
        for fid in self.frame_ids:
            yield self.load_frame(fid)
