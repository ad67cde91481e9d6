"""Writing a segmentation: ``instances.npz``, ScanNet submission files, PLY, ``summary.json``.

Everything is first written into a staging folder inside ``OUT`` and then renamed into
place, ``summary.json`` last, so a crash never leaves a half-written file: either the
old outputs or the new ones (a present ``summary.json`` means the set is complete).
"""

from __future__ import annotations

import io
import json
import os
import shutil
import tempfile
import typing
import zipfile
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from re0 import __version__
from re0.arrays import NPY_ERRORS
from re0.lift.filter import instance_groups
from re0.lift.unions import union_masks
from re0.pictures import instance_colors, label_colors, topdown_marks, topdown_png
from re0.scene.ply import write_ply
from re0.scene.types import SceneError


def _write_extra_plys(
    stage: Path,
    out: Path,
    scene_name: str,
    points: np.ndarray,
    point_instance: np.ndarray,
    labels: np.ndarray,
    instance_rgb: np.ndarray,
    fused_colors: np.ndarray | None,
    export_instances: bool,
) -> dict[str, Path]:
    """The label PLY, the fused cloud and the per-instance PLYs, into ``stage``."""
    names: dict[str, Path] = {}
    # Label of each point through its instance (0 = no instance or unknown class).
    point_label = np.r_[0, labels][point_instance]
    write_ply(stage / f"{scene_name}_labels.ply", points, label_colors(point_label))
    names["labels_ply"] = out / f"{scene_name}_labels.ply"
    if fused_colors is not None:
        write_ply(stage / f"{scene_name}_fused.ply", points, fused_colors,
                  comments=["re0: fused from the depth frames"])  # fmt: skip
        names["fused_ply"] = out / f"{scene_name}_fused.ply"
    if export_instances:
        (stage / "instances").mkdir()
        rgb = instance_rgb if fused_colors is None else fused_colors
        # One sort groups the points of every instance: no pass over the cloud per instance.
        order, bounds = instance_groups(point_instance, labels.size)
        for k in range(1, labels.size + 1):
            idx = order[bounds[k - 1] : bounds[k]]
            write_ply(stage / "instances" / f"{scene_name}_{k:03d}.ply", points[idx], rgb[idx])
        names["instances_dir"] = out / "instances"
    return names


def instance_names(labels: np.ndarray, listed: list[dict[str, Any]] | None = None) -> list[str]:
    """Label name per instance: ``listed[i]["name"]`` (``Summary.instances``: semantics
    writes them, for any vocabulary), else the ScanNet200 name of each class id ("" =
    none)."""
    k = int(np.asarray(labels).shape[0])
    if isinstance(listed, list) and len(listed) == k and all(isinstance(e, dict) for e in listed):
        return [str(e.get("name") or "") for e in listed]
    from re0.evaluation.classes import SCANNET200_CLASSES

    names = dict(SCANNET200_CLASSES)
    return [names.get(int(v), "") if v > 0 else "" for v in np.asarray(labels).tolist()]


def mask_stem(scene_name: str) -> str:
    """The scene's name as the stem of its ``pred_mask/`` files: the submission's lines
    are split at whitespace (as the ScanNet script reads them), so a name with spaces
    gets underscores there; any other character, non-ASCII letters included, stays."""
    return "_".join(scene_name.split()) or "scene"


