"""ROS bags (``rosbag``): a synthetic room written as ROS 2 (sqlite3, mcap) and ROS 1 bags,
with raw and compressed images, millimetre and metre depth, and poses from /tf, Odometry
or PoseStamped, reads back as the same frames as its ScanNet copy and segments as that
copy does; bags that cannot be read are one line naming the bag."""

from __future__ import annotations

import json
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
from conftest import SMALL, SMALL_READ
from PIL import Image
from scenes import fused_ap
from test_formats_e2e import STEP

from re0.cli import main
from re0.scene.config import SourceConfig
from re0.scene.layouts import write_layout
from re0.scene.readers import detect_format, open_scene
from re0.scene.rosbag_images import compressed_kind, depth_image, raw_color, raw_depth
from re0.scene.rosbag_poses import Track, track_poses
from re0.scene.rosbag_writer import CAMERA_FRAME, FPS, T0_NS, BagWriter
from re0.scene.synth import SynthScene, write_scene
from re0.scene.types import Frame, SceneError


def _same(frames: list[Frame], ref: list[Frame], colour_tol: float) -> None:
    assert [f.index for f in frames] == [r.index for r in ref]
    for f, r in zip(frames, ref, strict=True):
        np.testing.assert_allclose(f.pose, r.pose, atol=1e-6)
        np.testing.assert_allclose(f.depth, r.depth, atol=1e-6)
        assert np.count_nonzero(f.depth) == np.count_nonzero(r.depth)
        for a, b in ((f.intrinsics, r.intrinsics), (f.color_intrinsics, r.color_intrinsics)):
            assert b is not None and a is not None
            assert (a.width, a.height) == (b.width, b.height)
            np.testing.assert_allclose(
                [a.fx, a.fy, a.cx, a.cy], [b.fx, b.fy, b.cx, b.cy], rtol=1e-9, atol=1e-9
            )
        # The ScanNet copy's colour is a JPEG: raw colour is within its loss of it.
        assert np.abs(f.color.astype(int) - r.color.astype(int)).mean() < colour_tol


@pytest.mark.parametrize(
    ("fmt", "options", "colour_tol"),
    [
        ("rosbag", {}, 6.0),  # sqlite3, rgb8, 16UC1, /tf + /tf_static
        # CompressedImage colour (JPEG) and depth (compressedDepth PNG) in an mcap file.
        ("rosbag", {"storage": "mcap", "color": "jpeg", "depth": "compressedDepth"}, 8.0),
        # 32FC1 metres with NaN holes, bgr8, Odometry of camera_link + /tf_static.
        ("rosbag", {"color": "bgr8", "depth": "32FC1", "poses": "odometry"}, 6.0),
        ("rosbag", {"color": "png", "poses": "pose"}, 6.0),  # PoseStamped of the camera
        ("rosbag1", {}, 6.0),
        ("rosbag1", {"color": "jpeg", "depth": "32FC1", "poses": "odometry"}, 8.0),
    ],
)
def test_frames_match_the_scannet_copy(
    small: SynthScene,
    reference: list[Frame],
    tmp_path: Path,
    fmt: str,
    options: dict,
    colour_tol: float,
) -> None:
    root = write_layout(tmp_path / "bag", small, fmt, cloud=False, **options)
    assert detect_format(root) == "rosbag"
    scene = open_scene(root, SMALL_READ, SourceConfig(), cloud=False)
    assert scene.format == "rosbag" and scene.name == "bag" and not scene.skipped
    _same(list(scene.frames()), reference, colour_tol)
    assert {int(p.stem) for p in (root / "gt_masks").glob("*.png")} == set(scene.frame_ids)


def test_bag_files_are_detected_by_path(small: SynthScene, tmp_path: Path) -> None:
    ros1 = write_layout(tmp_path / "r1", small, "rosbag1", cloud=True)
    bag = ros1 / "r1.bag"
    assert detect_format(bag) == "rosbag"
    scene = open_scene(bag, SMALL_READ, SourceConfig())
    assert scene.name == "r1" and not scene.fused and scene.cloud_path == ros1 / "r1.ply"
    ros2 = write_layout(tmp_path / "r2", small, "rosbag", cloud=True)
    scene = open_scene(ros2, SMALL_READ, SourceConfig())
    assert not scene.fused and scene.cloud_path == ros2 / "r2.ply"
    assert detect_format(ros2 / "r2.db3") == "rosbag"
    # re0 synth writes it too.
    cli = tmp_path / "cli"
    assert main(["synth", str(cli), "--format", "rosbag", "--frames", "3", "--no-cloud"]) == 0
    scene = open_scene(cli, SMALL_READ, SourceConfig(), cloud=False)
    assert scene.format == "rosbag" and scene.frame_ids == [0, 1, 2]


