"""``re0 segment``, ``re0 batch``, ``re0 demo``, ``re0 config`` and ``re0 masks``: the
commands that run re0 on scans. Each parses into a :class:`~re0.config.RunConfig` and
calls :func:`re0.run.segment_scene` (through :mod:`re0.batch` for many scenes)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from re0.cli.options import (
    SCAN_HELP,
    add_cache_option,
    add_config_options,
    add_frame_options,
    add_masks_option,
    add_segment_options,
    run_config,
)
from re0.scene.types import SceneError


def cmd_segment(args: argparse.Namespace) -> int:
    from re0.run import segment_scene

    scene = args.scene or replayed_scene(args.config)
    result = segment_scene(scene, args.out, run_config(args), quiet=args.quiet)
    summary = result.summary
    c, s = summary.counts, summary.seconds
    print(
        f"{summary.scene}: {c['instances']} instances (+{c.get('unions', 0)} union "
        f"proposals) from {c['frames']} frames, "
        f"{c['points']} points ({c['points_unassigned']} unassigned); "
        + ", ".join(f"{k} {v:.2f}s" for k, v in s.items())
    )
    names = ", ".join(Path(p).name for p in summary.outputs.values())
    print(f"outputs in {args.out}/: {names}")
    return 0


def replayed_scene(config: Path | None) -> Path:
    """The scan of the run whose ``summary.json`` is ``--config`` (SCAN left out)."""
    from re0.outputs import read_summary

    if config is None or config.name != "summary.json":
        raise SceneError("re0 segment: give SCAN (or --config OUT/summary.json to replay a run)")
    return Path(read_summary(config.parent).scene_dir)


def cmd_config(args: argparse.Namespace) -> int:
    from re0.config import keys
    from re0.registry import EMBEDDERS, MASK_PROVIDERS, SCAN_LAYOUTS

    if args.list:
        for title, registry in (
            ("masks", MASK_PROVIDERS),
            ("formats", SCAN_LAYOUTS),
            ("embedders", EMBEDDERS),
        ):
            print(f"{title}:")
            for name, spec in registry.items():
                arg = getattr(spec, "arg", None)  # layouts take no argument
                usage = f"{name}:{arg}" if arg else name
                print(f"  {usage:<22} {spec.help}")
        return 0
    cfg = run_config(args)
    if args.keys:
        print("\n".join(keys()))
    else:
        print(json.dumps(cfg.to_dict(), indent=2))
    return 0


def cmd_batch(args: argparse.Namespace) -> int:
    from re0.batch import BatchConfig, find_scenes, format_status, run_batch
    from re0.cli.tools import eval_config, write_json
    from re0.evaluation.scannet import format_table
    from re0.masks.providers import default_masks
    from re0.outputs import prepare_out_dir

    config = run_config(args)
    scenes = find_scenes(args.root, config.source.format)
    out_root = prepare_out_dir(args.out)
    if config.masks is None:
        config.masks = default_masks()  # decided once, so every scene uses the same

    def progress(done: int, running: int, failed: int, total: int) -> None:
        if not args.quiet:
            print(
                f"re0 batch: {done} done, {running} running, {failed} failed, of {total}",
                file=sys.stderr,
                flush=True,
            )

    cfg = BatchConfig(workers=args.workers, ray_address=args.ray_address)
    results = run_batch(scenes, out_root, config, cfg, progress)
    print(format_status(results))
    ok = [r for r in results if r.status != "failed"]
    if args.gt is not None and ok:
        result = evaluate_batch(ok, args.gt, eval_config(args))
        print(format_table(result))
        write_json(out_root / "eval.json", result)
        print(f"evaluation of {len(ok)} scenes written to {out_root / 'eval.json'}")
    return 1 if len(ok) < len(results) else 0


def evaluate_batch(ok: list[Any], gt_root: Path, config: Any) -> dict[str, Any]:
    """Pooled and per-scene evaluation of the finished scenes of a batch."""
    from re0.evaluation.scannet import evaluate_arrays, read_gt, read_predictions

    scenes = {}
    for r in ok:
        gt_file = gt_root / f"{r.scene}.txt"
        if not gt_file.exists():
            gt_file = gt_root / r.scene / "gt" / f"{r.scene}.txt"
        gt = read_gt(gt_file)
        scenes[r.scene] = (gt, read_predictions(Path(r.out) / f"{r.scene}.txt", gt.size))
    return evaluate_arrays(scenes, config)


def cmd_demo(args: argparse.Namespace) -> int:
    from re0.evaluation.scannet import EvalConfig, evaluate_dirs
    from re0.masks.providers import default_masks
    from re0.run import segment_scene
    from re0.scene.synth import SynthConfig, write_scene

    root: Path = args.out
    if root.exists() and not root.is_dir():
        raise SceneError(
            f"{root}: exists and is not a folder (the demo writes a scene and outputs)"
        )
    scene_dir = root / f"synth_{args.seed:03d}"
    print(f"1/3 synthesising a room (seed {args.seed}) in {scene_dir} ...")
    write_scene(scene_dir, SynthConfig(seed=args.seed))
    config = run_config(args)
    providers = [config.masks] if config.masks else ["oracle", "oracle-noisy", default_masks()]
    rows = []
    for spec in providers:
        print(f"2/3 segmenting with --masks {spec} ...")
        out = root / f"out_{spec.replace(':', '_').replace('/', '_')}"
        config.masks = spec
        summary = segment_scene(scene_dir, out, config, quiet=args.quiet).summary
        res = evaluate_dirs(out, scene_dir / "gt", EvalConfig(label_mode="agnostic"))
        secs = sum(summary.seconds.values())
        rows.append(
            (spec, summary.counts["instances"], res["AP"], res["AP50"], res["AP25"], secs, out)
        )
    print("3/3 class-agnostic evaluation (ScanNet protocol) against the exact ground truth:\n")
    print(
        f"{'masks':<14} {'instances':>9} {'AP':>6} {'AP50':>6} {'AP25':>6} {'seconds':>8}  outputs"
    )
    for spec, n, ap, ap50, ap25, secs, out in rows:
        print(f"{spec:<14} {n:>9d} {ap:>6.3f} {ap50:>6.3f} {ap25:>6.3f} {secs:>8.1f}  {out}")
    print(f"\nscene: {scene_dir}   ground truth: {scene_dir / 'gt'}")
    look = rows[-1][6]
    print(f"look at the result: {look}/{scene_dir.name}_topdown.png (top-down view),")
    print(f"                    {look}/{scene_dir.name}_views.jpg (seen from the cameras),")
    print(f"                    {look}/{scene_dir.name}_instances.ply (any PLY viewer),")
    print(f"                    re0 view {look}   (in the browser)")
    print(f'search it:          re0 query {look} "table"')
    return 0


def cmd_masks(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from re0.masks.cache import CachedProvider, write_label_png
    from re0.masks.formats import list_mask_files, write_rle_json
    from re0.masks.providers import make_provider
    from re0.outputs import prepare_out_dir
    from re0.pipeline import predict_frames
    from re0.run import open_scan

    cfg = run_config(args)
    scene = open_scan(args.scene, cfg, cloud=False)
    provider = make_provider(args.masks, scene, cfg, cache=cfg.cache)
    out = prepare_out_dir(args.out)
    bar = tqdm(
        total=len(scene.frame_ids),
        desc=f"{scene.name}: masks",
        unit="frame",
        disable=True if args.quiet else None,
    )
    suffix, write = (".json", write_rle_json) if args.as_ == "rle" else (".png", write_label_png)
    # A frame's file of another kind already there would make the folder ambiguous to
    # precomputed:DIR; it may be someone's own masks, so refuse rather than delete it.
    wanted = {str(i) for i in scene.frame_ids}
    clash = [p for p in list_mask_files(out) if p.stem in wanted and p.suffix != suffix]
    if clash:
        raise SceneError(
            f"{out}: already holds masks of another kind ({clash[0].name}"
            f"{f' and {len(clash) - 1} more' if len(clash) > 1 else ''}); "
            "choose another --out or remove them"
        )
    n = 0
    for frame, labels in predict_frames(scene, provider):
        write(out / f"{frame.index}{suffix}", labels)
        n += 1
        bar.update(1)
    bar.close()
    hits = provider.hits if isinstance(provider, CachedProvider) else 0
    h, w = cfg.read.size
    kind = "COCO RLE mask files" if args.as_ == "rle" else "label images"
    print(
        f"{n} {kind} ({args.masks}, {h}x{w}) written to {out} ({hits} from the mask "
        f"cache); use them with --masks precomputed:{out}"
    )
    return 0


def add_parsers(sub: Any) -> None:
    s = sub.add_parser(
        "segment",
        help="segment one scan into 3D instances",
        description="Segment a scan (ScanNet, 7-Scenes, TUM RGB-D, a JSON manifest or a "
        "registered layout; see docs/formats.md); writes instances.npz, the ScanNet "
        "submission files, PLYs coloured by instance and by label, pictures and "
        "summary.json. A scan without a point cloud gets one fused from its depth frames.",
    )
    s.add_argument(
        "scene",
        type=Path,
        nargs="?",
        default=None,
        help=SCAN_HELP + " (default with --config OUT/summary.json: that run's)",
    )
    s.add_argument("--out", type=Path, required=True, help="output folder")
    add_segment_options(s)
    s.set_defaults(func=cmd_segment)

    s = sub.add_parser(
        "batch",
        help="segment every scene folder under ROOT (Ray tasks, resumable)",
        description="Segment every scene folder under ROOT into OUTROOT/<scene>/ as Ray "
        "tasks. Scenes already done with the same inputs and config are skipped (status "
        "'cached'); a failing scene is reported and the others go on; the exit status is "
        "1 when any scene failed. A scene whose worker or node is lost runs again on "
        "another node. OUTROOT/batch.jsonl gets a line per scene as it finishes (status, "
        "node). All options of 're0 segment' apply.",
    )
    s.add_argument("root", type=Path, help="folder whose subfolders are scenes")
    s.add_argument("--out", type=Path, required=True, help="output root (one folder per scene)")
    s.add_argument(
        "--workers", type=int, default=0, help="scenes at once (default: one per CPU core)"
    )
    s.add_argument(
        "--ray-address",
        default=None,
        help="join an existing Ray cluster (default: a local Ray instance)",
    )
    s.add_argument(
        "--gt",
        type=Path,
        default=None,
        help="ground truth: a folder of <scene>.txt (or ROOT itself, with "
        "<scene>/gt/<scene>.txt); writes OUTROOT/eval.json",
    )
    s.add_argument("--agnostic", action="store_true", help="class-agnostic evaluation")
    s.add_argument(
        "--label-mode", choices=["pred", "agnostic", "gt"], default=None, help="see re0 eval"
    )
    s.add_argument("--include-wall-floor", action="store_true", help="see re0 eval")
    add_segment_options(s)
    s.set_defaults(func=cmd_batch)

    s = sub.add_parser(
        "config",
        help="print the effective run config (every setting) as JSON",
        description="Print the run config that 're0 segment' would use with the same "
        "--method, --config, flags and --set: every setting of every stage, as JSON "
        "(a file 're0 segment --config' reads back). --keys lists the dotted keys that "
        "--set takes; --list the registered mask providers, scan layouts and embedders.",
    )
    s.add_argument("--keys", action="store_true", help="list the dotted keys instead")
    s.add_argument("--list", action="store_true", help="list the registered plug-ins instead")
    add_segment_options(s)
    s.set_defaults(func=cmd_config)

    s = sub.add_parser(
        "masks",
        help="write the 2D label images of a scan (and cache them)",
        description="Run a mask provider over a scan's frames and write one label PNG per "
        "frame (DIR/N.png, 0 = background), or with --as rle one COCO RLE JSON list of "
        "masks per frame (DIR/N.json, as SAM writes them): formats --masks "
        "precomputed:DIR reads.",
    )
    s.add_argument("scene", type=Path, help=SCAN_HELP)
    s.add_argument("--out", type=Path, required=True, help="folder for the per-frame files")
    s.add_argument(
        "--as",
        dest="as_",
        choices=["png", "rle"],
        default="png",
        help="png: N.png label images (default); rle: N.json COCO RLE masks",
    )
    add_masks_option(s, "sam")
    add_config_options(s)
    add_frame_options(s.add_argument_group("frames"))
    add_cache_option(s)
    s.set_defaults(func=cmd_masks)

    s = sub.add_parser(
        "demo",
        help="synthesise a room, segment it, evaluate it",
        description="End-to-end demo on a synthetic room: prints a table of AP per mask "
        "provider and where the outputs are.",
    )
    s.add_argument(
        "--out",
        type=Path,
        default=Path("out/demo"),
        help="folder for the scene and outputs (default: out/demo)",
    )
    s.add_argument("--seed", type=int, default=0, help="scene seed (default: 0)")
    add_segment_options(s)
    s.set_defaults(func=cmd_demo)
