"""nerfstudio's ``transforms.json`` (what ``ns-process-data`` writes for Polycam,
Record3D, COLMAP... captures; ``docs/formats.md``).

::

    SCENE/transforms.json     {"fl_x", "fl_y", "cx", "cy", "w", "h", "camera_model",
                               "k1".."k4", "p1", "p2", "applied_transform",
                               "ply_file_path", "frames": [{"file_path",
                               "depth_file_path", "transform_matrix", per-frame
                               camera keys...}]}
    SCENE/images/frame_00001.jpg, depths/frame_00001.png (uint16 millimetres)

Conventions, as nerfstudio's own dataparser (``nerfstudio_dataparser.py``) reads them:

- ``transform_matrix`` is camera-to-world in OpenGL camera axes (x right, y up, z back).
- The camera keys sit at the top level or in each frame (a frame's win). ``cx``, ``cy``
  count pixel centres at +0.5 (nerfstudio casts the ray of pixel ``u`` through
  ``u + 0.5``), so they are shifted by half a pixel into re0's (OpenCV) convention.
- Depth is scaled to metres by nerfstudio's ``depth_unit_scale_factor`` (default 1e-3:
  millimetres); a top-level ``depth_unit_scale_factor`` key is honoured, and
  ``--depth-scale`` overrides both. Depth shares the colour camera's field of view
  (nerfstudio resizes it to the image).
- ``applied_transform`` maps the original capture's coordinates to the saved ones; the
  saved poses and the ``ply_file_path`` cloud are both in the saved coordinates
  (nerfstudio loads that cloud with the dataparser's own transform only), so nothing is
  applied. An ``applied_scale`` other than 1 would leave the poses out of scale with the
  metric depth: refused.
- Lens distortion is refused, never ignored: re0's cameras are pinholes.

Frames are numbered by the number in their image's file name (``frame_00012.jpg`` is 12;
the list index where names carry no number or repeat one).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from re0.scene.capture import frame_number, numbers, opengl_pose, pinhole, read_json
from re0.scene.config import ReadConfig, SourceConfig
from re0.scene.listing import FrameEntry, FrameListing, shared_fov
from re0.scene.manifest import MANIFEST_NAMES
from re0.scene.types import Intrinsics, SceneError

#: nerfstudio's default ``depth_unit_scale_factor``: depth PNGs hold millimetres.
NERFSTUDIO_DEPTH_UNIT = 1e-3

#: Camera models that are a pinhole once their distortion coefficients are all zero.
PINHOLE_MODELS = ("PINHOLE", "SIMPLE_PINHOLE", "OPENCV", "SIMPLE_RADIAL", "RADIAL", "FULL_OPENCV")

#: nerfstudio's distortion keys.
DISTORTION_KEYS = ("k1", "k2", "k3", "k4", "k5", "k6", "p1", "p2")

_CAMERA_KEYS = ("fl_x", "fl_y", "cx", "cy", "w", "h")


def transforms_file(root: Path) -> Path | None:
    """The ``transforms.json`` a path names: a ``transforms*.json`` file itself, or the
    ``transforms.json`` of a folder that holds no re0 manifest (which is explicit and so
    read first)."""
    if root.is_file():
        ok = root.suffix.lower() == ".json" and root.name.startswith("transforms")
        return root if ok else None
    if (root / "transforms.json").is_file() and not any(
        (root / n).is_file() for n in MANIFEST_NAMES
    ):
        return root / "transforms.json"
    return None


def _camera(doc: dict[str, Any], fr: dict[str, Any], where: str, path: Path) -> Intrinsics:
    """A frame's pinhole camera (its own keys over the top-level ones), in re0's pixel
    convention; a missing key, a lens model re0 cannot read or non-zero distortion is an
    error."""

    def get(key: str) -> Any:
        return fr.get(key, doc.get(key))

    model = str(get("camera_model") or "PINHOLE")
    if model not in PINHOLE_MODELS:
        raise SceneError(
            f"{path}: {where}camera_model {model!r} is not a pinhole camera "
            f"(re0 reads {', '.join(PINHOLE_MODELS)} without distortion)"
        )
    dist = {k: get(k) for k in DISTORTION_KEYS if get(k) not in (None, 0, 0.0)}
    if dist:
        coeffs = ", ".join(f"{k}={v}" for k, v in dist.items())
        raise SceneError(
            f"{path}: {where}non-zero lens distortion ({coeffs}): re0 reads undistorted "
            "pinhole images only; undistort the frames first (e.g. ns-process-data's "
            "undistorted output)"
        )
    vals = {k: get(k) for k in _CAMERA_KEYS}
    if vals["fl_y"] is None:
        vals["fl_y"] = vals["fl_x"]  # one focal length given: square pixels
    missing = [k for k, v in vals.items() if v is None]
    if missing:
        raise SceneError(
            f"{path}: {where}missing intrinsics {', '.join(missing)} (in the frame or at "
            "the top level)"
        )
    try:
        fx, fy, cx, cy = (float(vals[k]) for k in _CAMERA_KEYS[:4])
        w, h = int(vals["w"]), int(vals["h"])
    except (TypeError, ValueError) as err:
        raise SceneError(f"{path}: {where}fl_x, fl_y, cx, cy, w, h must be numbers") from err
    pinhole(fx, fy, cx, cy, where, path)
    if w <= 0 or h <= 0:
        raise SceneError(f"{path}: {where}w and h must be positive")
    return Intrinsics(fx, fy, cx - 0.5, cy - 0.5, w, h)


def _pose(fr: dict[str, Any], where: str, path: Path) -> np.ndarray:
    if "transform_matrix" not in fr:
        raise SceneError(f"{path}: {where}missing 'transform_matrix'")
    m = numbers(fr["transform_matrix"], 16, f"{where}'transform_matrix'", path)
    return opengl_pose(m.reshape(4, 4))


def _fids(frames: list[dict[str, Any]]) -> list[int]:
    """Frame numbers from the image names; list indices when a name has none or two
    frames share one (so that ids stay unique)."""
    nums = [frame_number(str(fr.get("file_path", ""))) for fr in frames]
    if None in nums or len(set(nums)) != len(nums):
        return list(range(len(frames)))
    return [int(n) for n in nums if n is not None]


def _depth_scale(doc: dict[str, Any], path: Path) -> float:
    unit = doc.get("depth_unit_scale_factor", NERFSTUDIO_DEPTH_UNIT)
    if not isinstance(unit, int | float) or not unit > 0:
        raise SceneError(f"{path}: 'depth_unit_scale_factor' must be a positive number")
    return 1.0 / float(unit)


class NerfstudioLayout:
    """nerfstudio transforms.json (Polycam, Record3D via ns-process-data)."""

    def detect(self, root: Path) -> bool:
        return transforms_file(root) is not None

    def list_frames(self, root: Path, read: ReadConfig, source: SourceConfig) -> FrameListing:
        path = transforms_file(root)
        if path is None:
            raise SceneError(f"{root}: no transforms.json")
        base = path.parent
        doc = read_json(path)
        if not isinstance(doc, dict):
            raise SceneError(f"{path}: must be a JSON object")
        frames = doc.get("frames")
        if not isinstance(frames, list) or not frames:
            raise SceneError(f"{path}: 'frames' must be a non-empty list")
        if not all(isinstance(fr, dict) for fr in frames):
            raise SceneError(f"{path}: every entry of 'frames' must be an object")
        scale = doc.get("applied_scale", 1.0)
        if not isinstance(scale, int | float) or abs(float(scale) - 1.0) > 1e-9:
            raise SceneError(
                f"{path}: applied_scale {scale!r}: the poses are scaled against the metric "
                "depth; re0 needs the unscaled poses"
            )
        if not any("depth_file_path" in fr for fr in frames):
            raise SceneError(
                f"{path}: no frame has a 'depth_file_path' (re0 needs depth; ns-process-data "
                "writes it for Polycam and Record3D captures)"
            )
        cams: list[Intrinsics] = []
        entries = []
        for i, (fid, fr) in enumerate(zip(_fids(frames), frames, strict=True)):
            where = f"frames[{i}]: "
            if "file_path" not in fr:
                raise SceneError(f"{path}: {where}missing 'file_path'")
            cams.append(_camera(doc, fr, where, path))
            problem = None if "depth_file_path" in fr else "no depth_file_path"
            depth = base / str(fr.get("depth_file_path", ""))
            entries.append(
                FrameEntry(fid, base / str(fr["file_path"]), depth, _pose(fr, where, path),
                           problem=problem)
            )  # fmt: skip
        shared = cams[0]
        if any(k != shared for k in cams):
            entries = [
                FrameEntry(e.fid, e.color, e.depth, e.pose, shared_fov(k), problem=e.problem)
                for e, k in zip(entries, cams, strict=True)
            ]
        entries.sort(key=lambda e: e.fid)
        cloud = None
        if doc.get("ply_file_path") is not None:
            cloud = base / str(doc["ply_file_path"])
            if not cloud.is_file():
                raise SceneError(f"{path}: 'ply_file_path' {cloud} not found")
        return FrameListing(
            root=base,
            name=base.name,
            entries=entries,
            cameras=shared_fov(shared),
            depth_scale=_depth_scale(doc, path),
            cloud=cloud,
            find_cloud=False,
        )
