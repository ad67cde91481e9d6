"""On-disk ``.npy`` cache entries: validated on read, written atomically, never fatal.

Used for what is derived from inputs and slow to recompute (superpoints of a cloud, the
text embeddings of a vocabulary). A cache only ever costs time: an entry that does not
load or has the wrong shape is recomputed, and one that cannot be written is skipped.
"""

from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path

import numpy as np

from re0.arrays import NPY_ERRORS


def load_npy(path: Path, shape: tuple[int, ...]) -> np.ndarray | None:
    """The array at ``path`` if it loads and has ``shape``, else None."""
    try:
        arr = np.load(path, allow_pickle=False)
    except NPY_ERRORS:
        return None
    return arr if arr.shape == shape else None


def save_npy(path: Path, arr: np.ndarray) -> None:
    """Write ``arr`` to ``path`` as a cache entry (:func:`write_atomic`)."""
    buf = io.BytesIO()
    np.save(buf, arr)
    write_atomic(path, buf.getvalue())


def write_atomic(path: Path, data: bytes) -> bool:
    """Write a cache file through a temporary file and a rename, so readers never see a
    partial entry; a folder that cannot be written (read-only home, full disk) leaves no
    entry and no error. Returns whether the entry was written."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=path.suffix, dir=path.parent)
    except OSError:
        return False
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except OSError:
        Path(tmp).unlink(missing_ok=True)
        return False
    return True