def mask_file_bytes(mask: np.ndarray) -> bytes:
    """A ScanNet ``pred_mask`` file: one ``0``/``1`` line per point, built without a loop."""
    buf = np.empty((mask.size, 2), dtype=np.uint8)
    buf[:, 0] = np.where(mask, ord("1"), ord("0"))
    buf[:, 1] = ord("\n")
    return buf.tobytes()


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """An ``.npz`` (deflated zip of ``.npy`` members) that ``np.load`` reads, byte-identical
    for identical arrays: ``np.savez_compressed`` stamps each member with the current time,
    which would make reruns differ."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(arrays):
            member = io.BytesIO()
            np.save(member, np.ascontiguousarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, member.getvalue())
    return buf.getvalue()


def _write_bytes(path: Path, data: bytes) -> None:
    with open(path, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())


def prepare_out_dir(out: Path) -> Path:
    """Create ``out`` (and parents); one-line errors for a file in the way or no permission."""
    probe_out_dir(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise SceneError(f"{out}: cannot write ({err.strerror})") from err
    return probe_out_dir(out)


def probe_out_dir(out: Path) -> Path:
    """The one-line errors of :func:`prepare_out_dir` (a file in the way, no permission)
    without creating anything: the probe file goes into ``out`` when it exists, else into
    its nearest existing parent (where ``out`` will be created), and is removed at once."""
    if out.exists() and not out.is_dir():
        raise SceneError(f"{out}: output path exists and is not a folder")
    base = out
    while not base.exists() and base != base.parent:
        base = base.parent
    if not base.is_dir():
        raise SceneError(f"{out}: cannot create the output folder ({base} is not a folder)")
    try:
        with tempfile.NamedTemporaryFile(dir=base, prefix=".re0-probe-"):
            pass
    except PermissionError as err:
        raise SceneError(f"{out}: no permission to write here") from err
    except OSError as err:
        raise SceneError(f"{out}: cannot write ({err.strerror})") from err
    return out


def check_out_dir(out: Path, scene_name: str | None, scene_root: Path | str | None) -> None:
    """Refuse an output folder that must not take the outputs of ``scene_name``: the scan
    folder itself or a folder inside it (outputs would mix with the scan's files), or one
    that holds the outputs of another scene (its ``summary.json`` names another scene:
    ``re0 segment`` replaces its own outputs, never another scene's; skipped while the
    name is not known, None)."""
    if scene_root is not None:
        root = Path(scene_root).resolve()
        if root.is_file():  # a manifest: its folder holds the scan's files
            root = root.parent
        here = out.resolve()
        if here == root or root in here.parents:
            where = "is the scan folder" if here == root else f"is inside the scan folder {root}"
            raise SceneError(f"--out {out} {where}: choose an output folder outside the scan")
    summary = out / "summary.json"
    if scene_name is not None and summary.is_file():
        try:
            other = json.loads(summary.read_text()).get("scene")
        except (OSError, ValueError, UnicodeDecodeError, AttributeError):
            other = None  # not a re0 summary: nothing to keep apart
        if isinstance(other, str) and other != scene_name:
            raise SceneError(
                f"{out}: holds the outputs of another scene ({other!r}, summary.json); "
                f"use another --out folder for {scene_name!r}"
            )


def write_segmentation(
    out: Path,
    scene_name: str,
    points: np.ndarray,
    point_instance: np.ndarray,
    scores: np.ndarray,
    labels: np.ndarray | None,
    arrays: dict[str, np.ndarray],
    summary: Summary,
    *,
    fused_colors: np.ndarray | None = None,
    export_instances: bool = False,
    unions: np.ndarray | None = None,
    union_scores: np.ndarray | None = None,
    views: bytes | None = None,
) -> dict[str, Path]:
    """Write all outputs of one scene atomically.

    Parameters
    ----------
    out : Path
        Output folder (created).
    scene_name : str
    points : (N, 3) float32
    point_instance : (N,) int32
        1..K, 0 = none.
    scores : (K,) float
        Confidence per instance.
    labels : (K,) int or None
        ScanNet200 class id per instance (0 = unknown, before semantics).
    arrays : dict
        Extra arrays for ``instances.npz``.
    summary : Summary
        Contents of ``summary.json`` (the paths written are added).
    fused_colors : (N, 3) uint8, optional
        The scene's own colours when its cloud was fused from depth: ``points`` with
        them are written as ``<scene>_fused.ply``, the cloud the other outputs index.
    export_instances : bool
        Also write ``instances/<scene>_NNN.ply``, the points of each instance in their
        scene colours (``fused_colors``) or, without those, the instance colour.
    unions : (M, 2) int, optional
        Union proposals (``re0.lift.unions``): pairs of instance ids whose points
        together are one more prediction in the submission (``<scene>_uNNN.txt``,
        labelled with the larger instance's class), and ``unions`` in the npz.
    union_scores : (M,) float, optional
        Their confidences (required with ``unions``).
    views : bytes, optional
        The camera-view sheet (a JPEG, :func:`re0.pictures.camera_views`), written as
        ``<scene>_views.jpg``.
    """
    out = prepare_out_dir(out)
    # Staging folders of a run that was killed: never part of the outputs, so remove.
    for stale in [*out.glob(".re0-stage-*"), *out.glob(".re0-old-*")]:
        shutil.rmtree(stale, ignore_errors=True)
    k = int(scores.shape[0])
    lab = np.zeros(k, np.int64) if labels is None else np.asarray(labels, np.int64)
    pairs = np.zeros((0, 2), np.int64) if unions is None else np.asarray(unions, np.int64)
    u_scores = np.zeros(0) if union_scores is None else np.asarray(union_scores, np.float64)
    if pairs.shape[0] != u_scores.shape[0]:
        raise ValueError(f"{pairs.shape[0]} unions but {u_scores.shape[0]} union scores")
    stage = Path(tempfile.mkdtemp(prefix=".re0-stage-", dir=out))
    try:
        names: dict[str, Path] = {}
        # instances.npz
        payload: dict[str, np.ndarray] = {
            "point_instance": point_instance.astype(np.int32),
            "scores": scores.astype(np.float32),
            "labels": lab.astype(np.int32),
            "unions": pairs.reshape(-1, 2).astype(np.int32),
            "union_scores": u_scores.astype(np.float32),
            **arrays,
        }
        _write_bytes(stage / "instances.npz", npz_bytes(payload))
        names["npz"] = out / "instances.npz"
        # ScanNet submission: <scene>.txt + pred_mask/<scene>_<k>.txt
        (stage / "pred_mask").mkdir()
        lines = []
        for i in range(k):
            fname = f"{mask_stem(scene_name)}_{i + 1:03d}.txt"
            _write_bytes(stage / "pred_mask" / fname, mask_file_bytes(point_instance == i + 1))
            lines.append(f"pred_mask/{fname} {int(lab[i])} {float(scores[i]):.6f}\n")
        sizes = np.bincount(point_instance, minlength=k + 1)
        masks = union_masks(point_instance, pairs)
        for m, ((a, b), u_score, mask) in enumerate(zip(pairs, u_scores, masks, strict=True)):
            fname = f"{mask_stem(scene_name)}_u{m + 1:03d}.txt"
            _write_bytes(stage / "pred_mask" / fname, mask_file_bytes(mask))
            u_lab = lab[(a if sizes[a] >= sizes[b] else b) - 1]
            lines.append(f"pred_mask/{fname} {int(u_lab)} {float(u_score):.6f}\n")
        _write_bytes(stage / f"{scene_name}.txt", "".join(lines).encode())
        names["submission"] = out / f"{scene_name}.txt"
        # PLY coloured by instance, with each point's instance and class id as int32
        # vertex properties: scalar fields to filter by in CloudCompare or MeshLab.
        colors = instance_colors(k)[point_instance]
        point_label = np.r_[0, lab][point_instance]  # 0 = no instance or unknown class
        ids = {"instance": point_instance.astype(np.int32), "label": point_label.astype(np.int32)}
        write_ply(stage / f"{scene_name}_instances.ply", points, colors, fields=ids)
        names["ply"] = out / f"{scene_name}_instances.ply"
        names.update(_write_extra_plys(stage, out, scene_name, points, point_instance, lab,
                                       colors, fused_colors, export_instances))  # fmt: skip
        marks = topdown_marks(points, point_instance, instance_names(lab, summary.instances))
        topdown = topdown_png(points, colors, marks=marks)
        _write_bytes(stage / f"{scene_name}_topdown.png", topdown)
        names["topdown"] = out / f"{scene_name}_topdown.png"
        if views is not None:
            _write_bytes(stage / f"{scene_name}_views.jpg", views)
            names["views"] = out / f"{scene_name}_views.jpg"
        else:  # an earlier run's sheet would show other instances
            (out / f"{scene_name}_views.jpg").unlink(missing_ok=True)
        outputs = {key: str(p) for key, p in names.items()}
        outputs["summary"] = str(out / "summary.json")
        summary = replace(summary, outputs=outputs)
        _write_bytes(stage / "summary.json", json.dumps(summary.to_dict(), indent=2).encode())

        # Commit: summary.json first removed, then everything moved, summary.json last.
        final_summary = out / "summary.json"
        if final_summary.exists():
            final_summary.unlink()
        # Folders cannot be replaced in one rename: move the old ones aside first. An old
        # instances/ goes even when this run exports none, so no stale PLYs remain.
        for sub in ("pred_mask", "instances"):
            old = out / sub
            if old.exists():
                trash = Path(tempfile.mkdtemp(prefix=".re0-old-", dir=out))
                old.rename(trash / sub)
                shutil.rmtree(trash, ignore_errors=True)
        for p in stage.iterdir():
            if p.name != "summary.json":
                os.replace(p, out / p.name)
        os.replace(stage / "summary.json", final_summary)
    except OSError as err:
        raise SceneError(f"{out}: writing outputs failed ({err.strerror or err})") from err
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    names["summary"] = out / "summary.json"
    return names


# --------------------------------------------------------------------------- reading back

SCHEMA_VERSION = 1
"""Version of the ``summary.json`` layout; ``read_result`` reads this one and 0.13's."""

OLDEST_READ = (0, 13)
"""The oldest re0 version whose output folders :func:`read_result` reads."""


@dataclass
class Summary:
    """``summary.json``: what a run read, did and wrote. Written by :func:`re0.run.segment_scene`,
    read by :func:`read_result` (and so by ``re0 query``, ``re0 view`` and ``re0 batch``)."""

    scene: str
    re0_version: str = __version__
    scene_dir: str = ""
    format: str = "scannet"
    point_cloud: str = ""
    """The cloud file the outputs index, or ``fused from depth``."""
    masks: str = ""
    """The mask provider spec used (the default resolved)."""
    counts: dict[str, int] = field(default_factory=dict)
    superpoints: str = "off"
    """Where the superpoints came from (``re0.pipeline.SUPERPOINT_SOURCES``)."""
    seconds: dict[str, float] = field(default_factory=dict)
    config: dict[str, Any] = field(default_factory=dict)
    """The :class:`re0.config.RunConfig` of the run, as a dict: ``--config`` replays it."""
    skipped_frames: dict[str, str] = field(default_factory=dict)
    fingerprint: str | None = None
    """Hash of the inputs and config (``re0 batch`` skips a scene whose hash is unchanged)."""
    semantics: dict[str, Any] | None = None
    """Embedder, vocabulary and fusion counts; None without semantics."""
    instances: list[dict[str, Any]] = field(default_factory=list)
    """One entry per instance with semantics (id, label, name, confidence...)."""
    pose_offset: dict[str, Any] | None = None
    """What the pose check measured (degrees, metres, frames, refined); None unchecked."""
    outputs: dict[str, str] = field(default_factory=dict)
    """Paths written, by kind (npz, submission, ply, topdown, views, summary...)."""
    schema: int = SCHEMA_VERSION

    def to_dict(self) -> dict[str, Any]:
        data = {"re0_version": self.re0_version, **asdict(self)}
        for key in ("semantics", "pose_offset"):
            if data[key] is None:
                del data[key]
        if not data["instances"]:
            del data["instances"]
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: Path) -> Summary:
        """Parse a summary dict; a folder of another version is a one-line error."""
        version = str(data.get("re0_version", "?"))
        schema = data.get("schema", 0)
        if not isinstance(schema, int) or schema > SCHEMA_VERSION:
            raise SceneError(
                f"{where}: written by re0 {version} (summary schema {schema}); this re0 "
                f"{__version__} reads schema {SCHEMA_VERSION} and older: upgrade re0"
            )
        if schema == 0 and _version_tuple(version) < OLDEST_READ:
            raise SceneError(
                f"{where}: written by re0 {version}; re0 {__version__} reads output folders "
                f"of re0 {'.'.join(map(str, OLDEST_READ))} and newer: segment the scan again"
            )
        from re0.config import coerce

        hints = typing.get_type_hints(cls)
        known = {k: coerce(v, hints[k], f"{where}: {k}") for k, v in data.items() if k in hints}
        known["schema"] = SCHEMA_VERSION
        try:
            return cls(**known)
        except TypeError as err:
            raise SceneError(f"{where}: incomplete summary ({err})") from err

    @property
    def embedder(self) -> str | None:
        """The embedder spec that made the features (None without semantics)."""
        spec = (self.semantics or {}).get("embedder") or self.config.get("embedder")
        return str(spec) if spec and spec != "none" else None

    def run_config(self) -> Any:
        """The run's :class:`re0.config.RunConfig`; settings an older version had and
        this one dropped are left out."""
        from re0.config import RunConfig

        config = dict(self.config)
        config["masks"] = self.masks
        return RunConfig.from_dict(config, strict=self.re0_version == __version__)


def _version_tuple(version: str) -> tuple[int, ...]:
    parts = []
    for p in version.split(".")[:3]:
        digits = "".join(c for c in p if c.isdigit())
        parts.append(int(digits) if digits else 0)
    return tuple(parts)


@dataclass
class Result:
    """One scene's segmentation, as :func:`re0.segment_scene` returns it and
    :func:`read_result` reads it back from the output folder.

    Attributes
    ----------
    point_instance : (N,) int32
        Instance of each point, 1..K (by descending score), 0 = none.
    scores : (K,) float32
        Submission confidence of each instance (row k-1 for instance k).
    labels : (K,) int32
        Class id of each instance (0 = unknown, e.g. without semantics).
    features : (K, D) float32 or None
        L2-normalised image-text feature of each instance, None without semantics.
    summary : Summary
        ``summary.json``.
    arrays : dict of str to ndarray
        Every array of ``instances.npz`` (unions, view frames and boxes...).
    out : Path
        The output folder.
    """

    point_instance: np.ndarray
    scores: np.ndarray
    labels: np.ndarray
    features: np.ndarray | None
    summary: Summary
    arrays: dict[str, np.ndarray]
    out: Path

    @property
    def n_instances(self) -> int:
        return int(self.scores.shape[0])

    @property
    def scene(self) -> str:
        return self.summary.scene

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Result):
            return NotImplemented
        same = self.arrays.keys() == other.arrays.keys() and all(
            np.array_equal(v, other.arrays[k]) for k, v in self.arrays.items()
        )
        return same and self.summary == other.summary


