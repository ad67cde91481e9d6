"""Segmentation quality: class-agnostic AP / AP50 / AP25 per mask provider and method.

    .venv/bin/python benchmarks/bench_quality.py [--scenes synth3,scene0470_00]
        [--masks oracle,oracle-noisy,sam] [--frame-step 10]
        [--variants paper,re0,re0-nosp] [--set superpoints.max_color_diff=0.1 ...]
        [--key-motion 0.1,8] [--pose-noise 1.0,0.02] [--unscored 13,22,63]

Scenes with ground truth: a synthetic room (``synthS`` = seed S, written once under the
system temp folder; ``clutterS``: the room of seed S with pillows on the couch, a book
and shoes, ``SynthConfig.clutter``), ../shared/data/scene0470_00 (a real ScanNet mesh
with rendered views and approximate ground truth), and either as a mesh-free scan (``fused-synthS``,
``fused-scene0470_00``: noisy poses and depth, the cloud fused from the frames, ground
truth by nearest point; :func:`fused_scene`) or with its views drawn again from its
points (``points-BASE``: each point a disc that closes the surface; ``dots-BASE``: each
point a dot, speckled views with pinholes; ``dots2x-``, ``dotsc-`` and ``dotscm-BASE``:
the dots at twice the size, the colour at the colour camera, the masks too;
:func:`points_scene`); ``cloud-BASE``: BASE's mesh as its vertices alone
(:func:`cloud_scene`). Every row is one ``re0 segment`` run
(:func:`re0.run.segment_scene` with the variant's :class:`re0.config.RunConfig`, no
embedder, into a temporary folder), scored on its submission (instances and unions).
Every scene runs each variant on the same masks:
``paper`` (the paper's text), ``re0`` (the default), ``re0-nosp`` (re0 without
superpoint smoothing), ``re0-graph`` (a mesh's superpoints from the point graph instead
of ScanNet's mesh segmentation), ``re0-nofused`` (no TSDF superpoints on a cloud too
rough for the graph), ``re0-nosplit`` (no depth-seam mask split), ``re0-nocorners``
(no corner split), ``re0-nosize`` (no size prior on the scores), ``re0-noplanes`` (no
planar-instance cleanup), ``re0-nounions`` (no union proposals), ``re0-parts``
(with the part penalty on the instance scores, off by default), ``re0-novis`` (no
visibility weight), ``re0-noneighbours`` (no neighbour penalty), ``re0-oldscores``
(neither, 0.7.0's scores), ``re0-nomerge``, ``re0-noaffinity`` (no superpoint affinity
clustering after the merge), ``re0-affinity-sp`` (the clustering from single superpoints
instead of the merge's instances, SAI3D's start), ``re0-poses`` (with the per-frame pose
refinement always on, ``--refine-poses``; by default the re0 variants run the pose check,
which switches it on only when the poses sit off the cloud, as ``re0 segment`` does;
such rows end in ``poses refined``); ``--set key.path=value`` (a
:class:`~re0.config.RunConfig` key, JSON value; ``re0 config`` lists them) overrides a
config field in every re0 variant (for sweeps; ``--set 'refine_poses="off"'`` skips the
pose check; ``sam.field`` sets a ``SamConfig`` field of the ``sam`` masks for every
variant); ``sam`` masks come from the on-disk mask cache after the first run, so a rerun
costs seconds.

Columns: ``inst`` predicted instances (``+uni`` union proposals beside them); ``objs``
evaluated GT objects (walls and floor out); ``medIoU`` the median over objects of the
best IoU with any instance; ``split`` objects that two or more instances each hold
>= 20 % of (under-merged); ``merged`` objects sharing an instance that holds >= 20 % of
another object too (over-merged); ``unasg`` share of the objects' points no instance holds;
``3D s`` the 3D stages' seconds (``summary.seconds``, keys ``re0.pipeline.LIFT_STAGES``);
``total s`` the wall time of the whole run (pose check, masks, outputs written).

``--pose-noise DEGREES,METRES[,DRAW]`` multiplies every frame's camera-to-world pose by a
random rigid motion (rotation about a random axis by an angle of standard deviation
DEGREES, translation of standard deviation METRES per axis, drawn from the frame id and
DRAW, default 0, so every variant and rerun sees the same poses): the registration error
of a real scan, with the image, the depth and the masks left as they are. One draw moves
AP by several hundredths; average a few.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
WORK = Path(tempfile.gettempdir()) / "re0_bench"


def scene_dir(name: str) -> Path | None:
    if name.startswith("fused-"):
        return fused_scene(name[len("fused-") :])
    if name.startswith("points-"):
        return points_scene(name[len("points-") :])
    if name.startswith("cloud-"):
        return cloud_scene(name[len("cloud-") :])
    if name.startswith("dots-"):
        return points_scene(name[len("dots-") :], splat=0.0)
    if name.startswith("dots2x-"):
        return points_scene(name[len("dots2x-") :], splat=0.0, scale=2)
    if name.startswith("dotsc-"):
        return points_scene(name[len("dotsc-") :], splat=0.0, color_camera=True)
    if name.startswith("dotscm-"):
        return points_scene(name[len("dotscm-") :], splat=0.0, color_camera=True, masks_color=True)
    if name.startswith(("synth", "clutter")):
        from re0.scene.synth import SynthConfig, write_scene

        clutter = name.startswith("clutter")
        seed = int(name[len("clutter") if clutter else len("synth") :] or 0)
        d = WORK / (f"clutter_{seed:03d}" if clutter else f"synth_{seed:03d}")
        if not (d / "gt").exists():
            write_scene(d, SynthConfig(seed=seed, clutter=clutter))
        return d
    d = SHARED / name
    return d if d.is_dir() else None


#: The fused scans' sensor: per-frame pose error (degrees, metres per axis) and depth
#: noise (standard deviation ``FUSED_DEPTH_NOISE x depth^2``, metres).
FUSED_POSE_NOISE = (0.15, 0.003)
FUSED_DEPTH_NOISE = 0.001


def _build_once(name: str, subs: tuple[str, ...]) -> tuple[Path, Path | None]:
    """A derived scene's folder under WORK, and the side folder (with ``subs``) to build
    it in, renamed into place when done, so an interrupted build is redone; None when
    the scene is built already."""
    d = WORK / name
    if (d / "gt" / f"{name}.txt").is_file():
        return d, None
    tmp = WORK / f".{name}.partial"
    if tmp.exists():
        shutil.rmtree(tmp)
    for sub in subs:
        (tmp / sub).mkdir(parents=True)
    return d, tmp


def _finish(src: Path, tmp: Path, d: Path, gt: np.ndarray) -> Path:
    """Write the derived scene's ground truth (and ``src``'s object list) into ``tmp``
    and rename it into place as ``d``."""
    np.savetxt(tmp / "gt" / f"{d.name}.txt", gt, fmt="%d")
    shutil.copy(src / "gt" / "objects.json", tmp / "gt" / "objects.json")
    if d.exists():
        shutil.rmtree(d)
    tmp.rename(d)
    return d


def fused_scene(base: str) -> Path | None:
    """``fused-BASE``: the scan BASE (``synthS`` or a ../shared/data scene with ground
    truth) as a mesh-free capture gives it, written once under the temp folder.

    Every frame's pose gets a random rigid error (``FUSED_POSE_NOISE``) and its depth
    Gaussian noise growing with the square of the depth (``FUSED_DEPTH_NOISE``), both drawn
    from the frame id; the point cloud is fused from all frames at re0's defaults (2 cm
    voxels, ``re0.scene.fuse``) with those poses, as ``re0 segment`` fuses a scan without
    one; each fused point takes the ground truth of BASE's nearest point within 3 cm
    (else unannotated). On scene0470_00 the fused surfaces come out about as thick as
    scene0378_00's real fused cloud: 2.9 % of the points pass the superpoint graph's
    flatness test, against 2.5 % there (66 % on the mesh).
    """
    from PIL import Image
    from scipy.spatial import cKDTree

    from re0.evaluation.scannet import read_gt
    from re0.lift.registration import random_motion
    from re0.scene.config import ReadConfig, SourceConfig
    from re0.scene.files import find_point_cloud
    from re0.scene.ply import read_ply, write_ply
    from re0.scene.readers import open_scene

    src = scene_dir(base)
    if src is None:
        return None
    d, tmp = _build_once(f"fused_{base}", ("pose", "depth", "gt"))
    if tmp is None:
        return d
    name = d.name
    for sub in ("color", "intrinsic", "gt_masks"):
        (tmp / sub).symlink_to((src / sub).resolve())
    deg, metres = FUSED_POSE_NOISE
    for pose_file in sorted((src / "pose").glob("*.txt")):
        fid = int(pose_file.stem)
        rng = np.random.default_rng([11, fid])
        motion = random_motion(rng, deg, metres)  # then the depth noise from the same draws
        np.savetxt(tmp / "pose" / f"{fid}.txt", np.loadtxt(pose_file) @ motion)
        depth = np.asarray(Image.open(src / "depth" / f"{fid}.png"), np.float64) / 1000.0
        noisy = depth + rng.normal(size=depth.shape) * FUSED_DEPTH_NOISE * depth**2
        mm = np.where(depth > 0, np.clip(np.round(noisy * 1000.0), 1, 65535), 0)
        Image.fromarray(mm.astype(np.uint16)).save(tmp / "depth" / f"{fid}.png")
    scan = open_scene(tmp, ReadConfig(frame_step=1, min_frames=0), SourceConfig())
    src_points, _ = read_ply(find_point_cloud(src, src.name))
    gt = read_gt(src / "gt" / f"{src.name}.txt")
    dist, near = cKDTree(src_points).query(scan.points, k=1, workers=-1)
    fused_gt = np.where(dist <= 0.03, gt[near], 0)
    write_ply(tmp / f"{name}_vh_clean_2.ply", scan.points, scan.colors)
    return _finish(src, tmp, d, fused_gt)


#: The point-rendered scans' splat radius: each point is drawn as a disc of this many
#: times its distance to its third-nearest point (then at least 1 and at most
#: ``POINTS_MAX_RADIUS`` pixels), so neighbouring discs overlap into a closed surface
#: where the cloud is dense and sparse.
POINTS_SPLAT = 0.75
POINTS_MAX_RADIUS = 8


def points_scene(
    base: str,
    splat: float = POINTS_SPLAT,
    scale: int = 1,
    color_camera: bool = False,
    masks_color: bool = False,
) -> Path | None:
    """``points-BASE``: the scan BASE with every view rendered again from its points
    (each vertex a coloured disc, nearest first) instead of its surfaces: speckled
    colour, thin depth holes between discs, and the ground-truth masks drawn the same
    way, as a scan published as a point cloud with rendered views comes. Same poses,
    intrinsics (the depth camera's, for colour too) and cloud; written once.

    ``dots-BASE`` (``splat = 0``): every point a 1-pixel-radius dot instead, so the
    views are speckled and the depth is full of pinholes that show what lies behind.
    ``dots2x-BASE`` (``scale = 2``): the same dots at twice the width and height (the
    focal length doubled), so the pinholes are twice as wide in pixels.
    ``dotsc-BASE`` (``color_camera``): the colour drawn as dots at BASE's own colour
    camera (ScanNet's 1296 x 968 for scene0470_00), the depth and the masks at the depth
    camera's, as a ScanNet-layout scan drawn from points comes.
    ``dotscm-BASE`` (``masks_color``): as ``dotsc-BASE`` with the ground-truth masks drawn
    as dots at the colour camera too (ScanNet's 2-D labels are at the colour size).
    """
    from PIL import Image
    from scipy.spatial import cKDTree

    from re0.evaluation.scannet import read_gt
    from re0.scene.files import find_point_cloud
    from re0.scene.ply import read_ply
    from re0.scene.point_render import render_points

    src = scene_dir(base)
    if src is None:
        return None
    name = f"points_{base}" if splat == POINTS_SPLAT else f"dots_{base}"
    if scale != 1:
        name = f"dots{scale}x_{base}"
    if color_camera:
        name = f"dotscm_{base}" if masks_color else f"dotsc_{base}"
    d, tmp = _build_once(name, ("color", "depth", "pose", "intrinsic", "gt", "gt_masks"))
    if tmp is None:
        return d
    ply = find_point_cloud(src, src.name)
    points, colors = read_ply(ply)
    gt = read_gt(src / "gt" / f"{src.name}.txt")
    _, gt_index = np.unique(gt, return_inverse=True)
    gt_index = np.where(gt > 0, gt_index.ravel() + (gt.min() > 0), 0).astype(np.uint16)
    spacing = cKDTree(points).query(points, k=4, workers=-1)[0][:, 3]
    K = np.loadtxt(src / "intrinsic" / "intrinsic_depth.txt")
    h, w = np.asarray(Image.open(next((src / "depth").glob("*.png")))).shape
    K[:2, :3] *= scale
    K[:2, 2] += (scale - 1) / 2  # pixel centres: the same rays at the new size
    h, w = h * scale, w * scale
    values = np.concatenate([colors.astype(np.float64), gt_index[:, None]], axis=1)
    Kc, hc, wc = K, h, w
    if color_camera:
        Kc = np.loadtxt(src / "intrinsic" / "intrinsic_color.txt")
        wc, hc = Image.open(next((src / "color").glob("*.jpg"))).size
    for pose_file in sorted((src / "pose").glob("*.txt")):
        fid = int(pose_file.stem)
        pose = np.loadtxt(pose_file)
        shutil.copy(pose_file, tmp / "pose" / pose_file.name)
        depth, val = render_points(
            points, values, pose, K, (h, w), spacing * splat, POINTS_MAX_RADIUS
        )
        mm = np.clip(np.round(depth * 1000.0), 0, 65535).astype(np.uint16)
        Image.fromarray(mm).save(tmp / "depth" / f"{fid}.png")
        labels = val[..., 3]
        color = val[..., :3]
        if color_camera:
            cval = render_points(points, values, pose, Kc, (hc, wc),
                                 spacing * splat, POINTS_MAX_RADIUS)[1]  # fmt: skip
            color = cval[..., :3]
            if masks_color:
                labels = cval[..., 3]
        Image.fromarray(color.astype(np.uint8)).save(tmp / "color" / f"{fid}.jpg", quality=95)
        Image.fromarray(labels.astype(np.uint16)).save(tmp / "gt_masks" / f"{fid}.png")
    np.savetxt(tmp / "intrinsic" / "intrinsic_depth.txt", K)
    np.savetxt(tmp / "intrinsic" / "intrinsic_color.txt", Kc)
    shutil.copy(ply, tmp / f"{name}_vh_clean_2.ply")
    return _finish(src, tmp, d, gt)


def cloud_scene(base: str) -> Path | None:
    """``cloud-BASE``: the scan BASE with its mesh given as its vertices alone (the
    triangles dropped), as a scan published as a point cloud comes: the superpoints then
    come from the point graph (or a TSDF) instead of the mesh's segmentation. Views,
    poses, masks and ground truth are BASE's; written once."""
    from re0.evaluation.scannet import read_gt
    from re0.scene.files import find_point_cloud
    from re0.scene.ply import read_ply, write_ply

    src = scene_dir(base)
    if src is None:
        return None
    d, tmp = _build_once("cloud_" + base.replace("-", "_"), ("gt",))
    if tmp is None:
        return d
    for sub in ("color", "depth", "pose", "intrinsic", "gt_masks"):
        if (src / sub).is_dir():
            shutil.copytree(src / sub, tmp / sub)
    points, colors = read_ply(find_point_cloud(src, src.name))
    write_ply(tmp / f"{d.name}_vh_clean_2.ply", points, colors)
    return _finish(src, tmp, d, read_gt(src / "gt" / f"{src.name}.txt"))


def parse_sets(items: list[str]) -> dict[str, object]:
    """``--set KEY=VALUE`` arguments (VALUE is JSON) as a dict."""
    return {k: json.loads(v) for k, _, v in (item.partition("=") for item in items)}


def mask_provider(masks: str, sc: Any, sam_fields: dict[str, object]) -> Any:
    """The provider of ``masks`` for a scene, as a run builds it (``sam`` with
    ``SamConfig`` overrides, through the on-disk mask cache). For benchmarks that time or
    score the 2D masks alone (bench_mask_recall); a segmentation goes through
    :func:`re0.run.segment_scene`, which builds its own."""
    from re0.config import RunConfig
    from re0.masks.providers import make_provider

    cfg = RunConfig().with_values({f"sam.{k}": v for k, v in sam_fields.items()})
    return make_provider(masks, sc, cfg)


VARIANTS: dict[str, tuple[str, dict[str, object]]] = {
    "paper": ("paper", {}),
    "re0": ("re0", {}),
    "re0-nosp": ("re0", {"superpoints.enabled": False}),
    "re0-graph": ("re0", {"superpoints.mesh_segments": False}),
    "re0-nofused": ("re0", {"superpoints.fused_segments": False}),
    "re0-nomerge": ("re0", {"merge.enabled": False}),
    "re0-noaffinity": ("re0", {"affinity.enabled": False}),
    "re0-affinity-sp": ("re0", {"affinity.start": "superpoints"}),
    "re0-poses": ("re0", {"refine_poses": "on"}),
    "re0-nosplit": ("re0", {"hygiene.split_depth_edges": False}),
    "re0-nocorners": ("re0", {"hygiene.split_corners": False}),
    "re0-nosize": ("re0", {"filter.size_scale": 0.0}),
    "re0-noplanes": ("re0", {"planes.enabled": False}),
    "re0-nounions": ("re0", {"unions.enabled": False}),
    "re0-parts": ("re0", {"unions.part_penalty": 1.0}),
    "re0-novis": ("re0", {"filter.visibility_weight": False}),
    "re0-noneighbours": ("re0", {"unions.neighbour_penalty": 0.0}),
    "re0-oldscores": (
        "re0",
        {"filter.visibility_weight": False, "unions.neighbour_penalty": 0.0},
    ),
}
"""Variant name -> (preset, dotted config keys set on top of it)."""


def variant_config(
    masks: str,
    variant: str,
    frame_step: int,
    overrides: dict[str, object],
    key_motion: tuple[float, float] | None = None,
    min_frames: int = 0,
) -> Any:
    """The :class:`re0.config.RunConfig` of one row: the variant's preset with its
    ``masks``, no embedder (the AP here is class-agnostic), the frame settings, then
    ``--set`` (``sam.*`` for every variant, the rest for the re0 variants only) and the
    variant's own keys."""
    from re0.config import RunConfig

    method, fields = VARIANTS[variant]
    cfg = RunConfig.preset(method, masks=masks, embedder="none")
    values: dict[str, object] = {"read.frame_step": frame_step, "read.key_motion": key_motion}
    if method == "re0":  # the paper's text reads exactly every frame-step-th frame
        values["read.min_frames"] = min_frames
    values.update({k: v for k, v in overrides.items() if k.startswith("sam.")})
    if method == "re0":
        values.update({k: v for k, v in overrides.items() if not k.startswith("sam.")})
    values.update(fields)
    return cfg.with_values(values)


def run(
    scene: Path,
    masks: str,
    variant: str,
    frame_step: int,
    overrides: dict[str, object],
    key_motion: tuple[float, float] | None = None,
    min_frames: int = 0,
    pose_noise: tuple[float, float, int] | None = None,
    unscored: tuple[int, ...] = (),
) -> dict[str, Any]:
    """Segment ``scene`` as ``re0 segment`` does (:func:`re0.run.segment_scene`: the pose
    check, the mask cache, the 3D stages, the submission), into a temporary folder, and
    score the submission's instances and unions against the ground truth (the objects
    of the ScanNet200 ids ``unscored`` counted as unannotated points)."""
    from re0.evaluation.diagnostics import diagnose
    from re0.evaluation.scannet import EvalConfig, evaluate_arrays, read_gt
    from re0.lift.unions import union_masks
    from re0.pipeline import LIFT_STAGES
    from re0.run import open_scan, segment_scene

    cfg = variant_config(masks, variant, frame_step, overrides, key_motion, min_frames)
    sc = open_scan(scene, cfg)
    if pose_noise is not None:
        from re0.lift.registration import perturb_poses

        sc = perturb_poses(sc, *pose_noise)
    with tempfile.TemporaryDirectory(prefix="re0-bench-quality-") as out:
        t0 = time.perf_counter()
        res = segment_scene(sc, out, cfg, quiet=True)
        secs = time.perf_counter() - t0
    pi, scores = res.point_instance, res.scores
    pairs, pair_scores = res.arrays["unions"], res.arrays["union_scores"]
    gt = read_gt(scene / "gt" / f"{sc.name}.txt")
    if unscored:
        gt = np.where(np.isin(gt // 1000, unscored), 0, gt)
    preds = [(pi == k + 1, 0, float(scores[k])) for k in range(res.n_instances)]
    unions = union_masks(pi, pairs)
    preds += [(u, 0, float(s)) for u, s in zip(unions, pair_scores, strict=True)]
    ev = evaluate_arrays({sc.name: (gt, preds)}, EvalConfig(label_mode="agnostic"))
    diag = diagnose(gt, pi)
    seconds = res.summary.seconds
    return {
        "objects": int(diag.gt_ids.size),
        "median_iou": diag.median_best_iou,
        "split": int(diag.split.sum()),
        "merged": int(diag.merged.sum()),
        "obj_unassigned": diag.unassigned,
        "AP": ev["AP"],
        "AP50": ev["AP50"],
        "AP25": ev["AP25"],
        "instances": res.n_instances,
        "unions": int(pairs.shape[0]),
        "seconds_3d": sum(seconds.get(k, 0.0) for k in LIFT_STAGES),
        "seconds": secs,
        "pose_offset": res.summary.pose_offset,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenes", default="synth3,scene0470_00")
    ap.add_argument("--masks", default="oracle,oracle-noisy,sam")
    ap.add_argument("--frame-step", type=int, default=10)
    ap.add_argument(
        "--min-frames",
        type=int,
        default=0,
        help="ReadConfig.min_frames (the CLI's default is 50; 0 here: exactly every "
        "--frame-step-th frame, for both methods)",
    )
    ap.add_argument("--variants", default="paper,re0,re0-nosp")
    ap.add_argument(
        "--key-motion",
        default=None,
        metavar="METRES,DEGREES",
        help="key frames by camera motion, every variant (after --frame-step)",
    )
    ap.add_argument(
        "--pose-noise",
        default=None,
        metavar="DEGREES,METRES[,DRAW]",
        help="perturb every frame's pose by a random rigid motion of these standard "
        "deviations (DRAW picks the random draw, default 0)",
    )
    ap.add_argument(
        "--unscored",
        default="",
        metavar="IDS",
        help="ScanNet200 class ids (comma-separated) whose objects are scored as "
        "unannotated points, e.g. 13,22,63: a cluttered room without its pillows, "
        "books and shoes",
    )
    ap.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE")
    args = ap.parse_args()
    unscored = tuple(int(v) for v in args.unscored.split(",") if v)
    # The reader says once per scene when --min-frames shrinks the step; the header says it.
    warnings.filterwarnings("ignore", message=".*frames: frame step")
    overrides = parse_sets(args.set)
    key_motion = None
    if args.key_motion:
        move, turn = (float(v) for v in args.key_motion.split(","))
        key_motion = (move, turn)
    pose_noise = None
    if args.pose_noise:
        vals = args.pose_noise.split(",")
        pose_noise = (float(vals[0]), float(vals[1]), int(vals[2]) if len(vals) > 2 else 0)
    head = (
        f"{'scene':<14}{'masks':<14}{'variant':<12}{'AP':>7}{'AP50':>7}{'AP25':>7}"
        f"{'inst':>6}{'+uni':>5}{'objs':>5}{'medIoU':>7}{'split':>6}{'merged':>7}{'unasg':>6}"
        f"{'3D s':>6}{'total s':>8}"
    )
    keys = f", key motion {key_motion}" if key_motion else ""
    keys += f", at least {args.min_frames} frames" if args.min_frames else ""
    if unscored:
        keys += f", classes {','.join(map(str, unscored))} unscored"
    if pose_noise:
        keys += f", pose noise {pose_noise[0]} deg / {pose_noise[1]} m (draw {pose_noise[2]})"
    print(f"class-agnostic ScanNet AP, frame step {args.frame_step}{keys}; overrides: {overrides}")
    print(head)
    print("-" * len(head))
    for name in args.scenes.split(","):
        d = scene_dir(name)
        if d is None:
            print(f"{name}: not found, skipped")
            continue
        for masks in args.masks.split(","):
            for variant in args.variants.split(","):
                r = run(
                    d,
                    masks,
                    variant,
                    args.frame_step,
                    overrides,
                    key_motion,
                    args.min_frames,
                    pose_noise,
                    unscored,
                )
                off = r["pose_offset"] or {}
                note = (
                    f"  poses refined ({off['degrees']:.2f} deg / {off['metres'] * 100:.1f} cm)"
                    if off.get("refined")
                    else ""
                )
                print(
                    f"{name:<14}{masks:<14}{variant:<12}{r['AP']:>7.3f}{r['AP50']:>7.3f}"
                    f"{r['AP25']:>7.3f}{r['instances']:>6d}{r['unions']:>5d}{r['objects']:>5d}"
                    f"{r['median_iou']:>7.2f}{r['split']:>6d}{r['merged']:>7d}"
                    f"{r['obj_unassigned']:>6.2f}{r['seconds_3d']:>6.2f}{r['seconds']:>8.1f}"
                    f"{note}",
                    flush=True,
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
