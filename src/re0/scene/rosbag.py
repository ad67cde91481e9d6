"""ROS bags (``rosbag``): colour and depth image topics, their CameraInfo, and poses
from ``/tf`` or a pose topic, read in place with ``rosbags`` (``docs/formats.md``,
"ROS bags").

::

    BAG/metadata.yaml + BAG.db3 or BAG.mcap   a ROS 2 bag (or the .db3 / .mcap itself)
    SCENE.bag                                 a ROS 1 bag (or a folder holding one)

A frame is a message of the depth topic (frame id: its index in the topic), paired
with the colour message nearest in stamp (``header.stamp``) within
``SourceConfig.tolerance`` and posed at the depth stamp. One pass over the chosen
topics lists the frames (every message is deserialised once, the pixels are not
decoded); a used frame's images are read again from the bag when it loads, through the
storage's time index, so a large bag is never held in memory.

Poses are camera-to-world of the depth image's ``header.frame_id`` in OpenCV axes:
REP 103 gives camera *optical* frames (``*_optical_frame``) exactly those axes (x right,
y down, z forward), so they are used as they are. A frame by any other name is used the
same way, with one warning, since its axes may be a body frame's (x forward, y left,
z up) and the poses then wrong. Colour is taken to share the depth camera's optical
centre, as in every re0 layout (aligned depth topics, such as RealSense's
``aligned_depth_to_color``, have it exactly).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from re0.scene.config import ReadConfig, SourceConfig
from re0.scene.listing import FrameEntry, FrameListing
from re0.scene.rosbag_file import BagFile, Message, bag_path, frame_name, stamp_ns
from re0.scene.rosbag_images import (
    DEPTH_SCALES,
    BadImage,
    color_image,
    depth_image,
    message_kind,
    message_size,
)
from re0.scene.rosbag_poses import (
    NS,
    Samples,
    Track,
    TrackBuilder,
    chain,
    compose,
    track_poses,
)
from re0.scene.rosbag_topics import (
    TF_TOPICS,
    bag_cameras,
    first_infos,
    image_kinds,
    info_for,
    pick_image_topic,
    pose_topics,
    topic_list,
)
from re0.scene.types import FrameBlob, SceneError

_WHAT = {"color": "colour", "depth": "depth"}


@dataclass(frozen=True)
class ImageRecord:
    """One image message as listed: where it is in the bag, its stamp and frame, its
    size and kind, or why it cannot be used."""

    index: int
    log_ns: int
    ordinal: int
    stamp: int
    frame: str
    size: tuple[int, int] | None
    kind: str | None
    problem: str | None


def _record(index: int, m: Message, msgtype: str, role: str) -> ImageRecord:
    """What the listing keeps of an image message (its pixels are not kept)."""
    rec = ImageRecord(index, m.log_ns, m.ordinal, m.log_ns, "", None, None, None)
    if m.error is not None:
        return replace(rec, problem=f"unreadable message ({m.error})")
    # Drivers that leave the stamp at zero are placed by their bag time instead.
    rec = replace(
        rec, stamp=stamp_ns(m.msg) or m.log_ns, frame=frame_name(str(m.msg.header.frame_id))
    )
    kind = message_kind(msgtype, m.msg)
    if kind.role != role:
        return replace(rec, problem=f"{kind.kind} is not a {_WHAT[role]} image")
    try:
        size = message_size(msgtype, m.msg)
    except BadImage as err:
        return replace(rec, problem=str(err))
    return replace(rec, size=size, kind=kind.depth if role == "depth" else kind.kind)


def _consistent(records: list[ImageRecord], what: str) -> list[ImageRecord]:
    """Records whose size (and depth units) differ from the first usable one's get a
    problem: every frame of a scan has one colour size and one depth size."""
    first = next((r for r in records if r.problem is None), None)
    if first is None or first.size is None:
        return records
    w, h = first.size
    return [
        replace(
            r,
            problem=f"{what} {r.size[0]}x{r.size[1]} {r.kind} differs from the first "
            f"({w}x{h} {first.kind})",
        )
        if r.problem is None and r.size is not None and (r.size, r.kind) != (first.size, first.kind)
        else r
        for r in records
    ]


class _Image:
    """A FrameBlob's read: one image message fetched from the bag again and converted."""

    def __init__(self, bag: BagFile, topic: str, msgtype: str, rec: ImageRecord, role: str):
        self.bag, self.topic, self.msgtype, self.rec, self.role = bag, topic, msgtype, rec, role

    def __call__(self) -> bytes | np.ndarray:
        msg = self.bag.fetch(self.topic, self.rec.log_ns, self.rec.ordinal)
        try:
            if self.role == "color":
                return color_image(self.msgtype, msg)
            return depth_image(self.msgtype, msg)
        except BadImage as err:
            where = f"{self.bag.path}: {self.topic} message {self.rec.index}"
            raise SceneError(f"{where}: {err}") from err


