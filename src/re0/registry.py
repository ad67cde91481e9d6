"""Plug-in registries: mask providers, scan layouts and image-text embedders by name.

Built-ins register themselves the same way a third-party package does: with the
decorators below (exported as ``re0.mask_provider``, ``re0.scan_layout`` and
``re0.embedder``) or :meth:`Registry.add`. Other packages plug in through the entry
point groups ``re0.mask_providers``, ``re0.scan_layouts`` and ``re0.embedders``: each
entry point names a module (or an object in it) that registers on import; they are
loaded on the first lookup of their registry, so the CLI and the Python API both see
them. What batch caching and fingerprints need (is a provider's output worth the disk
cache, which files does a spec read) is declared on the spec, never probed.

This module imports nothing of re0 but the scene types, so that any stage can register
into it without an import cycle.
"""

from __future__ import annotations

import difflib
import hashlib
import importlib.metadata
import inspect
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np

from re0.scene.types import Frame, SceneError

S = TypeVar("S")


def split_spec(spec: str) -> tuple[str, str | None]:
    """``"precomputed:DIR"`` -> ("precomputed", "DIR"); ``"sam"`` -> ("sam", None)."""
    name, sep, arg = spec.partition(":")
    return name, (arg if sep else None)


class Registry(Generic[S]):
    """Specs by name, filled by built-ins and by the entry points of ``group``."""

    def __init__(self, kind: str, group: str, flag: str, builtins: str) -> None:
        self.kind = kind
        self.group = group
        self.flag = flag
        self.builtins = builtins
        """The module that registers the built-ins, imported like a plug-in's."""
        self._specs: dict[str, S] = {}
        self._plugins_loaded = False

    def add(self, name: str, spec: S, *, replace: bool = False) -> S:
        """Register ``spec`` under ``name``; a second registration of a name is an error
        unless ``replace`` (a plugin that means to shadow a built-in says so)."""
        if not name or ":" in name or name != name.strip():
            raise ValueError(f"{self.kind} name {name!r}: a non-empty word without ':'")
        if name in self._specs and not replace:
            raise ValueError(f"{self.kind} {name!r} is registered already")
        self._specs[name] = spec
        return spec

    def remove(self, name: str) -> None:
        """Unregister ``name`` (tests and plugins that replace a spec for a while)."""
        self._specs.pop(name, None)

    def load_plugins(self) -> None:
        """Import the built-ins' module, then the modules of this registry's entry points,
        once. A plugin that fails to load is a warning naming it, never a failed run."""
        if self._plugins_loaded:
            return
        self._plugins_loaded = True
        importlib.import_module(self.builtins)
        for ep in importlib.metadata.entry_points(group=self.group):
            try:
                ep.load()
            except Exception as err:  # noqa: BLE001 - a broken plugin must not stop re0
                warnings.warn(
                    f"{self.group} plugin {ep.name!r} ({ep.value}) failed to load: {err}",
                    stacklevel=2,
                )

    def names(self) -> list[str]:
        self.load_plugins()
        return list(self._specs)

    def items(self) -> Iterable[tuple[str, S]]:
        self.load_plugins()
        return list(self._specs.items())

    def get(self, name: str) -> S:
        """The spec of ``name``; an unknown name is a one-line error naming the
        nearest registered ones."""
        self.load_plugins()
        if name in self._specs:
            return self._specs[name]
        near = difflib.get_close_matches(name, self._specs, n=3, cutoff=0.5)
        hint = f"did you mean {' or '.join(near)}? " if near else ""
        raise SceneError(
            f"{self.flag} {name!r}: unknown {self.kind} ({hint}choose from "
            f"{', '.join(self._specs)})"
        )


# --------------------------------------------------------------------------- mask providers

LabelFn = Callable[[Frame], np.ndarray]


