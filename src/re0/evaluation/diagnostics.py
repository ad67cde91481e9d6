"""Why an AP is what it is: per-object best IoU, split and merged objects.

AP alone does not say whether a pipeline shatters objects or glues neighbours together;
the quality benchmark reports both from one (GT object x prediction) contingency table.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from re0.evaluation.scannet import EvalConfig, evaluated_classes


@dataclass
class Diagnostics:
    """Per-scene segmentation diagnostics against GT instances.

    Attributes
    ----------
    gt_ids : (G,) int64
        Evaluated GT instance ids (``label * 1000 + instance``), walls and floor left out
        as in the benchmark.
    best_iou : (G,) float64
        Highest IoU of each GT object with any predicted instance.
    split : (G,) bool
        Over-segmented (under-merged): at least two predictions each hold at least
        ``share`` of the object's points.
    merged : (G,) bool
        Over-merged: the object shares a prediction with another GT object, that
        prediction holding at least ``share`` of both.
    unassigned : float
        Share of the evaluated objects' points that no prediction holds.
    """

    gt_ids: np.ndarray
    best_iou: np.ndarray
    split: np.ndarray
    merged: np.ndarray
    unassigned: float

    @property
    def median_best_iou(self) -> float:
        return float(np.median(self.best_iou)) if self.best_iou.size else float("nan")


def diagnose(
    gt: np.ndarray,
    point_instance: np.ndarray,
    share: float = 0.2,
    config: EvalConfig | None = None,
) -> Diagnostics:
    """Compare a point labelling with GT instances.

    Parameters
    ----------
    gt : (N,) int
        ScanNet GT ids per point (``label * 1000 + instance``, 0 = unannotated).
    point_instance : (N,) int
        Predicted instance per point (0 = none).
    share : float
        Share of a GT object a prediction must hold to count for ``split`` / ``merged``.
    config : EvalConfig, optional
        Which classes are evaluated (default: the benchmark's, walls and floor out).
    """
    gt = np.asarray(gt, dtype=np.int64).ravel()
    pred = np.asarray(point_instance, dtype=np.int64).ravel()
    class_ids, _ = evaluated_classes(config or EvalConfig(label_mode="agnostic"))
    is_obj = (gt >= 1000) & np.isin(gt // 1000, class_ids)
    gt_ids, g_code = np.unique(gt[is_obj], return_inverse=True)
    n_g = gt_ids.size
    gt_size = np.bincount(g_code, minlength=n_g).astype(np.float64)
    p_ids, p_code_all = np.unique(pred, return_inverse=True)
    pred_size = np.bincount(p_code_all).astype(np.float64)
    p_code = p_code_all[is_obj]
    on = pred[is_obj] > 0
    # Sparse contingency (object, prediction) over assigned object points.
    n_p = p_ids.size
    key, inter = np.unique(g_code[on] * n_p + p_code[on], return_counts=True)
    kg, kp = key // n_p, key % n_p
    iou = inter / (gt_size[kg] + pred_size[kp] - inter)
    best = np.zeros(n_g)
    np.maximum.at(best, kg, iou)
    big = inter >= share * gt_size[kg]
    split = np.bincount(kg[big], minlength=n_g) >= 2
    # A prediction holding a big share of two or more objects merges all of them.
    holders = np.bincount(kp[big], minlength=n_p)
    merged = np.zeros(n_g, dtype=bool)
    merged[kg[big & (holders[kp] >= 2)]] = True
    assigned = np.bincount(kg, weights=inter, minlength=n_g).sum()
    unassigned = 1.0 - assigned / gt_size.sum() if n_g else 0.0
    return Diagnostics(gt_ids, best, split, merged, float(unassigned))
