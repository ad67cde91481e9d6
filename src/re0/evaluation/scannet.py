"""ScanNet(200) 3D instance-segmentation evaluation (AP, AP50, AP25).

A vectorised re-implementation of the official ScanNet benchmark script
``BenchmarkScripts/3d_evaluation/evaluate_semantic_instance.py`` (and its maintained
Python 3 copies in Mask3D / OpenMask3D), meant to give the same numbers.  The protocol
is summarised in ``docs/evaluation.md``; the points where the script is subtle are
commented where they are implemented.

Terms used below:

- *GT id*: the per-point ground-truth integer ``label_id * 1000 + instance``.
- *void* point: its label id ``gt_id // 1000`` is not an evaluated class (this includes
  unannotated points, ``gt_id == 0``, and ScanNet "groups", ``0 < gt_id < 1000``).
- *valid* GT instance: a GT id of an evaluated class with at least ``min_region_size``
  points; too-small instances of an evaluated class are kept only to let predictions that
  cover them be ignored instead of counted as false positives.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from re0.evaluation.classes import SCANNET200_CLASSES, WALL_FLOOR_IDS
from re0.scene.types import SceneError

#: IoU thresholds, built exactly as the script does (``0.6000000000000001`` etc.), since a
#: match needs ``IoU > threshold`` and an IoU equal to the rounded value must compare alike.
OVERLAPS: np.ndarray = np.append(np.arange(0.5, 0.95, 0.05), 0.25)
#: Columns of :data:`OVERLAPS` averaged into AP (0.50 ... 0.90), and the AP50 / AP25 columns.
_AP_COLS = np.flatnonzero(~np.isclose(OVERLAPS, 0.25))
_AP50_COL = int(np.flatnonzero(np.isclose(OVERLAPS, 0.5))[0])
_AP25_COL = int(np.flatnonzero(np.isclose(OVERLAPS, 0.25))[0])

#: Name of the single class in ``label_mode="agnostic"``.
AGNOSTIC_CLASS_NAME = "object"
#: File the official script writes into the prediction folder; never a scene.
_RESULT_FILE_NAME = "semantic_instance_evaluation.txt"
_CLASS_TSV = Path("shared") / "data" / "scannet200_classes.tsv"

#: One predicted instance: ``(mask, label_id, confidence)``, ``mask`` bool of shape ``(N,)``.
Prediction = tuple[np.ndarray, int, float]


@dataclass
class EvalConfig:
    """Options of the evaluation; the defaults reproduce the ScanNet200 benchmark."""

    label_mode: str = "pred"
    """How predictions get their class.

    ``"pred"``: the predicted label id (benchmark).  ``"agnostic"``: all GT instances of
    evaluated classes form one class and every prediction belongs to it, whatever its label.
    ``"gt"`` (mAP_GT): each prediction takes the most frequent GT label id among its points
    that carry an instance (``gt_id >= 1000``, any class, ties to the smaller id); with no
    such point it keeps its predicted label.
    """

    include_wall_floor: bool = False
    """Evaluate wall (1) and floor (3) too; the benchmark leaves them out (198 classes)."""

    min_region_size: int = 100
    """Minimum point count of a GT instance to be evaluated and of a prediction to be kept."""

    class_ids: tuple[int, ...] | None = None
    """Explicit evaluated label ids (subset of the class table); ``None``: all 200 classes,
    minus wall/floor unless ``include_wall_floor``.  Overrides ``include_wall_floor``."""

    class_file: str | None = None
    """Class table ``id<TAB>name`` with a header row; ``None``: look for
    ``shared/data/scannet200_classes.tsv`` above the cwd and the package, else use the
    embedded copy in :mod:`re0.evaluation.classes`."""

    include_missing_scenes: bool = False
    """:func:`evaluate_dirs` only: also evaluate GT scenes that have no prediction file, as
    scenes without predictions.  Off by default, as in the script, which evaluates exactly
    the scenes found in the prediction folder."""

    def __post_init__(self) -> None:
        if self.label_mode not in ("pred", "agnostic", "gt"):
            raise ValueError(
                f"label_mode must be 'pred', 'agnostic' or 'gt', got {self.label_mode!r}"
            )
        if self.min_region_size < 0:
            raise ValueError(f"min_region_size must be >= 0, got {self.min_region_size}")


@dataclass
class _Scene:
    """What one scene contributes once its masks are reduced to counts.

    ``G`` evaluated-class GT instances (valid or too small), ``P`` kept predictions.
    """

    gt_cls: np.ndarray  # (G,) int64 class index into the evaluated class list
    gt_size: np.ndarray  # (G,) int64 point count
    pred_cls: np.ndarray  # (P,) int64 class index
    pred_conf: np.ndarray  # (P,) float64
    pred_size: np.ndarray  # (P,) int64 point count
    pred_ignore_void: np.ndarray  # (P,) int64 points on void GT
    inter: np.ndarray  # (P, G) int64, zero where prediction and GT classes differ
    valid_gt: np.ndarray = field(init=False)  # (G,) bool

    def set_min_size(self, min_region_size: int) -> None:
        self.valid_gt = self.gt_size >= min_region_size


# --------------------------------------------------------------------------- classes


def _find_class_file() -> Path | None:
    """The class tsv in ``shared/data`` of the cwd, the package, or one of their parents."""
    starts = [Path.cwd().resolve(), Path(__file__).resolve().parent]
    for start in starts:
        for folder in (start, *start.parents):
            candidate = folder / _CLASS_TSV
            if candidate.is_file():
                return candidate
    return None


def load_class_table(path: str | os.PathLike[str] | None = None) -> list[tuple[int, str]]:
    """Read the ScanNet200 class table.

    Parameters
    ----------
    path
        A tsv ``id<TAB>name`` with one header row.  ``None``: the first
        ``shared/data/scannet200_classes.tsv`` found walking up from the cwd or from this
        package, else the embedded :data:`re0.evaluation.classes.SCANNET200_CLASSES`.

    Returns
    -------
    list of (int, str)
        ``(label_id, name)`` in file order.
    """
    file = Path(path) if path is not None else _find_class_file()
    if file is None:
        return list(SCANNET200_CLASSES)
    try:
        lines = file.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise SceneError(f"{file}: cannot read class table ({exc.strerror})") from None
    table: list[tuple[int, str]] = []
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        parts = line.split("\t")
        try:
            table.append((int(parts[0]), parts[1].strip()))
        except (ValueError, IndexError):
            raise SceneError(f"{file}:{number}: expected 'id<TAB>name', got {line!r}") from None
    if not table:
        raise SceneError(f"{file}: class table is empty")
    return table


def evaluated_classes(config: EvalConfig) -> tuple[np.ndarray, list[str]]:
    """Label ids and names of the evaluated classes.

    Returns
    -------
    ids : numpy.ndarray
        int64, shape ``(K,)``, in class-table order.
    names : list of str
        ``K`` names; ``[AGNOSTIC_CLASS_NAME]`` is *not* substituted here.
    """
    table = load_class_table(config.class_file)
    if config.class_ids is not None:
        wanted = set(config.class_ids)
        unknown = wanted - {i for i, _ in table}
        if unknown:
            raise ValueError(f"class_ids not in the class table: {sorted(unknown)}")
        table = [(i, n) for i, n in table if i in wanted]
    elif not config.include_wall_floor:
        table = [(i, n) for i, n in table if i not in WALL_FLOOR_IDS]
    return np.array([i for i, _ in table], dtype=np.int64), [n for _, n in table]


# --------------------------------------------------------------------------- reading


def _parse_ints(data: bytes, path: Path) -> np.ndarray:
    """Whitespace-separated integers -> int64 array; SceneError naming ``path`` otherwise."""
    if not data.strip():
        return np.zeros(0, dtype=np.int64)
    try:
        # np.fromstring's text mode is C-speed and, in NumPy 2, raises on any token that is
        # not an integer instead of stopping early.
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            return np.fromstring(data, dtype=np.int64, sep=" ")
    except (ValueError, DeprecationWarning):
        raise SceneError(f"{path}: expected one integer per line") from None


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as exc:
        raise SceneError(f"{path}: cannot read ({exc.strerror or exc})") from None


def read_gt(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a ScanNet GT instance file.

    Parameters
    ----------
    path
        ``<scene>.txt``: one integer per point, ``label_id * 1000 + instance``.

    Returns
    -------
    numpy.ndarray
        int64, shape ``(N,)``.
    """
    file = Path(path)
    return _parse_ints(_read_bytes(file), file)


