"""Benchmark of the ``sam`` mask provider: seconds per frame, masks per frame, a contact sheet.

Reads ``color/N.jpg`` of a ScanNet-layout scan (default ../shared/data/scene0378_00) at a
frame step (default 10), resizes to the processing size (default 240 x 320, bilinear),
runs :class:`re0.masks.sam.SamProvider` on chunks of ``frames_per_encoder`` frames and
prints mean and worst seconds per frame (the chunk's time shared by its frames) and masks
per frame. Writes a contact sheet PNG (frame | coloured masks) outside the repository.

Usage::

    python benchmarks/bench_masks.py [--scene DIR] [--step 10] [--size 240x320]
        [--out /tmp/re0_bench/masks_contact.png] [--set field=value ...] [--with-3d]
        [--prompts grid,scene]

``--prompts grid,scene`` times the grid prompts and the 3D prompts
(``SamConfig.prompts = scene``: points of the scan's cloud seen by each frame) one after
the other on the same frames, read through the scan reader (real depth and poses), in
one run; the contact sheet shows the last.

``--with-3d`` adds a third panel per frame: the instances of ``re0 segment`` (CLI
defaults) seen from that frame, so the sheet shows the masks and what the 3D stages made
of them side by side.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from re0.masks.sam import SamConfig, SamProvider  # noqa: E402
from re0.pictures import overlay  # noqa: E402
from re0.scene.types import Frame, Intrinsics  # noqa: E402


def load_frames(scene: Path, step: int, size: tuple[int, int]) -> list[Frame]:
    """Colour frames of a scan at ``size`` (H, W); depth/pose are placeholders."""
    ids = sorted(int(p.stem) for p in (scene / "color").glob("*.jpg"))[::step]
    h, w = size
    intr = Intrinsics(1.0, 1.0, w / 2, h / 2, w, h)
    frames = []
    for i in ids:
        img = Image.open(scene / "color" / f"{i}.jpg").convert("RGB")
        color = np.asarray(img.resize((w, h), Image.Resampling.BILINEAR))
        frames.append(
            Frame(
                i,
                color,
                np.zeros((h, w), np.float32),
                np.eye(4),
                intr,
                scene / "color" / f"{i}.jpg",
            )
        )
    return frames


def contact_sheet(
    frames: list[Frame],
    labels: list[np.ndarray],
    path: Path,
    cols: int = 4,
    instances: list[tuple[np.ndarray, np.ndarray]] | None = None,
) -> None:
    """Write frame | masks (| 3D instances) panels in a grid, with frame id and counts."""
    h, w = frames[0].color.shape[:2]
    extra = [None] * len(frames) if instances is None else instances
    per = 2 if instances is None else 3  # images per frame
    rows = (len(frames) + cols - 1) // cols
    sheet = Image.new("RGB", (cols * per * w + (cols - 1) * 8, rows * (h + 16)), "white")
    draw = ImageDraw.Draw(sheet)
    for k, (f, lab, inst) in enumerate(zip(frames, labels, extra, strict=True)):
        r, c = divmod(k, cols)
        x, y = c * (per * w + 8), r * (h + 16)
        sheet.paste(Image.fromarray(f.color), (x, y + 14))
        sheet.paste(Image.fromarray(overlay(f.color, lab)), (x + w, y + 14))
        title = f"frame {f.index}: {len(np.unique(lab[lab > 0]))} masks"
        if inst is not None:
            color, ids = inst
            sheet.paste(Image.fromarray(overlay(color, ids)), (x + 2 * w, y + 14))
            title += f" | 3D: {len(np.unique(ids[ids > 0]))} instances"
        draw.text((x + 2, y + 1), title, fill="black")
    path.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(path)


def instances_in_frames(
    scene: Path, step: int, size: tuple[int, int], cfg: SamConfig
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``re0 segment``'s instances (CLI defaults: on scene0378_00 its 64 views, masks
    ``sam`` with ``cfg`` from the cache; no embedder, which leaves the instances as they
    are) seen from every ``step``-th frame: (colour, instance image) pairs in the
    pipeline's processing camera (re0.pictures)."""
    import tempfile

    from re0.config import RunConfig
    from re0.pictures import frame_instances
    from re0.run import open_scan, segment_scene
    from re0.scene.config import ReadConfig, SourceConfig
    from re0.scene.readers import open_scene

    run = RunConfig(masks="sam", embedder="none", sam=cfg).with_values({"read.size": list(size)})
    sc = open_scan(scene, run)
    with tempfile.TemporaryDirectory(prefix="re0-bench-masks-") as folder:
        res = segment_scene(sc, folder, run, quiet=True)
    print(f"3D: {res.n_instances} instances from {len(sc.frame_ids)} views")
    views = open_scene(scene, ReadConfig(frame_step=step, min_frames=0, size=size), SourceConfig())
    out = []
    for i in views.frame_ids:
        f = views.load_frame(i)
        out.append((f.color, frame_instances(sc.points, res.point_instance, f, run.projection)))
    return out


