"""One scene, end to end: a :class:`~re0.config.RunConfig` in, an output folder and a
:class:`~re0.outputs.Result` out.

:func:`segment_scene` is the only orchestration of a run: the CLI (``re0 segment``,
``re0 demo``), ``re0 batch``, the benchmarks and the Python API all call it, so they all
get the same pose check, mask cache, semantics and atomic outputs.
"""

from __future__ import annotations

import copy
import functools
import os
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from re0 import __version__
from re0.config import RunConfig
from re0.lift.registration import check_poses, pose_change
from re0.outputs import Result, Summary, check_out_dir, instance_names, probe_out_dir, read_result
from re0.scene.types import Frame, Scene, SceneError


@functools.cache
def load_embedder(spec: str, quiet: bool = False) -> Any:
    """The embedder of ``spec``, built once per process (a batch worker reuses it across
    scenes). Unless ``quiet``, its one-off steps (first run on a machine) are announced
    on stderr."""
    from re0.semantics.embedders import make_embedder

    def say(message: str) -> None:
        print(f"re0: {message}", file=sys.stderr, flush=True)

    return make_embedder(spec, notify=None if quiet else say)


def pose_check(scene: Scene, cfg: RunConfig) -> tuple[dict[str, Any] | None, dict[str, float]]:
    """Before the 3D stages (``refine_poses`` "auto", method re0): check a few frames
    against the cloud (:func:`re0.lift.registration.check_poses`) and switch the per-frame
    refinement on in ``cfg`` when the poses look off, starting it from the scan-wide
    offset the check found, if any (``cfg.registration.correction``); warn when the frames
    cannot be registered at all (the poses are then kept). Returns the ``pose_offset``
    entry of the summary (None when not checked) and its seconds."""
    reg = cfg.registration
    if cfg.refine_poses != "auto" or cfg.method != "re0":
        return None, {}
    t0 = time.perf_counter()
    found = check_poses(scene, reg)
    seconds = {"pose_check": time.perf_counter() - t0}
    if found is None:
        return None, seconds
    deg, metres, n = found.degrees, found.metres, found.frames
    entry: dict[str, Any] = {
        "degrees": deg,
        "metres": metres,
        "frames": n,
        "inliers_before": found.inliers_before,
        "inliers_after": found.inliers_after,
        "registered": found.registered,
        "scan_offset": None,
        "refined": False,
    }
    if not found.registered:
        warnings.warn(
            f"{scene.name}: the depth frames cannot be registered to the point cloud: "
            f"{found.inliers_after:.0%} of their depth points lie within "
            f"{reg.inlier_distance * 100:g} cm of it at best (as given "
            f"{found.inliers_before:.0%}; offsets searched up to "
            f"{reg.search_translation:g} m and {reg.search_yaw:g} degrees about z): "
            "keeping the poses as given",
            stacklevel=1,
        )
        return entry, seconds
    how = f"median over {n} frames aligned by ICP"
    if found.correction is not None:
        reg.correction = tuple(float(v) for v in found.correction.ravel())
        turn, shift = pose_change(found.correction, np.eye(4))
        entry["scan_offset"] = {"degrees": turn, "metres": shift, "matrix": list(reg.correction)}
        how = (
            f"a scan-wide offset of {turn:.1f} degrees / {shift * 100:.1f} cm found, depth "
            f"points within {reg.inlier_distance * 100:g} cm of the cloud "
            f"{found.inliers_before:.0%} -> {found.inliers_after:.0%}"
        )
    off = found.correction is not None or deg > reg.warn_rotation or metres > reg.warn_translation
    if off:
        reg.enabled = True
        entry["refined"] = True
        warnings.warn(
            f"{scene.name}: the depth frames sit {deg:.2f} degrees / {metres * 100:.1f} cm "
            f"off the point cloud ({how}): refining every "
            "frame's pose before lifting (--no-refine-poses keeps them)",
            stacklevel=1,
        )
    return entry, seconds


