"""ROS image messages to re0's images: ``sensor_msgs/Image`` (raw pixels in a named
encoding) and ``sensor_msgs/CompressedImage`` (JPEG or PNG bytes, and
``compressed_depth_image_transport``'s ``compressedDepth``), for the ``rosbag`` layout.

Colour comes back as an (h, w, 3) uint8 array or as the encoded bytes (decoded by the
image reader, drafted to size for JPEG); depth as a uint16 array in millimetres, a
float32 array in metres, or 16-bit PNG bytes in millimetres, so depth is always 16-bit
or float, as everywhere in re0.
"""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np
from PIL import Image, UnidentifiedImageError

#: Raw colour encodings (``sensor_msgs/image_encodings.h``): channels per pixel and the
#: order that makes RGB of them. cv_bridge reads ``8UC3`` as BGR and ``8UC1`` as grey.
COLOR_ENCODINGS: dict[str, tuple[int, tuple[int, ...]]] = {
    "rgb8": (3, (0, 1, 2)),
    "bgr8": (3, (2, 1, 0)),
    "rgba8": (4, (0, 1, 2)),
    "bgra8": (4, (2, 1, 0)),
    "mono8": (1, (0, 0, 0)),
    "8UC3": (3, (2, 1, 0)),
    "8UC1": (1, (0, 0, 0)),
}

#: Raw depth encodings, as REP 118 has them: uint16 millimetres (0 = none) and float32
#: metres (NaN = none).
DEPTH_ENCODINGS: dict[str, str] = {"16UC1": "u2", "32FC1": "f4"}

#: Depth units per metre of each depth kind.
DEPTH_SCALES = {"16UC1": 1000.0, "32FC1": 1.0}

_PNG = b"\x89PNG\r\n\x1a\n"
#: compressed_depth_image_transport prefixes its PNG with a ConfigHeader: int32 format,
#: float32 depthParam[2] (the inverse-depth quantisation of 32FC1 images).
_DEPTH_HEADER = 12

COMPRESSED = "sensor_msgs/msg/CompressedImage"
RAW = "sensor_msgs/msg/Image"


class BadImage(ValueError):
    """A message whose pixels cannot be read (the frame is skipped with this reason)."""


@dataclass(frozen=True)
class ImageKind:
    """What an image message holds: ``role`` 'color' or 'depth' (None: neither, such as an
    infrared ``mono16`` image), ``kind`` its encoding (raw) or 'jpeg' / 'png' /
    'compressedDepth' (compressed), and for depth the raw encoding its values are in."""

    role: str | None
    kind: str
    depth: str | None = None


def compressed_kind(fmt: str, data: bytes | np.ndarray) -> ImageKind:
    """Classify a CompressedImage by its ``format`` field (``jpeg``, ``png``,
    ``rgb8; jpeg compressed bgr8``, ``16UC1; compressedDepth png``...) and, for a plain
    PNG, by its header: a 16-bit grey PNG is depth in millimetres."""
    low = fmt.lower()
    head = fmt.split(";", 1)[0].strip().upper() if ";" in fmt else ""
    if "compresseddepth" in low:
        if "rvl" in low:
            return ImageKind(None, "rvl")  # RVL run-length depth: not decoded here
        return ImageKind("depth", "compressedDepth", head if head in DEPTH_ENCODINGS else "16UC1")
    if head == "16UC1":
        return ImageKind("depth", "png", "16UC1")
    if head.startswith(("MONO16", "16")):
        return ImageKind(None, low)  # 16-bit infrared (mono16), not depth
    blob = bytes(data[:32])
    if blob.startswith(_PNG) and len(blob) >= 26 and blob[24] == 16 and blob[25] == 0:
        return ImageKind("depth", "png", "16UC1")
    if "jpeg" in low or "jpg" in low:
        return ImageKind("color", "jpeg")
    if "png" in low:
        return ImageKind("color", "png")
    return ImageKind(None, low or "unknown")


def raw_kind(encoding: str) -> ImageKind:
    """Classify a raw Image by its ``encoding``."""
    if encoding in COLOR_ENCODINGS:
        return ImageKind("color", encoding)
    if encoding in DEPTH_ENCODINGS:
        return ImageKind("depth", encoding, encoding)
    return ImageKind(None, encoding)


def message_kind(msgtype: str, msg: Any) -> ImageKind:
    """The kind of an Image or CompressedImage message."""
    if msgtype == COMPRESSED:
        return compressed_kind(str(msg.format), msg.data)
    return raw_kind(str(msg.encoding))


def _pixels(msg: Any, channels: int, dtype: np.dtype) -> np.ndarray:
    """(h, w, channels) of ``dtype`` from a raw Image's rows (``step`` bytes each, which
    may pad a row), in the message's byte order."""
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row = w * channels * dtype.itemsize
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if h <= 0 or w <= 0:
        raise BadImage(f"empty {w}x{h} image")
    if step < row or data.size < h * step:
        raise BadImage(
            f"{w}x{h} {msg.encoding} image needs {h} rows of {row} bytes, the message holds "
            f"{data.size} bytes with step {step}"
        )
    rows = data[: h * step].reshape(h, step)[:, :row]
    wire = dtype.newbyteorder(">") if int(msg.is_bigendian) else dtype.newbyteorder("<")
    return np.ascontiguousarray(rows).view(wire).reshape(h, w, channels)


