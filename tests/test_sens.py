"""ScanNet's raw ``.sens`` container: the bytes as ScanNet's SensReader lays them out,
a lazy read (an offset index, nothing decoded until a frame is used), the round trip
through ``re0 segment`` with oracle masks, and one-line errors for broken files."""

from __future__ import annotations

import io
import json
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scenes import fused_ap

from re0.cli import main
from re0.scene import sens
from re0.scene.config import ReadConfig, SourceConfig
from re0.scene.layouts import write_layout
from re0.scene.readers import detect_format, open_scene
from re0.scene.synth import SynthScene
from re0.scene.types import SceneError

FRAMES = 60  # of the shared synth fixture (conftest.py)
STEP = ["--frame-step", "5", "--min-frames", "0"]


@pytest.fixture(scope="module")
def scans(synth: SynthScene, tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("sens")
    write_layout(root / "scene0003_00", synth, "sens", cloud=False)
    write_layout(root / "scene0003_01", synth, "sens", cloud=True, invalid_poses=(5,))
    return root


def test_bytes_follow_scannet_sensreader(synth: SynthScene, scans: Path) -> None:
    """Parsed field by field in the order of ScanNet's SensorData.py, independently of
    the reader: version 4, both cameras, JPEG colour, zlib uint16 millimetre depth."""
    data = (scans / "scene0003_00" / "scene0003_00.sens").read_bytes()
    pos = 0

    def take(fmt: str) -> tuple:
        nonlocal pos
        vals = struct.unpack_from(fmt, data, pos)
        pos += struct.calcsize(fmt)
        return vals

    assert take("<I") == (4,)
    (strlen,) = take("<Q")
    pos += strlen
    k_color = np.array(take("<16f")).reshape(4, 4)
    take("<16f")
    k_depth = np.array(take("<16f")).reshape(4, 4)
    take("<16f")
    assert take("<ii") == (2, 1)  # jpeg, zlib_ushort
    (cw, ch, dw, dh) = take("<4I")
    assert (cw, ch, dw, dh) == (640, 480, 320, 240)
    assert take("<f") == (1000.0,)
    assert take("<Q") == (FRAMES,)
    assert k_color[0, 0] == pytest.approx(synth.color_intrinsics.fx, rel=1e-6)
    assert k_depth[1, 2] == pytest.approx(synth.depth_intrinsics.cy, rel=1e-6)
    for f in range(2):
        pose = np.array(take("<16f")).reshape(4, 4)
        np.testing.assert_allclose(pose, synth.poses[f], atol=1e-6)
        _, _, nc, nd = take("<4Q")
        color = np.asarray(Image.open(io.BytesIO(data[pos : pos + nc])))
        pos += nc
        depth = np.frombuffer(zlib.decompress(data[pos : pos + nd]), "<u2").reshape(dh, dw)
        pos += nd
        assert color.shape == (ch, cw, 3)
        np.testing.assert_array_equal(depth, np.rint(synth.depths[f] * 1000).astype(np.uint16))


def test_round_trip_mesh_free(synth: SynthScene, scans: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    argv = ["segment", str(scans / "scene0003_00"), "--out", str(out), "--masks", "oracle"]
    assert main([*argv, "--embedder", "none", "--quiet", *STEP]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["format"] == "sens" and summary["point_cloud"] == "fused from depth"
    res = fused_ap(synth, out, "scene0003_00")
    # The same frames as the ScanNet layout gives: AP 0.973, AP50 0.973 (re0 0.14.0).
    assert res["AP"] >= 0.97, res


def test_cloud_beside_and_invalid_pose(synth: SynthScene, scans: Path, tmp_path: Path) -> None:
    """The PLY beside the .sens is the cloud; ScanNet's -inf pose skips the frame with
    the one warning; the .sens path itself opens the same scan."""
    scan = scans / "scene0003_01"
    with pytest.warns(UserWarning, match=r"skipped 1 of 12 frames \(first: frame 5: non-finite"):
        scene = open_scene(scan, ReadConfig(frame_step=5, min_frames=0), SourceConfig())
    assert scene.format == "sens" and not scene.fused
    assert scene.cloud_path == scan / "scene0003_01.ply"
    assert scene.frame_ids == [f for f in range(0, FRAMES, 5) if f != 5]
    assert scene.name == "scene0003_01" and scene.root == scan
    with pytest.warns(UserWarning, match="skipped 1"):
        direct = open_scene(scan / "scene0003_01.sens", ReadConfig(frame_step=5, min_frames=0),
                            SourceConfig(), cloud=False)  # fmt: skip
    assert direct.frame_ids == scene.frame_ids and direct.root == scan
    frame = scene.load_frame(10)
    # Colour and depth keep their own cameras (640 x 480 and 320 x 240 here; float32
    # in the header).
    for got, want in ((frame.color_intrinsics, synth.color_intrinsics),
                      (frame.intrinsics, synth.depth_intrinsics)):  # fmt: skip
        assert (got.width, got.height) == (want.width, want.height)
        np.testing.assert_allclose(got.matrix(), want.matrix(), rtol=1e-6)
    np.testing.assert_allclose(frame.pose, synth.poses[10], atol=1e-6)
    assert np.abs(frame.depth - synth.depths[10]).max() < 1e-3


def test_frame_step_decodes_only_the_frames_used(
    scans: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    index = sens.read_sens_index(scans / "scene0003_00" / "scene0003_00.sens")
    color_at = {int(a): f for f, a in enumerate(index.color_at)}
    depth_at = {int(a): f for f, a in enumerate(index.depth_at)}
    reads: list[tuple[str, int]] = []
    inflates = []
    read_at, inflate = sens._read_at, sens._inflate

    def counted_read(path: Path, offset: int, size: int) -> bytes:
        reads.append(
            ("color", color_at[offset]) if offset in color_at else ("depth", depth_at[offset])
        )
        return read_at(path, offset, size)

    def counted_inflate(data: bytes) -> bytes:
        inflates.append(len(data))
        return inflate(data)

    monkeypatch.setattr(sens, "_read_at", counted_read)
    monkeypatch.setattr(sens, "_inflate", counted_inflate)
    scene = open_scene(scans / "scene0003_00", ReadConfig(frame_step=10, min_frames=0),
                       SourceConfig(), cloud=False)  # fmt: skip
    assert len(inflates) == 1  # opening decodes the first frame's depth only (its size)
    for _ in scene.frames():
        pass
    used = list(range(0, FRAMES, 10))
    assert scene.frame_ids == used
    assert len(inflates) == len(used)  # a tenth of the frames, each once
    assert {f for kind, f in reads if kind == "depth"} == set(used)
    assert {f for kind, f in reads if kind == "color"} == set(used)


def test_detection(scans: Path, tmp_path: Path) -> None:
    assert detect_format(scans / "scene0003_00") == "sens"
    assert detect_format(scans / "scene0003_00" / "scene0003_00.sens") == "sens"
    # An export beside the .sens (SensReader's color/, depth/...) reads as ScanNet, as before.
    both = tmp_path / "scene0009_00"
    (both / "color").mkdir(parents=True)
    (both / "scene0009_00.sens").write_bytes(b"")
    assert detect_format(both) == "scannet"
    two = tmp_path / "two"
    two.mkdir()
    for name in ("a.sens", "b.sens"):
        (two / name).write_bytes(b"")
    assert detect_format(two) == "sens"
    with pytest.raises(SceneError, match=r"several \.sens files \(a\.sens, b\.sens\)"):
        open_scene(two, ReadConfig(), SourceConfig())


def _corrupt(src: Path, dst: Path, edit) -> Path:  # type: ignore[no-untyped-def]
    data = bytearray(src.read_bytes())
    dst.mkdir()
    path = dst / f"{dst.name}.sens"
    path.write_bytes(bytes(edit(data)))
    return path


def _set(offset: int, fmt: str, value: int):  # type: ignore[no-untyped-def]
    def edit(data: bytearray) -> bytearray:
        struct.pack_into(fmt, data, offset, value)
        return data

    return edit


# Header offsets after the 13-byte sensor name "re0 synthetic": version 0, name length 4,
# then four matrices (256 bytes), colour compression at 12 + 13 + 256.
_COMP = 12 + len(b"re0 synthetic") + 256


@pytest.mark.parametrize(
    ("name", "edit", "message"),
    [
        ("version", _set(0, "<I", 3), r"\.sens version 3, expected 4"),
        ("colour", _set(_COMP, "<i", 7), "unknown colour compression type 7"),
        ("occi", _set(_COMP + 4, "<i", 2), r"depth compression type 2 \(occi_ushort\) is not"),
        ("depth", _set(_COMP + 4, "<i", 9), "depth compression type 9 is unknown"),
        ("truncated", lambda d: d[: len(d) - 5000], r"truncated \.sens file \(frame 59 of 60"),
        ("header", lambda d: d[:100], r"truncated \.sens file \(header"),
        ("empty", lambda d: d[:0], r"truncated \.sens file \(version"),
    ],
)
def test_broken_files_are_one_line_errors(
    scans: Path, tmp_path: Path, name: str, edit, message: str
) -> None:  # type: ignore[no-untyped-def]
    path = _corrupt(scans / "scene0003_00" / "scene0003_00.sens", tmp_path / name, edit)
    with pytest.raises(SceneError, match=message) as err:
        sens.read_sens_index(path)
    text = str(err.value)
    assert text.startswith(str(path)) and "\n" not in text


def test_broken_file_through_the_cli(scans: Path, tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    path = _corrupt(scans / "scene0003_00" / "scene0003_00.sens", tmp_path / "cut",
                    lambda d: d[: len(d) // 2])  # fmt: skip
    out = tmp_path / "out"
    assert main(["segment", str(path), "--out", str(out), "--masks", "oracle", "--quiet"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and "truncated .sens file" in err[0]
    assert not out.exists() or not (out / "summary.json").exists()
