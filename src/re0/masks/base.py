"""The mask-provider interface: a frame in, a label image out."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from re0.scene.types import Frame


class MaskProvider(Protocol):
    """A class-agnostic 2D instance segmenter.

    ``provider(frame)`` returns an ``(H, W)`` int32 label image at the frame's
    processing resolution (``frame.shape``): 0 = background, 1..m = instance masks
    (ids need not be contiguous). ``provider.name`` is a short spec string;
    ``provider.cache_key()`` identifies model + config for the on-disk mask cache.
    """

    name: str

    def __call__(self, frame: Frame) -> np.ndarray: ...

    def cache_key(self) -> str: ...
