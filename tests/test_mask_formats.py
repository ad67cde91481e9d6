"""``precomputed:DIR`` reads the mask files other tools write (label PNGs, SAM's COCO RLE
JSON, ``.npy`` / ``.npz`` stacks), and ``re0 masks --as rle`` writes RLE that reads back."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from pycocotools import mask as mask_utils

from re0.cli import main
from re0.masks.cache import read_label_png, write_label_png
from re0.masks.formats import paint_masks, read_mask_file, write_rle_json
from re0.masks.providers import PrecomputedProvider
from re0.masks.sam_rules import paint_labels
from re0.outputs import read_result
from re0.scene.synth import SynthConfig, write_scene
from re0.scene.types import Frame, Intrinsics, SceneError

BASE = ["--embedder", "none", "--quiet", "--views", "0"]


@pytest.fixture(scope="module")
def room(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg = SynthConfig(seed=3, frames=30, color_size=(120, 160), depth_size=(60, 80))
    return write_scene(tmp_path_factory.mktemp("maskfmt") / "room3", cfg)


def _stack(labels: np.ndarray) -> np.ndarray:
    """(K, H, W) masks of a label image's ids, in increasing id."""
    ids = np.unique(labels)
    ids = ids[ids > 0]
    return labels[None] == ids[:, None, None]


def _sam_json(masks: np.ndarray, *, compressed: bool = True) -> list[dict[str, object]]:
    """The masks as SAM's amg.py writes them (a list, no ids), with pycocotools."""
    out: list[dict[str, object]] = []
    for m in masks:
        rle = mask_utils.encode(np.asfortranarray(m.astype(np.uint8)))
        counts: object = rle["counts"].decode()
        if not compressed:  # amg.py's uncompressed_rle: run lengths, column-major
            flat = m.ravel(order="F").astype(np.int8)
            edges = np.flatnonzero(np.diff(np.r_[0, flat, 1 - flat[-1]]))
            # Runs alternate from 0s (an empty first run when the mask starts with a 1).
            counts = np.diff(np.r_[0, edges]).tolist()
        seg = {"size": list(m.shape), "counts": counts}
        out.append({"segmentation": seg, "area": int(m.sum()), "predicted_iou": 0.9,
                    "stability_score": 0.95})  # fmt: skip
    return out


def _frame(shape: tuple[int, int], index: int = 0) -> Frame:
    h, w = shape
    return Frame(
        index=index,
        color=np.zeros((h, w, 3), np.uint8),
        depth=np.ones((h, w), np.float32),
        pose=np.eye(4),
        intrinsics=Intrinsics(fx=w, fy=w, cx=w / 2, cy=h / 2, width=w, height=h),
    )


def _segment(room: Path, masks: Path, out: Path) -> bytes:
    assert main(["segment", str(room), "--out", str(out), "--masks", f"precomputed:{masks}",
                 *BASE]) == 0  # fmt: skip
    result = read_result(out)
    assert result.n_instances > 3
    return (out / "instances.npz").read_bytes()


def test_rle_and_stacks_give_the_instances_of_pngs(room: Path, tmp_path: Path) -> None:
    gt = room / "gt_masks"
    kinds = {k: tmp_path / k for k in ("rle", "rle_list", "sa1b", "npy", "npz")}
    for d in kinds.values():
        d.mkdir()
    for png in sorted(gt.glob("*.png")):
        labels = read_label_png(png)
        n = png.stem
        masks = _stack(labels)
        (kinds["rle"] / f"{n}.json").write_text(json.dumps(_sam_json(masks)))
        entries = _sam_json(masks, compressed=False)
        (kinds["rle_list"] / f"{n}.json").write_text(json.dumps(entries))
        sa1b = {"image": {"height": labels.shape[0], "width": labels.shape[1]},
                "annotations": _sam_json(masks)}  # fmt: skip
        (kinds["sa1b"] / f"{n}.json").write_text(json.dumps(sa1b))
        np.save(kinds["npy"] / f"{n}.npy", masks)
        np.savez_compressed(kinds["npz"] / f"{n}.npz", masks=masks.astype(np.uint8))
    # Every kind reads back to the PNG's label image, its masks numbered 1..K in the
    # file's order (here: increasing PNG id)...
    provider = {k: PrecomputedProvider(d) for k, d in kinds.items()}
    for n in (0, 7, 29):
        labels = read_label_png(gt / f"{n}.png")
        ids = np.unique(labels)
        want = np.searchsorted(ids[ids > 0], labels) + 1
        want[labels == 0] = 0
        frame = _frame(labels.shape, n)
        for k, p in provider.items():
            assert np.array_equal(p(frame), want), (k, n)
    # ... so segmenting gives the instances of the PNGs, byte for byte.
    ref = _segment(room, gt, tmp_path / "out_png")
    assert _segment(room, kinds["rle"], tmp_path / "out_rle") == ref
    assert _segment(room, kinds["npy"], tmp_path / "out_npy") == ref


