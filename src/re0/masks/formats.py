"""Mask files made elsewhere, as ``precomputed:DIR`` reads them, and COCO RLE writing.

One file per frame, named by the frame number ``N``:

- ``N.png``: a label image (8- or 16-bit greyscale, 0 = background), as ``re0 masks``
  writes and CropFormer-style tools export;
- ``N.json``: COCO run-length encoded masks as SAM writes them: a list of masks (the
  automatic mask generator's ``amg.py --convert-to-rle``), or a dict with an
  ``annotations`` list (SA-1B's per-image files). Each mask has ``segmentation``
  ``{"size": [h, w], "counts": ...}`` (compressed string or uncompressed list counts),
  and optionally ``predicted_iou``, ``stability_score``, ``area``, ``id``;
- ``N.npy`` / ``N.npz``: a stack of boolean masks ``(K, H, W)`` (an ``.npz`` holds one
  array).

Stacks of masks (JSON, npy, npz) may overlap. They are painted into one label image as
the ``sam`` provider paints its own (:func:`re0.masks.sam_rules.paint_labels`): largest
first, so a small object on a large surface (a box on a desk) is painted last and stays
visible; equal areas keep the file's order. Mask ``k`` of the file (1-based) gets label
``k``, except in a JSON file whose every mask has a distinct integer ``id`` in 1..65535
(as ``re0 masks --as rle`` writes them), whose ids are the labels; a mask hidden
entirely under smaller ones leaves no label. The scores SAM stores are not used: the
painting order is by area alone, as ``sam``'s is.
"""

from __future__ import annotations

import json
import os
import tempfile
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from re0.arrays import NPY_ERRORS
from re0.masks.cache import read_label_png
from re0.scene.types import SceneError

#: The kinds of mask file, by suffix, in the order they are named in messages.
MASK_SUFFIXES = (".png", ".json", ".npy", ".npz")

#: Largest label a label PNG holds (so a JSON ``id`` above it is not used as a label).
_MAX_ID = 65535


def mask_files(folder: Path) -> dict[int, Path]:
    """The mask file of each frame number in ``folder`` (``N.png``, ``N.json``, ``N.npy``
    or ``N.npz``).

    Raises
    ------
    SceneError
        When one frame has files of several kinds (naming them): which one is meant is
        a guess re0 does not make.
    """
    found: dict[int, Path] = {}
    for path in sorted(folder.iterdir()):
        if path.suffix.lower() not in MASK_SUFFIXES or not path.stem.isdigit():
            continue
        n = int(path.stem)
        if n in found:
            raise SceneError(
                f"{folder}: frame {n} has masks in both {found[n].name} and {path.name} "
                "(keep one kind per frame)"
            )
        found[n] = path
    return found


def paint_masks(masks: np.ndarray, ids: np.ndarray | None = None) -> np.ndarray:
    """Paint a ``(K, H, W)`` boolean stack into an ``(H, W)`` int32 label image in the
    order the ``sam`` provider uses: largest area first (stable), so smaller masks stay
    on top. Mask ``k`` gets ``ids[k]`` (default ``k + 1``); 0 = background."""
    k, h, w = masks.shape
    labels = np.zeros((h, w), dtype=np.int32)
    if k == 0:
        return labels
    values = np.arange(1, k + 1, dtype=np.int32) if ids is None else np.asarray(ids, np.int32)
    # The same sort as re0.masks.sam_rules.paint_labels (kept in step by a test), which
    # renumbers ids in painting order; here a mask keeps its file's number instead, so
    # a folder written by re0 masks --as rle reads back to the very label images.
    order = np.argsort(-masks.reshape(k, -1).sum(axis=1), kind="stable")
    for i in order:  # a loop over masks, each a vectorised assignment
        labels[masks[i]] = values[i]
    return labels


def _stack_shape_error(path: Path, shape: tuple[int, ...]) -> SceneError:
    return SceneError(
        f"{path}: expected a (K, H, W) stack of boolean masks, got an array of shape {shape}"
    )


