"""re0: zero-shot 3D instance segmentation and open-vocabulary search of indoor scans.

>>> import re0
>>> config = re0.RunConfig(masks="oracle", embedder="none")
>>> result = re0.segment_scene("../shared/data/scene0470_00", "out/s470", config)  # doctest: +SKIP
>>> re0.evaluate(result, "../shared/data/scene0470_00/gt", agnostic=True)["AP"]  # doctest: +SKIP

The names below load on first use, so ``import re0`` stays cheap for the CLI.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.17.0"

__all__ = [
    "Frame",
    "Result",
    "RunConfig",
    "Scene",
    "SceneError",
    "Segmenter",
    "embedder",
    "evaluate",
    "mask_provider",
    "open_scene",
    "query",
    "read_result",
    "scan_layout",
    "segment_scene",
]

_WHERE = {
    "Frame": "re0.scene.types",
    "Scene": "re0.scene.types",
    "SceneError": "re0.scene.types",
    "Segmenter": "re0.live",
    "Result": "re0.outputs",
    "read_result": "re0.outputs",
    "RunConfig": "re0.config",
    "segment_scene": "re0.run",
    "open_scene": "re0.api",
    "evaluate": "re0.api",
    "query": "re0.api",
    "mask_provider": "re0.registry",
    "scan_layout": "re0.registry",
    "embedder": "re0.registry",
}

if TYPE_CHECKING:
    from re0.api import evaluate, open_scene, query
    from re0.config import RunConfig
    from re0.live import Segmenter
    from re0.outputs import Result, read_result
    from re0.registry import embedder, mask_provider, scan_layout
    from re0.run import segment_scene
    from re0.scene.types import Frame, Scene, SceneError


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        value = getattr(importlib.import_module(_WHERE[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 're0' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
