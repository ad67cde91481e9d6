"""The 3D pipeline: frames -> masks -> projection -> alignment + votes -> merge -> filter.

Frames stream through once; each frame leaves only its sparse observation (visible
point indices, their mask ids and pixels) behind for the merge module.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from tqdm import tqdm

from re0.arrays import PointGrid, unique_ids
from re0.config import RunConfig
from re0.lift.affinity import cluster_superpoints, merged_fragments, superpoint_pairs
from re0.lift.align import AlignConfig, align
from re0.lift.filter import (
    fill_grid,
    fill_unassigned,
    filter_small,
    relabel,
    size_prior,
)
from re0.lift.merge import (
    FrameObservation,
    frame_table,
    instance_scores,
    mean_visibility,
    merge_instances,
    pair_views,
)
from re0.lift.planes import detach_from_planes
from re0.lift.projection import project
from re0.lift.registration import RegistrationConfig, refine_pose, start_pose
from re0.lift.superpoints import (
    SuperpointConfig,
    cached_fused_segments,
    cached_superpoints,
    read_segs_json,
    smooth_labels,
)
from re0.lift.unions import contact_grid, union_proposals
from re0.lift.votes import VoteTable
from re0.masks.base import MaskProvider
from re0.masks.hygiene import clean_labels
from re0.scene.types import Frame, Scene, SceneError

LIFT_STAGES = ("register", "project", "align", "superpoints", "merge", "planes", "filter", "unions")
"""The 3D stages' keys in ``SegmentResult.seconds`` (besides ``read`` and ``masks``)."""


@dataclass
class SegmentResult:
    """What the 3D stages produce for one scene.

    Attributes
    ----------
    point_instance : (N,) int32
        Instance per point, 1..K, 0 = none. Instances are numbered by descending score.
    scores : (K,) float64
        Confidence of each instance (row k-1 for instance k).
    observations : list of FrameObservation
        The sparse per-frame projections, for later stages (features).
    frame_ids : list of int
        Scene frame id of each observation's ``frame`` position.
    unions : (M, 2) int32
        Union proposals (``lift/unions.py``): the points of instances ``a`` and ``b``
        together, a further, lower-scored prediction; none in ``--method paper``.
    union_scores : (M,) float64
    union_weights : (M,) float64
        The view weight in each union's score (``UnionConfig.view_weight``), kept so the
        export can rank the unions from the submission's confidences the same way.
    seconds : dict
        Wall time per stage.
    counts : dict
        Sizes worth reporting (frames, points, instances before/after merge...).
    """

    point_instance: np.ndarray
    scores: np.ndarray
    observations: list[FrameObservation]
    frame_ids: list[int]
    seconds: dict[str, float]
    counts: dict[str, int]
    unions: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int32))
    union_scores: np.ndarray = field(default_factory=lambda: np.zeros(0))
    union_weights: np.ndarray = field(default_factory=lambda: np.zeros(0))
    superpoints: str = "off"
    """Where the superpoints came from: one of :data:`SUPERPOINT_SOURCES`."""

    @property
    def n_instances(self) -> int:
        return int(self.scores.shape[0])


def _frames_timed(scene: Scene, seconds: dict[str, float]) -> Iterator[Frame]:
    for fid in scene.frame_ids:
        t0 = time.perf_counter()
        frame = scene.load_frame(fid)
        seconds["read"] += time.perf_counter() - t0
        yield frame


def _batches(frames: Iterator[Frame], size: int) -> Iterator[list[Frame]]:
    batch: list[Frame] = []
    for f in frames:
        batch.append(f)
        if len(batch) == size:
            yield batch
            batch = []
    if batch:
        yield batch


def predict(provider: MaskProvider, frames: list[Frame]) -> list[np.ndarray]:
    if len(frames) > 1:
        return list(provider.predict_batch(frames))
    return [provider(f) for f in frames]


def check_shapes(provider: MaskProvider, frames: list[Frame], labels: list[np.ndarray]) -> None:
    """A provider's label images must match their frames' size."""
    for frame, lab in zip(frames, labels, strict=True):
        if lab.shape != frame.shape:
            got, want = lab.shape, frame.shape
            raise SceneError(
                f"{provider.name}: mask for frame {frame.index} is {got[1]}x{got[0]}, "
                f"expected {want[1]}x{want[0]}"
            )


