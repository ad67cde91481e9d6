"""``re0 export``: an output folder's instances in formats other viewers open.

``--glb FILE`` writes one binary glTF with one node per instance, named by its label
name and id (``chair_003``; ``instance_003`` without a class), each a point cloud in
the instance colours of ``<scene>_instances.ply``: a file a browser (three.js,
Blender, <model-viewer>) or a phone opens as it is. Points of no instance are left out.
glTF is +Y up and scans are +Z up, so every node carries the rotation that stands the
room upright; the point coordinates themselves are the scan's, unchanged.
"""

from __future__ import annotations

import argparse
import os
import re
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from re0.scene.types import SceneError

#: Scan axes (+Z up) to glTF's (+Y up): a -90 degree turn about +X, (x, y, z) -> (x, z, -y).
Z_UP_TO_Y_UP = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)


def node_names(names: list[str]) -> list[str]:
    """``<label>_<id>`` per instance (ids from 1, three digits as in ``pred_mask/``), the
    label's runs of other characters than letters and digits made ``_``."""
    out = []
    for k, name in enumerate(names, start=1):
        stem = re.sub(r"[^0-9A-Za-z]+", "_", name).strip("_") or "instance"
        out.append(f"{stem}_{k:03d}")
    return out


def glb_bytes(
    points: np.ndarray, colors: np.ndarray, point_instance: np.ndarray, names: list[str]
) -> bytes:
    """The GLB of a segmentation: one point-cloud node per instance (``names[k - 1]``
    for instance k), in ``colors``; points of instance 0 are left out."""
    import trimesh

    from re0.lift.filter import instance_groups

    scene = trimesh.Scene()
    k = len(names)
    # One sort groups every instance's points: no pass over the cloud per instance.
    order, bounds = instance_groups(point_instance, k)
    rgba = np.c_[colors, np.full(len(colors), 255, np.uint8)]
    for i, name in enumerate(node_names(names)):
        idx = order[bounds[i] : bounds[i + 1]]
        if idx.size == 0:  # an instance with no point (never from re0 segment)
            continue
        cloud = trimesh.PointCloud(points[idx].astype(np.float32), colors=rgba[idx])
        scene.add_geometry(cloud, node_name=name, geom_name=name, transform=Z_UP_TO_Y_UP)
    return bytes(scene.export(file_type="glb"))


def export_glb(out: Path, dest: Path) -> int:
    """Write the instances of the output folder ``out`` as a GLB at ``dest``; returns
    the number of nodes. One-line errors for a folder that is not re0's or a ``dest``
    whose folder is missing."""
    from re0.outputs import instance_names, read_result
    from re0.scene.ply import read_ply

    if not dest.parent.is_dir():
        raise SceneError(f"--glb {dest}: folder {dest.parent} not found")
    if dest.is_dir():
        raise SceneError(f"--glb {dest}: is a folder (give a file name such as scene.glb)")
    result = read_result(out)
    ply = Path(result.summary.outputs.get("ply") or out / f"{result.scene}_instances.ply")
    if not ply.is_file():  # a moved output folder: its summary names the old place
        ply = out / f"{result.scene}_instances.ply"
    points, colors = read_ply(ply)
    if len(points) != len(result.point_instance):
        raise SceneError(
            f"{ply}: {len(points)} points, but instances.npz has {len(result.point_instance)}"
        )
    names = instance_names(result.labels, result.summary.instances)
    data = glb_bytes(points, colors, result.point_instance, names)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", dir=dest.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        # mkstemp makes the file private; a GLB is for sharing: the usual permissions.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, dest)  # a reader never sees half a file
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return int(np.count_nonzero(np.bincount(result.point_instance, minlength=len(names) + 1)[1:]))


def cmd_export(args: argparse.Namespace) -> int:
    n = export_glb(args.out, args.glb)
    print(f"{n} instances written to {args.glb}")
    return 0


def add_parsers(sub: Any) -> None:
    s = sub.add_parser(
        "export",
        help="write an output folder's instances for other viewers (GLB)",
        description="Write the instances of an output folder of 're0 segment' as one "
        "GLB: a node per instance, named by label and id (chair_003), its points in the "
        "instance colour; +Y up, as glTF viewers (browsers, phones) expect.",
    )
    s.add_argument("out", type=Path, help="output folder of re0 segment")
    s.add_argument("--glb", type=Path, required=True, help="GLB file to write")
    s.set_defaults(func=cmd_export)
