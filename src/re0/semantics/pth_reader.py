"""Read a PyTorch ``.pth`` state dict into NumPy arrays without PyTorch.

The packaged classifier's weights ship as a ``torch.save`` file, and PyTorch (750 MB) is
no dependency of a plain install any more: only the weights are needed, not the library.

Hand-written rather than taken from PyPI: the packages that claim to read these files
without torch are young single-author projects outside the 15,000 most downloaded, and
what a state dict needs is small (an ``OrderedDict`` of strided views of raw storages).
The unpickler below resolves only those few globals, so a file that names anything else
(code to run, a pickled module) is refused instead of executed.

Both layouts of ``torch.save`` are read:

- the zip archive (PyTorch >= 1.6): ``<prefix>/data.pkl`` plus one raw little- or
  big-endian file per storage under ``<prefix>/data/<key>``;
- the legacy stream (``_use_new_zipfile_serialization=False``, and the packaged
  EfficientNet-Lite0 file): a magic-number pickle, the protocol version, a system-info
  pickle, the object pickle, the list of storage keys, then each storage as an int64
  element count followed by its bytes.
"""

from __future__ import annotations

import io
import pickle
import zipfile
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

#: ``torch.save``'s legacy-format magic number and protocol version.
LEGACY_MAGIC = 0x1950A86A20F9469CFC6C
LEGACY_PROTOCOL = 1001

#: Storage classes of ``torch`` (as pickled) -> element dtype. bfloat16 has no NumPy
#: dtype and is refused.
STORAGE_DTYPES: dict[str, np.dtype] = {
    "FloatStorage": np.dtype(np.float32),
    "DoubleStorage": np.dtype(np.float64),
    "HalfStorage": np.dtype(np.float16),
    "LongStorage": np.dtype(np.int64),
    "IntStorage": np.dtype(np.int32),
    "ShortStorage": np.dtype(np.int16),
    "CharStorage": np.dtype(np.int8),
    "ByteStorage": np.dtype(np.uint8),
    "BoolStorage": np.dtype(np.bool_),
}


@dataclass(frozen=True)
class _StorageType:
    dtype: np.dtype


@dataclass
class _Storage:
    """A storage named in the pickle; its bytes are attached once read (legacy files
    put them after the object pickle)."""

    dtype: np.dtype
    numel: int
    data: np.ndarray | None = None


@dataclass
class _StorageView:
    """A legacy storage that is a slice of another (``view_metadata``)."""

    root: _Storage
    offset: int
    numel: int


@dataclass
class _Tensor:
    """``torch._utils._rebuild_tensor_v2`` arguments, turned into an array at the end."""

    storage: _Storage | _StorageView
    offset: int
    size: tuple[int, ...]
    stride: tuple[int, ...]
    extra: dict[str, Any] = field(default_factory=dict)


def _rebuild_tensor_v2(
    storage: _Storage | _StorageView,
    storage_offset: int,
    size: tuple[int, ...],
    stride: tuple[int, ...],
    *_rest: Any,
) -> _Tensor:
    return _Tensor(storage, int(storage_offset), tuple(size), tuple(stride))


def _rebuild_parameter(data: _Tensor, *_rest: Any) -> _Tensor:
    # nn.Parameter(data, requires_grad): the values are all a reader needs.
    return data


_GLOBALS: dict[tuple[str, str], Any] = {
    ("collections", "OrderedDict"): OrderedDict,
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor_v2,
    ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
    **{("torch", name): _StorageType(dt) for name, dt in STORAGE_DTYPES.items()},
}


class _StateDictUnpickler(pickle.Unpickler):
    """Resolves only the globals of a plain state dict; storages through ``persistent``."""

    def __init__(self, file: Any, persistent: Callable[[tuple[Any, ...]], Any]) -> None:
        super().__init__(file)
        self._persistent = persistent

    def find_class(self, module: str, name: str) -> Any:
        try:
            return _GLOBALS[(module, name)]
        except KeyError:
            raise pickle.UnpicklingError(
                f"{module}.{name}: not part of a plain tensor state dict (refused)"
            ) from None

    def persistent_load(self, pid: Any) -> Any:
        return self._persistent(tuple(pid))


class _PlainUnpickler(pickle.Unpickler):
    """The legacy header pickles: numbers, strings and dicts only."""

    def find_class(self, module: str, name: str) -> Any:
        raise pickle.UnpicklingError(f"{module}.{name} in a .pth header (refused)")


def _storage_type(obj: Any) -> np.dtype:
    if not isinstance(obj, _StorageType):
        raise pickle.UnpicklingError(f"unsupported storage type {obj!r}")
    return obj.dtype


def _storage_array(s: _Storage | _StorageView) -> np.ndarray:
    root = s.root if isinstance(s, _StorageView) else s
    if root.data is None:
        raise ValueError("a storage named in the pickle has no data in the file")
    if isinstance(s, _StorageView):
        return root.data[s.offset : s.offset + s.numel]
    return root.data


