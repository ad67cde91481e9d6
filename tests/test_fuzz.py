"""Property-based tests: malformed inputs give a documented SceneError or a valid result,
never another exception."""

from __future__ import annotations

import io
import tempfile
import warnings
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from PIL import Image
from scenes import plane_scene

from re0.lift.projection import project
from re0.scene.config import ReadConfig, SourceConfig
from re0.scene.readers import open_scene
from re0.scene.types import Intrinsics, SceneError

floats = st.floats(allow_nan=True, allow_infinity=True, width=32)


@settings(max_examples=60, deadline=None)
@given(
    pts=arrays(np.float32, st.tuples(st.integers(0, 40), st.just(3)), elements=floats),
    depth=arrays(np.float32, (6, 8), elements=floats),
    angle=st.floats(-3.2, 3.2),
    t=st.tuples(*[st.floats(-5, 5)] * 3),
)
def test_projection_never_crashes_and_stays_in_bounds(pts, depth, angle, t) -> None:
    c, s = np.cos(angle), np.sin(angle)
    pose = np.eye(4)
    pose[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    pose[:3, 3] = t
    k = Intrinsics(5.0, 5.0, 3.5, 2.5, 8, 6)
    with np.errstate(all="ignore"):
        p = project(pts, pose, k, depth)
    assert p.index.dtype == np.int32 and (np.diff(p.index) > 0).all()
    assert ((p.pixel[:, 0] >= 0) & (p.pixel[:, 0] < 6)).all()
    assert ((p.pixel[:, 1] >= 0) & (p.pixel[:, 1] < 8)).all()
    assert (depth[p.pixel[:, 0], p.pixel[:, 1]] > 0).all()


_SCENE_DIR = Path(tempfile.mkdtemp(prefix="re0-fuzz-")) / "s"
plane_scene(_SCENE_DIR, frames=2)

pose_text = st.one_of(
    st.text(max_size=60),
    st.lists(floats, min_size=0, max_size=20).map(lambda v: " ".join(map(str, v))),
)


def _png(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format="PNG")
    return buf.getvalue()


depth_bytes = st.one_of(
    st.binary(max_size=64),
    arrays(np.uint16, st.tuples(st.integers(1, 30), st.integers(1, 40))).map(_png),
    arrays(np.uint8, (24, 32, 3)).map(_png),
    arrays(np.uint8, (24, 32)).map(_png),
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pose=pose_text, depth=depth_bytes, intr=pose_text)
def test_reader_gives_scene_or_scene_error(pose: str, depth: bytes, intr: str) -> None:
    root = _SCENE_DIR
    originals = {
        p: p.read_bytes()
        for p in (root / "pose/1.txt", root / "depth/1.png", root / "intrinsic/intrinsic_depth.txt")
    }
    try:
        (root / "pose/1.txt").write_text(pose)
        (root / "depth/1.png").write_bytes(depth)
        (root / "intrinsic/intrinsic_depth.txt").write_text(intr)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sc = open_scene(root, ReadConfig(frame_step=1, size=(12, 16)), SourceConfig())
                for f in sc.frames():
                    assert f.depth.shape == (12, 16) and np.isfinite(f.pose).all()
        except SceneError as err:
            assert str(root) in str(err)  # names the file or the folder
    finally:
        for p, data in originals.items():
            p.write_bytes(data)