def test_overlaps_are_painted_large_first_as_sam_paints(tmp_path: Path) -> None:
    masks = np.zeros((3, 4, 6), bool)
    masks[0, 1:3, 1:3] = True  # a box (4 px), first in the file
    masks[1] = True  # the desk under it (24 px)
    masks[2, :, 4:] = True  # a board over the desk's right side (8 px)
    want = np.array(
        [
            [2, 2, 2, 2, 3, 3],
            [2, 1, 1, 2, 3, 3],
            [2, 1, 1, 2, 3, 3],
            [2, 2, 2, 2, 3, 3],
        ]
    )
    assert np.array_equal(paint_masks(masks), want)  # labels: the file's order
    # sam's painter gives the same regions (it numbers them in painting order instead).
    sam = paint_labels(masks, 1)
    assert np.array_equal(np.unique(np.c_[want.ravel(), sam.ravel()], axis=0)[:, 0], [1, 2, 3])
    assert len(np.unique(np.c_[want.ravel(), sam.ravel()], axis=0)) == 3
    # Equal areas keep the file's order: the later one is painted over the earlier.
    twins = np.zeros((2, 2, 4), bool)
    twins[0, :, :2] = True
    twins[1, :, 1:3] = True
    np.save(tmp_path / "0.npy", twins)
    out = read_mask_file(tmp_path / "0.npy", (2, 4))
    assert out.tolist() == [[1, 2, 2, 0], [1, 2, 2, 0]]
    # The same masks in RLE JSON paint the same way.
    (tmp_path / "1.json").write_text(json.dumps(_sam_json(twins)))
    assert np.array_equal(read_mask_file(tmp_path / "1.json", (2, 4)), out)


def test_transposed_masks_are_an_error(tmp_path: Path) -> None:
    np.save(tmp_path / "0.npy", np.ones((1, 80, 60), bool))  # frame is 60x80
    write_label_png(tmp_path / "1.png", np.ones((160, 120), np.uint8))  # swapped, 2x
    write_label_png(tmp_path / "2.png", np.ones((120, 160), np.uint8))  # 2x: resized
    provider = PrecomputedProvider(tmp_path)
    for n in (0, 1):
        with pytest.raises(SceneError, match="height and width swapped") as err:
            provider(_frame((60, 80), n))
        assert "\n" not in str(err.value) and f"{n}." in str(err.value)
    assert provider(_frame((60, 80), 2)).shape == (60, 80)


