"""Where ``re0 live`` takes its frames from: a scan folder that is still being written
(:class:`GrowingFolder`), or a finished scan or bag read in capture order.

A frame of a growing folder counts once the layout lists it and its colour, depth and
pose files have all kept their size and modification time over one poll and were last
written at least a poll ago: a capture app or a robot writing a file is never read
halfway, even one that pauses within a file for up to a poll. Frames are taken in capture order,
so the frame step and the key-frame rule pick what ``re0 segment`` picks on the full
folder.
"""

from __future__ import annotations

import dataclasses
import os
import time
import warnings
from collections.abc import Iterator
from pathlib import Path

from re0.config import RunConfig
from re0.registry import SCAN_LAYOUTS
from re0.scene.build import build_scene
from re0.scene.files import point_cloud_or_none
from re0.scene.listing import FrameEntry, FrameListing
from re0.scene.readers import ReadScene, detect_format
from re0.scene.types import Frame, Scene, SceneError


def _stamp(path: object) -> tuple[int, int] | None:
    """(size, mtime_ns) of a file, None if missing (a FrameBlob inside a container is
    as complete as its container)."""
    if not isinstance(path, Path):
        return (0, 0)
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_size, st.st_mtime_ns)


class GrowingFolder:
    """The frames of a scan folder as they are written.

    :meth:`poll` lists the folder and returns the frames that became ready since the
    last call, in capture order; :meth:`load` reads one (the frames read lazily, as in
    any scan). ``scene`` is the scan as listed so far (None before its first frame).
    """

    def __init__(self, root: Path, config: RunConfig) -> None:
        self.root = Path(root)
        read = dataclasses.replace(config.read, min_frames=0)  # the count is not known
        self.read, self.source = read, config.source
        self.poll_s = config.live.poll_s
        self.scene: ReadScene | None = None
        self._stamps: dict[int, tuple[object, ...]] = {}
        self._done: set[int] = set()
        self._cloud_stamp: tuple[int, int] | None = None
        self._format = self.source.format
        self.waiting_for: str | None = None
        """Why nothing is listed yet (no layout recognised, no intrinsics...), if so."""

    def _listing(self) -> FrameListing | None:
        try:
            fmt = self.source.format if self.source.format != "auto" else detect_format(self.root)
            listing = SCAN_LAYOUTS.get(fmt).list_frames(self.root, self.read, self.source)
        except SceneError as err:
            self.waiting_for = str(err)
            return None
        self.waiting_for = None
        self._format = fmt
        return listing

    def _ready(self, entries: list[FrameEntry]) -> list[FrameEntry]:
        """The longest prefix of ``entries`` whose files all exist and kept their stamps
        since the last poll."""
        ready: list[FrameEntry] = []
        blocked = False
        # Written within the last poll: maybe paused halfway, even if unchanged since.
        recent = time.time_ns() - int(self.poll_s * 1e9)
        for e in entries:  # every entry's stamp is noted, also past the first unready one
            stamp = tuple(_stamp(p) for p in (e.color, e.depth, e.pose_file) if p is not None)
            before = self._stamps.get(e.fid)
            self._stamps[e.fid] = stamp
            fresh = any(s is not None and s[1] > recent for s in stamp)
            blocked = blocked or None in stamp or stamp != before or fresh
            if not blocked:
                ready.append(e)
        return ready

    def poll(self) -> list[int]:
        """The ids of the frames that became ready, in order."""
        listing = self._listing()
        if listing is None:
            return []
        ready = self._ready(listing.entries)
        if not ready:
            return []
        cameras = listing.cameras
        if self.source.intrinsics is not None:
            from re0.scene.listing import colour_camera

            cameras = colour_camera(self.source.intrinsics)
        if cameras is None:
            self.waiting_for = f"{self.root}: no camera intrinsics yet (or give --intrinsics)"
            return []
        # Poses read at an earlier poll are not read again (a long capture's pose files).
        known = self.scene.poses or {} if self.scene is not None else {}
        ready = [dataclasses.replace(e, pose=known[e.fid]) if e.fid in known else e for e in ready]
        sub = dataclasses.replace(listing, entries=ready)
        with warnings.catch_warnings():  # skipped frames: counted once, by the caller
            warnings.simplefilter("ignore")
            try:
                scene = build_scene(
                    sub, self.read, cameras, self.source.depth_scale or listing.depth_scale
                )
            except SceneError:
                return []
        cloud = None
        if not listing.find_cloud:
            cloud = listing.cloud
        else:
            try:
                cloud = listing.cloud or point_cloud_or_none(listing.root, listing.name, None)
            except SceneError:
                cloud = None  # several candidates while they are written: none yet
        # A cloud counts once it kept its stamp over a poll, as a frame's files must.
        stamp = _stamp(cloud) if cloud is not None else None
        stable = cloud is not None and stamp is not None and stamp == self._cloud_stamp
        self._cloud_stamp = stamp
        cloud = cloud if stable else None
        base = {f.name: getattr(scene, f.name) for f in dataclasses.fields(Scene)}
        self.scene = ReadScene(**base, format=self._format, fused=cloud is None, cloud_path=cloud)
        new = [f for f in scene.frame_ids if f not in self._done]
        self._done.update(new)
        return new

    def load(self, fid: int) -> Frame:
        if self.scene is None:
            raise SceneError(f"{self.root}: frame {fid} is not listed yet")
        return self.scene.load_frame(fid)


def scan_frames(scene: Scene) -> Iterator[tuple[int, Frame | SceneError]]:
    """A finished scan's (or bag's) frames in order; a frame that cannot be read comes
    as its error, so the caller skips it and goes on."""
    for fid in scene.frame_ids:
        try:
            yield fid, scene.load_frame(fid)
        except SceneError as err:
            yield fid, err
