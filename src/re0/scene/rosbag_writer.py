"""Synthetic scans as ROS bags, for ``re0 synth --format rosbag`` / ``rosbag1`` and the
round-trip tests (``docs/formats.md``, "ROS bags").

:class:`BagWriter` writes the messages the ``rosbag`` layout reads (Image,
CompressedImage, CameraInfo, TFMessage, Odometry, PoseStamped) into a ROS 2 bag
(sqlite3 or mcap) or a ROS 1 bag; :func:`write_rosbag` writes a synthetic room with it,
as a RealSense-like camera records one: ``/camera/color/image_raw`` and
``/camera/depth/image_raw`` with their ``camera_info``, both in the frame
``camera_optical_frame``, posed by ``/tf`` (``world -> camera_link``) and ``/tf_static``
(``camera_link -> camera_optical_frame``, REP 103's optical rotation).
"""

from __future__ import annotations

import io
import shutil
import struct
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image
from scipy.spatial.transform import Rotation

from re0.scene.synth import SynthScene
from re0.scene.types import Intrinsics

#: First stamp written (a plausible Unix time) and the frame rate.
T0_NS = 1_700_000_000 * 1_000_000_000
FPS = 30
#: Colour stamps lag the depth stamps by this much, as two streams of one camera do:
#: the reader pairs them by nearest stamp.
COLOR_LAG_NS = 5_000_000

CAMERA_FRAME = "camera_optical_frame"
#: camera_link (REP 103 body axes: x forward, y left, z up) -> its optical frame (x right,
#: y down, z forward): the columns are the optical axes in body coordinates.
LINK_TO_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _time(types: dict[str, Any], t_ns: int) -> Any:
    return types["builtin_interfaces/msg/Time"](
        sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000
    )