def realign(
    start: np.ndarray, observations: list[FrameObservation], next_id: int, cfg: AlignConfig
) -> tuple[VoteTable, int]:
    """Another alignment pass over the stored observations, starting from a finished
    labelling: every frame now meets a state that already knows the whole scene, so
    what the first frames got wrong (two objects first seen under one mask) is outvoted.
    Needs no frame decoding and no projection."""
    votes = VoteTable(start.shape[0])
    votes.labels[:] = start
    for o in observations:
        aligned, next_id = align(votes.labels[o.index], o.mask, next_id, cfg, votes.best[o.index])
        votes.add(o.index, aligned)
    return votes, next_id


def predict_frames(scene: Scene, provider: MaskProvider) -> Iterator[tuple[Frame, np.ndarray]]:
    """Frames with their label images, in chunks the provider prefers."""
    size = max(1, int(provider.frames_per_encoder))
    for batch in _batches(scene.frames(), size):
        yield from zip(batch, predict(provider, batch), strict=True)


#: Where a scene's superpoints came from (``SegmentResult.superpoints``).
SUPERPOINT_SOURCES = ("off", "segs.json", "mesh segments", "point graph", "tsdf segments")


def scene_superpoints(
    scene: Scene,
    points: np.ndarray,
    config: SuperpointConfig,
    poses: PoseBoard | None = None,
) -> tuple[np.ndarray | None, str]:
    """The scene's superpoints and where they came from (one of
    :data:`SUPERPOINT_SOURCES`): its own ScanNet ``segs.json`` when it ships one for this
    cloud, else ScanNet's segmentation of its mesh, else the point graph, and where the
    cloud is too rough for the graph (every point its own superpoint) the segmentation of
    a TSDF mesh fused from the frames (all cached); None when switched off. With
    ``poses`` the TSDF fuses each frame with the pose posted there (the refined one)."""
    if not config.enabled:
        return None, "off"
    given = read_segs_json(scene.root, scene.name, scene.n_points) if config.use_segs_json else None
    if given is not None:
        return given, "segs.json"
    faces = scene.faces if scene.faces is not None and scene.faces.size else None
    if faces is not None and config.mesh_segments:
        return cached_superpoints(points, scene.colors, config, faces=faces), "mesh segments"
    graph = cached_superpoints(points, scene.colors, config)
    if config.fused_segments and scene.frame_ids and int(graph.max(initial=-1)) + 1 == len(graph):
        load, refined = scene.load_frame, ""
        if poses is not None:
            load, refined = poses.loader(scene.load_frame), poses.key
        fused = cached_fused_segments(
            points, scene.colors, list(scene.frame_ids), load, config,
            poses=scene.poses, refined=refined, read_frame=scene.load_frame,
        )  # fmt: skip
        if fused is not None:
            return fused, "tsdf segments"
    return graph, "point graph"


class PoseBoard:
    """The pose each frame is lifted with, posted by the frame loop as the per-frame
    refinement finds it, for the TSDF on the superpoint thread: its mesh must lie where
    the votes land, so it fuses the frames with the same (refined) poses, reading each
    frame once its pose is there. Frames never posted (the loop stopped) keep the
    scan's pose."""

    def __init__(self, frame_ids: list[int], key: str) -> None:
        self.key = key
        """What the posted poses are (a cache-key part: the refinement's settings)."""
        self._poses: dict[int, Future[np.ndarray | None]] = {f: Future() for f in frame_ids}

    def post(self, frame_id: int, pose: np.ndarray) -> None:
        slot = self._poses.get(frame_id)
        if slot is not None and not slot.done():
            slot.set_result(pose)

    def close(self) -> None:
        """Release every reader still waiting (with the scan's own poses)."""
        for slot in self._poses.values():
            if not slot.done():
                slot.set_result(None)

    def loader(self, load_frame: Callable[[int], Frame]) -> Callable[[int], Frame]:
        def load(frame_id: int) -> Frame:
            pose = self._poses[frame_id].result()
            frame = load_frame(frame_id)
            return frame if pose is None else dataclasses.replace(frame, pose=pose)

        return load


