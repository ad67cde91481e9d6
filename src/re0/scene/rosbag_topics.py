"""Which topics of a ROS bag the ``rosbag`` layout reads: the colour and depth image
topics (picked when one of each kind is there, else named in ``SourceConfig``), the
``sensor_msgs/CameraInfo`` of each, and the pose topics.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from re0.scene.listing import Cameras
from re0.scene.rosbag_file import BagFile, Topic, frame_name
from re0.scene.rosbag_images import COMPRESSED, RAW, ImageKind, message_kind
from re0.scene.types import Intrinsics, SceneError

INFO = "sensor_msgs/msg/CameraInfo"
TF_TOPICS = ("/tf", "/tf_static")
#: Pose messages a pose topic may carry (the pose of ``child_frame_id``, or of the frame
#: the pose is for when the message names none, in ``header.frame_id``).
POSE_TYPES = (
    "nav_msgs/msg/Odometry",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "geometry_msgs/msg/TransformStamped",
)
_ROLE = {"color": "colour", "depth": "depth"}


def image_kinds(bag: BagFile, topics: dict[str, Topic]) -> dict[str, ImageKind | None]:
    """The kind of each image topic, from its first message (None: unreadable)."""
    kinds: dict[str, ImageKind | None] = {}
    for name, topic in topics.items():
        if topic.msgtype in (RAW, COMPRESSED):
            first = bag.first(name)
            readable = first is not None and first.error is None
            kinds[name] = message_kind(topic.msgtype, first.msg) if first and readable else None
    return kinds


def describe(topics: dict[str, Topic], kinds: dict[str, ImageKind | None]) -> str:
    """``/a (sensor_msgs/msg/Image rgb8), /tf (tf2_msgs/msg/TFMessage)``: what a bag holds,
    for an error that has to say why nothing fitted."""
    parts = []
    for name, topic in sorted(topics.items()):
        kind = kinds.get(name)
        parts.append(f"{name} ({topic.msgtype}{f' {kind.kind}' if kind else ''})")
    return ", ".join(parts) or "none"


def pick_image_topic(
    path: Path,
    role: str,
    chosen: str | None,
    topics: dict[str, Topic],
    kinds: dict[str, ImageKind | None],
) -> str:
    """The colour (``role`` 'color') or depth image topic: ``chosen`` if given, else the
    one topic of that kind. A topic whose transport twin (``T/compressed``,
    ``T/compressedDepth``) is there too counts once, as ``T``."""
    key = f"source.bag_{role}_topic"
    if chosen is not None:
        if chosen not in topics or topics[chosen].msgtype not in (RAW, COMPRESSED):
            images = [n for n in sorted(topics) if n in kinds]
            raise SceneError(
                f"{path}: {key} {chosen!r} is not an image topic of the bag (image topics: "
                f"{', '.join(images) or 'none'})"
            )
        return chosen
    found = sorted(n for n, k in kinds.items() if k is not None and k.role == role)
    found = [n for n in found if n.rsplit("/", 1)[0] not in found]
    if len(found) == 1:
        return found[0]
    what = _ROLE[role]
    if not found:
        raise SceneError(f"{path}: no {what} image topic; topics: {describe(topics, kinds)}")
    raise SceneError(
        f"{path}: {len(found)} {what} image topics ({', '.join(found)}); choose one with "
        f"--set {key}=TOPIC"
    )


def pose_topics(topics: dict[str, Topic]) -> list[str]:
    """The topics carrying pose messages, sorted."""
    return sorted(n for n, t in topics.items() if t.msgtype in POSE_TYPES)


# ------------------------------------------------------------------------------ cameras


@dataclass(frozen=True)
class CameraInfo:
    """The pinhole part of a CameraInfo: K for an image of ``width`` x ``height`` (0: the
    size was not filled in; K is then taken at the image's own size)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def at(self, size: tuple[int, int]) -> Intrinsics:
        w, h = (self.width, self.height) if self.width > 0 and self.height > 0 else size
        return Intrinsics(self.fx, self.fy, self.cx, self.cy, w, h).scaled(*size)


def camera_info(msg: Any) -> CameraInfo | None:
    """K of a CameraInfo message (ROS 2 ``k``, ROS 1 ``K``), None for an uncalibrated
    camera (a zero or non-finite focal length)."""
    k = getattr(msg, "k", None)
    k = np.asarray(k if k is not None else msg.K, np.float64).reshape(-1)
    if k.size != 9:
        return None
    fx, fy, cx, cy = float(k[0]), float(k[4]), float(k[2]), float(k[5])
    if not (np.isfinite([fx, fy, cx, cy]).all() and fx > 0 and fy > 0):
        return None
    return CameraInfo(fx, fy, cx, cy, int(msg.width), int(msg.height))


def first_infos(bag: BagFile, topics: dict[str, Topic]) -> dict[str, tuple[str, CameraInfo]]:
    """Each CameraInfo topic's frame and first calibrated K (cameras do not change
    within a recording; uncalibrated topics are left out)."""
    out = {}
    for name, topic in topics.items():
        if topic.msgtype != INFO:
            continue
        for m in bag.scan([name]):
            info = camera_info(m.msg) if m.error is None else None
            if info is not None:
                out[name] = (frame_name(str(m.msg.header.frame_id)), info)
                break
    return out


def info_for(
    image_topic: str, frame: str, infos: dict[str, tuple[str, CameraInfo]]
) -> CameraInfo | None:
    """The CameraInfo of an image topic: ``camera_info`` beside it or in a namespace
    above (``/cam/color/image_raw/compressed`` -> ``/cam/color/camera_info``), else the
    only one for the image's frame."""
    ns = image_topic
    while "/" in ns:
        ns = ns.rsplit("/", 1)[0]
        if (name := f"{ns}/camera_info") in infos:
            return infos[name][1]
    same = [info for f, info in infos.values() if f == frame]
    return same[0] if len(same) == 1 else None


def bag_cameras(color: CameraInfo | None, depth: CameraInfo | None) -> Cameras | None:
    """Both cameras at the images' sizes; one without a CameraInfo shares the other's
    field of view (None: neither has one, ``--intrinsics`` must give them)."""
    if color is None and depth is None:
        return None

    def cams(csize: tuple[int, int], dsize: tuple[int, int]) -> tuple[Intrinsics, Intrinsics]:
        ck = color.at(csize) if color is not None else None
        dk = depth.at(dsize) if depth is not None else None
        if ck is None:
            assert dk is not None
            ck = dk.scaled(*csize)
        return ck, dk if dk is not None else ck.scaled(*dsize)

    return cams


def topic_list(names: Sequence[str]) -> list[str]:
    """``names`` without None or repeats, in order."""
    return list(dict.fromkeys(n for n in names if n))
