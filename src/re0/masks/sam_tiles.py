"""Tiles of the ``sam`` provider: where each frame sits in the 1024 x 1024 encoder input,
its preprocessing, the prompt grid, the decoder window's positional grid, and the
upsampling of the decoder's low-resolution logits back to the frame (pure functions of
shapes and arrays; the provider in :mod:`re0.masks.sam` uses them)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image

#: SAM's pixel normalisation (on 0..255 RGB).
PIXEL_MEAN = np.array([123.675, 116.28, 103.53], dtype=np.float32)
PIXEL_STD = np.array([58.395, 57.12, 57.375], dtype=np.float32)
#: Side of the square encoder input and the embedding stride (1024 / 64).
INPUT_SIZE = 1024
PATCH = 16


@dataclass(frozen=True)
class TileLayout:
    """Where one frame sits in the encoder input.

    Attributes
    ----------
    y0, x0 : int
        Top-left of the tile in the 1024 x 1024 input (multiples of 16).
    th, tw : int
        Tile size in input pixels (multiples of 16): the decoder's embedding window is
        ``th // 16`` x ``tw // 16`` cells.
    rh, rw : int
        Size of the resized frame inside the tile (top-left aligned, rest is padding).
    scale_y, scale_x : float
        ``rh / H`` and ``rw / W`` of the frame.
    """

    y0: int
    x0: int
    th: int
    tw: int
    rh: int
    rw: int
    scale_y: float
    scale_x: float

    @property
    def low_res(self) -> tuple[int, int]:
        """(rows, cols) of the frame on the decoder's low-resolution mask grid (one cell
        = 4 input pixels)."""
        return max(1, self.rh // 4), max(1, self.rw // 4)


def tile_origins(tile_size: tuple[int, int] | None) -> list[tuple[int, int]]:
    """Top-left corners of the tiles of one encoder input, row-major."""
    if tile_size is None:
        return [(0, 0)]
    th, tw = tile_size
    return [
        (y, x) for y in range(0, INPUT_SIZE - th + 1, th) for x in range(0, INPUT_SIZE - tw + 1, tw)
    ]


def layout_for(
    shape: tuple[int, int], origin: tuple[int, int], tile_size: tuple[int, int] | None
) -> TileLayout:
    """Fit a frame of ``shape`` into a tile, aspect kept (SAM: long side to the tile).

    Parameters
    ----------
    shape : (int, int)
        Frame height and width.
    origin : (int, int)
        Tile top-left in the encoder input.
    tile_size : (int, int) or None
        Tile size; ``None`` = the whole 1024 x 1024 input.
    """
    h, w = shape
    th, tw = tile_size if tile_size is not None else (INPUT_SIZE, INPUT_SIZE)
    s = min(th / h, tw / w)
    # SAM's ResizeLongestSide rounds the short side with int(x + 0.5).
    rh, rw = min(th, int(h * s + 0.5)), min(tw, int(w * s + 0.5))
    return TileLayout(origin[0], origin[1], th, tw, rh, rw, rh / h, rw / w)


def preprocess_tile(color: np.ndarray, lay: TileLayout) -> np.ndarray:
    """Resize (bilinear) and normalise one frame into its ``(3, th, tw)`` tile.

    Padding (bottom/right of the resized frame) is 0 after normalisation, as in SAM.
    """
    img = Image.fromarray(np.ascontiguousarray(color, dtype=np.uint8))
    if (lay.rh, lay.rw) != color.shape[:2]:
        img = img.resize((lay.rw, lay.rh), Image.Resampling.BILINEAR)
    x = (np.asarray(img, dtype=np.float32) - PIXEL_MEAN) / PIXEL_STD
    out = np.zeros((3, lay.th, lay.tw), dtype=np.float32)
    out[:, : lay.rh, : lay.rw] = x.transpose(2, 0, 1)
    return out


def grid_points(shape: tuple[int, int], grid: tuple[int, int]) -> np.ndarray:
    """Point prompts in frame pixels, ``(n, 2)`` float32 ``(x, y)``, coarse-to-fine order.

    The ``rows x cols`` grid has SAM's cell centres ``(i + 0.5) / n``. Points are sorted
    by a stride key (points on every 4th row/col first, then every 2nd, then the rest)
    so that each chunk of prompts is spread over the whole frame and masks found early
    let later points be skipped.
    """
    h, w = shape
    rows, cols = grid
    ys = (np.arange(rows) + 0.5) / rows * h
    xs = (np.arange(cols) + 0.5) / cols * w
    gy, gx = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    # Level 0 = both indices divisible by 4, 1 = by 2, 2 = the rest.
    level = np.where(
        (gy % 4 == 0) & (gx % 4 == 0), 0, np.where((gy % 2 == 0) & (gx % 2 == 0), 1, 2)
    )
    order = np.lexsort((gx.ravel(), gy.ravel(), level.ravel()))
    pts = np.stack([xs[gx.ravel()], ys[gy.ravel()]], axis=1)[order]
    return pts.astype(np.float32)


def to_input_coords(points: np.ndarray, lay: TileLayout) -> np.ndarray:
    """Frame pixel ``(x, y)`` -> encoder-input pixels (SAM's ``apply_coords`` + offset)."""
    out = points.astype(np.float32) * np.array([lay.scale_x, lay.scale_y], dtype=np.float32)
    return out + np.array([lay.x0, lay.y0], dtype=np.float32)


def pe_grid(lay: TileLayout) -> np.ndarray:
    """The decoder's dense positional grid for the tile's embedding window.

    SAM's prompt encoder uses cell centres ``2 * (i + 0.5) / 64 - 1`` as ``(x, y)``; the
    window keeps the tile's absolute positions, consistent with the prompt coordinates.
    """
    n = INPUT_SIZE // PATCH
    gy0, gx0 = lay.y0 // PATCH, lay.x0 // PATCH
    ys = (np.arange(gy0, gy0 + lay.th // PATCH) + 0.5) / n
    xs = (np.arange(gx0, gx0 + lay.tw // PATCH) + 0.5) / n
    gx, gy = np.meshgrid(xs, ys)
    return (2.0 * np.stack([gx, gy], axis=-1) - 1.0).astype(np.float32)


def bilinear_matrix(n_out: int, n_in: int, scale: float) -> np.ndarray:
    """``(n_out, n_in)`` bilinear (half-pixel centres, edge clamp) resampling matrix.

    Output pixel ``i`` samples input position ``(i + 0.5) * scale - 0.5``. Resampling a
    stack of logit maps is then two matrix products, with no per-pixel Python loop.
    """
    src = np.clip((np.arange(n_out) + 0.5) * scale - 0.5, 0.0, n_in - 1)
    i0 = np.floor(src).astype(np.int64)
    i1 = np.minimum(i0 + 1, n_in - 1)
    f = (src - i0).astype(np.float32)
    m = np.zeros((n_out, n_in), dtype=np.float32)
    rows = np.arange(n_out)
    np.add.at(m, (rows, i0), 1.0 - f)
    np.add.at(m, (rows, i1), f)
    return m


def upsample_logits(logits: np.ndarray, shape: tuple[int, int], lay: TileLayout) -> np.ndarray:
    """Low-resolution window logits ``(n, th/4, tw/4)`` -> frame logits ``(n, H, W)``.

    A frame pixel is ``scale`` input pixels and a low-res cell 4 input pixels. This
    is SAM's upsample-crop-resize chain folded into one bilinear map.
    """
    h, w = shape
    ay = bilinear_matrix(h, logits.shape[1], lay.scale_y / 4.0)
    ax = bilinear_matrix(w, logits.shape[2], lay.scale_x / 4.0)
    return np.matmul(np.matmul(ay, logits), ax.T)