def _smoothing(config: SuperpointConfig, source: str) -> SuperpointConfig:
    """The smoothing's settings for superpoints from ``source``: on TSDF segments,
    well-voted points keep their labels (``fused_keep_votes``)."""
    if source == "tsdf segments":
        return dataclasses.replace(
            config, keep_votes=max(config.keep_votes, config.fused_keep_votes)
        )
    return config


def scene_grids(points: np.ndarray, cfg: RunConfig) -> tuple[PointGrid | None, PointGrid | None]:
    """The cloud's cells for the fill and for the unions' contact test (None where that
    stage is off)."""
    fill = fill_grid(points, cfg.filter.fill_radius) if cfg.filter.fill_radius > 0 else None
    return fill, contact_grid(points, cfg.unions)


#: A frame with its mask-hygiene job and its pose-refinement job (None when off).
_FrameJobs = tuple[Frame, Future[np.ndarray], Future[np.ndarray] | None]


def _cleaned_batches(
    scene: Scene,
    provider: MaskProvider,
    cfg: RunConfig,
    seconds: dict[str, float],
    hygiene: ThreadPoolExecutor,
    register: Callable[[Frame], np.ndarray] | None = None,
) -> Iterator[list[_FrameJobs]]:
    """Batches of frames with their mask hygiene (and, with ``register``, their pose
    refinement) submitted to ``hygiene``, one batch ahead: a batch is yielded only once
    the next one's hygiene is queued, so the second thread cleans batch k + 1 while the
    caller projects and aligns batch k (within one batch its first frame would otherwise
    always wait for its own cleaning)."""
    batch_size = max(1, int(provider.frames_per_encoder))
    ahead: list[_FrameJobs] | None = None
    for batch in _batches(_frames_timed(scene, seconds), batch_size):
        t0 = time.perf_counter()
        label_images = predict(provider, batch)
        seconds["masks"] += time.perf_counter() - t0
        check_shapes(provider, batch, label_images)
        t0 = time.perf_counter()
        jobs = [
            (
                f,
                hygiene.submit(clean_labels, lab, f.depth, f.intrinsics, cfg.hygiene),
                None if register is None else hygiene.submit(register, f),
            )
            for f, lab in zip(batch, label_images, strict=True)
        ]
        seconds["project"] += time.perf_counter() - t0
        if ahead is not None:
            yield ahead
        ahead = jobs
    if ahead is not None:
        yield ahead


def frame_registration(
    points: np.ndarray, config: RegistrationConfig, seconds: dict[str, float]
) -> Callable[[Frame], np.ndarray] | None:
    """The per-frame pose refinement (None when off): a KD-tree over the cloud, built
    here, and a function of a frame that adds its time to ``seconds["register"]``."""
    if not config.enabled:
        return None
    from scipy.spatial import cKDTree

    t0 = time.perf_counter()
    cloud = np.asarray(points, np.float64)
    tree = cKDTree(cloud)
    seconds["register"] += time.perf_counter() - t0

    def register(frame: Frame) -> np.ndarray:
        t1 = time.perf_counter()
        start = start_pose(frame.pose, config)  # the scan-wide correction, if any
        pose = refine_pose(start, frame.depth, frame.intrinsics, tree, cloud, config)
        # On the hygiene thread, beside the main one: this is its own cost, not a wait.
        seconds["register"] += time.perf_counter() - t1
        return pose

    return register


@dataclass
class FrameChange:
    """What lifting one frame changed: the instances it created and those it grew, each
    with the points that joined it in this frame (the ids of the running labelling;
    the end stages renumber them)."""

    frame: int
    created: dict[int, np.ndarray]
    grown: dict[int, np.ndarray]
    seconds: dict[str, float] = field(default_factory=dict)
    """Set by :class:`re0.live.Segmenter`: ``masks`` (the frame's share of its batch's
    mask time), ``batch`` (that batch's whole mask time) and ``3d`` (hygiene, pose
    refinement, cloud growth, projection, alignment, votes)."""


