"""Scene readers and types."""

from re0.scene.types import Frame, Intrinsics, Scene, SceneError

__all__ = ["Frame", "Intrinsics", "Scene", "SceneError"]