def _check_kind(
    npz: Path, name: str, arr: np.ndarray, kind: str, shape: tuple[int, ...] | None
) -> None:
    """A one-line error unless ``arr`` is of numpy kind ``kind`` (integer "i" or float
    "f", unsigned counting as integer) with ``shape`` (None: any 1-D shape)."""
    is_kind = arr.dtype.kind in ("iu" if kind == "i" else "f")
    ok_shape = arr.ndim == 1 if shape is None else arr.shape == shape
    if not (is_kind and ok_shape):
        want = "integer" if kind == "i" else "float"
        dims = "(N,)" if shape is None else str(shape)
        raise SceneError(
            f"{npz}: {name} must be a {want} array of shape {dims}, got {arr.dtype} {arr.shape}"
        )


def read_summary(out: Path | str) -> Summary:
    """``OUT/summary.json``, typed; one-line errors naming the file."""
    path = Path(out) / "summary.json"
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError as err:
        raise SceneError(f"{path}: missing (is {out} an output folder of re0 segment?)") from err
    except (OSError, ValueError, UnicodeDecodeError) as err:
        raise SceneError(f"{path}: not valid JSON") from err
    if not isinstance(data, dict):
        raise SceneError(f"{path}: not a re0 summary")
    return Summary.from_dict(data, path)