@dataclass
class _Pass:
    """What one pass over the bag collects: image records, tf edges, pose samples."""

    color: list[ImageRecord]
    depth: list[ImageRecord]
    tf: dict[str, Track]
    poses: dict[str, Track]


def _xyzq(p: Any, q: Any) -> tuple[tuple[float, ...], tuple[float, ...]]:
    return (p.x, p.y, p.z), (q.x, q.y, q.z, q.w)


def _pose_sample(msgtype: str, msg: Any) -> tuple[str, str, Any, Any]:
    """(parent, child, position, orientation) of a pose message."""
    parent = frame_name(str(msg.header.frame_id))
    if msgtype.endswith("TransformStamped"):
        tr = msg.transform
        return parent, frame_name(str(msg.child_frame_id)), tr.translation, tr.rotation
    pose = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
    child = frame_name(str(getattr(msg, "child_frame_id", "")))
    return parent, child, pose.position, pose.orientation


def _scan(bag: BagFile, types: dict[str, str], color: str, depth: str, poses: list[str]) -> _Pass:
    tf = TrackBuilder()
    records: dict[str, list[ImageRecord]] = {color: [], depth: []}
    samples: dict[str, Samples] = {}
    tf_topics = [t for t in TF_TOPICS if t in types]
    for m in bag.scan(topic_list([color, depth, *tf_topics, *poses])):
        if m.topic in records:
            role = "color" if m.topic == color else "depth"
            out = records[m.topic]
            out.append(_record(len(out), m, types[m.topic], role))
        elif m.error is not None:
            continue  # a broken tf or pose message: its stamp has no pose, as if absent
        elif m.topic in tf_topics:
            for tr in m.msg.transforms:
                parent = frame_name(str(tr.header.frame_id))
                child = frame_name(str(tr.child_frame_id))
                xyz, q = _xyzq(tr.transform.translation, tr.transform.rotation)
                tf.add(parent, child, stamp_ns(tr), xyz, q, static=m.topic == "/tf_static")
        else:
            parent, child, p, q = _pose_sample(types[m.topic], m.msg)
            # A pose topic is one sequence: its first message names its frames.
            track = samples.setdefault(m.topic, Samples(parent, child))
            track.add(stamp_ns(m.msg), *_xyzq(p, q))
    return _Pass(
        _consistent(records[color], "colour"),
        _consistent(records[depth], "depth"),
        tf.tracks(),
        {topic: s.track() for topic, s in samples.items()},
    )


def _moving(edges: list[Track]) -> bool:
    return any(not e.static for e in edges)