# ------------------------------------------------------------------ segmentation round trip


def test_segments_as_its_scannet_copy(synth: SynthScene, tmp_path: Path) -> None:
    bag = write_layout(tmp_path / "bag", synth, "rosbag", cloud=False)
    sn = write_scene(tmp_path / "scene0003_00", scene=synth)
    (sn / "scene0003_00_vh_clean_2.ply").unlink()
    shutil.rmtree(sn / "gt")
    aps = {}
    for root in (bag, sn):
        out = tmp_path / f"out_{root.name}"
        argv = ["segment", str(root), "--out", str(out), "--masks", "oracle", "--quiet"]
        assert main([*argv, "--embedder", "none", *STEP]) == 0
        summary = json.loads((out / "summary.json").read_text())
        assert summary["point_cloud"] == "fused from depth"
        aps[root.name] = fused_ap(synth, out, root.name)["AP"]
    assert json.loads((tmp_path / "out_bag" / "summary.json").read_text())["format"] == "rosbag"
    assert abs(aps["bag"] - aps["scene0003_00"]) <= 0.02, aps


# ----------------------------------------------------------------------- bags written here


def _bag(
    path: Path,
    scene: SynthScene,
    colour_topics: tuple[str, ...] = ("/camera/color/image_raw",),
    depth: bool = True,
    posed: set[int] | None = None,
    broken: frozenset[int] = frozenset(),
) -> Path:
    """A ROS 2 bag of ``scene`` written message by message: the colour topics given, the
    depth topic unless ``depth`` is False (depth messages in ``broken`` hold 10 bytes
    for a full-size image), and /tf at the frames of ``posed`` (default: all)."""
    with BagWriter(path) as bag:
        for f in range(scene.poses.shape[0]):
            t = T0_NS + f * 1_000_000_000 // FPS
            for topic in colour_topics:
                bag.image(topic, t, CAMERA_FRAME, scene.color_image(f), "rgb8")
            bag.camera_info("/camera/color/camera_info", t, CAMERA_FRAME, scene.color_intrinsics)
            mm = np.rint(scene.depths[f] * 1000).astype(np.uint16)
            if depth and f in broken:
                h, w = mm.shape
                msg = bag.types["sensor_msgs/msg/Image"](
                    header=bag.header(t, CAMERA_FRAME),
                    height=h,
                    width=w,
                    encoding="16UC1",
                    is_bigendian=0,
                    step=2 * w,
                    data=np.zeros(10, np.uint8),
                )
                bag.write("/camera/depth/image_raw", msg, t)
            elif depth:
                bag.image("/camera/depth/image_raw", t, CAMERA_FRAME, mm, "16UC1")
            if posed is None or f in posed:
                bag.transforms("/tf", t, [("world", CAMERA_FRAME, scene.poses[f])])
    return path


def test_no_depth_topic(small: SynthScene, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    path = _bag(tmp_path / "nodepth", small, depth=False)
    with pytest.raises(SceneError) as err:
        open_scene(path, SMALL_READ, SourceConfig())
    text = str(err.value)
    assert "\n" not in text and text.startswith(f"{path}: no depth image topic; topics: ")
    assert "/camera/color/image_raw (sensor_msgs/msg/Image rgb8)" in text and "/tf (" in text
    out = tmp_path / "out"
    assert main(["segment", str(path), "--out", str(out), "--masks", "oracle", "--quiet"]) == 2
    err_text = capsys.readouterr().err
    assert err_text.count("\n") == 1 and str(path) in err_text
    assert not (out / "summary.json").exists()


def test_two_colour_topics_need_a_choice(small: SynthScene, tmp_path: Path) -> None:
    topics = ("/left/image_raw", "/right/image_raw")
    path = _bag(tmp_path / "two", small, colour_topics=topics)
    with pytest.raises(SceneError) as err:
        open_scene(path, SMALL_READ, SourceConfig())
    text = str(err.value)
    assert "\n" not in text and text.startswith(f"{path}: 2 colour image topics (")
    assert all(t in text for t in topics) and "--set source.bag_color_topic=TOPIC" in text
    scene = open_scene(
        path, SMALL_READ, SourceConfig(bag_color_topic="/right/image_raw"), cloud=False
    )
    assert len(scene.frame_ids) == SMALL
    with pytest.raises(SceneError, match=r"'/nope' is not an image topic of the bag"):
        open_scene(path, SMALL_READ, SourceConfig(bag_color_topic="/nope"))


def test_frames_without_pose_or_readable_depth_are_skipped(
    small: SynthScene, tmp_path: Path
) -> None:
    path = _bag(tmp_path / "gaps", small, posed={0, 1, 4, 5}, broken=frozenset({1}))
    with pytest.warns(UserWarning, match=r"skipped 3 of 6 frames \(first: .*message 1: .*bytes"):
        scene = open_scene(path, SMALL_READ, SourceConfig(bag_pose_gap=0.0), cloud=False)
    assert scene.frame_ids == [0, 4, 5]
    assert "no pose at the depth stamp" in scene.skipped[2]
    # Across the gap of frames 2 and 3 (0.1 s), a wider bag_pose_gap interpolates.
    with pytest.warns(UserWarning, match="skipped 1 of 6"):
        scene = open_scene(path, SMALL_READ, SourceConfig(bag_pose_gap=0.2), cloud=False)
    assert scene.frame_ids == [0, 2, 3, 4, 5]


def test_unreadable_bag_is_one_line(tmp_path: Path) -> None:
    path = tmp_path / "junk.bag"
    path.write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 40)
    with pytest.raises(SceneError, match=r"junk\.bag: not a readable ROS bag") as err:
        open_scene(path, SMALL_READ, SourceConfig())
    assert "\n" not in str(err.value)