def read_result(out: Path | str) -> Result:
    """The :class:`Result` in an output folder of ``re0 segment`` (this version's or 0.13's).

    Examples
    --------
    >>> import re0                                     # doctest: +SKIP
    >>> result = re0.read_result("out/scene0470_00")   # doctest: +SKIP
    >>> result.n_instances, result.point_instance.shape  # doctest: +SKIP
    (52, (237360,))
    """
    out = Path(out)
    summary = read_summary(out)
    npz = out / "instances.npz"
    try:
        with np.load(npz, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError as err:
        raise SceneError(f"{npz}: missing") from err
    except NPY_ERRORS as err:
        raise SceneError(f"{npz}: unreadable ({err})".replace("\n", " ")) from err
    try:
        point_instance, scores = arrays["point_instance"], arrays["scores"]
    except KeyError as err:
        raise SceneError(f"{npz}: no {err.args[0]} array") from err
    k = int(scores.shape[0]) if scores.ndim else 0
    labels = arrays.get("labels", np.zeros(k, np.int32))
    features = arrays.get("features")
    _check_kind(npz, "point_instance", point_instance, "i", None)
    _check_kind(npz, "scores", scores, "f", (k,))
    _check_kind(npz, "labels", labels, "i", (k,))
    if features is not None:
        _check_kind(npz, "features", features, "f", (k, features.shape[-1] if features.ndim else 0))
    if point_instance.size and int(point_instance.min()) < 0:
        raise SceneError(f"{npz}: point_instance has negative instance ids")
    if int(point_instance.max(initial=0)) > k:
        raise SceneError(f"{npz}: point_instance refers to instance > {k}")
    return Result(point_instance, scores, labels, features, summary, arrays, out)
