"""Content hashes of files, memoised on disk so that hashing a scan again costs little.

Cache keys and ``re0 batch`` fingerprints hash the bytes of the files they depend on
(never their names, sizes or times alone). Hashing a 55 MB scan takes a fraction of a
second, but a batch rerun does it for every scene, so each file's sha256 is memoised in
``<cache root>/file-hashes/`` (``$RE0_CACHE_DIR``, else ``~/.cache/re0``) under its path
and its stat fields: size, ``st_mtime_ns``, ``st_ctime_ns``, inode and device. A memo is
used only when all of them still match.

The change time is what catches a file rewritten in place whose size and modification
time were restored (``os.utime`` can set the mtime but not the ctime: the kernel sets
the ctime to now on every write and every ``utime``). A file whose mtime or ctime is
less than :data:`RACY_NS` old when it is hashed is not memoised (it is hashed afresh the
next time): on a filesystem with coarse timestamps a second write within the same tick
could leave every stat field equal (git calls such entries "racily clean").

Tables are one JSON file per folder, written to a temporary name and renamed, so
parallel workers (one scene each) never see a partial table; a table that does not load
is ignored, and one that cannot be written is skipped: the memo only ever saves time.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Iterable
from pathlib import Path

from re0.cachefiles import write_atomic

#: Files changed less than this long (ns) before they are hashed are not memoised.
RACY_NS = 2_000_000_000


def cache_root() -> Path:
    """``$RE0_CACHE_DIR``, else ``~/.cache/re0`` (the parent of the default mask cache)."""
    env = os.environ.get("RE0_CACHE_DIR")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "re0"


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _stamp(st: os.stat_result) -> list[int]:
    return [st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino, st.st_dev]


class HashCache:
    """sha256 of files, memoised by path and stat fields (see the module docstring).

    Parameters
    ----------
    folder : path-like, optional
        Where the tables live (default ``cache_root() / "file-hashes"``).

    Attributes
    ----------
    hashed, memo_hits : int
        Files read and hashed / answered from the memo (for reports and tests).
    """

    def __init__(self, folder: str | os.PathLike[str] | None = None) -> None:
        self.folder = Path(folder) if folder is not None else cache_root() / "file-hashes"
        self._tables: dict[Path, dict[str, list[object]]] = {}
        self._dirty: set[Path] = set()
        self.hashed = 0
        self.memo_hits = 0

    def _table_file(self, directory: Path) -> Path:
        name = hashlib.sha256(str(directory).encode()).hexdigest()[:24]
        return self.folder / f"{name}.json"

    def _table(self, directory: Path) -> dict[str, list[object]]:
        table = self._tables.get(directory)
        if table is None:
            table = {}
            try:
                doc = json.loads(self._table_file(directory).read_text())
                if isinstance(doc, dict) and doc.get("dir") == str(directory):
                    table = dict(doc.get("files", {}))
            except (OSError, ValueError):
                pass
            self._tables[directory] = table
        return table

    def digest(self, path: str | os.PathLike[str]) -> str:
        """Hex sha256 of ``path``'s bytes (from the memo when its stat fields match).

        Raises
        ------
        OSError
            When the file cannot be read.
        """
        p = Path(os.path.abspath(path))
        st = p.stat()
        table = self._table(p.parent)
        entry = table.get(p.name)
        stamp = _stamp(st)
        if isinstance(entry, list) and len(entry) == 2 and entry[0] == stamp:
            self.memo_hits += 1
            return str(entry[1])
        digest = sha256_file(p)
        self.hashed += 1
        after = p.stat()
        fresh = time.time_ns() - max(after.st_mtime_ns, after.st_ctime_ns) < RACY_NS
        if _stamp(after) == stamp and not fresh:
            table[p.name] = [stamp, digest]
            self._dirty.add(p.parent)
        elif table.pop(p.name, None) is not None:
            self._dirty.add(p.parent)
        return digest

    def digests(self, paths: Iterable[str | os.PathLike[str]]) -> list[str]:
        """:meth:`digest` of each path, then :meth:`save`."""
        try:
            return [self.digest(p) for p in paths]
        finally:
            self.save()

    def save(self) -> None:
        """Write the tables that changed (atomically; never fatal)."""
        for directory in sorted(self._dirty):
            doc = {"dir": str(directory), "files": self._tables[directory]}
            text = json.dumps(doc, separators=(",", ":"))
            write_atomic(self._table_file(directory), text.encode())
        self._dirty.clear()


def file_sha256(path: str | os.PathLike[str]) -> str:
    """Hex sha256 of one file's bytes through the on-disk memo (:class:`HashCache`)."""
    return HashCache().digests([path])[0]
