"""``re0 live SOURCE --out OUT``: segment a scan while it is captured.

SOURCE is a scan folder still being written (any layout; frames are taken as their
files complete) or a finished scan or ROS bag, read frame by frame. OUT is refreshed
atomically with a snapshot (no semantics) every ``--every`` seconds; Ctrl-C, SIGTERM,
``--idle`` seconds without a new frame, or the end of a finished source writes the
final outputs, as ``re0 segment`` writes them.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path
from typing import Any

from re0.scene.types import SceneError


class _Status:
    """One status line on stderr: rewritten in place on a terminal, else printed at
    each refresh."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet
        self.tty = sys.stderr.isatty()
        self.instances = 0

    def show(self, seg: Any, queued: int, final: bool = False) -> None:
        if self.quiet:
            return
        st = seg.stats
        line = (
            f"re0 live: {st.frames} frames lifted ({st.skipped} skipped), {queued} queued, "
            f"last frame {st.last_masks_s:.2f} s masks + {st.last_3d_s * 1000:.0f} ms 3D, "
            f"{self.instances} instances"
        )
        if self.tty and not final:
            print(f"\r{line}\033[K", end="", file=sys.stderr, flush=True)
        else:
            print(("\r" if self.tty else "") + line, file=sys.stderr, flush=True)


def cmd_live(args: argparse.Namespace) -> int:
    from re0.cli.options import run_config
    from re0.masks.providers import default_masks
    from re0.outputs import check_out_dir, probe_out_dir

    config = run_config(args)
    if args.every is not None:
        config.live.every_s = args.every
    if args.every_frames is not None:
        config.live.every_frames = args.every_frames
    config = type(config).from_dict(config.to_dict())  # the flags checked as --set is
    if not args.idle >= 0:
        raise SceneError(f"--idle {args.idle}: must be >= 0 seconds (0: wait for Ctrl-C)")
    if config.masks is None:
        config.masks = default_masks()
    out = probe_out_dir(args.out)
    source: Path = args.source
    if not source.exists():
        raise SceneError(f"{source}: not found")
    check_out_dir(out, None, source)
    status = _Status(args.quiet)
    if source.is_dir() and not _is_bag(source):
        return _live_folder(source, out, config, args, status)
    return _live_scan(source, out, config, args, status)


def _is_bag(path: Path) -> bool:
    try:
        from re0.scene.readers import detect_format

        return detect_format(path) == "rosbag"
    except SceneError:
        return False


def _segmenter(config: Any, scene: Any, load: Any, name: str, root: Path) -> Any:
    """A Segmenter on the scene's cloud when it has one (read once), else growing one."""
    from re0.live import Segmenter
    from re0.scene.ply import read_mesh

    cloud_path = getattr(scene, "cloud_path", None)
    if cloud_path is not None:
        try:
            scene.points, scene.colors, scene.faces = read_mesh(cloud_path)
        except SceneError as err:  # being replaced, or broken: the frames still count
            warnings.warn(f"{err}: growing a cloud from the depth frames", stacklevel=2)
        else:
            scene.fused = False
            return Segmenter(config, cloud=scene, load_frame=load, name=name, root=root)
    return Segmenter(config, load_frame=load, name=name, root=root)


def _refresh(seg: Any, out: Path, status: _Status) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = seg.write_snapshot(out)
    status.instances = result.n_instances


def _finish(
    seg: Any,
    out: Path,
    status: _Status,
    quiet: bool,
    source: Path | None = None,
    config: Any = None,
    unreadable: dict[int, str] | None = None,
) -> int:
    """The final outputs. For a folder (``source``) whose complete frame selection is
    not what was lifted (``read.min_frames`` lowers the frame step of a short scan, which
    a live run cannot know), ``live.relift`` segments the folder as ``re0 segment``
    would instead: the final outputs are then that run's (without the ``unreadable``
    frames the live run skipped)."""
    from re0.run import open_scan, segment_scene

    if not seg.frame_ids and not seg.queued:
        raise SceneError(f"{out}: no frame was lifted: nothing written")
    result = None
    if source is not None and config.live.relift:
        bad = unreadable or {}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            listed = open_scan(source, config, cloud=False)  # no cloud read or fused yet
        used = [f for f in listed.frame_ids if f not in bad]
        # The final outputs index the scan's own cloud when it has one by now (a capture
        # app may write it last), and its frame selection.
        other_cloud = (listed.cloud_path is None) != seg.grown
        if other_cloud or used != seg.frame_ids + seg.queued_ids:
            if not quiet:
                print(
                    f"re0 live: the finished scan has {len(used)} frames to use "
                    f"({len(seg.frame_ids) + seg.queued} lifted: the frame step and "
                    "--min-frames apply to the whole scan) and "
                    + ("a point cloud file" if listed.cloud_path else "no point cloud file")
                    + ": segmenting it as re0 segment does",
                    file=sys.stderr,
                )
            seg.close()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                full = open_scan(source, config)
            full.frame_ids = [f for f in full.frame_ids if f not in bad]
            full.skipped.update(bad)
            result = segment_scene(full, out, config, quiet=quiet)
    if result is None:
        result = seg.finish(out)
    status.instances = result.n_instances
    status.show(seg, 0, final=True)
    if not quiet:
        print(f"{result.scene}: {result.n_instances} instances; outputs in {out}/")
    return 0