class FrameLifter:
    """The per-frame 3D stages over a fixed cloud (section 3.2: projection, Alg. 1's
    alignment against the running labels, Eq. 2's votes), one frame at a time: what
    :func:`segment`'s frame loop and :class:`re0.live.Segmenter` both run.

    Attributes
    ----------
    votes : VoteTable
    observations : list of FrameObservation
        One sparse observation per lifted frame, in order.
    next_id : int
        The next unused instance id.
    """

    def __init__(self, points: np.ndarray, cfg: RunConfig, seconds: dict[str, float]) -> None:
        self.points = points
        self.cfg = cfg
        self.seconds = seconds
        self.votes = VoteTable(points.shape[0])
        self.observations: list[FrameObservation] = []
        self.next_id = 1

    def lift(self, frame: Frame, labels: np.ndarray, pose: np.ndarray) -> FrameChange:
        """Project ``frame``'s cleaned label image with ``pose``, align and vote."""
        cfg, votes = self.cfg, self.votes
        t0 = time.perf_counter()
        proj = project(self.points, pose, frame.intrinsics, frame.depth, cfg.projection)
        mask = labels[proj.pixel[:, 0], proj.pixel[:, 1]].astype(np.int32)
        t1 = time.perf_counter()
        first_new = self.next_id
        was = votes.labels[proj.index]
        aligned, self.next_id = align(was, mask, self.next_id, cfg.align, votes.best[proj.index])
        votes.add(proj.index, aligned)
        t2 = time.perf_counter()
        self.seconds["project"] += t1 - t0
        self.seconds["align"] += t2 - t1
        camera = np.asarray(pose[:3, 3], dtype=np.float64)
        up = -np.asarray(pose[:3, 1], dtype=np.float64)
        pos = len(self.observations)
        self.observations.append(FrameObservation(pos, proj.index, mask, proj.pixel, camera, up))
        return _change(frame.index, proj.index, was, votes.labels[proj.index], first_new)


def _change(
    frame: int, index: np.ndarray, was: np.ndarray, now: np.ndarray, first_new: int
) -> FrameChange:
    """The instances whose points grew in one frame, split into new and existing ones."""
    joined = (now != was) & (now > 0)
    pts, ids = index[joined], now[joined]
    order = np.argsort(ids, kind="stable")
    pts, ids = pts[order], ids[order]
    uniq, starts = np.unique(ids, return_index=True)
    groups = np.split(pts, starts[1:]) if uniq.size else []
    created = {int(i): g for i, g in zip(uniq, groups, strict=True) if i >= first_new}
    grown = {int(i): g for i, g in zip(uniq, groups, strict=True) if i < first_new}
    return FrameChange(frame, created, grown)


def _frame_loop(
    scene: Scene,
    provider: MaskProvider,
    lifter: FrameLifter,
    bar: Any,
    poses: PoseBoard | None = None,
) -> None:
    """Stream the frames: masks, projection, alignment and votes (``lifter``), posting
    each refined pose to ``poses``."""
    cfg, seconds = lifter.cfg, lifter.seconds
    # Mask hygiene runs on a second thread while this one projects and aligns (on two
    # cores it hides most of its cost).
    register = frame_registration(lifter.points, cfg.registration, seconds)
    with ThreadPoolExecutor(max_workers=1) as hygiene:
        for batch in _cleaned_batches(scene, provider, cfg, seconds, hygiene, register):
            for frame, job, pose_job in batch:
                labels = job.result()
                pose = frame.pose if pose_job is None else pose_job.result()
                if poses is not None:
                    poses.post(frame.index, pose)
                lifter.lift(frame, labels, pose)
                bar.update(1)