def _semantics(
    scene: Scene, result: Any, cfg: RunConfig, embedder: Any, vocab: Any
) -> tuple[Any, Any, dict[str, np.ndarray], dict[str, Any], dict[str, float]]:
    """Labels, confidences, npz arrays, summary entries and seconds of the semantics
    stage; with no embedder (``embedder="none"``) labels 0 and the 3D scores."""
    if embedder is None:
        return None, result.scores, {}, {}, {}
    from re0.semantics.stage import run_semantics, semantic_arrays, semantic_summary

    sem = run_semantics(scene, result, embedder, vocab, cfg.fusion, cfg.confidence, cfg.structure)
    arrays = semantic_arrays(sem, result.scores)
    info = semantic_summary(sem, cfg.embedder, result.point_instance, result.scores)
    return sem.labels.labels, sem.confidence, arrays, info, sem.seconds


#: Bytes a frame needs per processing pixel while it is in flight, counted generously
#: over the stages (colour, depth, labels, hygiene and projection arrays, a few frames
#: at once on two threads), so a size that cannot fit is refused before any work.
BYTES_PER_PIXEL = 256


def check_frame_memory(size: tuple[int, int]) -> None:
    """Refuse a processing size whose frame buffers would not fit in this machine's
    available memory, saying how much they would need."""
    h, w = size
    need = h * w * BYTES_PER_PIXEL
    try:
        have = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # not every platform reports it
        return
    if need > have:
        raise SceneError(
            f"--size {h}x{w}: the frames would need about {need / 2**30:.1f} GiB of memory, "
            f"{have / 2**30:.1f} GiB is available; choose a smaller --size (default 240x320)"
        )


def open_scan(path: Path | str, config: RunConfig | None = None, *, cloud: bool = True) -> Any:
    """The scan at ``path`` read with the ``read`` and ``source`` settings of ``config``
    (:func:`re0.scene.readers.open_scene`)."""
    from re0.scene.readers import open_scene

    cfg = config or RunConfig()
    return open_scene(path, cfg.read, cfg.source, cloud=cloud)


def segment_scene(
    scene: Scene | Path | str,
    out: Path | str,
    config: RunConfig | None = None,
    *,
    quiet: bool = False,
    fingerprint: str | None = None,
) -> Result:
    """Segment one scan into 3D instances and write its outputs atomically into ``out``.

    Reads the scan (a path, in any registered layout, or a :class:`Scene` from
    :func:`re0.open_scene`), checks its poses against the cloud (method re0), runs the
    mask provider (through the mask cache), the 3D stages and the semantics, draws the
    pictures and writes ``instances.npz``, the ScanNet submission, PLYs and
    ``summary.json``.

    Parameters
    ----------
    scene : Scene or path
    out : path
        Output folder (created when the outputs are written; an earlier run's outputs of
        the same scene there are replaced whole). Refused: the scan folder or a folder
        inside it, and a folder holding another scene's outputs.
    config : RunConfig, optional
        Default ``RunConfig()`` (method re0, default masks, packaged embedder).
    quiet : bool
        No progress bars and no notes on stderr.
    fingerprint : str, optional
        Recorded in the summary (``re0 batch`` skips a scene whose fingerprint holds).

    Returns
    -------
    Result
        Equal to ``read_result(out)``.

    Examples
    --------
    >>> import re0
    >>> cfg = re0.RunConfig(masks="oracle", embedder="none")
    >>> result = re0.segment_scene("../shared/data/scene0470_00", "out/s470", cfg)  # doctest: +SKIP
    >>> result.point_instance.shape  # doctest: +SKIP
    (237360,)
    """
    from re0.masks.cache import CachedProvider
    from re0.masks.providers import default_masks, make_provider, provider_spec
    from re0.pipeline import segment
    from re0.semantics.labels import make_vocab

    # Checked again: fields set on a built config (cfg.merge.k_mask = 2) skip the checks.
    given = RunConfig.from_dict(config.to_dict()) if config is not None else RunConfig()
    cfg = copy.deepcopy(given)  # the pose check switches the refinement on in the copy
    if cfg.refine_poses == "on":
        cfg.registration.enabled = True
    cfg.superpoints.cache = cfg.superpoints.cache and cfg.cache
    spec = cfg.masks or default_masks()
    provider_spec(spec)  # an unknown provider fails before any work
    check_frame_memory(cfg.read.size)
    # OUT is only probed here (created by write_segmentation): an input error leaves none.
    out = probe_out_dir(Path(out))
    if not isinstance(scene, Scene):
        check_out_dir(out, None, scene)  # --out inside the scan: before reading it
    vocab = make_vocab(cfg.vocab)  # before any work: a bad file fails at once
    t0 = time.perf_counter()
    embedder = load_embedder(cfg.embedder, quiet)
    load_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    if not isinstance(scene, Scene):
        scene = open_scan(scene, cfg)
    open_s = time.perf_counter() - t0
    if cfg.masks is None and not quiet:
        print(f"re0: masks: {spec} (choose with --masks)", file=sys.stderr)
    provider = make_provider(spec, scene, cfg, cache=cfg.cache)
    check_out_dir(out, scene.name, scene.root)  # the scan, or another scene's outputs
    pose_offset, check_s = pose_check(scene, cfg)
    result = segment(scene, provider, cfg, progress=False if quiet else None)
    if isinstance(provider, CachedProvider):
        result.counts["masks_from_cache"] = provider.hits
    seconds = {"open": open_s, **check_s}
    if embedder is not None:
        seconds["embedder_load"] = load_s
    return write_run(
        out, scene, result, cfg, given, spec,
        embedder=embedder, vocab=vocab, seconds=seconds, pose_offset=pose_offset,
        fingerprint=fingerprint, prompts=getattr(provider, "frame_prompts", None),
    )  # fmt: skip