def read_stack(path: Path) -> np.ndarray:
    """The ``(K, H, W)`` boolean masks of an ``.npy`` file or a one-array ``.npz``."""
    try:
        data = np.load(path, allow_pickle=False)
        if isinstance(data, np.ndarray):  # .npy
            arr = data
        else:
            with data:  # an NpzFile keeps the file open until closed
                if len(data.files) != 1:
                    raise SceneError(
                        f"{path}: expected one array of masks, found {len(data.files)} "
                        f"({', '.join(data.files) or 'none'})"
                    )
                arr = data[data.files[0]]
    except SceneError:
        raise
    except NPY_ERRORS as err:
        raise SceneError(f"{path}: not a readable NumPy file ({err})") from err
    return _as_masks(path, arr)


def _as_masks(path: Path, arr: np.ndarray) -> np.ndarray:
    if arr.ndim != 3:
        raise _stack_shape_error(path, arr.shape)
    if arr.dtype == bool:
        return arr
    # 0/1 integers or floats (masks saved as uint8) are masks too; anything else is not.
    if arr.dtype.kind in "iuf" and np.isin(arr, (0, 1)).all():
        return arr.astype(bool)
    raise SceneError(f"{path}: masks must be boolean (or 0/1), got {arr.dtype} values")


def _rle_list(path: Path, data: Any) -> list[dict[str, Any]]:
    """The mask entries of a SAM JSON file: a list, or SA-1B's ``{"annotations": [...]}``."""
    if isinstance(data, dict) and isinstance(data.get("annotations"), list):
        data = data["annotations"]
    if not isinstance(data, list) or not all(isinstance(e, dict) for e in data):
        raise SceneError(
            f"{path}: expected a list of masks (or a dict with an 'annotations' list), each "
            "with a 'segmentation' {size, counts}"
        )
    return data


def read_rle_json(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """The masks of a COCO RLE JSON file, ``(K, H, W)`` bool, and their label ids (the
    entries' ``id`` fields where every entry has a distinct one in 1..65535, else None:
    numbered by position)."""
    from pycocotools import mask as mask_utils

    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError, UnicodeDecodeError) as err:
        raise SceneError(f"{path}: not valid JSON ({err})") from err
    entries = _rle_list(path, data)
    rles = []
    for i, entry in enumerate(entries):
        seg = entry.get("segmentation")
        size = seg.get("size") if isinstance(seg, dict) else None
        counts = seg.get("counts") if isinstance(seg, dict) else None
        if (
            not isinstance(size, list)
            or len(size) != 2
            or not all(isinstance(v, int) and v > 0 for v in size)
            or not isinstance(counts, str | list)
        ):
            raise SceneError(f"{path}: mask {i} has no RLE 'segmentation' {{size: [h, w], counts}}")
        h, w = size
        if isinstance(counts, list):
            # Uncompressed RLE (amg.py's uncompressed_rle mode): pycocotools compresses it.
            rles.append(mask_utils.frPyObjects({"size": [h, w], "counts": counts}, h, w))
        elif not counts.isascii():  # COCO's compressed counts are printable ASCII
            raise SceneError(f"{path}: mask {i}'s RLE counts are not ASCII")
        else:
            rles.append({"size": [h, w], "counts": counts.encode("ascii")})
    sizes = {tuple(r["size"]) for r in rles}
    if len(sizes) > 1:
        raise SceneError(f"{path}: masks of several sizes ({', '.join(map(str, sorted(sizes)))})")
    if not rles:
        return np.zeros((0, 0, 0), dtype=bool), None
    try:
        with warnings.catch_warnings():
            # pycocotools 2.0 builds its array with NumPy 1's copy=False: a NumPy 2
            # DeprecationWarning about its code, nothing the user can act on.
            warnings.simplefilter("ignore", DeprecationWarning)
            decoded = mask_utils.decode(rles)  # (H, W, K) uint8, Fortran order
    except Exception as err:  # pycocotools raises bare exceptions on bad counts
        raise SceneError(f"{path}: undecodable RLE counts ({err})") from err
    masks = np.ascontiguousarray(np.moveaxis(decoded, 2, 0)).astype(bool)
    ids = [e.get("id") for e in entries]
    use_ids = all(isinstance(v, int) and 1 <= v <= _MAX_ID for v in ids) and len(set(ids)) == len(
        ids
    )
    return masks, (np.asarray(ids, np.int32) if use_ids else None)


