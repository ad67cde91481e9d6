"""Image-level reading: decode colour and depth files and bring them to the processing
resolution in the *depth* camera's geometry.

Depth is resized nearest-neighbour (blending depths across an edge invents surfaces);
colour is resampled through the affine map between the two pinhole models, which is
exact for co-located, undistorted cameras such as ScanNet's registered exports. Every
layout reader shares this code, so colour and depth may differ in size in any layout.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from re0.arrays import NPY_ERRORS
from re0.scene.types import FrameBlob, ImageSource, Intrinsics, SceneError


def open_image(src: ImageSource) -> Image.Image:
    """A PIL image of a file, or of a :class:`FrameBlob`'s bytes or array (lazy decode,
    as ``Image.open``; use it in a ``with``)."""
    if isinstance(src, FrameBlob):
        data = src.read()
        if isinstance(data, np.ndarray):
            return Image.fromarray(data)
        return Image.open(io.BytesIO(data))
    return Image.open(src)


def _blob_array(src: ImageSource) -> np.ndarray | None:
    """The decoded array a blob holds (None for a file or encoded bytes)."""
    if isinstance(src, FrameBlob):
        data = src.read()
        return data if isinstance(data, np.ndarray) else None
    return None


def image_size(path: ImageSource) -> tuple[int, int]:
    """(width, height) from the image header, without decoding pixels."""
    arr = _blob_array(path)
    if arr is not None:
        return int(arr.shape[1]), int(arr.shape[0])
    try:
        with open_image(path) as im:
            return im.size
    except (OSError, UnidentifiedImageError) as err:
        raise SceneError(f"{path}: not a readable image") from err


def color_to_depth_affine(color: Intrinsics, proc: Intrinsics) -> tuple[float, ...]:
    """PIL affine coefficients mapping a processing pixel to the colour image pixel.

    Both cameras share the optical centre, so a ray through processing pixel (u, v)
    hits colour pixel ``u_c = fx_c / fx_p * (u - cx_p) + cx_c`` (same for v). PIL
    samples at pixel centres offset by 0.5, hence the half-pixel terms.
    """
    ax = color.fx / proc.fx
    ay = color.fy / proc.fy
    bx = color.cx + 0.5 - ax * (proc.cx + 0.5)
    by = color.cy + 0.5 - ay * (proc.cy + 0.5)
    return (ax, 0.0, bx, 0.0, ay, by)


def load_color(path: ImageSource, color_k: Intrinsics, proc_k: Intrinsics) -> np.ndarray:
    """Decode a colour image and resample it into the processing camera, (H, W, 3) uint8."""
    try:
        with open_image(path) as im:
            if im.size != (color_k.width, color_k.height):
                raise SceneError(
                    f"{path}: size {im.size[0]}x{im.size[1]} differs from the scene's colour "
                    f"size {color_k.width}x{color_k.height}"
                )
            coeffs = color_to_depth_affine(color_k, proc_k)
            # JPEG draft decoding at a reduced DCT scale is several times faster and
            # loses nothing once we downsample anyway.
            scale = min(color_k.width / proc_k.width, color_k.height / proc_k.height)
            if scale >= 2 and im.format == "JPEG":
                want = (
                    max(1, int(color_k.width / scale * 1.01)),
                    max(1, int(color_k.height / scale * 1.01)),
                )
                im.draft("RGB", want)
                fx = im.size[0] / color_k.width
                fy = im.size[1] / color_k.height
                coeffs = (
                    coeffs[0] * fx,
                    0.0,
                    coeffs[2] * fx,
                    0.0,
                    coeffs[4] * fy,
                    coeffs[5] * fy,
                )
            rgb = im.convert("RGB")
            out = rgb.transform(
                (proc_k.width, proc_k.height),
                Image.Transform.AFFINE,
                coeffs,
                resample=Image.Resampling.BILINEAR,
            )
            return np.asarray(out, dtype=np.uint8)
    except SceneError:
        raise
    except (OSError, UnidentifiedImageError, SyntaxError, ValueError) as err:
        raise SceneError(f"{path}: corrupt or unreadable colour image ({err})") from err


def read_rgb(path: ImageSource) -> np.ndarray:
    """Decode a colour image at its own size, (h, w, 3) uint8."""
    try:
        with open_image(path) as im:
            return np.asarray(im.convert("RGB"), dtype=np.uint8)
    except (OSError, UnidentifiedImageError, SyntaxError, ValueError) as err:
        raise SceneError(f"{path}: corrupt or unreadable colour image ({err})") from err


def warp_labels(labels: np.ndarray, color_k: Intrinsics, proc_k: Intrinsics) -> np.ndarray:
    """A label image in the colour camera's pixels brought into the processing camera by
    the same map :func:`load_color` resamples the colour with, nearest-neighbour (ids are
    never blended); processing pixels that fall outside the colour image are 0."""
    src = Image.fromarray(np.ascontiguousarray(labels, dtype=np.int32), mode="I")
    out = src.transform(
        (proc_k.width, proc_k.height),
        Image.Transform.AFFINE,
        color_to_depth_affine(color_k, proc_k),
        resample=Image.Resampling.NEAREST,
        fillcolor=0,
    )
    return np.asarray(out, dtype=np.int32)


def resize_nearest(arr: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize on pixel centres of a (h, w) array to ``size`` = (H, W).

    Used for depth: blending depths across an edge would invent surfaces.
    """
    h, w = size
    if arr.shape[:2] == (h, w):
        return arr
    rows = ((np.arange(h) + 0.5) * arr.shape[0] / h).astype(np.int64)
    cols = ((np.arange(w) + 0.5) * arr.shape[1] / w).astype(np.int64)
    return arr[rows[:, None], cols[None, :]]