def segment(
    scene: Scene,
    provider: MaskProvider,
    config: RunConfig | None = None,
    progress: bool | None = None,
) -> SegmentResult:
    """Run the 3D stages of the paper (section 3.2-3.3) on one scene.

    Parameters
    ----------
    scene : Scene
    provider : MaskProvider
        2D masks per frame. Providers with ``predict_batch`` get frames in chunks of
        ``provider.frames_per_encoder`` (several frames share one encoder run).
    config : RunConfig
    progress : bool or None
        Show a progress bar (None: only on a terminal).
    """
    cfg = config or RunConfig()
    seconds = new_seconds(cfg)
    points = np.ascontiguousarray(scene.points, dtype=np.float32)
    lifter = FrameLifter(points, cfg, seconds)
    bar = tqdm(
        total=len(scene.frame_ids),
        desc=f"{scene.name}: frames",
        unit="frame",
        disable=(not progress) if progress is not None else None,
        leave=False,
    )
    # Superpoints depend on the cloud alone: get them on a second thread while the frames
    # stream (the heavy parts, kNN, eigh, matrix products, release the GIL), so on two
    # cores their cost mostly hides behind decoding. seconds["superpoints"] is the wait
    # after the frame loop plus the smoothing.
    # With the refinement on, a TSDF waits for the refined poses of its frames.
    board = None
    if cfg.registration.enabled:
        board = PoseBoard(list(scene.frame_ids), repr(cfg.registration))
    with ThreadPoolExecutor(max_workers=1) as pool:
        pending = pool.submit(scene_superpoints, scene, points, cfg.superpoints, board)
        # The fill's and the unions' point grids, also of the cloud alone (one pass of
        # floor / ravel each, 20-30 ms on scene0378_00), queue behind them.
        grids = pool.submit(scene_grids, points, cfg)
        try:
            _frame_loop(scene, provider, lifter, bar, board)
        finally:  # never leave the superpoint thread waiting (the pool's exit joins it)
            if board is not None:
                board.close()
        t0 = time.perf_counter()
        segments, superpoint_source = pending.result()
        seconds["superpoints"] += time.perf_counter() - t0
        fill_cells, contact_cells = grids.result()
    bar.close()
    counts = {"frames": len(scene.frame_ids), "frames_skipped": len(scene.skipped)}
    return end_stages(
        lifter,
        (segments, superpoint_source),
        (fill_cells, contact_cells),
        list(scene.frame_ids),
        counts,
        scene.colors,
    )


def new_seconds(cfg: RunConfig) -> dict[str, float]:
    """The stage timer of a run, every stage at 0 ("register" only when it runs)."""
    stages = [k for k in LIFT_STAGES if k != "register" or cfg.registration.enabled]
    return dict.fromkeys(("read", "masks", *stages), 0.0)


def _aligned_merge(
    lifter: FrameLifter, segments: np.ndarray | None, smoothing: SuperpointConfig
) -> tuple[VoteTable, np.ndarray, int, int]:
    """The running labels' further alignment passes, their superpoint smoothing and the
    mask-based merge: the last pass's votes, the merged labels, the instance count
    before the merge and the merge's iterations."""
    cfg, seconds = lifter.cfg, lifter.seconds
    votes, next_id, observations = lifter.votes, lifter.next_id, lifter.observations
    t0 = time.perf_counter()
    for _ in range(cfg.align.passes - 1):
        votes, next_id = realign(votes.labels, observations, next_id, cfg.align)
    seconds["align"] += time.perf_counter() - t0

    t0 = time.perf_counter()
    before = votes.labels
    if segments is not None and cfg.superpoints.before_merge:
        # Bleeding mask borders and holes are small next to the surface patch a point
        # lies on: let each patch's clear majority decide before instances are compared.
        before = smooth_labels(before, segments, smoothing, votes.best)
    seconds["superpoints"] += time.perf_counter() - t0

    t0 = time.perf_counter()
    n_before = int(unique_ids(before[before > 0]).size)
    merged, iters = merge_instances(before, observations, cfg.merge)
    seconds["merge"] = time.perf_counter() - t0

    return votes, merged, n_before, iters