# --------------------------------------------------------------------------- pieces


class _Msg:
    def __init__(self, **kw: object) -> None:
        self.__dict__.update(kw)


def test_raw_pixels_step_order_and_endianness() -> None:
    bgr = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    padded = np.zeros((2, 12), np.uint8)  # 9 bytes of pixels, 3 of row padding
    padded[:, :9] = bgr.reshape(2, 9)
    msg = _Msg(height=2, width=3, step=12, encoding="bgr8", is_bigendian=0, data=padded.ravel())
    np.testing.assert_array_equal(raw_color(msg), bgr[..., ::-1])
    mm = np.array([[1, 2], [300, 65535]], np.uint16)
    msg = _Msg(
        height=2,
        width=2,
        step=4,
        encoding="16UC1",
        is_bigendian=1,
        data=np.frombuffer(mm.astype(">u2").tobytes(), np.uint8),
    )
    out = raw_depth(msg)
    assert out.dtype == np.uint16 and out.dtype.isnative
    np.testing.assert_array_equal(out, mm)


def test_compressed_depth_formats() -> None:
    import io

    q = np.array([[0, 1000], [2000, 40000]], np.uint16)
    buf = io.BytesIO()
    Image.fromarray(q).save(buf, format="PNG")
    a, b = 20.0, -0.5
    data = np.frombuffer(struct.pack("<iff", 0, a, b) + buf.getvalue(), np.uint8)
    msg = _Msg(format="32FC1; compressedDepth png", data=data)
    kind = compressed_kind(msg.format, data)
    assert (kind.role, kind.kind, kind.depth) == ("depth", "compressedDepth", "32FC1")
    depth = depth_image("sensor_msgs/msg/CompressedImage", msg)
    assert isinstance(depth, np.ndarray) and depth[0, 0] == 0
    np.testing.assert_allclose(depth[1], a / (q[1].astype(np.float32) - b), rtol=1e-6)
    # A plain PNG CompressedImage: a 16-bit grey one is depth, an RGB one colour.
    assert compressed_kind("png", np.frombuffer(buf.getvalue(), np.uint8)).role == "depth"
    assert compressed_kind("mono16; png compressed mono16", data).role is None
    assert compressed_kind("16UC1; compressedDepth rvl", data).role is None
    assert compressed_kind("rgb8; jpeg compressed bgr8", b"").role == "color"


def test_pose_interpolation_and_tolerance() -> None:
    t = np.array([0, 100_000_000], np.int64)  # two samples 0.1 s apart
    turn = np.array([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])  # 90 degrees about z
    track = Track(
        "w", "c", t, np.array([[0.0, 0, 0], [1.0, 0, 0]]), np.array([[0.0, 0, 0, 1], turn])
    )
    at = np.array([50_000_000, 10_000_000, 120_000_000, 200_000_000], np.int64)
    m = track_poses(track, at, gap=0.2, tolerance=0.02)
    np.testing.assert_allclose(m[0, :3, 3], [0.5, 0, 0])
    angle = np.degrees(np.arctan2(m[0, 1, 0], m[0, 0, 0]))
    assert angle == pytest.approx(45.0)
    np.testing.assert_allclose(m[2, :3, 3], [1.0, 0, 0])  # 20 ms past the end: nearest
    assert np.isnan(m[3]).all()  # 100 ms past: none
    m = track_poses(track, at, gap=0.05, tolerance=0.02)  # samples too far apart
    assert np.isnan(m[0]).all()
    np.testing.assert_allclose(m[1, :3, 3], [0, 0, 0])  # 10 ms from the first sample