class BagWriter:
    """Messages into one bag: ROS 2 (``storage`` 'sqlite3' or 'mcap') or ROS 1
    (``ros1``). Use as a context manager; the path must not exist yet."""

    def __init__(self, path: Path, *, ros1: bool = False, storage: str = "sqlite3") -> None:
        from rosbags.typesys import Stores, get_typestore

        self.ros1 = ros1
        self.store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.LATEST)
        if "tf2_msgs/msg/TFMessage" not in self.store.types:
            # rosbags' ROS 1 store lacks tf2_msgs; its one message is a list of transforms.
            from rosbags.typesys import get_types_from_msg

            tf2 = get_types_from_msg(
                "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
            )
            self.store.register(tf2)
        self.types = self.store.types
        if ros1:
            from rosbags.rosbag1 import Writer as Writer1

            self.writer: Any = Writer1(path)
        else:
            from rosbags.rosbag2 import StoragePlugin
            from rosbags.rosbag2 import Writer as Writer2

            plugin = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}[storage]
            self.writer = Writer2(path, version=Writer2.VERSION_LATEST, storage_plugin=plugin)
        self._conns: dict[str, Any] = {}
        self._seq = 0

    def __enter__(self) -> BagWriter:
        self.writer.open()
        return self

    def __exit__(self, kind: object, *exc: object) -> None:
        if kind is None:
            self.writer.close()
        else:  # a failed write leaves no half bag behind
            self.writer.abort()

    def header(self, t_ns: int, frame: str) -> Any:
        extra = {"seq": self._next()} if self.ros1 else {}
        return self.types["std_msgs/msg/Header"](
            stamp=_time(self.types, t_ns), frame_id=frame, **extra
        )

    def _next(self) -> int:
        self._seq += 1
        return self._seq

    def write(self, topic: str, msg: Any, t_ns: int) -> None:
        """Serialise ``msg`` onto ``topic`` at bag time ``t_ns``."""
        msgtype = msg.__msgtype__
        if topic not in self._conns:
            extra = {"latching": 1} if self.ros1 and topic == "/tf_static" else {}
            self._conns[topic] = self.writer.add_connection(
                topic, msgtype, typestore=self.store, **extra
            )
        data = (
            self.store.serialize_ros1(msg, msgtype)
            if self.ros1
            else self.store.serialize_cdr(msg, msgtype)
        )
        self.writer.write(self._conns[topic], t_ns, data)

    def image(self, topic: str, t_ns: int, frame: str, pixels: np.ndarray, encoding: str) -> None:
        """A raw ``sensor_msgs/Image`` of (h, w) or (h, w, c) pixels, little-endian."""
        h, w = pixels.shape[:2]
        little = pixels.astype(pixels.dtype.newbyteorder("<"), copy=False)
        data = np.ascontiguousarray(little).view(np.uint8).reshape(-1)
        msg = self.types["sensor_msgs/msg/Image"](
            header=self.header(t_ns, frame),
            height=h,
            width=w,
            encoding=encoding,
            is_bigendian=0,
            step=data.size // h,
            data=data,
        )
        self.write(topic, msg, t_ns)

    def compressed(self, topic: str, t_ns: int, frame: str, data: bytes, fmt: str) -> None:
        """A ``sensor_msgs/CompressedImage`` of encoded bytes in format ``fmt``."""
        msg = self.types["sensor_msgs/msg/CompressedImage"](
            header=self.header(t_ns, frame),
            format=fmt,
            data=np.frombuffer(data, np.uint8),
        )
        self.write(topic, msg, t_ns)

    def camera_info(self, topic: str, t_ns: int, frame: str, k: Intrinsics) -> None:
        """A ``sensor_msgs/CameraInfo`` of a pinhole camera without distortion."""
        kk = k.matrix().reshape(-1)
        p = np.hstack([k.matrix(), np.zeros((3, 1))]).reshape(-1)
        # ROS 1 names the matrices in capitals, ROS 2 in lower case.
        names = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
        cams = dict(zip(names, (np.zeros(5), kk, np.eye(3).reshape(-1), p), strict=True))
        roi = self.types["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        msg = self.types["sensor_msgs/msg/CameraInfo"](
            header=self.header(t_ns, frame),
            height=k.height,
            width=k.width,
            distortion_model="plumb_bob",
            binning_x=0,
            binning_y=0,
            roi=roi,
            **cams,
        )
        self.write(topic, msg, t_ns)

    def _pose_parts(self, m: np.ndarray) -> tuple[Any, Any]:
        x, y, z, w = Rotation.from_matrix(m[:3, :3]).as_quat()
        q = self.types["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)
        return m[:3, 3], q

    def transforms(self, topic: str, t_ns: int, edges: list[tuple[str, str, np.ndarray]]) -> None:
        """A ``tf2_msgs/TFMessage`` of ``(parent, child, parent_T_child)`` edges."""
        out = []
        for parent, child, m in edges:
            xyz, q = self._pose_parts(m)
            tr = self.types["geometry_msgs/msg/Transform"](
                translation=self.types["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2]),
                rotation=q,
            )
            out.append(
                self.types["geometry_msgs/msg/TransformStamped"](
                    header=self.header(t_ns, parent), child_frame_id=child, transform=tr
                )
            )
        self.write(topic, self.types["tf2_msgs/msg/TFMessage"](transforms=out), t_ns)

    def _pose(self, m: np.ndarray) -> Any:
        xyz, q = self._pose_parts(m)
        point = self.types["geometry_msgs/msg/Point"](x=xyz[0], y=xyz[1], z=xyz[2])
        return self.types["geometry_msgs/msg/Pose"](position=point, orientation=q)

    def odometry(self, topic: str, t_ns: int, parent: str, child: str, m: np.ndarray) -> None:
        """A ``nav_msgs/Odometry``: the pose of ``child`` in ``parent``, zero twist."""
        t = self.types
        cov = np.zeros(36)
        zero = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        msg = t["nav_msgs/msg/Odometry"](
            header=self.header(t_ns, parent),
            child_frame_id=child,
            pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=self._pose(m), covariance=cov),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=t["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=cov
            ),
        )
        self.write(topic, msg, t_ns)

    def pose_stamped(self, topic: str, t_ns: int, parent: str, m: np.ndarray) -> None:
        """A ``geometry_msgs/PoseStamped`` (it names no child frame)."""
        msg = self.types["geometry_msgs/msg/PoseStamped"](
            header=self.header(t_ns, parent), pose=self._pose(m)
        )
        self.write(topic, msg, t_ns)


def _encode(pixels: np.ndarray, fmt: str) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(pixels).save(buf, format=fmt, **({"quality": 92} if fmt == "JPEG" else {}))
    return buf.getvalue()


def _millimetres(depth: np.ndarray) -> np.ndarray:
    """Metres -> uint16 millimetres; 0 stays 0 (no depth), and so does depth past the range."""
    raw = np.rint(depth * 1000.0)
    return np.where(raw <= 65535, raw, 0).astype(np.uint16)


def _frames(bag: BagWriter, scene: SynthScene, color: str, depth: str) -> None:
    """Every frame's colour and depth images and both CameraInfo messages."""
    for f in range(scene.poses.shape[0]):
        t = T0_NS + f * 1_000_000_000 // FPS
        tc = t + COLOR_LAG_NS
        rgb = scene.color_image(f)
        if color == "rgb8":
            bag.image("/camera/color/image_raw", tc, CAMERA_FRAME, rgb, "rgb8")
        elif color == "bgr8":
            bag.image("/camera/color/image_raw", tc, CAMERA_FRAME, rgb[..., ::-1], "bgr8")
        else:  # image_transport's compressed plugin names the source encoding first
            fmt = "JPEG" if color == "jpeg" else "PNG"
            bag.compressed(
                "/camera/color/image_raw/compressed",
                tc,
                CAMERA_FRAME,
                _encode(rgb, fmt),
                f"rgb8; {color} compressed bgr8",
            )
        bag.camera_info("/camera/color/camera_info", tc, CAMERA_FRAME, scene.color_intrinsics)
        mm = _millimetres(scene.depths[f])
        if depth == "16UC1":
            bag.image("/camera/depth/image_raw", t, CAMERA_FRAME, mm, "16UC1")
        elif depth == "32FC1":  # REP 118: float metres, NaN where there is no depth
            metres = np.where(mm > 0, mm / np.float32(1000.0), np.nan).astype(np.float32)
            bag.image("/camera/depth/image_raw", t, CAMERA_FRAME, metres, "32FC1")
        else:  # compressed_depth_image_transport: a 12-byte header, then the PNG
            data = struct.pack("<iff", 0, 0.0, 0.0) + _encode(mm, "PNG")
            bag.compressed(
                "/camera/depth/image_raw/compressedDepth",
                t,
                CAMERA_FRAME,
                data,
                "16UC1; compressedDepth png",
            )
        bag.camera_info("/camera/depth/camera_info", t, CAMERA_FRAME, scene.depth_intrinsics)


def _poses(bag: BagWriter, scene: SynthScene, poses: str) -> None:
    """The camera poses: /tf (with the optical frame in /tf_static), an Odometry topic
    (of camera_link, linked to the camera by /tf_static), or a PoseStamped topic (of
    the camera itself)."""
    optical = np.eye(4)
    optical[:3, :3] = LINK_TO_OPTICAL
    link = scene.poses @ np.linalg.inv(optical)  # world_T_link = world_T_cam @ cam_T_link
    if poses != "pose":
        bag.transforms("/tf_static", T0_NS, [("camera_link", CAMERA_FRAME, optical)])
    for f in range(scene.poses.shape[0]):
        t = T0_NS + f * 1_000_000_000 // FPS
        if poses == "tf":
            bag.transforms("/tf", t, [("world", "camera_link", link[f])])
        elif poses == "odometry":
            bag.odometry("/odom", t, "odom", "camera_link", link[f])
        else:
            bag.pose_stamped("/camera/pose", t, "world", scene.poses[f])


def write_rosbag(
    out: Path,
    scene: SynthScene,
    cloud: str | None = None,
    *,
    ros1: bool = False,
    storage: str = "sqlite3",
    color: str = "rgb8",
    depth: str = "16UC1",
    poses: str = "tf",
) -> list[int]:
    """``out`` as a ROS 2 bag (``metadata.yaml`` + ``<name>.db3``, or ``.mcap``), or with
    ``ros1`` holding ``<name>.bag``; frame N is depth message N.

    Parameters
    ----------
    color : {'rgb8', 'bgr8', 'jpeg', 'png'}
        Raw Image encoding, or a CompressedImage on ``.../image_raw/compressed``.
    depth : {'16UC1', '32FC1', 'compressedDepth'}
        Raw Image millimetres or metres, or a ``16UC1; compressedDepth png`` image.
    poses : {'tf', 'odometry', 'pose'}
        ``/tf``, ``/odom`` (nav_msgs/Odometry of camera_link) or ``/camera/pose``.
    """
    for name, value, allowed in (
        ("color", color, ("rgb8", "bgr8", "jpeg", "png")),
        ("depth", depth, ("16UC1", "32FC1", "compressedDepth")),
        ("poses", poses, ("tf", "odometry", "pose")),
        ("storage", storage, ("sqlite3", "mcap")),
    ):
        if value not in allowed:
            raise ValueError(f"rosbag {name}={value!r}: choose from {', '.join(allowed)}")
    if ros1:
        with BagWriter(out / f"{out.name}.bag", ros1=True) as bag:
            _frames(bag, scene, color, depth)
            _poses(bag, scene, poses)
        return list(range(scene.poses.shape[0]))
    # rosbags writes a new folder, naming the storage file after it: write <name>/ aside,
    # then move its two files into out (which already holds gt_masks/).
    stage = Path(tempfile.mkdtemp(prefix=".rosbag-", dir=out))
    try:
        with BagWriter(stage / out.name, storage=storage) as bag:
            _frames(bag, scene, color, depth)
            _poses(bag, scene, poses)
        for p in (stage / out.name).iterdir():
            p.rename(out / p.name)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return list(range(scene.poses.shape[0]))


def write_rosbag1(
    out: Path, scene: SynthScene, cloud: str | None = None, **options: Any
) -> list[int]:
    """``out/<name>.bag``: the same messages as :func:`write_rosbag` in a ROS 1 bag."""
    return write_rosbag(out, scene, cloud, ros1=True, **options)
