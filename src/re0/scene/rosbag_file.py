"""One ROS bag, read with ``rosbags`` (no ROS install): which path names a bag, its
topics, one pass over chosen topics, and a single message fetched again by its place
(``docs/formats.md``, "ROS bags").

A bag is a ROS 2 folder (``metadata.yaml`` with its ``.db3`` or ``.mcap`` files), a bare
ROS 2 storage file (``.db3``, ``.mcap``) or a ROS 1 ``.bag`` file; a folder holding
exactly one such file (and no ``metadata.yaml``) names that file.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from re0.scene.types import SceneError

#: Suffixes of a bag file read on its own: ROS 1, and ROS 2's two storage formats.
BAG_SUFFIXES = (".bag", ".db3", ".mcap")


def bag_path(root: Path) -> Path | None:
    """The path ``rosbags`` opens for ``root``: a ROS 2 bag folder itself, a bag file
    itself, or the only bag file in a folder; None when ``root`` names no bag."""
    if root.is_file():
        return root if root.suffix.lower() in BAG_SUFFIXES else None
    if not root.is_dir():
        return None
    if (root / "metadata.yaml").is_file():
        storage = [p for p in root.iterdir() if p.suffix.lower() in (".db3", ".mcap")]
        return root if storage else None
    files = [p for p in root.iterdir() if p.is_file() and p.suffix.lower() in BAG_SUFFIXES]
    return files[0] if len(files) == 1 else None


@dataclass(frozen=True)
class Topic:
    """A topic of the bag: its name, message type and message count."""

    name: str
    msgtype: str
    count: int


@dataclass(frozen=True)
class Message:
    """A message as the listing pass saw it: the topic, the bag (log) time in ns, its
    ordinal among the topic's messages at that bag time (so it can be fetched again),
    and the deserialised message or why it could not be."""

    topic: str
    log_ns: int
    ordinal: int
    msg: Any
    error: str | None


class BagFile:
    """A bag opened on demand, once per process (a forked worker opens its own: the
    storage's file offsets and SQLite handle are not shared across processes), and read
    under a lock so frames may load from threads."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._reader: Any = None
        self._pid = -1
        self._lock = threading.Lock()

    def _open(self) -> Any:
        if self._reader is None or self._pid != os.getpid():
            from rosbags.highlevel import AnyReader
            from rosbags.typesys import Stores, get_typestore

            try:
                # ROS 2 bags before Iron hold no message definitions: the standard
                # messages read here have not changed since, so the latest store fits.
                reader = AnyReader([self.path], default_typestore=get_typestore(Stores.LATEST))
                reader.open()
            except FileNotFoundError as err:
                raise SceneError(f"{self.path}: missing") from err
            except Exception as err:  # noqa: BLE001 - rosbags, apsw and lz4 raise their own types
                raise SceneError(f"{self.path}: not a readable ROS bag ({_one_line(err)})") from err
            self._reader, self._pid = reader, os.getpid()
        return self._reader

    def topics(self) -> dict[str, Topic]:
        """Every topic with a known message type, by name."""
        with self._lock:
            reader = self._open()
            return {
                name: Topic(name, info.msgtype, info.msgcount)
                for name, info in reader.topics.items()
                if info.msgtype is not None
            }

    def _connections(self, reader: Any, topics: Sequence[str]) -> list[Any]:
        wanted = set(topics)
        return [c for c in reader.connections if c.topic in wanted]

    def _deserialize(self, reader: Any, raw: bytes, msgtype: str) -> tuple[Any, str | None]:
        try:
            return reader.deserialize(raw, msgtype), None
        except Exception as err:  # noqa: BLE001 - a corrupt message: skipped, not fatal
            return None, _one_line(err)

    def first(self, topic: str) -> Message | None:
        """The first message of ``topic`` (None when it has none)."""
        return next(self.scan([topic]), None)

    def scan(self, topics: Sequence[str]) -> Iterator[Message]:
        """The messages of ``topics`` in bag-time order, each deserialised (or with its
        error). The reader lock is held between messages only, so this may be stopped
        early; it must not be interleaved with :meth:`fetch` in the same thread."""
        with self._lock:
            reader = self._open()
            conns = self._connections(reader, topics)
        if not conns:
            return
        seen: dict[tuple[str, int], int] = {}
        try:
            for conn, log_ns, raw in reader.messages(connections=conns):
                key = (conn.topic, log_ns)
                ordinal = seen[key] = seen.get(key, -1) + 1
                msg, error = self._deserialize(reader, raw, conn.msgtype)
                yield Message(conn.topic, log_ns, ordinal, msg, error)
        except SceneError:
            raise
        except Exception as err:  # noqa: BLE001 - a truncated or corrupt storage file
            raise SceneError(f"{self.path}: unreadable ({_one_line(err)})") from err

    def fetch(self, topic: str, log_ns: int, ordinal: int) -> Any:
        """The message of ``topic`` at bag time ``log_ns`` (the ``ordinal``-th there),
        read again: the storage's time index finds it without reading the others."""
        with self._lock:
            reader = self._open()
            conns = self._connections(reader, [topic])
            try:
                for n, (conn, _, raw) in enumerate(
                    reader.messages(connections=conns, start=log_ns, stop=log_ns + 1)
                ):
                    if n == ordinal:
                        msg, error = self._deserialize(reader, raw, conn.msgtype)
                        if error is not None:
                            raise SceneError(f"{self.path}: {topic} at {log_ns} ns: {error}")
                        return msg
            except SceneError:
                raise
            except Exception as err:  # noqa: BLE001 - a storage file changed or truncated
                raise SceneError(f"{self.path}: unreadable ({_one_line(err)})") from err
        raise SceneError(f"{self.path}: {topic} has no message at {log_ns} ns any more")


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split()) or type(err).__name__
    return text if len(text) <= 200 else text[:197] + "..."


def stamp_ns(msg: Any) -> int:
    """A message's ``header.stamp`` in ns (ROS 1 and ROS 2 stamps alike)."""
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def frame_name(frame: str) -> str:
    """A tf frame id as tf2 compares it: ROS 1's leading slash dropped."""
    return frame.lstrip("/")
