"""The mask-provider interface: a frame in, a label image out."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np

from re0.scene.types import Frame


class MaskProvider(Protocol):
    """A class-agnostic 2D instance segmenter.

    ``provider(frame)`` returns an ``(H, W)`` int32 label image at the frame's
    processing resolution (``frame.shape``): 0 = background, 1..m = instance masks
    (ids need not be contiguous). ``provider.name`` is a short spec string;
    ``provider.cache_key()`` identifies model + config for the on-disk mask cache.
    ``predict_batch`` labels several frames at once, ``frames_per_encoder`` at a time
    is what the provider prefers; ``batch_dependent`` says a frame's masks depend on the
    frames computed with it (the mask cache then keys entries by the batch).
    An optional ``frame_inputs`` attribute names the frame fields the masks depend on
    (of :data:`re0.masks.cache.FRAME_FIELDS`: ``color``, ``depth``, ``intrinsics``,
    ``pose``, ``index``); the mask cache hashes exactly those, and all of them for a
    provider that declares none. An optional ``frame_prompts(frame)`` method gives the
    point prompts a frame was asked with, frame pixels ``(n, 2)`` (x, y) or None, for
    the camera-view sheet to draw (``sam`` with 3D prompts has one).
    :class:`ProviderBase` gives the one-frame-at-a-time defaults.
    """

    name: str

    @property
    def frames_per_encoder(self) -> int: ...

    @property
    def batch_dependent(self) -> bool: ...

    def __call__(self, frame: Frame) -> np.ndarray: ...

    def predict_batch(self, frames: Sequence[Frame]) -> list[np.ndarray]: ...

    def cache_key(self) -> str: ...


class ProviderBase:
    """Defaults of :class:`MaskProvider` for a provider that labels one frame at a time."""

    name = "provider"
    frames_per_encoder = 1
    batch_dependent = False

    def __call__(self, frame: Frame) -> np.ndarray:
        raise NotImplementedError

    def predict_batch(self, frames: Sequence[Frame]) -> list[np.ndarray]:
        return [self(f) for f in frames]

    def cache_key(self) -> str:
        raise NotImplementedError