def _materialise(obj: Any) -> Any:
    """Placeholders -> arrays (copies: nothing refers to the file's buffers after this)."""
    if isinstance(obj, _Tensor):
        flat = _storage_array(obj.storage)
        item = flat.dtype.itemsize
        need = obj.offset + sum((n - 1) * st for n, st in zip(obj.size, obj.stride, strict=True))
        if any(n == 0 for n in obj.size):
            return np.zeros(obj.size, flat.dtype)
        if obj.offset < 0 or need >= flat.size or min(obj.stride, default=0) < 0:
            raise ValueError(f"tensor of size {obj.size} runs past its storage")
        view = np.lib.stride_tricks.as_strided(
            flat[obj.offset :],
            shape=obj.size,
            strides=tuple(st * item for st in obj.stride),
            writeable=False,
        )
        return np.array(view, copy=True, order="C")
    if isinstance(obj, dict):
        out = type(obj)() if isinstance(obj, OrderedDict) else {}
        for k, v in obj.items():
            out[k] = _materialise(v)
        return out
    if isinstance(obj, list | tuple):
        return type(obj)(_materialise(v) for v in obj)
    return obj


def _read_zip(path: Path) -> Any:
    with zipfile.ZipFile(path) as z:
        pkl = [n for n in z.namelist() if n.endswith("data.pkl") and n.count("/") == 1]
        if len(pkl) != 1:
            raise ValueError(f"{path}: a zip without one <prefix>/data.pkl")
        prefix = pkl[0][: -len("data.pkl")]
        order = "little"
        if f"{prefix}byteorder" in z.namelist():
            order = z.read(f"{prefix}byteorder").decode().strip()
        storages: dict[str, _Storage] = {}

        def persistent(pid: tuple[Any, ...]) -> _Storage:
            if pid[0] != "storage" or len(pid) < 5:
                raise pickle.UnpicklingError(f"unexpected persistent id {pid[:1]!r}")
            dtype, key, numel = _storage_type(pid[1]), str(pid[2]), int(pid[4])
            if key not in storages:
                raw = z.read(f"{prefix}data/{key}")
                dt = dtype.newbyteorder("<" if order == "little" else ">")
                arr = np.frombuffer(raw, dt, count=numel).astype(dtype)
                storages[key] = _Storage(dtype, numel, arr)
            return storages[key]

        return _StateDictUnpickler(io.BytesIO(z.read(pkl[0])), persistent).load()


def _read_legacy(path: Path) -> Any:
    with open(path, "rb") as f:
        if _PlainUnpickler(f).load() != LEGACY_MAGIC:
            raise ValueError(f"{path}: not a torch.save file")
        if _PlainUnpickler(f).load() != LEGACY_PROTOCOL:
            raise ValueError(f"{path}: unknown torch.save protocol")
        info = _PlainUnpickler(f).load()
        little = not isinstance(info, dict) or bool(info.get("little_endian", True))
        storages: dict[str, _Storage] = {}

        def persistent(pid: tuple[Any, ...]) -> _Storage | _StorageView | None:
            if pid[0] == "module":  # the source of a pickled module class: not loaded
                return None
            if pid[0] != "storage" or len(pid) < 6:
                raise pickle.UnpicklingError(f"unexpected persistent id {pid[:1]!r}")
            dtype, key, numel, view = _storage_type(pid[1]), str(pid[2]), int(pid[4]), pid[5]
            root = storages.setdefault(key, _Storage(dtype, numel))
            if view is None:
                return root
            _view_key, offset, view_numel = view
            return _StorageView(root, int(offset), int(view_numel))

        obj = _StateDictUnpickler(f, persistent).load()
        keys = _PlainUnpickler(f).load()
        for key in keys:
            s = storages[str(key)]
            count = int(np.frombuffer(f.read(8), "<i8" if little else ">i8")[0])
            dt = s.dtype.newbyteorder("<" if little else ">")
            raw = f.read(count * s.dtype.itemsize)
            if len(raw) != count * s.dtype.itemsize:
                raise ValueError(f"{path}: truncated storage {key}")
            s.data = np.frombuffer(raw, dt).astype(s.dtype)
    return obj


def read_state_dict(path: str | Path) -> dict[str, np.ndarray]:
    """The tensors of a ``torch.save``'d state dict as NumPy arrays.

    Parameters
    ----------
    path : path
        A ``.pth`` / ``.pt`` file holding a (possibly nested) dict of tensors.

    Returns
    -------
    dict of str -> ndarray
        In the file's order; nested dicts are flattened with ``.``-joined keys.
        Arrays have the tensors' dtypes and shapes and are C-contiguous copies.

    Raises
    ------
    ValueError
        Not a tensor state dict, a global outside the allowed few, or a damaged file.
    """
    path = Path(path)
    try:
        obj = _read_zip(path) if zipfile.is_zipfile(path) else _read_legacy(path)
        obj = _materialise(obj)
    except (pickle.UnpicklingError, EOFError, KeyError, IndexError, TypeError) as err:
        raise ValueError(f"{path}: not a readable tensor state dict ({err})") from err
    if isinstance(obj, dict) and "state_dict" in obj and isinstance(obj["state_dict"], dict):
        obj = obj["state_dict"]  # a training checkpoint that wraps one
    out: dict[str, np.ndarray] = {}

    def flatten(prefix: str, d: dict[Any, Any]) -> None:
        for k, v in d.items():
            name = f"{prefix}{k}"
            if isinstance(v, dict):
                flatten(f"{name}.", v)
            elif isinstance(v, np.ndarray):
                out[name] = v
            else:
                raise ValueError(f"{path}: entry {name!r} is {type(v).__name__}, not a tensor")

    if not isinstance(obj, dict):
        raise ValueError(f"{path}: holds a {type(obj).__name__}, not a state dict")
    flatten("", obj)
    return out