def read_mask_file(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """The label image of one mask file of any kind, at its own size (``shape``, the
    frame's, only for a JSON file with no masks, whose size is unknown).

    Raises
    ------
    SceneError
        One line naming the file for unreadable or malformed content.
    """
    suffix = path.suffix.lower()
    if suffix == ".png":
        return read_label_png(path)
    if suffix == ".json":
        masks, ids = read_rle_json(path)
        if masks.shape[0] == 0:
            return np.zeros(shape, dtype=np.int32)
        return paint_masks(masks, ids)
    if suffix in (".npy", ".npz"):
        return paint_masks(read_stack(path))
    raise SceneError(f"{path}: not a mask file (expected one of {', '.join(MASK_SUFFIXES)})")


def is_transposed(size: tuple[int, int], frame: tuple[int, int]) -> bool:
    """Whether a mask of ``size`` has the frame's shape with height and width swapped, at
    any scale (within 2 % of aspect ratio): such a mask would be resized into a wrong
    image without complaint, and is almost always a mistake (an array indexed x, y)."""
    (mh, mw), (h, w) = size, frame
    if h == w or mh == 0 or mw == 0:
        return False
    aspect, want = mh / mw, h / w
    return abs(aspect * want - 1) < 0.02 and abs(aspect / want - 1) >= 0.02


def rle_entries(labels: np.ndarray) -> list[dict[str, Any]]:
    """COCO RLE entries of every label of an ``(H, W)`` label image, in increasing id:
    ``segmentation`` (compressed counts as a string), ``area`` and ``id`` (the label)."""
    from pycocotools import mask as mask_utils

    lab = np.asarray(labels)
    ids = np.unique(lab)
    ids = ids[ids > 0]
    if ids.size == 0:
        return []
    # One (H, W, K) Fortran-ordered stack, as pycocotools encodes: one call for all masks.
    stack = np.asfortranarray((lab[:, :, None] == ids[None, None, :]).astype(np.uint8))
    rles = mask_utils.encode(stack)
    areas = mask_utils.area(rles)
    return [
        {
            "segmentation": {"size": [int(v) for v in r["size"]], "counts": r["counts"].decode()},
            "area": int(a),
            "id": int(i),
        }
        for r, a, i in zip(rles, areas, ids, strict=True)
    ]


def write_rle_json(path: str | os.PathLike[str], labels: np.ndarray) -> None:
    """Write the masks of an ``(H, W)`` label image as a COCO RLE JSON list (the shape
    SAM's ``amg.py`` writes), atomically; ``precomputed:DIR`` reads it back to the same
    label image."""
    lab = np.asarray(labels)
    if lab.ndim != 2:
        raise SceneError(f"label image for {path} must be 2-D, got shape {lab.shape}")
    if lab.size and (int(lab.min()) < 0 or int(lab.max()) > _MAX_ID):
        raise SceneError(f"label ids for {path} must lie in 0..{_MAX_ID}")
    _write_text(Path(path), json.dumps(rle_entries(lab)))


def _write_text(dest: Path, text: str) -> None:
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=dest.suffix, dir=dest.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, dest)  # readers never see a partial file
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def list_mask_files(folder: Path) -> list[Path]:
    """Every mask file of ``folder`` (any kind), sorted; none when it is not a folder."""
    return (
        sorted(p for p in folder.iterdir() if p.suffix.lower() in MASK_SUFFIXES)
        if folder.is_dir()
        else []
    )


__all__: Sequence[str] = [
    "MASK_SUFFIXES",
    "is_transposed",
    "list_mask_files",
    "mask_files",
    "paint_masks",
    "read_mask_file",
    "read_rle_json",
    "read_stack",
    "rle_entries",
    "write_rle_json",
]