def _live_scan(source: Path, out: Path, config: Any, args: Any, status: _Status) -> int:
    """A finished scan or bag, frame by frame, as if it were being captured."""
    from re0.live_source import scan_frames
    from re0.run import open_scan

    scene = open_scan(source, config, cloud=False)
    seg = _segmenter(config, scene, scene.load_frame, scene.name, scene.root)
    last = time.monotonic()
    since = 0
    try:
        for fid, frame in scan_frames(scene):
            if isinstance(frame, SceneError):
                warnings.warn(f"frame {fid} skipped: {frame}", stacklevel=1)
                continue
            since += len(seg.add_frame(frame))
            status.show(seg, seg.queued)
            if _due(config.live, last, since):
                _refresh(seg, out, status)
                last, since = time.monotonic(), 0
    except KeyboardInterrupt:
        pass  # Ctrl-C finishes with the frames so far
    return _finish(seg, out, status, args.quiet)


def _live_folder(source: Path, out: Path, config: Any, args: Any, status: _Status) -> int:
    """A folder being written: poll it, lift each frame as it completes."""
    from re0.live_source import GrowingFolder

    folder = GrowingFolder(source, config)
    unreadable: dict[int, str] = {}
    seg = None
    last = idle_since = time.monotonic()
    since = 0
    said = None
    try:
        while True:
            new = folder.poll()
            if not new and seg is None and folder.waiting_for and folder.waiting_for != said:
                if not args.quiet:
                    print(f"re0 live: waiting for frames ({folder.waiting_for})", file=sys.stderr)
                said = folder.waiting_for
            for k, fid in enumerate(new):
                if seg is None:
                    scene = folder.scene
                    assert scene is not None  # set by the poll that listed fid
                    seg = _segmenter(config, scene, folder.load, scene.name, source)
                try:
                    frame = folder.load(fid)
                except SceneError as err:
                    warnings.warn(f"frame {fid} skipped: {err}", stacklevel=1)
                    unreadable[fid] = str(err)
                    continue
                since += len(seg.add_frame(frame))
                status.show(seg, len(new) - k - 1 + seg.queued)
            now = time.monotonic()
            if new:
                idle_since = now
            if seg is not None and since and _due(config.live, last, since):
                _refresh(seg, out, status)
                last, since = time.monotonic(), 0
            if args.idle and seg is not None and now - idle_since > args.idle:
                break
            if not new:
                time.sleep(config.live.poll_s)
    except KeyboardInterrupt:
        pass  # Ctrl-C (or SIGTERM) finishes with the frames lifted so far
    if seg is None:
        raise SceneError(f"{source}: no frame arrived: nothing written")
    return _finish(seg, out, status, args.quiet, source, config, unreadable)


def _due(live: Any, last: float, since: int) -> bool:
    """Whether OUT is refreshed now: ``every_s`` seconds or ``every_frames`` frames."""
    by_time = live.every_s > 0 and time.monotonic() - last >= live.every_s
    by_frames = live.every_frames > 0 and since >= live.every_frames
    return by_time or by_frames


def add_parsers(sub: Any) -> None:
    from re0.cli.options import SCAN_HELP, add_segment_options

    s = sub.add_parser(
        "live",
        help="segment a scan while it is captured (a growing folder or a ROS bag)",
        description="Segment SOURCE frame by frame: a scan folder still being written "
        "(any layout; a frame counts once its colour, depth and pose files have all "
        "stopped changing), or a finished scan or ROS 1 / ROS 2 bag, read in capture "
        "order. OUT is refreshed atomically every --every seconds with the instances so "
        "far (no semantics); Ctrl-C, SIGTERM, --idle seconds without a new frame, or "
        "the end of a finished source writes the final outputs as 're0 segment' does. "
        "Without a point cloud in SOURCE the cloud grows from the depth frames. All "
        "options of 're0 segment' apply; 're0 view OUT --follow' shows it as it grows.",
    )
    s.add_argument("source", type=Path, help=SCAN_HELP + ", possibly still being written")
    s.add_argument("--out", type=Path, required=True, help="output folder")
    s.add_argument(
        "--every",
        type=float,
        default=None,
        metavar="SECONDS",
        help="refresh OUT every SECONDS (live.every_s, default 5; 0: only at the end)",
    )
    s.add_argument(
        "--every-frames",
        type=int,
        default=None,
        metavar="N",
        help="also refresh OUT after every N lifted frames (live.every_frames)",
    )
    s.add_argument(
        "--idle",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="finish when no new frame arrived for SECONDS (default 0: wait for Ctrl-C)",
    )
    add_segment_options(s)
    s.set_defaults(func=cmd_live)
