"""How a scan is read: which frames and at what size (:class:`ReadConfig`), and which
layout with which overrides (:class:`SourceConfig`), with the parsers of their CLI options.

Both are plain dataclasses whose dicts are written into ``summary.json`` and replayed
(``re0 search`` reopens a segmented scan with them), so their fields are part of the
output format.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from re0.checks import check_ranges
from re0.scene.fuse import FuseConfig
from re0.scene.types import SceneError


@dataclass
class ReadConfig:
    """How frames are selected and resized."""

    frame_step: int = 10
    """Use every k-th frame ("jump frame" of the paper; 10 there), or a smaller step
    where ``min_frames`` asks for it. Range: >= 1."""

    min_frames: int = 50
    """re0: when every ``frame_step``-th frame would leave fewer frames than this, the
    step shrinks to ``frames // min_frames`` (at least 1), so a short or sparsely
    captured scan keeps enough views for the view-consensus merge (scene0470_00's 110
    views: step 2, 55 views, instead of 11). A scan of ``frame_step x min_frames``
    frames or more (500: 17 s of 30 fps video) keeps the step. 0 = exactly every
    ``frame_step``-th frame (``--method paper``). Range: >= 0."""

    size: tuple[int, int] = (240, 320)
    """Processing resolution (height, width) for masks, depth and projection (paper: 240 x 320).
    Range: > 0."""

    depth_scale: float = 1000.0
    """Depth PNG units per metre (ScanNet: millimetres, so 1000). Range: > 0."""

    max_depth: float = 0.0
    """Depth beyond this many metres is treated as invalid; 0 keeps everything. Range: >= 0."""

    ply: str | None = field(default=None)
    """Point cloud file inside the scene folder; None picks ``<scene>_vh_clean_2.ply``
    or the one ``.ply`` present."""

    key_motion: tuple[float, float] | None = None
    """Key frames by camera motion, independent of the capture rate: after the frame
    step, a frame is kept only when the camera has moved at least this many metres or
    turned this many degrees since the last kept frame (e.g. ``(0.1, 8)`` with
    ``frame_step=1``). None = every ``frame_step``-th frame. Range: > 0."""

    point_render: str = "auto"
    """Views drawn from a point cloud (speckled colour, pinholed depth, see-through dots;
    ``scene/point_render.py``): ``auto`` closes them when the scan's first frame has
    more than ``point_render_share`` thin holes, ``on`` always, ``off`` never. Closing
    gives every pixel the nearest dot's colour and depth within
    ``point_render_radius`` (and masks drawn on the raw views the same). Where the
    colour has another size than the depth (ScanNet's layout), the depth's dots close
    and each pixel takes the colour of the cloud point under its dot, in the depth
    camera (a cloud without colours: the depth only). ``off`` in ``--method paper``."""

    point_render_radius: int = 6
    """Pixels a dot's surface reaches when closing, in a 640-pixel-wide view (scaled to
    the view's width: at twice the resolution the dots lie twice as far apart in
    pixels). Range: >= 1."""

    point_render_behind: float = 1.1
    """A pixel whose depth is more than this factor behind the nearest dot's is a
    see-through dot and takes the nearer one. Range: >= 1."""

    point_render_share: float = 0.1
    """``auto``: the share of a frame's pixels that are thin holes (filled by a 3-pixel
    closing) above which the scan counts as drawn from points (depth cameras: under
    0.06 on the scans here; dot renders: over 0.16). Range: in [0, 1]."""

    def __post_init__(self) -> None:
        if self.point_render not in ("auto", "on", "off"):
            raise SceneError(f"point_render {self.point_render!r}: choose auto, on or off")
        check_ranges(
            self,
            {
                "point_render_radius": ">= 1",
                "point_render_behind": ">= 1",
                "point_render_share": "in [0, 1]",
                "frame_step": ">= 1",
                "min_frames": ">= 0",
                "size": "> 0",
                "depth_scale": "> 0",
                "max_depth": ">= 0",
                "key_motion": "> 0",
            },
        )


def parse_size(text: str) -> tuple[int, int]:
    """Parse ``"HxW"`` (e.g. ``"240x320"``) into ``(H, W)``."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError as err:
        raise SceneError(f"--size {text!r}: expected HxW, e.g. 240x320") from err
    if h <= 0 or w <= 0:
        raise SceneError(f"--size {text!r}: height and width must be positive")
    return h, w


@dataclass
class SourceConfig:
    """Which layout a scan is read as, and the overrides every layout accepts."""

    format: str = "auto"
    """Scan layout: auto (detect from the folder), scannet, 7scenes, tum or manifest
    (see docs/formats.md)."""

    intrinsics: tuple[float, float, float, float] | None = None
    """Colour camera FX,FY,CX,CY in pixels of the colour image, replacing the scan's
    (needed for TUM folders whose name does not say freiburg1/2/3). Range: > 0."""

    depth_scale: float | None = None
    """Depth units per metre, replacing the layout's (ScanNet and 7-Scenes 1000, TUM
    5000, manifest: its depth_scale field). Range: > 0."""

    tolerance: float = 0.02
    """TUM and rosbag: largest timestamp gap, seconds, when pairing colour with depth and
    poses. Range: >= 0."""

    bag_color_topic: str | None = None
    """rosbag: the colour topic (sensor_msgs Image or CompressedImage); None picks the
    bag's only colour topic (its /compressed twin counts as the same)."""

    bag_depth_topic: str | None = None
    """rosbag: the depth topic (Image 16UC1 / 32FC1, CompressedImage 16-bit PNG or
    compressedDepth); None picks the bag's only depth topic."""

    bag_pose_topic: str | None = None
    """rosbag: where poses come from: a nav_msgs/Odometry, geometry_msgs/PoseStamped,
    PoseWithCovarianceStamped or TransformStamped topic, or /tf; None takes /tf when it
    moves the depth image's frame, else the bag's only pose topic."""

    bag_world_frame: str | None = None
    """rosbag: the tf frame poses are given in; None: the root of the tf tree above the
    camera frame."""

    bag_pose_gap: float = 0.25
    """rosbag: poses are interpolated between two samples around the depth stamp at most
    this many seconds apart; otherwise the nearest sample within ``tolerance`` is used,
    else the frame is skipped. Range: >= 0."""

    fuse: FuseConfig = field(default_factory=FuseConfig)
    """How a scan without a point cloud gets one from its depth frames."""

    def __post_init__(self) -> None:
        check_ranges(
            self,
            {
                "intrinsics": "> 0",
                "depth_scale": "> 0",
                "tolerance": ">= 0",
                "bag_pose_gap": ">= 0",
            },
        )


def parse_intrinsics(text: str) -> tuple[float, float, float, float]:
    """Parse ``"FX,FY,CX,CY"`` (pixels of the colour image) for ``--intrinsics``."""
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError as err:
        raise SceneError(f"--intrinsics {text!r}: expected FX,FY,CX,CY numbers") from err
    if len(vals) != 4 or not all(np.isfinite(vals)) or vals[0] <= 0 or vals[1] <= 0:
        raise SceneError(f"--intrinsics {text!r}: expected FX,FY,CX,CY with FX, FY > 0")
    return vals[0], vals[1], vals[2], vals[3]