def raw_color(msg: Any) -> np.ndarray:
    """(h, w, 3) uint8 RGB of a raw colour Image."""
    enc = str(msg.encoding)
    if enc not in COLOR_ENCODINGS:
        raise BadImage(f"encoding {enc!r} is not a colour encoding ({', '.join(COLOR_ENCODINGS)})")
    channels, order = COLOR_ENCODINGS[enc]
    return _pixels(msg, channels, np.dtype(np.uint8))[..., list(order)]


def raw_depth(msg: Any) -> np.ndarray:
    """(h, w) uint16 millimetres or float32 metres of a raw depth Image, native order."""
    enc = str(msg.encoding)
    if enc not in DEPTH_ENCODINGS:
        raise BadImage(f"encoding {enc!r} is not a depth encoding ({', '.join(DEPTH_ENCODINGS)})")
    arr = _pixels(msg, 1, np.dtype(DEPTH_ENCODINGS[enc]))[..., 0]
    return arr.astype(arr.dtype.newbyteorder("="), copy=False)


def compressed_bytes(msg: Any) -> bytes:
    """The encoded image of a CompressedImage (for compressedDepth: the PNG after its
    12-byte header)."""
    data = np.asarray(msg.data, dtype=np.uint8).tobytes()
    if "compresseddepth" in str(msg.format).lower():
        if data.startswith(_PNG):
            return data  # some encoders leave the header out
        if data[_DEPTH_HEADER : _DEPTH_HEADER + 8] != _PNG:
            raise BadImage("compressedDepth data is not a PNG after its 12-byte header")
        return data[_DEPTH_HEADER:]
    return data


def inverse_depth(msg: Any) -> np.ndarray:
    """float32 metres of a ``32FC1; compressedDepth`` image: its PNG holds quantised
    inverse depth ``q``, and depth = a / (q - b) with ``a``, ``b`` from the header
    (q = 0: no depth), as ``compressed_depth_image_transport`` decodes it."""
    data = np.asarray(msg.data, dtype=np.uint8).tobytes()
    if len(data) < _DEPTH_HEADER:
        raise BadImage("compressedDepth data shorter than its 12-byte header")
    _, a, b = struct.unpack("<iff", data[:_DEPTH_HEADER])
    q = decode_png(compressed_bytes(msg)).astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.float32(a) / (q - np.float32(b))
    return np.where(q > 0, depth, np.float32(0.0)).astype(np.float32)


def decode_png(data: bytes) -> np.ndarray:
    """A single-channel 16-bit PNG as a uint16 array."""
    try:
        with Image.open(io.BytesIO(data)) as im:
            im.load()
            arr = np.asarray(im)
    except (OSError, UnidentifiedImageError, SyntaxError, ValueError) as err:
        raise BadImage(f"corrupt PNG ({err})") from err
    if arr.ndim != 2 or arr.dtype.itemsize != 2:
        raise BadImage(f"depth PNG must be 16-bit single-channel, got {arr.dtype} {arr.shape}")
    return arr.astype(np.uint16, copy=False)


def encoded_size(data: bytes) -> tuple[int, int]:
    """(width, height) of JPEG or PNG bytes from their header (nothing decoded)."""
    try:
        with Image.open(io.BytesIO(data)) as im:
            return im.size
    except (OSError, UnidentifiedImageError, SyntaxError, ValueError) as err:
        raise BadImage(f"not a readable JPEG or PNG ({err})") from err


def message_size(msgtype: str, msg: Any) -> tuple[int, int]:
    """(width, height) of an image message, checked as far as it can be without
    decoding: a raw image's byte count, a compressed image's header."""
    if msgtype == COMPRESSED:
        return encoded_size(compressed_bytes(msg))
    kind = raw_kind(str(msg.encoding))
    if kind.role == "color":
        channels, _ = COLOR_ENCODINGS[kind.kind]
        _pixels(msg, channels, np.dtype(np.uint8))
    elif kind.role == "depth":
        _pixels(msg, 1, np.dtype(DEPTH_ENCODINGS[kind.kind]))
    return int(msg.width), int(msg.height)


def color_image(msgtype: str, msg: Any) -> bytes | np.ndarray:
    """A colour message as a FrameBlob reads it: JPEG / PNG bytes, or RGB pixels."""
    if msgtype == COMPRESSED:
        return compressed_bytes(msg)
    return raw_color(msg)


def depth_image(msgtype: str, msg: Any) -> bytes | np.ndarray:
    """A depth message as a FrameBlob reads it: 16-bit PNG bytes in millimetres, or
    uint16 millimetres / float32 metres."""
    if msgtype == COMPRESSED:
        kind = compressed_kind(str(msg.format), msg.data)
        if kind.kind == "compressedDepth" and kind.depth == "32FC1":
            return inverse_depth(msg)
        return compressed_bytes(msg)
    return raw_depth(msg)