def write_run(
    out: Path,
    scene: Scene,
    result: Any,
    cfg: RunConfig,
    given: RunConfig,
    spec: str,
    *,
    embedder: Any,
    vocab: Any,
    seconds: dict[str, float],
    pose_offset: dict[str, Any] | None = None,
    fingerprint: str | None = None,
    views: bool = True,
    prompts: Callable[[Frame], np.ndarray | None] | None = None,
) -> Result:
    """After the 3D stages (``result``, a :class:`re0.pipeline.SegmentResult` of
    ``scene``): the semantics (with ``embedder``), the pictures (camera views unless
    ``views`` is False) and every output file, written atomically into ``out``.
    ``given`` is the config as the caller gave it (recorded in the summary, replayed by
    ``--config``), ``cfg`` the one the run used; ``seconds`` the stages run before;
    ``prompts`` the mask provider's ``frame_prompts``, drawn on the camera views."""
    from re0.lift.unions import union_scores
    from re0.outputs import write_segmentation
    from re0.pictures import camera_views

    labels, confidence, arrays, sem_info, sem_s = _semantics(scene, result, cfg, embedder, vocab)
    cloud_path = getattr(scene, "cloud_path", None)
    summary = Summary(
        re0_version=__version__,
        scene=scene.name,
        scene_dir=str(scene.root),
        format=str(getattr(scene, "format", "scannet")),
        point_cloud=str(cloud_path) if cloud_path else "fused from depth",
        masks=spec,
        counts=result.counts,
        superpoints=result.superpoints,
        seconds=_ordered_seconds(seconds, result.seconds, sem_s),
        config=given.to_dict(),
        skipped_frames={str(k): v for k, v in scene.skipped.items()},
        fingerprint=fingerprint,
        semantics=sem_info.get("semantics"),
        instances=sem_info.get("instances", []),
        pose_offset=pose_offset,
    )
    names = np.zeros(result.n_instances) if labels is None else labels
    sheet = None
    if views:
        sheet = camera_views(
            scene,
            result.point_instance,
            result.frame_ids,
            instance_names(names, summary.instances),
            cfg.projection,
            cfg.views,
            result.observations,
            prompts,
        )
    write_segmentation(
        out,
        scene.name,
        scene.points,
        result.point_instance,
        confidence,
        labels,
        {"frame_ids": np.asarray(result.frame_ids, dtype=np.int32), **arrays},
        summary,
        fused_colors=scene.colors if getattr(scene, "fused", False) else None,
        export_instances=cfg.export_instances,
        unions=result.unions,
        # Ranked like the instances they join: from the submission's confidences.
        union_scores=union_scores(
            result.unions, confidence, cfg.unions.score_factor, result.union_weights
        ),
        views=sheet,
    )
    return read_result(out)


def _ordered_seconds(
    before: dict[str, float], stages: dict[str, float], semantics: dict[str, float]
) -> dict[str, float]:
    """The summary's seconds in the order they always had: open, the pose check, the
    stages, the semantics, then the embedder's load."""
    load = {k: v for k, v in before.items() if k == "embedder_load"}
    first = {k: v for k, v in before.items() if k != "embedder_load"}
    return {**first, **stages, **semantics, **load}