def parse_set(items: list[str]) -> dict[str, object]:
    """``field=value`` overrides for SamConfig (values parsed as Python literals)."""
    import ast

    out: dict[str, object] = {}
    for it in items:
        k, v = it.split("=", 1)
        try:
            out[k] = ast.literal_eval(v)
        except (ValueError, SyntaxError):
            out[k] = v
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, default=ROOT.parent / "shared/data/scene0378_00")
    ap.add_argument("--step", type=int, default=10)
    ap.add_argument("--size", default="240x320", help="HxW processing size")
    ap.add_argument(
        "--out",
        type=Path,
        default=Path("/tmp/re0_bench/masks_contact.png"),
        help="contact sheet PNG (a folder: masks_contact.png in it)",
    )
    ap.add_argument("--limit", type=int, default=0, help="only the first N frames (0 = all)")
    ap.add_argument("--set", nargs="*", default=[], help="SamConfig overrides field=value")
    ap.add_argument(
        "--with-3d",
        action="store_true",
        help="also segment the scan (CLI defaults, masks cached) and show its 3D instances "
        "from the same frames as a third panel (what the 3D stages make of the masks)",
    )
    ap.add_argument(
        "--prompts",
        default="",
        help="comma-separated SamConfig.prompts modes to time one after the other "
        "(grid,scene), on frames with real depth and poses",
    )
    args = ap.parse_args(argv)
    if args.out.suffix.lower() != ".png":
        args.out = args.out / "masks_contact.png"
    h, w = (int(v) for v in args.size.lower().split("x"))
    modes = [m for m in args.prompts.split(",") if m]
    points = None
    if modes:
        from re0.config import RunConfig
        from re0.run import open_scan

        run = RunConfig(masks="sam", embedder="none").with_values(
            {"read.frame_step": args.step, "read.min_frames": 0, "read.size": [h, w]}
        )
        scan = open_scan(args.scene, run)
        frames = [scan.load_frame(i) for i in scan.frame_ids]
        points = scan.points
    else:
        frames = load_frames(args.scene, args.step, (h, w))
    if args.limit:
        frames = frames[: args.limit]
    base = dataclasses.replace(SamConfig(), **parse_set(args.set))  # type: ignore[arg-type]
    for mode in modes or [base.prompts]:
        cfg = dataclasses.replace(base, prompts=mode)
        labels = time_masks(args, frames, cfg, points)
    instances = None
    if args.with_3d:
        instances = instances_in_frames(args.scene, args.step, (h, w), cfg)[: len(frames)]
    contact_sheet(frames, labels, args.out, cols=3 if args.with_3d else 4, instances=instances)
    print(f"contact sheet: {args.out}")
    return 0


def time_masks(
    args: argparse.Namespace, frames: list[Frame], cfg: SamConfig, points: np.ndarray | None
) -> list[np.ndarray]:
    """Time ``cfg``'s masks on ``frames`` and print the table; returns the label images."""
    h, w = frames[0].shape
    # The provider itself, not a run: this benchmark times the masks alone (no cache, no
    # 3D stages); --with-3d segments through re0.run.segment_scene.
    prov = SamProvider(cfg)
    if cfg.prompts == "scene" and points is not None:
        prov.use_scene(points)
    k = prov.frames_per_encoder
    prov.predict_batch(frames[:k])  # warm-up: ORT allocates buffers on the first run
    per_frame: list[float] = []
    labels: list[np.ndarray] = []
    tot = {"enc": 0.0, "dec": 0.0, "post": 0.0, "prompts": 0.0}
    # CPU time of this process / threads: what wall time would be on 2 idle cores; it
    # stays honest when other jobs share the machine (wall time then inflates).
    cpu0 = time.process_time()
    for s in range(0, len(frames), k):
        chunk = frames[s : s + k]
        t0 = time.perf_counter()
        labels += prov.predict_batch(chunk)
        dt = time.perf_counter() - t0
        per_frame += [dt / len(chunk)] * len(chunk)
        st = prov.stats
        tot["enc"] += st.encoder_s
        tot["dec"] += st.decoder_s
        tot["post"] += st.post_s
        tot["prompts"] += st.prompts
    cpu_per_frame = (time.process_time() - cpu0) / len(frames) / cfg.threads
    n = len(frames)
    counts = [len(np.unique(lab[lab > 0])) for lab in labels]
    print(f"scene {args.scene.name}, {n} frames (step {args.step}) at {h}x{w}, {k} frames/encoder, "
          f"prompts {cfg.prompts}")  # fmt: skip
    print(f"config: {cfg}")
    print(f"{'metric':<28}{'value':>10}")
    print(f"{'mean s/frame':<28}{np.mean(per_frame):>10.3f}")
    print(f"{'worst s/frame':<28}{np.max(per_frame):>10.3f}")
    print(f"{'cpu s/frame / threads':<28}{cpu_per_frame:>10.3f}")
    print(f"{'encoder s/frame':<28}{tot['enc'] / n:>10.3f}")
    print(f"{'decoder s/frame':<28}{tot['dec'] / n:>10.3f}")
    print(f"{'post-processing s/frame':<28}{tot['post'] / n:>10.3f}")
    print(f"{'prompts/frame':<28}{tot['prompts'] / n:>10.1f}")
    print(f"{'masks/frame (mean)':<28}{np.mean(counts):>10.1f}")
    print(f"{'masks/frame (min-max)':<28}{f'{min(counts)}-{max(counts)}':>10}")
    return labels


if __name__ == "__main__":
    raise SystemExit(main())
