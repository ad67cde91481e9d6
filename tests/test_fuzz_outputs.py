"""Property-based tests of the readers of re0's own outputs and of the files they index:
an output folder, a submission, a PLY or a mask file damaged in any way is read as it
was written or refused with a one-line SceneError naming the file, never another
exception (``re0 query``, ``re0 view``, ``re0 eval`` and ``re0 batch`` read through them)."""

from __future__ import annotations

import io
import json
import shutil
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from re0.config import RunConfig
from re0.evaluation.scannet import read_gt, read_predictions
from re0.masks.formats import read_mask_file
from re0.outputs import read_result
from re0.run import segment_scene
from re0.scene.ply import read_mesh, write_ply
from re0.scene.synth import SynthConfig, write_scene
from re0.scene.types import SceneError

FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@pytest.fixture(scope="module")
def out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One real output folder of a small synthetic room (oracle masks, no semantics)."""
    root = tmp_path_factory.mktemp("fuzz_out")
    write_scene(
        root / "room", SynthConfig(seed=3, frames=24, color_size=(60, 80), depth_size=(60, 80))
    )
    config = RunConfig(masks="oracle", embedder="none")
    segment_scene(root / "room", root / "out", config, quiet=True)
    return root / "out"


def damage(data: bytes, how: str, at: float, junk: bytes) -> bytes:
    """``data`` truncated, with bytes overwritten, or with junk spliced in at ``at``."""
    i = int(at * len(data))
    if how == "truncate":
        return data[:i]
    if how == "overwrite":
        return data[:i] + junk + data[i + len(junk) :]
    return data[:i] + junk + data[i:]


damages = st.tuples(
    st.sampled_from(["truncate", "overwrite", "insert"]),
    st.floats(0, 1),
    st.binary(min_size=1, max_size=16),
)


def one_line_or_ok(read: Callable[[], Any], path: Path) -> None:
    try:
        read()
    except SceneError as err:
        assert "\n" not in str(err) and str(path) in str(err), str(err)


def _copy(out: Path) -> Path:
    tmp = Path(tempfile.mkdtemp())
    shutil.copytree(out, tmp / "out")
    return tmp / "out"


@FUZZ
@given(name=st.sampled_from(["instances.npz", "summary.json"]), hurt=damages)
def test_a_damaged_output_folder_reads_or_is_a_one_line_error(
    out: Path, name: str, hurt: tuple[str, float, bytes]
) -> None:
    folder = _copy(out)
    try:
        path = folder / name
        path.write_bytes(damage(path.read_bytes(), *hurt))
        one_line_or_ok(lambda: _use(read_result(folder)), path)
    finally:
        shutil.rmtree(folder.parent)


def _use(result: Any) -> None:
    """What the viewer and ``re0 query`` do with a result: index instances by point."""
    k = result.n_instances
    counts = np.bincount(result.point_instance, minlength=k + 1)
    assert counts.shape[0] == k + 1 and result.scores.shape == (k,)


arrays_ = st.sampled_from(
    [
        ("point_instance", np.array([[1, 2]], np.int32)),
        ("point_instance", np.array([0.5, 1.0], np.float32)),
        ("point_instance", np.array([-1, 0], np.int32)),
        ("scores", np.array([[0.1]], np.float32)),
        ("scores", np.array(["a"])),
        ("labels", np.array([1.5], np.float32)),
        ("features", np.zeros((1, 0, 2), np.float32)),
    ]
)


@FUZZ
@given(replace=arrays_)
def test_an_npz_with_arrays_of_the_wrong_kind_is_a_one_line_error(
    out: Path, replace: tuple[str, np.ndarray]
) -> None:
    folder = _copy(out)
    try:
        npz = folder / "instances.npz"
        with np.load(npz) as z:
            arrays = {k: z[k] for k in z.files}
        arrays[replace[0]] = replace[1]
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        npz.write_bytes(buf.getvalue())
        with pytest.raises(SceneError) as err:
            _use(read_result(folder))
        assert "\n" not in str(err.value) and str(npz) in str(err.value)
    finally:
        shutil.rmtree(folder.parent)


summary_edits = st.sampled_from(
    [
        ("schema", "1"),
        ("schema", 99),
        ("counts", []),
        ("counts", {"instances": "many"}),
        ("config", "x"),
        ("outputs", None),
        ("scene", 5),
        ("re0_version", 0.1),
    ]
)


@FUZZ
@given(edit=summary_edits)
def test_a_summary_with_fields_of_the_wrong_kind_is_a_one_line_error(
    out: Path, edit: tuple[str, Any]
) -> None:
    folder = _copy(out)
    try:
        path = folder / "summary.json"
        data = json.loads(path.read_text())
        data[edit[0]] = edit[1]
        path.write_text(json.dumps(data))
        with pytest.raises(SceneError) as err:
            read_result(folder)
        assert "\n" not in str(err.value) and str(path) in str(err.value)
    finally:
        shutil.rmtree(folder.parent)


@FUZZ
@given(hurt=damages, which=st.sampled_from(["txt", "mask"]))
def test_a_damaged_submission_reads_or_is_a_one_line_error(
    out: Path, hurt: tuple[str, float, bytes], which: str
) -> None:
    folder = _copy(out)
    try:
        txt = folder / "room.txt"
        n = read_result(folder).point_instance.shape[0]
        first = txt.read_text().split()[0]
        path = txt if which == "txt" else folder / first
        path.write_bytes(damage(path.read_bytes(), *hurt))
        try:
            preds = read_predictions(txt, n)
            assert all(m.shape == (n,) for m, _, _ in preds)
        except SceneError as err:
            assert "\n" not in str(err) and str(folder) in str(err), str(err)
    finally:
        shutil.rmtree(folder.parent)


@FUZZ
@given(hurt=damages)
def test_a_damaged_gt_file_reads_or_is_a_one_line_error(hurt: tuple[str, float, bytes]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scene.txt"
        path.write_bytes(damage(b"\n".join(b"%d" % v for v in [0, 3001, 3001, 5002]), *hurt))
        one_line_or_ok(lambda: read_gt(path), path)


def _ply_bytes(text: bool) -> bytes:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "c.ply"
        pts = np.random.default_rng(0).random((30, 3)).astype(np.float32)
        write_ply(path, pts, (pts * 255).astype(np.uint8), binary=not text)
        return path.read_bytes()


PLYS = {text: _ply_bytes(text) for text in (False, True)}


@FUZZ
@given(text=st.booleans(), hurt=damages)
def test_a_damaged_ply_reads_or_is_a_one_line_error(
    text: bool, hurt: tuple[str, float, bytes]
) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "c.ply"
        path.write_bytes(damage(PLYS[text], *hurt))

        def read() -> None:
            mesh = read_mesh(path)
            assert mesh.points.shape[1] == 3 and np.isfinite(mesh.points).all()
            assert mesh.points.shape[0] == mesh.colors.shape[0]

        one_line_or_ok(read, path)


def _mask_bytes(kind: str) -> bytes:
    labels = np.zeros((6, 8), np.uint8)
    labels[1:4, 2:6] = 3
    buf = io.BytesIO()
    if kind == "png":
        from PIL import Image

        Image.fromarray(labels).save(buf, format="PNG")
    elif kind == "npy":
        np.save(buf, labels[None] > 0)
    elif kind == "npz":
        np.savez(buf, m=labels[None] > 0)
    else:
        from re0.masks.formats import rle_entries

        buf.write(
            json.dumps([{"segmentation": e["segmentation"]} for e in rle_entries(labels)]).encode()
        )
    return buf.getvalue()


MASKS = {kind: _mask_bytes(kind) for kind in ("png", "npy", "npz", "json")}


@FUZZ
@given(kind=st.sampled_from(sorted(MASKS)), hurt=damages)
@example(kind="npz", hurt=("overwrite", 0.796875, b"\x01"))  # an unknown compression method
@example(kind="json", hurt=("overwrite", 0.875, b"\xc2\x80"))  # RLE counts not ASCII
def test_a_damaged_mask_file_reads_or_is_a_one_line_error(
    kind: str, hurt: tuple[str, float, bytes]
) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"0.{kind}"
        path.write_bytes(damage(MASKS[kind], *hurt))

        def read() -> None:
            labels = read_mask_file(path, (6, 8))
            assert labels.ndim == 2 and np.issubdtype(labels.dtype, np.integer)

        one_line_or_ok(read, path)


def test_the_fixture_output_is_what_segment_wrote(out: Path) -> None:
    # The fuzzing starts from a real, readable folder (else every case would be an error).
    result = read_result(out)
    assert result.n_instances >= 3
    # The submission lists every instance (and the unions of instance groups).
    preds = read_predictions(out / "room.txt", result.point_instance.shape[0])
    assert len(preds) >= result.n_instances
    assert zipfile.is_zipfile(out / "instances.npz")