def end_stages(
    lifter: FrameLifter,
    superpoints: tuple[np.ndarray | None, str],
    grids: tuple[PointGrid | None, PointGrid | None],
    frame_ids: list[int],
    counts: dict[str, int],
    colors: np.ndarray | None = None,
) -> SegmentResult:
    """The stages that wait for the last frame (section 3.3 and re0's additions): the
    further alignment passes, the superpoint smoothing, the merge, the planes, the
    filter and fill, the scores and the unions. ``lifter`` is left as it was; ``colors``
    are the cloud's, for the unions' colour boost."""
    cfg, seconds, points = lifter.cfg, lifter.seconds, lifter.points
    votes, observations = lifter.votes, lifter.observations
    segments, superpoint_source = superpoints
    smoothing = _smoothing(cfg.superpoints, superpoint_source)
    fill_cells, contact_cells = grids

    affinity = cfg.affinity
    clustered = affinity.enabled and superpoint_source in affinity.sources
    rounds = 0
    if segments is not None and clustered and np.bincount(segments).max() > 1:
        if affinity.start == "merged":
            votes, merged, n_before, iters = _aligned_merge(lifter, segments, smoothing)
            pieces, start = merged_fragments(merged, segments, affinity.own_share)
        else:  # SAI3D's start: the superpoints alone, no alignment passes or merge
            pieces, start, iters = segments, None, 0
            n_before = int(np.unique(segments).size)
            seconds["merge"] = 0.0
        t0 = time.perf_counter()
        pairs = superpoint_pairs(points, pieces, affinity.contact_voxel, contact_cells)
        merged, rounds = cluster_superpoints(pieces, observations, pairs, affinity, start)
        seconds["merge"] += time.perf_counter() - t0
    else:
        votes, merged, n_before, iters = _aligned_merge(lifter, segments, smoothing)

    t0 = time.perf_counter()
    cameras = np.array([o.camera for o in observations if o.camera is not None]).reshape(-1, 3)
    detached, n_detached = detach_from_planes(points, merged, cameras, cfg.planes)
    seconds["planes"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    kept = filter_small(detached, cfg.filter.min_points)
    kept = fill_unassigned(points, kept, cfg.filter.fill_radius, fill_cells)
    if segments is not None and cfg.superpoints.after_fill:
        kept = smooth_labels(kept, segments, smoothing, votes.best)
    tab = frame_table(kept, observations)
    raw_scores = instance_scores(tab, cfg.merge.k_proj)
    raw_scores = size_prior(raw_scores, tab.n_points, cfg.filter.size_scale)
    if cfg.filter.visibility_weight:
        raw_scores = raw_scores * mean_visibility(tab)
    score_by_label = np.zeros(int(kept.max(initial=0)) + 1)
    score_by_label[tab.instance_ids] = raw_scores
    seconds["filter"] = time.perf_counter() - t0

    t0 = time.perf_counter()

    def views(pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rows = np.searchsorted(tab.instance_ids, pairs)  # labels -> table rows
        return pair_views(tab, cfg.merge, rows[:, 0], rows[:, 1])

    # On the labels as they are (row l-1 = label l): the union candidates also rescore
    # the instances (neighbour penalty), so they are numbered once, afterwards.
    unions, union_scores, union_weights, rescored = union_proposals(
        points, kept, score_by_label[1:], cfg.unions, views, contact_cells, colors
    )
    point_instance, old_ids = relabel(kept, np.r_[0.0, rescored])
    scores = rescored[old_ids - 1]
    new_id = np.zeros(len(score_by_label), np.int32)
    new_id[old_ids] = np.arange(1, old_ids.size + 1, dtype=np.int32)
    unions = np.sort(new_id[unions], axis=1).astype(np.int32)
    # Best first, ties by the final instance ids (as if found on the final labels).
    order = np.lexsort((unions[:, 1], unions[:, 0], -union_scores))
    unions, union_scores, union_weights = unions[order], union_scores[order], union_weights[order]
    seconds["unions"] = time.perf_counter() - t0

    counts = {
        **counts,
        "points": int(points.shape[0]),
        "instances_aligned": n_before,
        "instances_merged": int(unique_ids(merged[merged > 0]).size),
        "instances": int(scores.size),
        "merge_iterations": iters,
        "affinity_rounds": rounds,
        "instances_detached": n_detached,
        "points_unassigned": int((point_instance == 0).sum()),
        "vote_entries": votes.n_entries,
        "unions": int(unions.shape[0]),
        # Superpoints of two points or more (0 when off, or when the cloud was too
        # rough for the graph and every point is its own).
        "superpoints": 0 if segments is None else int((np.bincount(segments) > 1).sum()),
    }
    return SegmentResult(
        point_instance=point_instance,
        scores=scores,
        observations=observations,
        frame_ids=list(frame_ids),
        seconds=seconds,
        counts=counts,
        unions=unions,
        union_scores=union_scores,
        union_weights=union_weights,
        superpoints=superpoint_source,
    )
