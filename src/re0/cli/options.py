"""The options of the commands that run re0 on scans, and how they become a RunConfig.

Every stage flag defaults to "not given": the run config starts from the ``--method``
preset (or ``--config FILE``), then the flags given, then each ``--set key.path=value``,
in that order. Help texts are the config fields' docstrings (:mod:`re0.configdoc`).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from re0.config import PRESETS, RunConfig, parse_assignment, read_config_file
from re0.configdoc import doc
from re0.lift.align import AlignConfig
from re0.lift.filter import FilterConfig
from re0.lift.merge import MergeConfig
from re0.lift.planes import PlaneConfig
from re0.lift.projection import ProjectionConfig
from re0.lift.registration import RegistrationConfig
from re0.lift.superpoints import SuperpointConfig
from re0.lift.unions import UnionConfig
from re0.masks.hygiene import HygieneConfig
from re0.pictures import ViewsConfig
from re0.registry import MASK_PROVIDERS, SCAN_LAYOUTS
from re0.scene.config import ReadConfig, SourceConfig, parse_intrinsics, parse_size
from re0.scene.fuse import FuseConfig
from re0.scene.types import SceneError
from re0.semantics.fusion import FusionConfig
from re0.semantics.structure import StructureConfig

SCAN_HELP = "scan folder (ScanNet, 7-Scenes, TUM RGB-D) or JSON manifest; see --format"

# Flag destination -> the config keys it sets (a bool flag's value is the field's value).
FLAG_KEYS: dict[str, tuple[str, ...]] = {
    "format": ("source.format",),
    "intrinsics": ("source.intrinsics",),
    "depth_scale": ("source.depth_scale",),
    "voxel": ("source.fuse.voxel",),
    "frame_step": ("read.frame_step",),
    "min_frames": ("read.min_frames",),
    "key_motion": ("read.key_motion",),
    "size": ("read.size",),
    "ply": ("read.ply",),
    "export_instances": ("export_instances",),
    "views": ("views.frames",),
    "depth_tol": ("projection.depth_tol",),
    "depth_rel_tol": ("projection.depth_rel_tol",),
    "refine_poses": ("refine_poses",),
    "k_align": ("align.k_align",),
    # A view is "valid" for the fusion by the same k_proj as for the merge (Eq. 6).
    "k_proj": ("merge.k_proj", "fusion.k_proj"),
    "k_mask": ("merge.k_mask",),
    "merge_ratio": ("merge.min_support_ratio",),
    "exclusive": ("align.exclusive",),
    "min_support": ("merge.min_support",),
    "merge": ("merge.enabled",),
    "split_depth_edges": ("hygiene.split_depth_edges",),
    "split_corners": ("hygiene.split_corners",),
    "superpoints": ("superpoints.enabled",),
    "mesh_segments": ("superpoints.mesh_segments",),
    "fused_segments": ("superpoints.fused_segments",),
    "keep_votes": ("superpoints.keep_votes",),
    "planes": ("planes.enabled",),
    "unions": ("unions.enabled",),
    "min_points": ("filter.min_points",),
    "embedder": ("embedder",),
    "vocab": ("vocab",),
    "k_scale": ("fusion.k_scale",),
    "confidence": ("confidence",),
    "structure": ("structure.enabled",),
    "masks": ("masks",),
    "noise_seed": ("noise.seed",),
    "cache": ("cache",),
}


def parse_key_motion(text: str) -> tuple[float, float]:
    """``"0.1,8"`` -> (0.1 metres, 8 degrees); both must be positive."""
    try:
        move, turn = (float(v) for v in text.split(","))
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"{text!r}: expected METRES,DEGREES, e.g. 0.1,8") from err
    if not (move > 0 and turn > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: metres and degrees must be positive")
    return move, turn


def add_config_options(p: argparse.ArgumentParser) -> None:
    """``--method``, ``--config FILE`` and ``--set KEY=VALUE``: the whole run config."""
    g = p.add_argument_group("config (re0 config prints the effective settings)")
    g.add_argument(
        "--method",
        default=None,
        choices=PRESETS,
        help="re0: improved defaults (view-consensus merge); paper: the paper's "
        "text (merge on any single frame) (default: re0, or the config file's)",
    )
    g.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help="settings from a JSON or YAML file (a partial tree is fine), or an "
        "output's summary.json to replay that run",
    )
    g.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        dest="assignments",
        type=parse_assignment,
        help="set any config field, e.g. --set sam.points_per_side=16 (repeatable; "
        "applied after the flags)",
    )


def add_frame_options(g: Any) -> None:
    """``--format``, ``--intrinsics``, ``--frame-step``, ``--min-frames``, ``--key-motion``
    and ``--size``, for every command that reads frames."""
    g.add_argument(
        "--format",
        default=None,
        choices=["auto", *SCAN_LAYOUTS.names()],
        help=doc(SourceConfig, "format"),
    )
    g.add_argument(
        "--intrinsics",
        type=parse_intrinsics,
        default=None,
        metavar="FX,FY,CX,CY",
        help=doc(SourceConfig, "intrinsics", "the scan's"),
    )
    g.add_argument("--frame-step", type=int, default=None, help=doc(ReadConfig, "frame_step"))
    g.add_argument(
        "--min-frames",
        type=int,
        default=None,
        metavar="N",
        help=doc(ReadConfig, "min_frames", f"{ReadConfig.min_frames}; 0 with --method paper"),
    )
    g.add_argument(
        "--key-motion",
        type=parse_key_motion,
        default=None,
        metavar="METRES,DEGREES",
        help=doc(ReadConfig, "key_motion") + " Example: --frame-step 1 --key-motion 0.1,8",
    )
    g.add_argument(
        "--size",
        type=parse_size,
        default=None,
        metavar="HxW",
        help=doc(ReadConfig, "size", "240x320"),
    )


def _off(g: Any, flag: str, dest: str, what: str, cls: type, name: str = "enabled") -> None:
    """A ``--no-X`` flag that turns off one of re0's additions to the paper's pipeline."""
    g.add_argument(
        flag,
        dest=dest,
        action="store_const",
        const=False,
        default=None,
        help=f"{what} (re0; --method paper implies it): " + doc(cls, name, "on in --method re0"),
    )


def add_segment_options(p: argparse.ArgumentParser) -> None:
    """Options shared by ``segment``, ``batch``, ``demo`` and ``config``."""
    add_config_options(p)
    g = p.add_argument_group("frames")
    add_frame_options(g)
    g.add_argument(
        "--depth-scale",
        type=float,
        default=None,
        help=doc(SourceConfig, "depth_scale", "the layout's"),
    )
    g.add_argument("--ply", default=None, help=doc(ReadConfig, "ply"))
    g.add_argument(
        "--voxel",
        type=float,
        default=None,
        help="scans without a point cloud: " + doc(FuseConfig, "voxel"),
    )
    g = p.add_argument_group("outputs")
    g.add_argument(
        "--export-instances",
        action="store_const",
        const=True,
        default=None,
        help="also write one PLY per instance (instances/<scene>_NNN.ply)",
    )
    g.add_argument("--views", type=int, default=None, metavar="N", help=doc(ViewsConfig, "frames"))
    g = p.add_argument_group("3D stages")
    for name in ("depth_tol", "depth_rel_tol"):
        g.add_argument(
            f"--{name.replace('_', '-')}",
            type=float,
            default=None,
            help=doc(ProjectionConfig, name),
        )
    poses = g.add_mutually_exclusive_group()
    poses.add_argument(
        "--refine-poses",
        dest="refine_poses",
        action="store_const",
        const="on",
        default=None,
        help="align every frame's depth to the point cloud (point-to-plane ICP) "
        "before lifting its masks, either method, 10-15 ms a frame. Without this "
        f"flag re0 checks {RegistrationConfig.check_frames} frames first and "
        f"refines only when the poses sit more than {RegistrationConfig.warn_rotation}"
        f" degrees or {RegistrationConfig.warn_translation * 100:g} cm off",
    )
    poses.add_argument(
        "--no-refine-poses",
        dest="refine_poses",
        action="store_const",
        const="off",
        help="keep the poses as given, even when the pose check finds them off",
    )
    g.add_argument("--k-align", type=float, default=None, help=doc(AlignConfig, "k_align"))
    g.add_argument("--k-proj", type=float, default=None, help=doc(MergeConfig, "k_proj"))
    g.add_argument("--k-mask", type=float, default=None, help=doc(MergeConfig, "k_mask"))
    g.add_argument(
        "--merge-ratio",
        type=float,
        default=None,
        help=doc(MergeConfig, "min_support_ratio") + "; --method paper sets 0",
    )
    g.add_argument(
        "--shared-labels",
        dest="exclusive",
        action="store_const",
        const=False,
        default=None,
        help="let several masks of one frame adopt the same label "
        "(Alg. 1 as written; --method paper implies it)",
    )
    g.add_argument(
        "--min-support",
        type=int,
        default=None,
        help=doc(MergeConfig, "min_support") + "; --method paper sets 1",
    )
    g.add_argument(
        "--no-merge",
        dest="merge",
        action="store_const",
        const=False,
        default=None,
        help="switch the merge module off",
    )
    _off(
        g,
        "--no-mask-split",
        "split_depth_edges",
        "do not split masks at depth seams",
        HygieneConfig,
        "split_depth_edges",
    )
    _off(
        g,
        "--no-corner-split",
        "split_corners",
        "do not split masks at room corners",
        HygieneConfig,
        "split_corners",
    )
    _off(g, "--no-superpoints", "superpoints", "no superpoint smoothing", SuperpointConfig)
    _off(
        g,
        "--no-mesh-segments",
        "mesh_segments",
        "superpoints of a mesh from the point graph",
        SuperpointConfig,
        "mesh_segments",
    )
    _off(
        g,
        "--no-fused-segments",
        "fused_segments",
        "no superpoints on a cloud too rough for the point graph",
        SuperpointConfig,
        "fused_segments",
    )
    g.add_argument(
        "--keep-votes",
        type=int,
        default=None,
        metavar="N",
        help=doc(SuperpointConfig, "keep_votes"),
    )
    _off(g, "--no-planes", "planes", "no planar-instance cleanup", PlaneConfig)
    _off(g, "--no-unions", "unions", "no union proposals in the submission", UnionConfig)
    g.add_argument("--min-points", type=int, default=None, help=doc(FilterConfig, "min_points"))
    g = p.add_argument_group("semantics")
    g.add_argument("--embedder", default=None, metavar="SPEC", help=doc(RunConfig, "embedder"))
    g.add_argument(
        "--vocab", default=None, metavar="FILE", help=doc(RunConfig, "vocab", "ScanNet200")
    )
    g.add_argument("--k-scale", type=int, default=None, help=doc(FusionConfig, "k_scale"))
    g.add_argument(
        "--confidence",
        choices=["instance", "product"],
        default=None,
        help=doc(RunConfig, "confidence"),
    )
    _off(
        g,
        "--no-structure-labels",
        "structure",
        "let the embedder name floors and walls too",
        StructureConfig,
    )
    g = p.add_argument_group("2D masks")
    add_masks_option(g, None)
    g.add_argument("--noise-seed", type=int, default=None, help="seed of oracle-noisy (default: 0)")
    add_cache_option(g)


def add_cache_option(g: Any) -> None:
    """``--no-cache`` and ``--quiet``."""
    g.add_argument(
        "--no-cache",
        dest="cache",
        action="store_const",
        const=False,
        default=None,
        help="recompute masks and superpoints even when the caches have them",
    )
    g.add_argument("--quiet", action="store_true", help="no progress bars")


def add_masks_option(g: Any, default: str | None) -> None:
    """``--masks``, its help listing the registered providers."""
    names = " | ".join(spec.usage for _, spec in MASK_PROVIDERS.items())
    default_text = default or "sam when its model is present, else classical"
    g.add_argument(
        "--masks", default=default, metavar="PROVIDER", help=f"{names} (default: {default_text})"
    )


def run_config(args: argparse.Namespace) -> RunConfig:
    """The effective run config of a command line: preset or file, flags, ``--set``."""
    from re0 import __version__

    values: dict[str, Any] = {}
    method = args.method
    if args.config is not None:
        data, version = read_config_file(args.config)
        method = method or data.get("method")
        base = RunConfig.preset(method or "re0")
        try:
            merged = _deep_update(base.to_dict(), data)
            cfg = RunConfig.from_dict(merged, strict=version in (None, __version__))
        except SceneError as err:
            raise SceneError(f"{args.config}: {err}") from err
    else:
        cfg = RunConfig.preset(method or "re0")
    for dest, config_keys in FLAG_KEYS.items():
        value = getattr(args, dest, None)
        if value is not None:
            for key in config_keys:
                values[key] = list(value) if isinstance(value, tuple) else value
    values.update(dict(args.assignments))
    return cfg.with_values(values) if values else cfg


def _deep_update(base: dict[str, Any], data: dict[str, Any]) -> dict[str, Any]:
    for key, value in data.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            _deep_update(base[key], value)
        else:
            base[key] = value
    return base
