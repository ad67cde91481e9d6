"""Public types of the synthetic scan generator: the class tables
(:data:`CLASS_NAMES`, :data:`STRUCTURAL_CLASSES`), the generation parameters
(:class:`SynthConfig`), the ground-truth instances (:class:`SynthObject`) and the
generated scan held in memory (:class:`SynthScene`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image

from re0.scene.types import Intrinsics

#: ScanNet200 ids and names of the classes the generator uses
#: (from ``data/scannet200_classes.tsv``).
CLASS_NAMES: dict[int, str] = {
    1: "wall",
    2: "chair",
    3: "floor",
    4: "table",
    5: "door",
    6: "couch",
    7: "cabinet",
    9: "desk",
    10: "office chair",
    11: "bed",
    13: "pillow",
    15: "picture",
    18: "bookshelf",
    19: "monitor",
    22: "book",
    24: "coffee table",
    26: "box",
    28: "lamp",
    34: "nightstand",
    40: "plant",
    56: "trash can",
    63: "shoe",
}

#: Classes that make up the room itself rather than objects in it.
STRUCTURAL_CLASSES: frozenset[int] = frozenset({1, 3})


@dataclass
class SynthConfig:
    """Parameters of one synthetic scan."""

    seed: int = 0
    """Seed of the layout, colours, trajectory and sensor noise; equal seeds give equal
    scans, byte for byte."""
    frames: int = 300
    """Number of camera frames: a smooth video, two loops around the room, through a
    key pose every ``min(10, frames // 30)`` frames (see :func:`_trajectory`)."""
    color_size: tuple[int, int] = (480, 640)
    """(height, width) of the colour images."""
    depth_size: tuple[int, int] = (240, 320)
    """(height, width) of the depth images and ground-truth masks; differs from the
    colour size on purpose, as in raw ScanNet. Same camera, scaled intrinsics."""
    fov_x_deg: float = 64.0
    """Horizontal field of view of the camera, degrees (ScanNet's depth camera: ~58)."""
    depth_noise: float = 0.005
    """Standard deviation of the Gaussian noise added to the written depth, metres."""
    hole_fraction: float = 0.02
    """Fraction of depth pixels dropped to 0 (invalid), in blobs, per frame."""
    voxel: float = 0.02
    """Voxel size of the fused point cloud, metres."""
    camera_height: float = 1.5
    """Mean camera height above the floor, metres (hand-held scanning height)."""
    jpeg_quality: int = 90
    """JPEG quality of the written colour images."""
    clutter: bool = False
    """Also small things on and beside the furniture: two pillows on the couch (half the
    time in its fabric), a book on the coffee table, a pair of shoes on the floor: the
    small, touching objects of a lived-in room (ScanNet's living rooms), which the
    furniture alone does not have. Drawn from a random stream of their own, so the room
    and its furniture stay those of the seed without them (the camera path may differ:
    it looks at the objects)."""

    def __post_init__(self) -> None:
        if self.frames < 1:
            raise ValueError(f"frames must be >= 1, got {self.frames}")
        for name in ("color_size", "depth_size"):
            size = getattr(self, name)
            if len(size) != 2 or min(size) < 8:
                raise ValueError(f"{name} must be (height, width) >= 8, got {size}")
        if not 20.0 <= self.fov_x_deg <= 120.0:
            raise ValueError(f"fov_x_deg must be in [20, 120], got {self.fov_x_deg}")
        if self.depth_noise < 0:
            raise ValueError(f"depth_noise must be >= 0, got {self.depth_noise}")
        if not 0.0 <= self.hole_fraction < 0.5:
            raise ValueError(f"hole_fraction must be in [0, 0.5), got {self.hole_fraction}")
        if self.voxel <= 0:
            raise ValueError(f"voxel must be > 0, got {self.voxel}")
        if not 1.0 <= self.camera_height <= 2.0:
            # Below 1 m the camera would fly through furniture; above 2 m, near the ceiling.
            raise ValueError(f"camera_height must be in [1, 2] m, got {self.camera_height}")


@dataclass
class SynthObject:
    """One ground-truth instance.

    Attributes
    ----------
    instance : int
        Instance id, 1..K, unique in the scene (the value in masks and ``gt`` files).
    class_id : int
        ScanNet200 class id.
    class_name : str
        ScanNet200 class name.
    n_points : int
        Points of the fused cloud that belong to it.
    """

    instance: int
    class_id: int
    class_name: str
    n_points: int = 0


@dataclass
class SynthScene:
    """A generated scan held in memory.

    Attributes
    ----------
    config : SynthConfig
        What it was generated from.
    room : (3,) float64
        Room width (x), depth (y) and height (z), metres.
    objects : list of SynthObject
        Every instance, walls and floor included, in instance order.
    color_intrinsics, depth_intrinsics : Intrinsics
        Intrinsics of the colour and of the depth images (one camera).
    poses : (T, 4, 4) float64
        Camera-to-world poses.
    colors : (T, Hd, Wd, 3) uint8
        Colour renders on the depth pixel grid; :meth:`color_image` resizes one to
        ``color_size``, as written (before JPEG compression).
    depths : (T, Hd, Wd) float32
        Depth as written: noise, holes and millimetre rounding applied; 0 = invalid.
    depths_clean : (T, Hd, Wd) float32
        Exact depth (z in the camera frame), metres; 0 where nothing was hit.
    masks : (T, Hd, Wd) uint16
        Instance id of the surface seen at each depth pixel (0 = nothing).
    points : (N, 3) float32
        Fused point cloud, world coordinates.
    point_colors : (N, 3) uint8
        Point colours.
    point_instance : (N,) int32
        Ground-truth instance of each point (1..K).
    primitives : int
        Number of primitives the room was built from.
    """

    config: SynthConfig
    room: np.ndarray
    objects: list[SynthObject]
    color_intrinsics: Intrinsics
    depth_intrinsics: Intrinsics
    poses: np.ndarray
    colors: np.ndarray
    depths: np.ndarray
    depths_clean: np.ndarray
    masks: np.ndarray
    points: np.ndarray
    point_colors: np.ndarray
    point_instance: np.ndarray
    primitives: int = 0

    def color_image(self, frame: int) -> np.ndarray:
        """(Hc, Wc, 3) uint8: colour frame ``frame`` at ``color_size`` (bilinear resize of
        the render; a little soft, like colour frames of real scans)."""
        hc, wc = self.config.color_size
        render = self.colors[frame]
        if render.shape[:2] == (hc, wc):
            return render
        im = Image.fromarray(render).resize((wc, hc), Image.Resampling.BILINEAR)
        return np.asarray(im)

    @property
    def instance_class(self) -> np.ndarray:
        """(K + 1,) int64: class id of each instance id (index 0, nothing, maps to 0)."""
        table = np.zeros(len(self.objects) + 1, dtype=np.int64)
        for obj in self.objects:
            table[obj.instance] = obj.class_id
        return table

    @property
    def point_labels(self) -> np.ndarray:
        """(N,) int64: ScanNet instance labels, ``class_id * 1000 + instance_id``."""
        inst = self.point_instance.astype(np.int64)
        return self.instance_class[inst] * 1000 + inst