def test_masks_at_the_colour_size_follow_the_colour_to_depth_map(tmp_path: Path) -> None:
    # Raw ScanNet-like cameras: a wider colour image whose centre is off the depth
    # camera's, so a plain resize would shift every mask by several pixels.
    proc = Intrinsics(fx=290.0, fy=290.0, cx=159.5, cy=119.5, width=320, height=240)
    col = Intrinsics(fx=1170.0, fy=1170.0, cx=660.0, cy=470.0, width=1296, height=968)
    frame = _frame((240, 320))
    frame.intrinsics, frame.color_intrinsics = proc, col
    # Labels at the colour size: 16-pixel blocks, each its own id.
    v, u = np.mgrid[0:968, 0:1296]
    labels = 1 + (v // 16) * 100 + u // 16
    write_label_png(tmp_path / "0.png", labels.astype(np.uint16))
    out = PrecomputedProvider(tmp_path)(frame)
    assert out.shape == (240, 320)
    # Every processing pixel's ray meets the colour image where its label was drawn.
    vp, up = np.mgrid[0:240, 0:320]
    uc = np.floor(col.fx / proc.fx * (up - proc.cx) + col.cx + 0.5).astype(int)
    vc = np.floor(col.fy / proc.fy * (vp - proc.cy) + col.cy + 0.5).astype(int)
    inside = (uc >= 0) & (uc < 1296) & (vc >= 0) & (vc < 968)
    expect = np.where(inside, labels[vc.clip(0, 967), uc.clip(0, 1295)], 0)
    assert np.mean(out == expect) > 0.97  # block borders may round either way
    resized = labels[(np.arange(240) * 968 // 240)[:, None], (np.arange(320) * 1296 // 320)]
    assert np.mean(resized == expect) < 0.5  # the test tells the two apart
    # The oracle's masks are drawn on depth pixels: a plain resize, never the colour map.
    frame.color_intrinsics = Intrinsics(fx=1.0, fy=1.0, cx=0, cy=0, width=640, height=480)
    write_label_png(
        tmp_path / "1.png", np.repeat(np.arange(480, dtype=np.uint16), 640).reshape(480, 640)
    )
    frame.index = 1
    precomputed = PrecomputedProvider(tmp_path)
    precomputed.depth_grid = True
    assert np.array_equal(precomputed(frame)[:, 0], np.arange(240) * 2 + 1)


def test_masks_of_another_size_are_an_error_naming_the_sizes(tmp_path: Path) -> None:
    frame = _frame((60, 80))
    frame.color_intrinsics = Intrinsics(fx=1, fy=1, cx=0, cy=0, width=200, height=100)
    write_label_png(tmp_path / "0.png", np.ones((70, 70), np.uint8))
    with pytest.raises(SceneError) as err:
        PrecomputedProvider(tmp_path)(frame)
    msg = str(err.value)
    assert "0.png: masks are 70x70" in msg and "100x200 (the colour image)" in msg
    assert "60x80 (the processing frame)" in msg and "\n" not in msg


def test_mixed_kinds_for_one_frame_are_an_error(tmp_path: Path) -> None:
    write_label_png(tmp_path / "3.png", np.ones((6, 8), np.uint8))
    np.save(tmp_path / "3.npy", np.ones((1, 6, 8), bool))
    write_label_png(tmp_path / "4.png", np.ones((6, 8), np.uint8))
    with pytest.raises(SceneError, match=r"frame 3 has masks in both 3\.npy and 3\.png"):
        PrecomputedProvider(tmp_path)


def test_bad_mask_files_are_one_line_errors(tmp_path: Path) -> None:
    bad = {
        "0.npy": lambda p: np.save(p, np.ones((6, 8), bool)),  # not a stack
        "1.npz": lambda p: np.savez(p, a=np.ones((1, 6, 8), bool), b=np.ones((1, 6, 8))),
        "2.json": lambda p: p.write_text('{"masks": []}'),
        "3.json": lambda p: p.write_text('[{"segmentation": [[0, 0, 1, 1]]}]'),  # polygon
        "4.npy": lambda p: np.save(p, np.full((1, 6, 8), 3, np.uint8)),
        "5.json": lambda p: p.write_text("[{"),
    }
    for name, make in bad.items():
        make(tmp_path / name)
        with pytest.raises(SceneError) as err:
            read_mask_file(tmp_path / name, (6, 8))
        assert str(err.value).startswith(str(tmp_path / name)) and "\n" not in str(err.value)
    # An empty list is a frame without masks.
    (tmp_path / "6.json").write_text("[]")
    assert not read_mask_file(tmp_path / "6.json", (6, 8)).any()


def test_rle_writer_reads_back_exactly(tmp_path: Path) -> None:
    labels = np.zeros((30, 40), np.int32)
    labels[2:10, 3:20] = 7
    labels[12:, :] = 300  # ids as they come: not contiguous, above 255
    labels[20:25, 30:35] = 2
    write_rle_json(tmp_path / "0.json", labels)
    assert np.array_equal(read_mask_file(tmp_path / "0.json", (30, 40)), labels)
    entries = json.loads((tmp_path / "0.json").read_text())
    assert [e["id"] for e in entries] == [2, 7, 300]
    assert [e["area"] for e in entries] == [25, 136, 18 * 40 - 25]


def test_masks_as_rle_round_trip(
    room: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    common = [str(room), "--masks", "oracle-noisy", "--quiet", "--no-cache"]
    assert main(["masks", *common, "--out", str(tmp_path / "png")]) == 0
    assert main(["masks", *common, "--out", str(tmp_path / "rle"), "--as", "rle"]) == 0
    pngs = sorted(p.name for p in (tmp_path / "png").iterdir())
    jsons = sorted(p.name for p in (tmp_path / "rle").iterdir())
    assert len(jsons) == len(pngs) == 30 and all(j.endswith(".json") for j in jsons)
    png, rle = PrecomputedProvider(tmp_path / "png"), PrecomputedProvider(tmp_path / "rle")
    for n in range(30):
        frame = _frame((60, 80), n)
        assert np.array_equal(rle(frame), png(frame)), n
    # The RLE folder is what the PNG one is to segment.
    ref = _segment(room, tmp_path / "png", tmp_path / "out_png")
    assert _segment(room, tmp_path / "rle", tmp_path / "out_rle") == ref
    # Writing PNGs where RLE files are would leave two kinds per frame: refused.
    assert main(["masks", *common, "--out", str(tmp_path / "rle")]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]  # after the scan's warnings
    assert "already holds masks of another kind (0.json and 29 more)" in err