def read_mask(path: str | os.PathLike[str], num_points: int | None = None) -> np.ndarray:
    """Read one predicted mask file (one integer per point, non-zero = in the instance).

    Parameters
    ----------
    path
        Mask ``.txt`` file.
    num_points
        If given, the expected number of points; a different length raises SceneError.

    Returns
    -------
    numpy.ndarray
        bool, shape ``(N,)``.
    """
    file = Path(path)
    data = _read_bytes(file)
    raw = np.frombuffer(data, dtype=np.uint8)
    # Fast path for the usual "0\n1\n..." layout: every odd byte a newline, every even one
    # '0' or '1' (ASCII 48/49, so OR-ing the low bit gives 49).  Anything else (other
    # integers, CRLF, no trailing newline, spaces) goes through the general parser.
    if raw.size and raw.size % 2 == 0 and np.all(raw[1::2] == 10) and np.all((raw[0::2] | 1) == 49):
        mask = raw[0::2] == 49
    else:
        mask = _parse_ints(data, file) != 0
    if num_points is not None and mask.size != num_points:
        raise SceneError(f"{file}: {mask.size} lines but the GT has {num_points} points")
    return mask


def read_predictions(
    txt_path: str | os.PathLike[str], num_points: int | None = None
) -> list[Prediction]:
    """Read a scene's predictions in ScanNet submission format.

    Parameters
    ----------
    txt_path
        ``<scene>.txt`` with one line per instance, ``<mask path> <label id> <confidence>``,
        the mask path relative to the folder of ``txt_path``.
    num_points
        If given, every mask must have this many lines (else SceneError naming the mask).

    Returns
    -------
    list of (numpy.ndarray, int, float)
        ``(mask, label_id, confidence)`` in file order; ``mask`` is bool of shape ``(N,)``.
        As in the script (which keys a dict by mask path), a mask path listed twice is one
        prediction at its first position with the label and confidence of its last line.
    """
    file = Path(txt_path)
    try:
        text = file.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError(f"{file}: cannot read ({exc})") from None
    entries: dict[Path, tuple[int, float]] = {}
    for number, line in enumerate(text.splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue  # blank lines (the script would reject them; harmless to skip)
        try:
            if len(parts) != 3:
                raise ValueError
            label = int(float(parts[1]))  # the script accepts "5.0" as label 5
            conf = float(parts[2])
        except ValueError:
            raise SceneError(
                f"{file}:{number}: expected '<mask path> <label id> <confidence>', got {line!r}"
            ) from None
        if not math.isfinite(conf):
            # The AP sorts by confidence: NaN would order the predictions arbitrarily.
            raise SceneError(f"{file}:{number}: confidence must be finite, got {parts[2]!r}")
        if "\0" in parts[0]:
            raise SceneError(f"{file}:{number}: mask path has a NUL byte, got {parts[0]!r}")
        if os.path.isabs(parts[0]):
            raise SceneError(f"{file}:{number}: mask path must be relative, got {parts[0]!r}")
        entries[(file.parent / parts[0]).resolve()] = (label, conf)
    return [(read_mask(mask, num_points), label, conf) for mask, (label, conf) in entries.items()]


# --------------------------------------------------------------------------- per scene


def _prepare_scene(
    gt_ids: np.ndarray,
    preds: Sequence[Prediction],
    class_ids: np.ndarray,
    config: EvalConfig,
    scene: str,
) -> _Scene:
    """Reduce a scene's GT and masks to instance sizes and intersection counts.

    Parameters
    ----------
    gt_ids
        int, shape ``(N,)``.
    preds
        ``(mask bool (N,), label_id, confidence)`` per prediction.
    class_ids
        int64, shape ``(K,)``: evaluated label ids.
    """
    gt_ids = np.asarray(gt_ids, dtype=np.int64).ravel()
    uniq, code = np.unique(gt_ids, return_inverse=True)
    uniq_label = uniq // 1000
    # Evaluated GT instances: every non-zero id whose label is evaluated (as get_instances
    # does; ids < 1000 have label 0 and are never evaluated, so groups are void points).
    is_inst = (uniq != 0) & np.isin(uniq_label, class_ids)
    inst_cols = np.flatnonzero(is_inst)
    void_cols = ~is_inst
    agnostic = config.label_mode == "agnostic"
    label_to_index = {int(c): k for k, c in enumerate(class_ids)}
    gt_cls = (
        np.zeros(inst_cols.size, dtype=np.int64)
        if agnostic
        else np.array([label_to_index[int(v)] for v in uniq_label[inst_cols]], dtype=np.int64)
    )
    gt_size = np.bincount(code, minlength=uniq.size)[inst_cols].astype(np.int64)
    # Votes for label_mode="gt": points with an instance (id >= 1000) of any class.
    has_inst_label = uniq >= 1000
    vote_labels = uniq_label[has_inst_label]

    rows_cls: list[int] = []
    rows_conf: list[float] = []
    rows_counts: list[np.ndarray] = []
    for index, (mask, label, conf) in enumerate(preds):
        mask = np.asarray(mask).ravel()
        if mask.dtype != np.bool_:
            mask = mask != 0
        if mask.size != gt_ids.size:
            raise SceneError(
                f"scene {scene}: prediction {index} has {mask.size} points, GT has {gt_ids.size}"
            )
        size = int(np.count_nonzero(mask))
        if size < config.min_region_size:
            continue  # the script drops small (and empty) predictions before matching
        counts = np.bincount(code[mask], minlength=uniq.size)  # points per GT id
        label = int(label)
        if config.label_mode == "gt":
            votes = counts[has_inst_label]
            if votes.sum() > 0:
                per_label = np.bincount(vote_labels, weights=votes)
                label = int(np.argmax(per_label))  # first maximum = smaller label id
        if agnostic:
            cls = 0
        elif label in label_to_index:
            cls = label_to_index[label]
        else:
            continue  # label outside the evaluated set: dropped, as in the script
        rows_cls.append(cls)
        rows_conf.append(float(conf))
        rows_counts.append(counts)

    num_gt = inst_cols.size
    if rows_counts:
        counts_mat = np.stack(rows_counts).astype(np.int64)  # (P, U)
        pred_cls = np.array(rows_cls, dtype=np.int64)
        inter = counts_mat[:, inst_cols]
        # A prediction is only ever compared with GT instances of its own class.
        inter = np.where(pred_cls[:, None] == gt_cls[None, :], inter, 0)
        sc = _Scene(
            gt_cls=gt_cls,
            gt_size=gt_size,
            pred_cls=pred_cls,
            pred_conf=np.array(rows_conf, dtype=np.float64),
            pred_size=counts_mat.sum(axis=1),
            pred_ignore_void=counts_mat[:, void_cols].sum(axis=1),
            inter=inter,
        )
    else:
        sc = _Scene(
            gt_cls=gt_cls,
            gt_size=gt_size,
            pred_cls=np.zeros(0, dtype=np.int64),
            pred_conf=np.zeros(0, dtype=np.float64),
            pred_size=np.zeros(0, dtype=np.int64),
            pred_ignore_void=np.zeros(0, dtype=np.int64),
            inter=np.zeros((0, num_gt), dtype=np.int64),
        )
    sc.set_min_size(config.min_region_size)
    return sc


def _match_scene(
    sc: _Scene, threshold: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Greedy GT-prediction matching of one scene at one IoU threshold.

    Returns
    -------
    cls, is_true, score : numpy.ndarray
        One entry per counted true or false positive: class index (int64), 1.0/0.0
        (float64), confidence (float64).
    hard_fn : numpy.ndarray
        int64, shape ``(G,)``: 1 for each valid GT instance left without a match.
    """
    num_pred, num_gt = sc.inter.shape
    union = sc.gt_size[None, :] + sc.pred_size[:, None] - sc.inter
    with np.errstate(divide="ignore", invalid="ignore"):
        # float64 division exactly as float(inter) / (gt + pred - inter) in the script
        iou = np.where(sc.inter > 0, sc.inter / np.maximum(union, 1), 0.0)
    above = iou > threshold

    visited = np.zeros(num_pred, dtype=bool)
    out_cls: list[int] = []
    out_true: list[float] = []
    out_score: list[float] = []
    hard_fn = np.zeros(num_gt, dtype=np.int64)
    # GT instances in increasing GT id (np.unique order, as get_instances), each scanning
    # the predictions that touch it in prediction order.
    for g in np.flatnonzero(sc.valid_gt):
        best: float | None = None
        for p in np.flatnonzero(sc.inter[:, g] > 0):
            if visited[p] or not above[p, g]:
                continue
            conf = float(sc.pred_conf[p])
            if best is None:
                best = conf
                visited[p] = True
            else:
                # A second match of the same GT: false positive with the lower confidence,
                # the GT keeps the higher.  Like the script, this prediction is not marked
                # visited, so a later GT may still take it (possible only below IoU 0.5).
                out_cls.append(int(sc.gt_cls[g]))
                out_true.append(0.0)
                out_score.append(min(best, conf))
                best = max(best, conf)
        if best is None:
            hard_fn[g] = 1
        else:
            out_cls.append(int(sc.gt_cls[g]))
            out_true.append(1.0)
            out_score.append(best)

    if num_pred:
        # A prediction above the threshold with any GT of its class (even a too-small one,
        # and whether or not it was used) is never an extra false positive.
        unmatched = ~above.any(axis=1)
        small = ~sc.valid_gt
        ignored = sc.pred_ignore_void + sc.inter[:, small].sum(axis=1)
        proportion = ignored / sc.pred_size
        fp = unmatched & (proportion <= threshold)
        out_cls.extend(sc.pred_cls[fp].tolist())
        out_true.extend([0.0] * int(fp.sum()))
        out_score.extend(sc.pred_conf[fp].tolist())
    return (
        np.array(out_cls, dtype=np.int64),
        np.array(out_true, dtype=np.float64),
        np.array(out_score, dtype=np.float64),
        hard_fn,
    )


def average_precision(y_true: np.ndarray, y_score: np.ndarray, hard_fn: int) -> float:
    """AP of one class at one threshold, integrated as the ScanNet script does.

    Parameters
    ----------
    y_true
        float64, shape ``(M,)``: 1 for a true positive, 0 for a false positive.
    y_score
        float64, shape ``(M,)``: their confidences.
    hard_fn
        Number of GT instances without any match.

    Returns
    -------
    float
        Area under the precision/recall curve evaluated at each distinct score, with an
        artificial end point (precision 1, recall 0) and step widths from
        ``convolve(recall, [-0.5, 0, 0.5])``.  0.0 when nothing was counted.
    """
    order = np.argsort(y_score)
    score_sorted = y_score[order]
    cumsum = np.cumsum(y_true[order])
    _, first = np.unique(score_sorted, return_index=True)
    num = score_sorted.size
    num_true = cumsum[-1] if num else 0.0
    before = np.append(cumsum, 0.0)[first - 1]  # trues strictly below each threshold
    tp = num_true - before
    fp = num - first - tp
    fn = before + hard_fn
    precision = np.ones(first.size + 1)
    recall = np.zeros(first.size + 1)
    precision[:-1] = tp / (tp + fp)
    recall[:-1] = tp / (tp + fn)
    padded = np.concatenate(([recall[0]], recall, [0.0]))
    widths = np.convolve(padded, [-0.5, 0.0, 0.5], "valid")
    return float(np.dot(precision, widths))


_Matches = list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]


def _match_all(scenes: Sequence[_Scene]) -> list[_Matches]:
    """:func:`_match_scene` for every threshold (outer list) and scene (inner list).

    Matching never crosses scenes, so the pooled and the per-scene APs share these.
    """
    return [[_match_scene(sc, float(t)) for sc in scenes] for t in OVERLAPS]


def _ap_table(
    scenes: Sequence[_Scene], matches: Sequence[_Matches], num_classes: int
) -> np.ndarray:
    """AP per class and threshold over the pooled ``scenes``.

    Parameters
    ----------
    scenes
        The scenes to pool.
    matches
        ``matches[oi][si]``: :func:`_match_scene` of ``scenes[si]`` at ``OVERLAPS[oi]``.
    num_classes
        ``K``.

    Returns
    -------
    numpy.ndarray
        float64, shape ``(K, len(OVERLAPS))``; NaN for a class without valid GT anywhere
        (left out of the means), 0 for a class with GT but no kept prediction.
    """
    has_gt = np.zeros(num_classes, dtype=bool)
    has_pred = np.zeros(num_classes, dtype=bool)
    for sc in scenes:
        has_gt[sc.gt_cls[sc.valid_gt]] = True
        has_pred[sc.pred_cls] = True
    aps = np.full((num_classes, OVERLAPS.size), np.nan)
    aps[has_gt & ~has_pred] = 0.0
    todo = np.flatnonzero(has_gt & has_pred)
    if todo.size == 0:
        return aps
    for oi, parts in enumerate(matches):
        cls = np.concatenate([p[0] for p in parts])
        true = np.concatenate([p[1] for p in parts])
        score = np.concatenate([p[2] for p in parts])
        fn_cls = np.concatenate([sc.gt_cls[p[3] > 0] for sc, p in zip(scenes, parts, strict=True)])
        fn_count = np.bincount(fn_cls, minlength=num_classes)
        for k in todo:
            sel = cls == k
            aps[k, oi] = average_precision(true[sel], score[sel], int(fn_count[k]))
    return aps


def _nanmean(values: np.ndarray) -> float:
    """``np.nanmean`` that returns NaN without a warning when everything is NaN."""
    if values.size == 0 or np.all(np.isnan(values)):
        return math.nan
    return float(np.nanmean(values))


def _summary(aps: np.ndarray) -> dict[str, float]:
    """Overall AP / AP50 / AP25 as compute_averages in the script (nanmean over all cells)."""
    return {
        "AP": _nanmean(aps[:, _AP_COLS]),
        "AP50": _nanmean(aps[:, _AP50_COL]),
        "AP25": _nanmean(aps[:, _AP25_COL]),
    }


def _json_float(value: float) -> float | None:
    return None if value is None or math.isnan(value) else float(value)


def _json_metrics(metrics: Mapping[str, float]) -> dict[str, float | None]:
    return {key: _json_float(value) for key, value in metrics.items()}


def _evaluate_prepared(
    prepared: Mapping[str, _Scene],
    names: list[str],
    class_ids: list[int],
    config: EvalConfig,
) -> dict[str, Any]:
    scenes = list(prepared.values())
    matches = _match_all(scenes)
    aps = _ap_table(scenes, matches, len(names))
    overall = _summary(aps)
    num_gt = np.zeros(len(names), dtype=np.int64)
    for sc in scenes:
        num_gt += np.bincount(sc.gt_cls[sc.valid_gt], minlength=len(names))

    per_class: dict[str, dict[str, Any]] = {}
    for k, name in enumerate(names):
        row = aps[k]
        per_class[name] = {
            "id": class_ids[k],
            "num_gt": int(num_gt[k]),
            # np.average as the script: NaN for a class without GT
            "AP": _json_float(float(np.average(row[_AP_COLS]))),
            "AP50": _json_float(float(row[_AP50_COL])),
            "AP25": _json_float(float(row[_AP25_COL])),
        }

    per_scene: dict[str, dict[str, float | None]] = {}
    scene_values: dict[str, list[float]] = {"AP": [], "AP50": [], "AP25": []}
    for si, (scene, sc) in enumerate(prepared.items()):
        own = [[parts[si]] for parts in matches]
        metrics = _summary(_ap_table([sc], own, len(names)))
        per_scene[scene] = _json_metrics(metrics)
        for key, value in metrics.items():
            if not math.isnan(value):
                scene_values[key].append(value)
    scene_mean = {
        key: (float(np.mean(vals)) if vals else None) for key, vals in scene_values.items()
    }

    per_overlap = {f"{t:.2f}": _json_float(_nanmean(aps[:, i])) for i, t in enumerate(OVERLAPS)}
    return {
        **_json_metrics(overall),
        "per_class": per_class,
        "per_scene": per_scene,
        "scene_mean": scene_mean,
        "per_overlap": per_overlap,
        "scenes": list(prepared),
        "missing_scenes": [],
        "config": asdict(config),
    }


def _class_setup(config: EvalConfig) -> tuple[np.ndarray, list[str], list[int]]:
    class_ids, names = evaluated_classes(config)
    if config.label_mode == "agnostic":
        return class_ids, [AGNOSTIC_CLASS_NAME], [0]
    return class_ids, names, [int(i) for i in class_ids]


def evaluate_arrays(
    scenes: Mapping[str, tuple[np.ndarray, Sequence[Prediction]]],
    config: EvalConfig | None = None,
) -> dict[str, Any]:
    """Evaluate in-memory scenes.

    Parameters
    ----------
    scenes
        ``{scene: (gt_ids, predictions)}``; ``gt_ids`` int of shape ``(N,)``
        (``label_id * 1000 + instance``), each prediction ``(mask, label_id, confidence)``
        with ``mask`` bool (or 0/1) of shape ``(N,)``, listed in matching order.
    config
        Evaluation options; default :class:`EvalConfig`.

    Returns
    -------
    dict
        JSON-safe (NaN -> None): ``AP``, ``AP50``, ``AP25`` pooled over all scenes as the
        benchmark; ``per_class`` ``{name: {id, num_gt, AP, AP50, AP25}}`` for every
        evaluated class; ``per_scene`` ``{scene: {AP, AP50, AP25}}`` with each scene alone;
        ``scene_mean`` the mean of ``per_scene`` over scenes where it is defined;
        ``per_overlap`` pooled class-mean AP per threshold; ``scenes``; ``missing_scenes``;
        ``config``.
    """
    config = config or EvalConfig()
    class_ids, names, ids_out = _class_setup(config)
    prepared = {
        name: _prepare_scene(gt, preds, class_ids, config, name)
        for name, (gt, preds) in scenes.items()
    }
    return _evaluate_prepared(prepared, names, ids_out, config)


def _find_prediction_files(pred_dir: Path) -> dict[str, Path]:
    """Scene name -> prediction txt, for the flat or the per-scene-folder layout."""
    flat = sorted(p for p in pred_dir.glob("*.txt") if p.is_file() and p.name != _RESULT_FILE_NAME)
    if flat:
        return {p.stem: p for p in flat}
    nested: dict[str, Path] = {}
    for sub in sorted(p for p in pred_dir.iterdir() if p.is_dir()):
        candidate = sub / f"{sub.name}.txt"
        if candidate.is_file():
            nested[sub.name] = candidate
    return nested


def evaluate_dirs(
    pred_dir: str | os.PathLike[str],
    gt_dir: str | os.PathLike[str],
    config: EvalConfig | None = None,
) -> dict[str, Any]:
    """Evaluate predictions in ScanNet submission format against a GT folder.

    Parameters
    ----------
    pred_dir
        Either holds ``<scene>.txt`` files (plus their mask folder, e.g. ``pred_mask/``),
        one or many, or holds per-scene folders ``<scene>/<scene>.txt``.
    gt_dir
        Holds ``<scene>.txt`` GT files.
    config
        Evaluation options.  Scenes are the prediction files found; with
        ``include_missing_scenes`` also every other GT scene, with no predictions.

    Returns
    -------
    dict
        As :func:`evaluate_arrays`; ``missing_scenes`` lists GT scenes without a prediction
        file (evaluated only with ``include_missing_scenes``).

    Raises
    ------
    SceneError
        Missing folders or files, a prediction without GT, unparsable lines, or a mask whose
        length differs from the GT.
    """
    config = config or EvalConfig()
    pred_root, gt_root = Path(pred_dir), Path(gt_dir)
    for folder in (pred_root, gt_root):
        if not folder.is_dir():
            raise SceneError(f"{folder}: not a directory")
    pred_files = _find_prediction_files(pred_root)
    if not pred_files:
        raise SceneError(f"{pred_root}: no prediction .txt files found")
    gt_files = {p.stem: p for p in sorted(gt_root.glob("*.txt")) if p.is_file()}
    for scene, file in pred_files.items():
        if scene not in gt_files:
            raise SceneError(f"{file}: no GT file {gt_root / (scene + '.txt')}")
    missing = [s for s in gt_files if s not in pred_files]
    order = list(pred_files) + (missing if config.include_missing_scenes else [])

    class_ids, names, ids_out = _class_setup(config)
    prepared: dict[str, _Scene] = {}
    for scene in order:
        gt = read_gt(gt_files[scene])
        # Masks are read one scene at a time and reduced to counts right away, so memory
        # stays at one scene's masks however many scenes there are.
        preds = read_predictions(pred_files[scene], gt.size) if scene in pred_files else []
        prepared[scene] = _prepare_scene(gt, preds, class_ids, config, scene)
    result = _evaluate_prepared(prepared, names, ids_out, config)
    result["missing_scenes"] = missing
    return result


# --------------------------------------------------------------------------- output


def _fmt(value: float | None) -> str:
    return "    -" if value is None else f"{value:.3f}"


def format_table(result: Mapping[str, Any]) -> str:
    """Readable text table of an :func:`evaluate_arrays` / :func:`evaluate_dirs` result.

    Overall AP / AP50 / AP25 pooled (benchmark) and as the per-scene mean, then one row
    per class that has GT instances.
    """
    width = 28
    lines = [f"{'':<{width}} {'AP':>7} {'AP50':>7} {'AP25':>7}"]
    rule = "-" * len(lines[0])
    lines.append(rule)
    scene_mean = result.get("scene_mean", {})
    lines.append(
        f"{'all (pooled)':<{width}} {_fmt(result.get('AP')):>7} "
        f"{_fmt(result.get('AP50')):>7} {_fmt(result.get('AP25')):>7}"
    )
    lines.append(
        f"{'all (per-scene mean)':<{width}} {_fmt(scene_mean.get('AP')):>7} "
        f"{_fmt(scene_mean.get('AP50')):>7} {_fmt(scene_mean.get('AP25')):>7}"
    )
    lines.append(rule)
    for name, row in result.get("per_class", {}).items():
        if not row.get("num_gt"):
            continue
        label = f"{name} ({row['num_gt']})"[:width]
        lines.append(
            f"{label:<{width}} {_fmt(row['AP']):>7} {_fmt(row['AP50']):>7} {_fmt(row['AP25']):>7}"
        )
    scenes = result.get("scenes", [])
    missing = result.get("missing_scenes", [])
    lines.append(rule)
    footer = f"{len(scenes)} scene(s) evaluated"
    if missing:
        footer += f", {len(missing)} GT scene(s) without predictions"
        footer += " (included)" if result.get("config", {}).get("include_missing_scenes") else ""
    lines.append(footer)
    return "\n".join(lines)