def _camera_poses(
    path: Path,
    found: _Pass,
    frame: str,
    stamps: np.ndarray,
    source: SourceConfig,
    pose_names: list[str],
) -> tuple[np.ndarray, list[str | None]]:
    """Camera-to-world of ``frame`` at each depth stamp, and why each missing one is."""
    gap, tol = source.bag_pose_gap, source.tolerance
    chosen = source.bag_pose_topic
    edges: list[Track] = []
    top = source.bag_world_frame
    if chosen is None or chosen in TF_TOPICS:
        try:
            edges, _ = chain(found.tf, frame, top)
        except ValueError as err:
            raise SceneError(f"{path}: {err}") from err
    use_tf = chosen in TF_TOPICS or (chosen is None and _moving(edges))
    if use_tf:
        if not _moving(edges):
            raise SceneError(
                f"{path}: no moving /tf chain above the camera frame {frame!r} (tf frames: "
                f"{', '.join(sorted(found.tf)) or 'none'})"
            )
        _note_axes(path, frame)
        poses, bad = compose(edges, stamps, gap, tol)
        names = [e.name for e in edges]
        return poses, [None if b < 0 else f"tf {names[b]}" for b in bad]
    if chosen is None:
        if len(pose_names) != 1:
            what = f"pose topics {', '.join(pose_names)}" if pose_names else "no pose topic"
            raise SceneError(
                f"{path}: no camera poses: no moving /tf chain above the camera frame "
                f"{frame!r}, and {what}; name one with --set source.bag_pose_topic=TOPIC"
            )
        chosen = pose_names[0]
    if chosen not in found.poses:
        raise SceneError(
            f"{path}: source.bag_pose_topic {chosen!r} holds no pose messages (pose topics: "
            f"{', '.join(pose_names) or 'none'}; or /tf)"
        )
    track = found.poses[chosen]
    below: list[Track] = []
    posed = track.child or frame
    if track.child and track.child != frame:
        try:  # the camera's offset from the tracked body, from tf
            below, _ = chain(found.tf, frame, track.child)
        except ValueError:
            warnings.warn(
                f"{path}: {chosen} poses {track.child!r}, which /tf does not link to the "
                f"camera frame {frame!r}: taken as the camera's pose",
                stacklevel=4,
            )
        else:
            posed = frame
    _note_axes(path, posed)
    poses = track_poses(track, stamps, gap, tol)
    rest, bad = compose(below, stamps, gap, tol)
    names = [chosen] + [e.name for e in below]
    missing = np.where(~np.isfinite(poses).all(axis=(1, 2)), 0, np.where(bad >= 0, bad + 1, -1))
    return poses @ rest, [None if b < 0 else names[b] for b in missing]


def _note_axes(path: Path, frame: str) -> None:
    if "optical" not in frame:
        warnings.warn(
            f"{path}: camera frame {frame!r} is not an optical frame (*_optical_frame): "
            "its axes are taken as OpenCV's (x right, y down, z forward)",
            stacklevel=5,
        )


def _pair(color: list[ImageRecord], depth: list[ImageRecord], tol: float) -> np.ndarray:
    """For each depth record, the index into ``color`` of the usable colour image nearest
    in stamp within ``tol`` seconds (-1: none)."""
    usable = np.array([i for i, r in enumerate(color) if r.problem is None], np.int64)
    out = np.full(len(depth), -1, np.int64)
    if usable.size == 0 or not depth:
        return out
    cs = np.array([color[i].stamp for i in usable], np.int64)
    order = np.argsort(cs, kind="stable")
    cs, usable = cs[order], usable[order]
    ds = np.array([r.stamp for r in depth], np.int64)
    hi = np.clip(np.searchsorted(cs, ds), 0, cs.size - 1)
    lo = np.clip(hi - 1, 0, cs.size - 1)
    near = np.where(np.abs(cs[lo] - ds) <= np.abs(cs[hi] - ds), lo, hi)
    ok = np.abs(cs[near] - ds) <= tol * NS
    out[ok] = usable[near[ok]]
    return out