@dataclass(frozen=True)
class MaskProviderSpec:
    """How to build a mask provider from its spec string ``name[:ARG]``."""

    name: str
    build: Callable[[str | None, Any, Any], Any]
    """``(arg, scene, masks_config) -> provider``: ``arg`` is the text after ``name:``
    (None without one), ``scene`` the :class:`~re0.scene.types.Scene` being segmented,
    ``masks_config`` the run's :class:`re0.config.MasksConfig`."""

    cache: bool = False
    """Wrap the provider in the on-disk mask cache (worth it for a model that takes
    seconds a frame; pointless for masks read from files)."""

    arg: str | None = None
    """What the text after ``name:`` is (e.g. ``DIR``), None when it takes none."""

    help: str = ""
    """One line for ``--help`` and ``re0 config``."""

    files: Callable[[str | None], list[Path]] = field(default=lambda arg: [])
    """Files outside the scan whose contents the masks depend on (batch fingerprints)."""

    available: Callable[[], bool] = field(default=lambda: True)
    """Whether it can run here (its model files present); the default provider is the
    first available of :data:`DEFAULT_MASKS`."""

    @property
    def usage(self) -> str:
        return f"{self.name}:{self.arg}" if self.arg else self.name


class FunctionProvider:
    """A plain ``(Frame) -> (H, W) int label image`` function as a mask provider."""

    frames_per_encoder = 1
    batch_dependent = False

    def __init__(self, name: str, fn: LabelFn, key: str) -> None:
        self.name = name
        self.fn = fn
        self._key = key

    def __call__(self, frame: Frame) -> np.ndarray:
        return np.asarray(self.fn(frame))

    def predict_batch(self, frames: list[Frame]) -> list[np.ndarray]:
        return [self(f) for f in frames]

    def cache_key(self) -> str:
        return self._key


def _function_key(name: str, fn: Callable[..., Any], arg: str | None) -> str:
    """The mask-cache key of a registered function: its name, where it is defined and a
    hash of its source, so an edited function does not read its old masks back."""
    where = f"{getattr(fn, '__module__', '?')}.{getattr(fn, '__qualname__', '?')}"
    try:
        source = inspect.getsource(fn)
    except (OSError, TypeError):
        source = ""
    return f"{name}:{arg}@{where}#{hashlib.sha256(source.encode()).hexdigest()[:12]}"


def _as_provider(name: str, made: Any, key: str) -> Any:
    """A factory's product: a provider object as it is, a plain function wrapped."""
    if hasattr(made, "cache_key") and hasattr(made, "name"):
        return made
    if callable(made):
        return FunctionProvider(name, made, key)
    raise TypeError(f"mask provider {name!r}: the factory returned {type(made).__name__}")


