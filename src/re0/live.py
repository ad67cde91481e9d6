"""Live segmentation: frames one at a time, the instances at any moment, the final
result when the scan ends (:class:`Segmenter`, behind ``re0 live``).

The paper's per-frame stages are online already: a frame's masks are projected onto
the cloud, aligned against the running labels (Alg. 1) and voted (Eq. 2), and nothing
of the frame is kept but its sparse observation. :meth:`Segmenter.add_frame` runs
exactly those (:class:`re0.pipeline.FrameLifter`, the offline frame loop's own code);
:meth:`Segmenter.snapshot` runs the end stages (:func:`re0.pipeline.end_stages`) on
what is there without touching it; :meth:`Segmenter.finish` runs them once more, with
the superpoints, and the semantics and outputs of :func:`re0.run.write_run`. Fed every
frame of a scan that has a cloud, ``finish`` gives what :func:`re0.segment_scene`
gives on that scan, byte for byte (``tests/test_live.py``).

Without a cloud the cloud grows from the depth frames (:class:`re0.live_cloud.
GrowingCloud`, the mesh-free path's fusion); ``finish`` keeps the voxels the offline
fusion keeps (seen by ``fuse.min_views`` frames), so the final cloud is the offline
one, while the votes are those each frame cast on the cloud as it was then.
"""

from __future__ import annotations

import copy
import time
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from re0.config import RunConfig
from re0.lift.merge import FrameObservation
from re0.lift.votes import VoteTable
from re0.live_config import LiveConfig
from re0.outputs import Result, Summary
from re0.pipeline import FrameChange, FrameLifter, SegmentResult, end_stages, new_seconds
from re0.scene.readers import ReadScene
from re0.scene.types import Frame, Scene, SceneError

__all__ = ["LiveConfig", "Segmenter", "FrameChange"]


@dataclass
class _Kept:
    """What finish needs of a lifted frame: its id and the pose it was lifted with (the
    frame itself only when it cannot be read again)."""

    index: int
    pose: np.ndarray
    frame: Frame | None = None


@dataclass
class LiveStats:
    """Counts and the last frame's timings, for a status line."""

    frames: int = 0
    skipped: int = 0
    queued: int = 0
    last_masks_s: float = 0.0
    last_3d_s: float = 0.0
    seconds: dict[str, float] = field(default_factory=dict)