def depth_to_metres(
    arr: np.ndarray,
    path: ImageSource,
    depth_size: tuple[int, int],
    size: tuple[int, int],
    scale: float,
    max_depth: float,
    invalid: float | None = None,
) -> np.ndarray:
    """Raw depth values (h, w) -> (H, W) float32 metres at the processing size, 0 = invalid.

    Parameters
    ----------
    arr : (h, w) numeric
        Decoded depth image in sensor units.
    path : Path
        The file it came from, for error messages.
    depth_size : (int, int)
        The scene's depth size (h, w); ``arr`` must have it.
    size : (int, int)
        Processing size (H, W).
    scale : float
        Sensor units per metre.
    max_depth : float
        Depth beyond this many metres becomes 0; 0 keeps everything.
    invalid : float, optional
        A sensor value that also means "no depth" (7-Scenes: 65535), besides 0 and
        non-finite values.
    """
    if arr.ndim != 2:
        raise SceneError(f"{path}: depth must be a single-channel image, got shape {arr.shape}")
    if arr.shape != depth_size:
        raise SceneError(
            f"{path}: depth is {arr.shape[1]}x{arr.shape[0]}, the scene's depth frames are "
            f"{depth_size[1]}x{depth_size[0]}"
        )
    arr = resize_nearest(arr, size)
    depth = arr.astype(np.float32) / np.float32(scale)
    if arr.dtype.kind != "u":  # only float/signed arrays (.npy) can hold NaN or negatives
        depth[~np.isfinite(depth) | (depth < 0)] = 0.0
    if invalid is not None:
        depth[arr == invalid] = 0.0
    if max_depth > 0:
        depth[depth > max_depth] = 0.0
    return depth


def load_depth(
    path: ImageSource,
    depth_size: tuple[int, int],
    size: tuple[int, int],
    scale: float,
    max_depth: float,
    invalid: int | None = None,
) -> np.ndarray:
    """Decode a uint16 depth PNG into metres at the processing size, (H, W) float32.

    ``invalid`` is a raw value that means "no depth" besides 0 (7-Scenes: 65535).
    """
    try:
        with open_image(path) as im:
            im.load()
            mode = im.mode
            arr = np.asarray(im)
    except (OSError, UnidentifiedImageError, SyntaxError, ValueError) as err:
        raise SceneError(f"{path}: corrupt or unreadable depth image ({err})") from err
    if mode in ("L", "P", "1", "LA", "PA"):
        # An 8-bit or palette image holds 256 levels at most: read as depth units it is
        # a wrong scene, not a coarse one (a depth map saved for viewing, a mask).
        raise SceneError(f"{path}: depth must be a 16-bit single-channel PNG, got {mode!r} (8-bit)")
    if arr.ndim != 2 or arr.dtype.kind not in "ui":
        raise SceneError(f"{path}: depth must be a single-channel integer PNG, got {arr.dtype}")
    return depth_to_metres(arr, path, depth_size, size, scale, max_depth, invalid)


def load_depth_any(
    path: ImageSource,
    depth_size: tuple[int, int],
    size: tuple[int, int],
    scale: float,
    max_depth: float,
    invalid: float | None,
) -> np.ndarray:
    """Depth PNG (integer), ``.npy`` (any numeric) or a blob's array -> (H, W) float32
    metres."""
    arr = _blob_array(path)
    if arr is not None:
        if arr.ndim != 2 or arr.dtype.kind not in "uif":
            raise SceneError(f"{path}: depth must be a 2-D numeric array, got {arr.dtype}")
        return depth_to_metres(arr, path, depth_size, size, scale, max_depth, invalid)
    if isinstance(path, FrameBlob) or path.suffix.lower() != ".npy":
        return load_depth(
            path, depth_size, size, scale, max_depth, None if invalid is None else int(invalid)
        )
    try:
        arr = np.load(path, allow_pickle=False)
    except NPY_ERRORS as err:
        raise SceneError(f"{path}: corrupt or unreadable depth array ({err})") from err
    if arr.dtype.kind not in "uif":
        raise SceneError(f"{path}: depth array must be numeric, got {arr.dtype}")
    return depth_to_metres(arr, path, depth_size, size, scale, max_depth, invalid)


def npy_size(path: Path) -> tuple[int, int]:
    """(width, height) of a ``.npy`` depth array from its header (no data read)."""
    try:
        arr = np.load(path, mmap_mode="r", allow_pickle=False)
    except NPY_ERRORS as err:
        raise SceneError(f"{path}: corrupt or unreadable depth array ({err})") from err
    if arr.ndim != 2:
        raise SceneError(f"{path}: depth must be 2-D, got shape {arr.shape}")
    return int(arr.shape[1]), int(arr.shape[0])