def mask_provider(
    name: str,
    *,
    factory: bool = False,
    cache: bool = False,
    arg: str | None = None,
    help: str = "",
    replace: bool = False,
) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Register a mask provider under ``name`` (``--masks NAME``, ``RunConfig(masks=NAME)``).

    Without ``factory`` the decorated function maps a :class:`~re0.scene.types.Frame` to
    an ``(H, W)`` int label image at ``frame.shape`` (0 = background). With ``factory``
    it is called once per scene with the text after ``name:`` (None without one), and
    ``scene=`` too when it has a ``scene`` parameter, and returns such a function (or a
    provider object with ``name``, ``__call__`` and ``cache_key``). ``cache`` keeps its
    masks in re0's on-disk mask cache.

    Examples
    --------
    >>> import numpy as np, re0
    >>> @re0.mask_provider("halves", replace=True)
    ... def halves(frame):
    ...     labels = np.ones(frame.shape, np.int32)
    ...     labels[:, frame.shape[1] // 2 :] = 2
    ...     return labels
    >>> re0.RunConfig(masks="halves").masks
    'halves'
    """

    def register(fn: Callable[..., Any]) -> Callable[..., Any]:
        if factory:
            wants_scene = "scene" in inspect.signature(fn).parameters

            def build(a: str | None, scene: Any, cfg: Any) -> Any:
                made = fn(a, scene=scene) if wants_scene else fn(a)
                return _as_provider(name, made, _function_key(name, fn, a))

        else:

            def build(a: str | None, scene: Any, cfg: Any) -> Any:
                if a is not None:
                    raise SceneError(f"--masks {name}:{a}: {name} takes no ':' argument")
                return FunctionProvider(name, fn, _function_key(name, fn, None))

        spec = MaskProviderSpec(name, build, cache=cache, arg=arg, help=help or _first_line(fn))
        MASK_PROVIDERS.add(name, spec, replace=replace)
        return fn

    return register


# --------------------------------------------------------------------------- scan layouts


@dataclass(frozen=True)
class ScanLayoutSpec:
    """A scan layout: how to recognise it and how to list its frames."""

    name: str
    detect: Callable[[Path], bool]
    """Whether a path (a folder, or a file such as a manifest) is in this layout."""

    list_frames: Callable[..., Any]
    """``(root, read_config, source_config) -> re0.scene.listing.FrameListing``."""

    priority: int = 100
    """Detection order: lower is tried first (explicit formats before guessed ones)."""

    help: str = ""
    """One line for ``--help``: what the layout looks like on disk."""


def scan_layout(
    name: str, *, priority: int = 50, help: str = "", replace: bool = False
) -> Callable[[Any], Any]:
    """Register a scan layout (``--format NAME``; tried by ``--format auto``).

    The decorated class (instantiated once, without arguments) or object has
    ``detect(root: Path) -> bool`` and ``list_frames(root, read, source) ->
    FrameListing`` (:mod:`re0.scene.listing`); re0 does the rest (skipped frames, key
    frames, the lazy loader, resizing, the point cloud). See docs/extending.md.
    """

    def register(obj: Any) -> Any:
        reader: Any = obj() if inspect.isclass(obj) else obj
        spec = ScanLayoutSpec(
            name, reader.detect, reader.list_frames, priority, help or _first_line(obj)
        )
        SCAN_LAYOUTS.add(name, spec, replace=replace)
        return obj

    return register


# --------------------------------------------------------------------------- embedders


@dataclass(frozen=True)
class EmbedderSpec:
    """How to build an image-text embedder from ``name[:ARG]``."""

    name: str
    build: Callable[[str | None, Callable[[str], None] | None], Any]
    """``(arg, notify) -> embedder`` (None for no semantics); ``notify(message)`` announces
    slow one-off steps."""

    arg: str | None = None
    help: str = ""
    files: Callable[[str | None], list[Path]] = field(default=lambda arg: [])
    """Files outside the scan whose contents the features depend on (fingerprints)."""


def embedder(
    name: str, *, arg: str | None = None, help: str = "", replace: bool = False
) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Register an image-text embedder factory (``--embedder NAME[:ARG]``).

    The factory takes the text after ``name:`` (None without one) and returns an object
    with ``dim``, ``embed_images(list of HxWx3 uint8) -> (n, dim)`` and
    ``embed_texts(list of str) -> (n, dim)``, both L2-normalised float32
    (:class:`re0.semantics.embedders.Embedder`).
    """

    def register(fn: Callable[..., Any]) -> Callable[..., Any]:
        spec = EmbedderSpec(name, lambda a, notify: fn(a), arg, help or _first_line(fn))
        EMBEDDERS.add(name, spec, replace=replace)
        return fn

    return register


def _first_line(obj: Any) -> str:
    doc = inspect.getdoc(obj) or ""
    return doc.strip().split("\n", 1)[0]


# The built-ins' modules are imported by name on the first lookup, as entry points are:
# they import this module to register, so importing them here would be a cycle.
MASK_PROVIDERS: Registry[MaskProviderSpec] = Registry(
    "mask provider", "re0.mask_providers", "--masks", "re0.masks.providers"
)
SCAN_LAYOUTS: Registry[ScanLayoutSpec] = Registry(
    "scan layout", "re0.scan_layouts", "--format", "re0.scene.readers"
)
EMBEDDERS: Registry[EmbedderSpec] = Registry(
    "embedder", "re0.embedders", "--embedder", "re0.semantics.embedders"
)

#: The default ``--masks``: the first of these whose spec says it is available.
DEFAULT_MASKS = ("sam", "classical")