class Segmenter:
    """Segment a scan frame by frame.

    Parameters
    ----------
    config : RunConfig, optional
        The run's settings (``live`` for the live-only ones). ``refine_poses`` "auto"
        checks the poses against the cloud on the frames ``cloud`` already lists, if it
        is a Scene with frames; "on" refines every frame (a cloud is needed).
    cloud : Scene, (points, colors) or None
        The point cloud the instances are made of: a :class:`re0.Scene` (its frames,
        read again lazily, give the semantics their crops), an array pair, or None to
        grow one from the depth frames.
    load_frame : callable, optional
        Reads a frame again by its index, for the crops and pictures at the end (a
        Scene's own ``load_frame`` by default). Without one, every lifted frame is kept
        in memory until :meth:`finish`.
    name, root : optional
        The scene's name and folder (a Scene's own by default).

    Examples
    --------
    >>> import re0                                                  # doctest: +SKIP
    >>> scene = re0.open_scene("../shared/data/scene0470_00")       # doctest: +SKIP
    >>> seg = re0.Segmenter(re0.RunConfig(masks="oracle"), cloud=scene)  # doctest: +SKIP
    >>> for frame in scene.frames():                                # doctest: +SKIP
    ...     changes = seg.add_frame(frame)
    >>> seg.snapshot().n_instances                                  # doctest: +SKIP
    >>> result = seg.finish("out/live")                             # doctest: +SKIP
    """

    def __init__(
        self,
        config: RunConfig | None = None,
        cloud: Scene | tuple[np.ndarray, np.ndarray] | None = None,
        *,
        load_frame: Callable[[int], Frame] | None = None,
        name: str | None = None,
        root: Path | str | None = None,
        quiet: bool = True,
    ) -> None:
        from re0.masks.providers import default_masks, make_provider, provider_spec
        from re0.run import pose_check

        self.given = RunConfig.from_dict(config.to_dict()) if config is not None else RunConfig()
        cfg = copy.deepcopy(self.given)
        if cfg.refine_poses == "on":
            cfg.registration.enabled = True
        cfg.superpoints.cache = cfg.superpoints.cache and cfg.cache
        self.cfg = cfg
        self.spec = cfg.masks or default_masks()
        provider_spec(self.spec)
        self.quiet = quiet
        self.seconds = new_seconds(cfg)
        self.stats = LiveStats(seconds=self.seconds)
        given_scene = cloud if isinstance(cloud, Scene) else None
        self._grow = None
        if cloud is None:
            from re0.live_cloud import GrowingCloud

            self._grow = GrowingCloud(cfg.source.fuse)
            points = np.zeros((0, 3), np.float32)
            colors = np.zeros((0, 3), np.uint8)
            if cfg.registration.enabled:
                warnings.warn("refine_poses on needs a point cloud: a growing one is not "
                              "refined against", stacklevel=2)  # fmt: skip
                cfg.registration.enabled = False
        elif isinstance(cloud, Scene):
            points, colors = cloud.points, cloud.colors
        else:
            points, colors = np.asarray(cloud[0]), np.asarray(cloud[1])
        points = np.ascontiguousarray(points, dtype=np.float32)
        self.scene = _scene_view(given_scene, points, colors, name, root, self._load_kept)
        # The scan's folder, which OUT must not be in (none known for frames from code).
        self._root = root if root is not None else (given_scene.root if given_scene else None)
        self._load_frame = load_frame or (given_scene.load_frame if given_scene else None)
        self.pose_offset: dict[str, Any] | None = None
        check_s: dict[str, float] = {}
        if given_scene is not None and given_scene.frame_ids and points.size:
            self.pose_offset, check_s = pose_check(given_scene, cfg)
        self._before_seconds = {"open": 0.0, **check_s}
        self.provider = make_provider(self.spec, given_scene or self.scene, cfg, cache=cfg.cache)
        self.lifter = FrameLifter(points, cfg, self.seconds)
        self._register = None
        if cfg.registration.enabled:
            from re0.pipeline import frame_registration

            self._register = frame_registration(points, cfg.registration, self.seconds)
        self._kept: list[_Kept] = []
        self._by_index: dict[int, _Kept] = {}
        self._queue: list[Frame] = []
        self._pool = ThreadPoolExecutor(max_workers=1)
        # The cloud's superpoints (point graph or mesh segments, cached on disk) on a
        # second thread from the start: the first snapshot after them uses them.
        self._superpoints: Future[tuple[np.ndarray | None, str]] | None = None
        if self._grow is None and cfg.superpoints.enabled and points.size:
            self._superpoints = self._pool.submit(self._cloud_superpoints)

    # ------------------------------------------------------------------ frames in

    @property
    def frame_ids(self) -> list[int]:
        """The frames lifted so far, in order."""
        return [k.index for k in self._kept]

    def add_frame(self, frame: Frame) -> list[FrameChange]:
        """Run the masks and the per-frame 3D stages on ``frame``.

        Returns what changed, one :class:`~re0.pipeline.FrameChange` per frame lifted by
        this call: none while a frame waits for its batch-mates (``live.batch``) or when
        it is skipped (``live.revisit``), several when a batch completes.
        """
        if self._revisits(frame.pose):
            self.stats.skipped += 1
            return []
        self._queue.append(frame)
        size = max(1, int(self.provider.frames_per_encoder)) if self.cfg.live.batch else 1
        self.stats.queued = len(self._queue)
        if len(self._queue) < size:
            return []
        return self.flush()

    def flush(self) -> list[FrameChange]:
        """Lift the frames waiting for batch-mates now (the end of a scan)."""
        from re0.masks.hygiene import clean_labels
        from re0.pipeline import check_shapes, predict

        batch, self._queue = self._queue, []
        self.stats.queued = 0
        if not batch:
            return []
        t0 = time.perf_counter()
        labels = predict(self.provider, batch)
        masks_s = time.perf_counter() - t0
        self.seconds["masks"] += masks_s
        check_shapes(self.provider, batch, labels)
        changes = []
        for frame, lab in zip(batch, labels, strict=True):
            t1 = time.perf_counter()
            clean = clean_labels(lab, frame.depth, frame.intrinsics, self.cfg.hygiene)
            pose = frame.pose if self._register is None else self._register(frame)
            if self._grow is not None:
                self._grow_cloud(replace(frame, pose=pose))
            change = self.lifter.lift(frame, clean, pose)
            kept = _Kept(frame.index, pose, None if self._load_frame else frame)
            self._kept.append(kept)
            self._by_index[frame.index] = kept
            self.stats.frames += 1
            self.stats.last_3d_s = time.perf_counter() - t1
            change.seconds = {
                "masks": masks_s / len(batch),
                "batch": masks_s,
                "3d": self.stats.last_3d_s,
            }
            changes.append(change)
        self.stats.last_masks_s = masks_s / len(batch)
        return changes

    def _grow_cloud(self, frame: Frame) -> None:
        assert self._grow is not None
        t0 = time.perf_counter()
        self._grow.add(frame)
        points, _ = self._grow.points()
        self.lifter.points = points
        _grow_votes(self.lifter.votes, points.shape[0])
        self.seconds["project"] += time.perf_counter() - t0

    def _revisits(self, pose: np.ndarray) -> bool:
        rule = self.cfg.live.revisit
        if rule is None or not self._kept:
            return False
        poses = np.stack([k.pose for k in self._kept])
        dist = np.linalg.norm(poses[:, :3, 3] - pose[:3, 3], axis=1)
        cos = (np.einsum("ij,kij->k", pose[:3, :3], poses[:, :3, :3]) - 1.0) / 2.0
        near = (dist < rule[0]) & (cos > np.cos(np.radians(rule[1])))
        return bool(near.any())

    # ------------------------------------------------------------------ results out

    def snapshot(self) -> Result:
        """The instances of the frames lifted so far, as a :class:`~re0.outputs.Result`
        in memory (no semantics, no files): the end stages on a copy of the state, with
        the cloud's superpoints once they are ready."""
        result, points, _ = self._snapshot()
        return _memory_result(result, self.scene.name, self.spec, self.given, points)

    def _snapshot(self) -> tuple[SegmentResult, np.ndarray, np.ndarray]:
        """The end stages on the state so far, and the cloud they label."""
        segments: tuple[np.ndarray | None, str] = (None, "off")
        if self._superpoints is not None and self._superpoints.done():
            segments = self._superpoints.result()
        lifter, points, colors, _ = self._state()
        return self._end(lifter, segments, points, colors, count=False), points, colors

    @property
    def grown(self) -> bool:
        """Whether the cloud grows from the depth frames (none was given)."""
        return self._grow is not None

    @property
    def queued(self) -> int:
        """Frames waiting for their batch-mates."""
        return len(self._queue)

    @property
    def queued_ids(self) -> list[int]:
        """Their ids, in order."""
        return [f.index for f in self._queue]

    def write_snapshot(self, out: Path | str) -> Result:
        """:meth:`snapshot` written into ``out`` atomically as ``re0 segment`` writes it,
        without semantics or camera views (what ``re0 live`` refreshes OUT with)."""
        from re0.outputs import check_out_dir, probe_out_dir
        from re0.run import write_run

        out = probe_out_dir(Path(out))
        check_out_dir(out, self.scene.name, self._root)
        result, points, colors = self._snapshot()
        scene = replace(self.scene, points=points, colors=colors, frame_ids=self.frame_ids)
        return write_run(
            out, scene, result, self.cfg, self.given, self.spec,
            embedder=None, vocab=None, seconds=dict(self._before_seconds),
            pose_offset=self.pose_offset, views=False,
        )  # fmt: skip

    def finish(self, out: Path | str, *, embedder: Any = "config", views: bool = True) -> Result:
        """Lift the waiting frames, run the end stages with the superpoints, the
        semantics (the config's embedder) and the pictures, and write every output into
        ``out`` atomically, as ``re0 segment`` does; returns ``read_result(out)``."""
        from re0.outputs import check_out_dir, probe_out_dir
        from re0.pipeline import PoseBoard, scene_superpoints
        from re0.run import load_embedder, write_run
        from re0.semantics.labels import make_vocab

        self.flush()
        if not self._kept:
            raise SceneError(f"{self.scene.name}: no frames were lifted: nothing to write")
        out = probe_out_dir(Path(out))
        check_out_dir(out, self.scene.name, self._root)
        lifter, points, colors, new_index = self._state()
        scene = replace(self.scene, points=points, colors=colors, frame_ids=self.frame_ids)
        board = None
        if self.cfg.registration.enabled:
            board = PoseBoard(self.frame_ids, repr(self.cfg.registration))
            for k in self._kept:
                board.post(k.index, k.pose)
            board.close()
        t0 = time.perf_counter()
        if self._grow is not None and self.cfg.live.relift:
            result = self._relift(scene)
        else:
            if self._superpoints is not None:
                self._superpoints.result()  # the graph is in the disk cache now
            segments = scene_superpoints(scene, points, self.cfg.superpoints, board)
            self.seconds["superpoints"] += time.perf_counter() - t0
            result = self._end(lifter, segments, points, colors, count=True)
        self._pool.shutdown(wait=False)
        vocab = make_vocab(self.cfg.vocab)
        spec = self.cfg.embedder if embedder == "config" else embedder
        t0 = time.perf_counter()
        model = load_embedder(spec, self.quiet) if isinstance(spec, str) else spec
        before = dict(self._before_seconds)
        if model is not None:
            before["embedder_load"] = time.perf_counter() - t0
        return write_run(
            out, scene, result, self.cfg, self.given, self.spec,
            embedder=model, vocab=vocab, seconds=before, pose_offset=self.pose_offset,
            views=views,
        )  # fmt: skip

    def _relift(self, scene: Scene) -> SegmentResult:
        """The offline pipeline on the kept frames and the final cloud (``live.relift``);
        its stage times replace the running ones."""
        from re0.pipeline import segment

        result = segment(scene, self.provider, self.cfg, progress=False)
        result.counts["frames_skipped"] = self.stats.skipped
        return result

    def close(self) -> None:
        self._pool.shutdown(wait=False)

    def _end(
        self,
        lifter: FrameLifter,
        segments: tuple[np.ndarray | None, str],
        points: np.ndarray,
        colors: np.ndarray | None,
        *,
        count: bool,
    ) -> SegmentResult:
        """The end stages on ``lifter`` (left as it was); their times go into the run's
        only when ``count`` (a snapshot's are its own)."""
        from re0.pipeline import scene_grids

        counts = {"frames": len(self._kept), "frames_skipped": self.stats.skipped}
        saved = lifter.seconds
        lifter.seconds = saved if count else dict(saved)
        try:
            return end_stages(
                lifter, segments, scene_grids(points, self.cfg), self.frame_ids, counts, colors
            )
        finally:
            lifter.seconds = saved

    def _state(self) -> tuple[FrameLifter, np.ndarray, np.ndarray, np.ndarray | None]:
        """The lifter the end stages read, and the cloud: for a grown cloud, the offline
        cloud with votes and observations moved onto it (a new lifter)."""
        if self._grow is None:
            return self.lifter, self.lifter.points, self.scene.colors, None
        points, colors, new_index = self._grow.final()
        lifter = FrameLifter(points, self.cfg, dict(self.seconds))
        old = self.lifter
        src = np.flatnonzero(new_index >= 0)  # running indices kept, to key order
        lifter.votes.labels[new_index[src]] = old.votes.labels[src]
        lifter.votes.best[new_index[src]] = old.votes.best[src]
        lifter.votes.table = old.votes.table
        lifter.next_id = old.next_id
        lifter.observations = [_moved(o, new_index) for o in old.observations]
        return lifter, points, colors, new_index

    def _cloud_superpoints(self) -> tuple[np.ndarray | None, str]:
        """The superpoints a snapshot uses: the cloud's own (segs.json, mesh segments or
        the point graph), never the TSDF, which needs every frame."""
        from re0.pipeline import scene_superpoints

        cfg = replace(self.cfg.superpoints, fused_segments=False)
        return scene_superpoints(self.scene, self.lifter.points, cfg)

    def _load_kept(self, index: int) -> Frame:
        """A lifted frame again, for the crops and pictures, with the pose it was lifted
        with."""
        kept = self._by_index.get(index)
        if kept is None:
            raise SceneError(f"{self.scene.name}: frame {index} was not lifted")
        if kept.frame is not None:
            return kept.frame
        assert self._load_frame is not None
        return replace(self._load_frame(index), pose=kept.pose)