class RosbagLayout:
    """ROS 1 .bag or ROS 2 bag (metadata.yaml + .db3 / .mcap): image, CameraInfo, /tf."""

    def detect(self, root: Path) -> bool:
        return bag_path(root) is not None

    def list_frames(self, root: Path, read: ReadConfig, source: SourceConfig) -> FrameListing:
        path = bag_path(root)
        if path is None:
            raise SceneError(f"{root}: no ROS bag (metadata.yaml with .db3 / .mcap, or a .bag)")
        bag = BagFile(path)
        topics = bag.topics()
        types = {n: t.msgtype for n, t in topics.items()}
        kinds = image_kinds(bag, topics)
        color = pick_image_topic(path, "color", source.bag_color_topic, topics, kinds)
        depth = pick_image_topic(path, "depth", source.bag_depth_topic, topics, kinds)
        names = pose_topics(topics)
        chosen = source.bag_pose_topic
        if chosen is not None and chosen not in TF_TOPICS and chosen not in names:
            raise SceneError(
                f"{path}: source.bag_pose_topic {chosen!r} is not a pose topic of the bag "
                f"(pose topics: {', '.join(names) or 'none'}; or /tf)"
            )
        found = _scan(bag, types, color, depth, [chosen] if chosen in names else names)
        for topic, recs in ((depth, found.depth), (color, found.color)):
            if not any(r.problem is None for r in recs):
                why = recs[0].problem if recs else "no messages"
                raise SceneError(f"{path}: no usable image on {topic} ({why})")
        first = next(r for r in found.depth if r.problem is None)
        first_color = next(r for r in found.color if r.problem is None)
        if first_color.frame != first.frame:
            warnings.warn(
                f"{path}: colour frame {first_color.frame!r} and depth frame {first.frame!r} "
                "differ: colour is mapped onto the depth image as if they shared an optical "
                "centre (read an aligned depth topic for exact colour)",
                stacklevel=3,
            )
        stamps = np.array([r.stamp for r in found.depth], np.int64)
        poses, pose_why = _camera_poses(path, found, first.frame, stamps, source, names)
        pairs = _pair(found.color, found.depth, source.tolerance)
        entries = []
        for d, c, pose, why in zip(found.depth, pairs, poses, pose_why, strict=True):
            problem = d.problem
            if problem is None and c < 0:
                problem = f"no colour image within {source.tolerance} s of the depth stamp"
            if problem is None and why is not None:
                problem = (
                    f"no pose at the depth stamp {d.stamp / NS:.6f} ({why}: no sample within "
                    f"{source.tolerance} s, nor two within {source.bag_pose_gap} s around it)"
                )
            crec = found.color[c] if c >= 0 else first_color  # unread when there is none
            color_blob = FrameBlob(
                f"{path}: {color} message {crec.index}",
                _Image(bag, color, types[color], crec, "color"),
            )
            depth_blob = FrameBlob(
                f"{path}: {depth} message {d.index}", _Image(bag, depth, types[depth], d, "depth")
            )
            problem = f"{depth} message {d.index}: {problem}" if problem else None
            entries.append(FrameEntry(d.index, color_blob, depth_blob, pose, problem=problem))
        infos = first_infos(bag, topics)
        cameras = bag_cameras(
            info_for(color, first_color.frame, infos), info_for(depth, first.frame, infos)
        )
        # A bag file named itself: its scene is the file's stem, its cloud <stem>.ply
        # beside it; a folder (a ROS 2 bag, or one holding a .bag): the folder's.
        named = root.is_file()
        cloud = path.with_suffix(".ply") if named else None
        return FrameListing(
            root=path.parent if named else root,
            name=path.stem if named else root.name,
            entries=entries,
            cameras=cameras,
            depth_scale=DEPTH_SCALES[str(first.kind)],
            cloud=cloud if cloud is not None and cloud.is_file() else None,
            find_cloud=not named,
        )


__all__ = ["RosbagLayout", "bag_path"]
