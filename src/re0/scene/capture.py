"""What the phone-capture and prepared-dataset layouts share (nerfstudio, Record3D, the
3D Scanner App, Replica): JSON files read with one-line errors, frame numbers taken from
file names, ARKit / OpenGL poses in the package convention, and the confidence filter
for ARKit depth."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from re0.scene.manifest import manifest_pose
from re0.scene.types import SceneError

#: ARKit depth confidence kept (``ARConfidenceLevel``: 0 low, 1 medium, 2 high): high only,
#: as viser's Record3D loader does. Every surface is seen by many frames, so dropping
#: medium confidence costs little coverage, while a wrong depth (medium is what ARKit
#: gives at depth edges and on far or dark surfaces) lifts a mask's label onto the wrong
#: points and fuses floating points into a mesh-free cloud.
MIN_CONFIDENCE = 2

_LAST_NUMBER = re.compile(r"(\d+)(?!.*\d)")


def read_json(path: Path) -> Any:
    """A JSON file's contents; a missing, unreadable or invalid file is one line naming it."""
    try:
        text = path.read_text()
    except FileNotFoundError as err:
        raise SceneError(f"{path}: missing") from err
    except (OSError, UnicodeDecodeError) as err:
        raise SceneError(f"{path}: unreadable ({err})") from err
    return parse_json(text, path)


def parse_json(text: str | bytes, path: Path | str) -> Any:
    """``json.loads`` with the error as one line naming ``path`` and the line."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise SceneError(f"{path}: invalid JSON at line {err.lineno} ({err.msg})") from err
    except UnicodeDecodeError as err:
        raise SceneError(f"{path}: not a UTF-8 JSON file") from err


def frame_number(name: str) -> int | None:
    """The frame number in a file name: its last run of digits (``frame_00012.jpg`` is 12,
    ``rgbd/7.jpg`` is 7), None when it has none."""
    m = _LAST_NUMBER.search(Path(name).stem)
    return int(m.group(1)) if m else None


def numbers(values: Any, count: int, what: str, path: Path | str) -> np.ndarray:
    """``count`` finite-or-not numbers as float64 (non-finite values are left for the pose
    check to reject); anything else is one line naming ``what``."""
    try:
        arr = np.asarray(values, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as err:
        raise SceneError(f"{path}: {what} must be {count} numbers") from err
    if arr.size != count:
        raise SceneError(f"{path}: {what} must be {count} numbers, found {arr.size}")
    return arr


def opengl_pose(c2w: np.ndarray) -> np.ndarray:
    """A camera-to-world pose in OpenGL / ARKit camera axes (x right, y up, looking down
    -z) in the package convention (OpenCV axes). A singular or non-finite matrix is
    returned as it is, for the pose check to skip the frame with its reason."""
    if not np.isfinite(c2w).all():
        return c2w
    return manifest_pose(c2w, "camera_to_world", "opengl")


def pinhole(fx: float, fy: float, cx: float, cy: float, where: str, path: Path) -> None:
    """Check a camera's numbers (positive focal lengths, finite principal point)."""
    if not (fx > 0 and fy > 0 and np.isfinite([fx, fy, cx, cy]).all()):
        raise SceneError(f"{path}: {where}focal lengths must be positive and finite")


def confident(depth: np.ndarray, conf: np.ndarray, label: str) -> np.ndarray:
    """``depth`` with the pixels whose ARKit confidence is below :data:`MIN_CONFIDENCE`
    set to 0 (no depth)."""
    if conf.shape != depth.shape:
        raise SceneError(
            f"{label}: confidence is {conf.shape[1]}x{conf.shape[0]}, depth "
            f"{depth.shape[1]}x{depth.shape[0]}"
        )
    out = np.array(depth, copy=True)
    out[conf < MIN_CONFIDENCE] = 0
    return out