def _grow_votes(votes: VoteTable, n: int) -> None:
    """Extend the per-point arrays of ``votes`` to ``n`` points (new ones unvoted)."""
    extra = n - votes.labels.shape[0]
    if extra > 0:
        votes.labels = np.concatenate([votes.labels, np.zeros(extra, np.int32)])
        votes.best = np.concatenate([votes.best, np.zeros(extra, np.int32)])


def _moved(o: FrameObservation, new_index: np.ndarray) -> FrameObservation:
    """An observation on the running cloud moved onto the final one (dropped points out)."""
    idx = new_index[o.index]
    keep = idx >= 0
    order = np.argsort(idx[keep], kind="stable")  # observations list points ascending
    pick = np.flatnonzero(keep)[order]
    return FrameObservation(
        o.frame, idx[pick].astype(o.index.dtype), o.mask[pick], o.pixel[pick], o.camera, o.up
    )


def _scene_view(
    scene: Scene | None,
    points: np.ndarray,
    colors: np.ndarray,
    name: str | None,
    root: Path | str | None,
    load: Callable[[int], Frame],
) -> ReadScene:
    """The Scene the end stages, semantics and pictures read: the given one's name,
    root, faces and layout, with frames read through ``load``."""
    return ReadScene(
        name=name or (scene.name if scene else "live"),
        root=Path(root) if root is not None else (scene.root if scene else Path("live")),
        points=points,
        colors=np.asarray(colors, np.uint8),
        frame_ids=[],
        load_frame=load,
        faces=scene.faces if scene is not None else None,
        format=str(getattr(scene, "format", "live")),
        fused=bool(getattr(scene, "fused", scene is None)),
        cloud_path=getattr(scene, "cloud_path", None),
    )


def _memory_result(
    result: SegmentResult, name: str, spec: str, given: RunConfig, points: np.ndarray
) -> Result:
    """A Result of the 3D stages alone, without writing: class 0 and the 3D scores."""
    k = result.n_instances
    arrays = {
        "point_instance": result.point_instance.astype(np.int32),
        "scores": result.scores.astype(np.float32),
        "labels": np.zeros(k, np.int32),
        "frame_ids": np.asarray(result.frame_ids, np.int32),
        "unions": result.unions,
    }
    summary = Summary(
        scene=name,
        masks=spec,
        counts=result.counts,
        superpoints=result.superpoints,
        seconds=dict(result.seconds),
        config=given.to_dict(),
    )
    return Result(
        arrays["point_instance"], arrays["scores"], arrays["labels"], None, summary, arrays,
        Path(""),
    )  # fmt: skip


def feed(segmenter: Segmenter, frames: Sequence[Frame]) -> list[FrameChange]:
    """Every frame of ``frames`` through ``segmenter``, then the waiting ones."""
    changes = []
    for f in frames:
        changes += segmenter.add_frame(f)
    return changes + segmenter.flush()
