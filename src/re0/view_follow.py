"""Reading OUT for ``re0 view``: once (:func:`load_result`), or whenever it is refreshed
(:class:`Follower`, ``re0 view OUT --follow``).

An output folder is committed atomically (:func:`re0.outputs.write_segmentation`):
``summary.json`` is removed first and renamed into place last, so a ``summary.json``
whose (mtime_ns, size, inode) changed stands for a complete new set of files. Polling
that stamp needs no dependency (inotify would) and works on any filesystem, network
mounts included; one ``stat`` per poll costs nothing next to a reload.
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Generic, TypeVar

import numpy as np

from re0.outputs import instance_names, read_result
from re0.scene.ply import read_ply
from re0.scene.types import SceneError


@dataclass
class ViewData:
    """A result folder, loaded.

    Attributes
    ----------
    scene : str
    points : (N, 3) float32
    point_instance : (N,) int32
        1..K, 0 = none.
    scores : (K,) float32
    labels : (K,) int64
        Class id per instance (0 = unknown).
    label_names : list of str
        Name of each instance's label ("" when unknown).
    rgb : (N, 3) uint8 or None
        The scan's own colours, when the cloud they belong to is at hand.
    features : (K, D) float32 or None
        L2-normalised instance embeddings, None before semantics.
    embedder : str or None
        Embedder spec recorded in ``summary.json``.
    frames : int or None
        Frames the run read (``summary.json``'s counts; None when not recorded).
    """

    scene: str
    points: np.ndarray
    point_instance: np.ndarray
    scores: np.ndarray
    labels: np.ndarray
    label_names: list[str]
    rgb: np.ndarray | None
    features: np.ndarray | None
    embedder: str | None
    frames: int | None = None

    @property
    def n_instances(self) -> int:
        return int(self.scores.shape[0])


def load_result(out: Path | str) -> ViewData:
    """:func:`re0.outputs.read_result` plus the positions of the instance PLY and, where
    the cloud they belong to is at hand, the scan's own colours.

    Raises
    ------
    SceneError
        One line naming the missing or broken file.
    """
    out = Path(out)
    res = read_result(out)
    scene = res.summary.scene
    # Positions: the cloud the outputs index. The instance PLY always has them; the
    # fused PLY (mesh-free scans) or the scan's own cloud adds the scan colours.
    ply = out / f"{scene}_instances.ply"
    points, _ = read_ply(ply)
    if points.shape[0] != res.point_instance.shape[0]:
        raise SceneError(
            f"{ply}: {points.shape[0]} points, instances.npz has {res.point_instance.shape[0]}"
        )
    rgb = None
    for cand in (out / f"{scene}_fused.ply", Path(res.summary.point_cloud)):
        if cand.name and cand.is_file():
            try:
                p, c = read_ply(cand)
            except SceneError:
                continue
            if p.shape == points.shape:
                rgb = c
                break
    labels = res.labels.astype(np.int64)
    return ViewData(
        scene=scene,
        points=points.astype(np.float32),
        point_instance=res.point_instance.astype(np.int32),
        scores=res.scores.astype(np.float32),
        labels=labels,
        label_names=instance_names(labels, res.summary.instances),
        rgb=rgb,
        features=None if res.features is None else res.features.astype(np.float32),
        embedder=res.summary.embedder,
        frames=res.summary.counts.get("frames"),
    )


T = TypeVar("T")
Stamp = tuple[int, int, int]

READ_ERRORS = (SceneError, OSError, ValueError)
"""What a read of a folder in the middle of a refresh, or of a damaged one, raises
(the readers turn what they know into SceneError; the rest is the unforeseen)."""


def summary_stamp(out: Path) -> Stamp | None:
    """(mtime_ns, size, inode) of ``out/summary.json``; None while there is none."""
    try:
        st = (out / "summary.json").stat()
    except OSError:  # missing, or out is no folder (yet)
        return None
    return (st.st_mtime_ns, st.st_size, st.st_ino)


def warn_stderr(message: str) -> None:
    print(f"re0 view: {message}", file=sys.stderr, flush=True)


class Follower(Generic[T]):
    """Look at ``out`` every ``interval`` seconds (on a daemon thread, :meth:`start`);
    hand each newly complete result, read by ``load``, to ``apply``.

    A read that fails (a refresh in progress, a damaged file) leaves what ``apply`` got
    last in place and is tried again on the next poll; each distinct error is reported
    once through ``warn``, and only when ``summary.json`` did not change during the
    read (a change means a refresh overtook the read: no fault to report).

    Parameters
    ----------
    out : Path
    load : callable
        ``load(out)``: the result, or one of :data:`READ_ERRORS`.
    apply : callable
        Receives each new result.
    interval : float
        Seconds between polls.
    since : Stamp or None
        The stamp of the result already shown (None: read the first one there is).
    warn : callable, optional
        One line per distinct error (default: ``re0 view: ...`` on stderr).

    Attributes
    ----------
    since : Stamp or None
        The stamp of the result handed to ``apply`` last.
    warned : set of str
        The errors reported so far.
    """

    def __init__(
        self,
        out: Path,
        load: Callable[[Path], T],
        apply: Callable[[T], None],
        *,
        interval: float,
        since: Stamp | None = None,
        warn: Callable[[str], None] = warn_stderr,
    ) -> None:
        self.out = Path(out)
        self.load, self.apply, self.interval, self.warn = load, apply, interval, warn
        self.since = since
        self.warned: set[str] = set()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def warn_once(self, message: str) -> None:
        # A live run refreshes every few seconds: a lasting fault would print a line each
        # poll, drowning the terminal.
        if message not in self.warned:
            self.warned.add(message)
            self.warn(message)

    def poll(self) -> bool:
        """Look once; True when a new result was read and applied."""
        now = summary_stamp(self.out)
        if now is None or now == self.since:
            return False
        try:
            data = self.load(self.out)
        except READ_ERRORS as err:
            if summary_stamp(self.out) == now:
                keep = "waiting" if self.since is None else "showing the previous result"
                self.warn_once(f"{err} ({keep}; trying again)")
            return False
        if summary_stamp(self.out) != now:
            return False  # rewritten while being read: the files may mix two sets
        self.since = now
        self.apply(data)
        return True

    def wait_first(self, stop: threading.Event | None = None) -> bool:
        """Poll until a first result is applied (saying once that it waits when there is
        no ``summary.json`` yet); False when ``stop`` was set first."""
        stop = stop or threading.Event()
        if summary_stamp(self.out) is None:
            self.warn(f"waiting for {self.out / 'summary.json'} ...")
        while not self.poll():
            if stop.wait(self.interval):
                return False
        return True

    def start(self) -> Follower[T]:
        self._thread = threading.Thread(target=self._run, name="re0-view-follow", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(self.interval):
            try:
                self.poll()
            except Exception as err:  # the thread must outlive one bad refresh: following
                # would otherwise stop without a word while the page looks alive
                self.warn_once(f"refresh failed ({type(err).__name__}: {err})")

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=10)
