"""Tests of the ScanNet instance evaluation (re0.evaluation.scannet).

Hand computations use the script's integration rule.  With the precision/recall points
listed from the lowest score threshold up, ``p_i, r_i`` (i = 0..n-1), then the artificial
point ``p_n = 1, r_n = 0``, the step widths of ``convolve(recall, [-0.5, 0, 0.5])`` are
``w_i = (r_{i-1} - r_{i+1}) / 2`` with ``r_{-1} := r_0`` and ``r_{n+1} := 0``, and
``AP = sum_i p_i * w_i``.  At a threshold s: tp = trues with score >= s,
fp = falses with score >= s, recall = tp / (#true + #hard false negatives).

Label ids (ScanNet200): 1 wall, 2 chair, 3 floor, 4 table, 5 door.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from re0.evaluation.classes import SCANNET200_CLASSES
from re0.evaluation.scannet import (
    OVERLAPS,
    EvalConfig,
    average_precision,
    evaluate_arrays,
    evaluate_dirs,
    evaluated_classes,
    format_table,
    load_class_table,
    read_gt,
    read_mask,
    read_predictions,
)
from re0.scene.types import SceneError

CHAIR, TABLE, DOOR, WALL = 2, 4, 5, 1


def gt_blocks(*blocks: tuple[int, int]) -> np.ndarray:
    """GT ids from consecutive ``(gt_id, n_points)`` blocks."""
    return np.concatenate([np.full(n, gid, dtype=np.int64) for gid, n in blocks])


def mask_of(gt: np.ndarray, *ids: int) -> np.ndarray:
    return np.isin(gt, ids)


def first(mask: np.ndarray, n: int) -> np.ndarray:
    """The first ``n`` points of ``mask``."""
    out = np.zeros_like(mask)
    out[np.flatnonzero(mask)[:n]] = True
    return out


def one(gt: np.ndarray, preds: list, **cfg: object) -> dict:
    return evaluate_arrays({"s": (gt, preds)}, EvalConfig(**cfg))


# --------------------------------------------------------------------- AP integration


def test_average_precision_hand_values() -> None:
    # two TPs .8/.9: thresholds .8 -> p 1 r 1, .9 -> p 1 r .5, end (1, 0);
    # w = [(1-.5)/2, (1-0)/2, (.5-0)/2] = [.25, .5, .25] -> AP 1
    assert average_precision(np.array([1.0, 1.0]), np.array([0.8, 0.9]), 0) == 1.0
    # TP .5, FP .6, 1 hard FN: .5 -> p .5 r .5; .6 -> p 0 r 0; w = [.25, .25, 0] -> .125
    assert average_precision(np.array([1.0, 0.0]), np.array([0.5, 0.6]), 1) == 0.125
    # nothing counted at all (every prediction ignored): only the end point, width 0
    assert average_precision(np.zeros(0), np.zeros(0), 3) == 0.0


# --------------------------------------------------------------------------- matching


def test_perfect_prediction_is_one() -> None:
    gt = gt_blocks((0, 100), (CHAIR * 1000 + 1, 100), (TABLE * 1000 + 2, 150))
    preds = [(mask_of(gt, 2001), CHAIR, 0.9), (mask_of(gt, 4002), TABLE, 0.3)]
    res = one(gt, preds)
    assert (res["AP"], res["AP50"], res["AP25"]) == (1.0, 1.0, 1.0)
    assert res["per_class"]["chair"] == {"id": 2, "num_gt": 1, "AP": 1.0, "AP50": 1.0, "AP25": 1.0}
    assert res["per_class"]["door"]["AP"] is None  # no GT: NaN -> None
    assert res["scene_mean"] == {"AP": 1.0, "AP50": 1.0, "AP25": 1.0}
    json.dumps(res, allow_nan=False)  # JSON-safe


@pytest.mark.parametrize(
    ("fp_conf", "expected"),
    [
        # FP below the TP: .4 -> p .5 r .5; .5 -> p 1 r .5; w = [0, .25, .25] -> .5
        (0.4, 0.5),
        # tie: one threshold .5 -> tp 1 fp 1 p .5 r .5; w = [.25, .25] -> .5*.25 + .25
        (0.5, 0.375),
        # FP above: .5 -> p .5 r .5; .6 -> p 0 r 0; w = [.25, .25, 0] -> .125
        (0.6, 0.125),
    ],
)
def test_confidence_ties(fp_conf: float, expected: float) -> None:
    # chairs A, B; the chair prediction on the table is an FP (table is evaluated, so its
    # points are not void); B has no match (hard FN).  Same at every threshold.
    gt = gt_blocks((2001, 100), (2002, 100), (4003, 100))
    preds = [(mask_of(gt, 2001), CHAIR, 0.5), (mask_of(gt, 4003), CHAIR, fp_conf)]
    res = one(gt, preds, class_ids=(CHAIR, TABLE))
    assert res["per_class"]["chair"]["AP"] == pytest.approx(expected, abs=1e-12)
    # table: GT without prediction -> 0, averaged in
    assert res["AP50"] == pytest.approx(expected / 2, abs=1e-12)


def test_one_prediction_covering_two_gt() -> None:
    # P = A u B (200 points), IoU with each = 100 / 200 = 0.5 exactly.
    # >= 0.50: no match (0.5 is not > 0.5): A, B hard FNs, P an FP -> AP 0.
    # 0.25: A (first GT id) takes P; B finds P visited -> hard FN; P is not an extra FP.
    #   y = [TP .9], 1 hard FN: p 1 r .5; w = [.25, .25] -> .5
    gt = gt_blocks((2001, 100), (2002, 100))
    res = one(gt, [(mask_of(gt, 2001, 2002), CHAIR, 0.9)], class_ids=(CHAIR,))
    assert (res["AP"], res["AP50"], res["AP25"]) == (0.0, 0.0, 0.5)


def test_iou_exactly_on_threshold_does_not_match() -> None:
    gt = gt_blocks((0, 100), (2001, 200))
    # 100 of 200 points: IoU 0.5 -> no match at 0.50 (AP50 0), match at 0.25 (AP25 1)
    res = one(gt, [(first(mask_of(gt, 2001), 100), CHAIR, 0.9)], class_ids=(CHAIR,))
    assert (res["AP"], res["AP50"], res["AP25"]) == (0.0, 0.0, 1.0)
    # 150 of 200: IoU 0.75 > 0.5 ... 0.70 but not > the script's 0.7500000000000002,
    # so 5 of the 9 thresholds give AP 1: AP = 5/9
    res = one(gt, [(first(mask_of(gt, 2001), 150), CHAIR, 0.9)], class_ids=(CHAIR,))
    assert res["AP"] == pytest.approx(5 / 9, abs=1e-12)
    assert (res["AP50"], res["AP25"]) == (1.0, 1.0)
    assert float(OVERLAPS[5]) == 0.7500000000000002


def test_unmatched_prediction_on_void_is_ignored() -> None:
    gt = gt_blocks((2001, 100), (1000 + 7, 100), (0, 50))  # chair, wall, unannotated
    tp = (mask_of(gt, 2001), CHAIR, 0.5)
    on_wall = (mask_of(gt, 1007), CHAIR, 0.9)
    # Default (wall not evaluated): the wall points are void, share 1 > every threshold,
    # so the extra chair prediction is ignored and chair AP stays 1.
    res = one(gt, [tp, on_wall])
    assert res["per_class"]["chair"]["AP"] == 1.0
    assert res["AP"] == 1.0
    # With wall evaluated its points are a wall instance, not void: the prediction is an FP
    # at .9 above the TP at .5: .5 -> p .5 r 1; .9 -> p 0 r 0; w = [.5, .5, 0] -> .25.
    # Wall has GT and no prediction -> 0, so the mean is (.25 + 0) / 2.
    res = one(gt, [tp, on_wall], include_wall_floor=True)
    assert res["per_class"]["chair"]["AP"] == 0.25
    assert res["per_class"]["wall"]["AP"] == 0.0
    assert res["AP"] == 0.125
    # Unannotated points (id 0) are void as well: ignored again.
    on_nothing = (np.concatenate([np.zeros(200, bool), np.ones(50, bool)]), CHAIR, 0.9)
    res = one(gt, [tp, on_nothing], min_region_size=50, include_wall_floor=True)
    assert res["per_class"]["chair"]["AP"] == 1.0


def test_prediction_on_too_small_gt_is_ignored() -> None:
    # chair A (100 points) and a 60-point chair S (< min_region_size 100: not evaluated)
    gt = gt_blocks((2001, 100), (2002, 60), (0, 40))
    tp = (mask_of(gt, 2001), CHAIR, 0.5)
    on_small = (mask_of(gt, 2002, 0), CHAIR, 0.9)  # 60 small-GT + 40 void = share 1
    res = one(gt, [tp, on_small], class_ids=(CHAIR,))
    assert res["per_class"]["chair"]["AP"] == 1.0
    assert res["per_class"]["chair"]["num_gt"] == 1
    # with min_region_size 50 the small chair counts: the second prediction is its TP
    res = one(gt, [tp, on_small], class_ids=(CHAIR,), min_region_size=50)
    assert res["per_class"]["chair"]["num_gt"] == 2
    # IoU(on_small, S) = 60 / 100 = 0.6: matched at .50, .55, not at 0.6000000000000001+
    # (there: S hard FN, prediction share ignored 40/100 <= th -> FP at .9 above TP .5
    # -> .5 -> p .5 r .5, .9 -> p 0 r 0, w = [.25, .25, 0] -> .125).  AP = (2 + 7*.125)/9
    assert res["AP"] == pytest.approx((2 + 7 * 0.125) / 9, abs=1e-12)


def test_all_predictions_ignored_scores_zero() -> None:
    # GT chair, the only chair prediction lies on void points: no TP, no FP, 1 hard FN.
    gt = gt_blocks((2001, 100), (0, 100))
    res = one(gt, [(mask_of(gt, 0), CHAIR, 0.9)], class_ids=(CHAIR,))
    assert (res["AP"], res["AP50"], res["AP25"]) == (0.0, 0.0, 0.0)


def test_duplicate_is_false_positive_with_lower_confidence() -> None:
    gt = gt_blocks((2001, 100), (2002, 100))
    # GT A matched by .4 (listed first) and .9: the duplicate is an FP scored with the
    # *lower* confidence .4, A keeps .9.  y = [TP .9, FP .4], B hard FN:
    # .4 -> p .5 r .5; .9 -> p 1 r .5; w = [0, .25, .25] -> .5
    # (an FP scored .9 instead would give .125).
    preds = [(mask_of(gt, 2001), CHAIR, 0.4), (mask_of(gt, 2001), CHAIR, 0.9)]
    res = one(gt, preds, class_ids=(CHAIR,))
    assert (res["AP"], res["AP50"], res["AP25"]) == (0.5, 0.5, 0.5)


def test_duplicate_stays_available_to_later_gt() -> None:
    # P1 = A (conf .9), P2 = A u B (conf .6), IoU(P2, A) = IoU(P2, B) = 0.5.
    # >= .50: A <- P1; P2 matches nothing: FP .6; B hard FN -> as above, AP .5.
    # .25: A <- P1, P2 duplicate of A -> FP .6; P2 was not marked visited, so B <- P2 (TP .6).
    #   y = [TP .9, FP .6, TP .6]: .6 -> tp 2 fp 1 p 2/3 r 1; .9 -> p 1 r .5;
    #   w = [.25, .5, .25] -> 2/3*.25 + .5 + .25 = 11/12
    gt = gt_blocks((2001, 100), (2002, 100))
    preds = [(mask_of(gt, 2001), CHAIR, 0.9), (mask_of(gt, 2001, 2002), CHAIR, 0.6)]
    res = one(gt, preds, class_ids=(CHAIR,))
    assert (res["AP"], res["AP50"]) == (0.5, 0.5)
    assert res["AP25"] == pytest.approx(11 / 12, abs=1e-12)


def test_class_without_predictions_zero_and_without_gt_nan() -> None:
    gt = gt_blocks((2001, 100), (4002, 100))
    # chair perfect; table has GT but no prediction -> 0; door has a prediction (on the
    # table) but no GT -> NaN, left out: AP = (1 + 0) / 2
    preds = [(mask_of(gt, 2001), CHAIR, 0.9), (mask_of(gt, 4002), DOOR, 0.9)]
    res = one(gt, preds, class_ids=(CHAIR, TABLE, DOOR))
    assert res["per_class"]["table"]["AP"] == 0.0
    door = {"id": 5, "num_gt": 0, "AP": None, "AP50": None, "AP25": None}
    assert res["per_class"]["door"] == door
    assert (res["AP"], res["AP50"], res["AP25"]) == (0.5, 0.5, 0.5)


def test_small_and_invalid_predictions_dropped() -> None:
    gt = gt_blocks((2001, 100), (4002, 100))
    preds = [
        (mask_of(gt, 2001), CHAIR, 0.9),
        (first(mask_of(gt, 4002), 99), CHAIR, 0.95),  # 99 points < 100: dropped, else FP
        (mask_of(gt, 4002), 9999, 0.95),  # label not a class: dropped
    ]
    # (table evaluated, so its points are not void and a kept chair mask there is an FP)
    res = one(gt, preds, class_ids=(CHAIR, TABLE))
    assert res["per_class"]["chair"]["AP"] == 1.0
    # with min_region_size 50 the 99-point one is kept: FP .95 above TP .9 -> .25
    res = one(gt, preds, class_ids=(CHAIR, TABLE), min_region_size=50)
    assert res["per_class"]["chair"]["AP"] == 0.25


def test_empty_evaluation_is_none() -> None:
    gt = gt_blocks((0, 100))
    res = one(gt, [])
    assert (res["AP"], res["AP50"], res["AP25"]) == (None, None, None)
    assert res["per_scene"]["s"]["AP"] is None
    assert res["scene_mean"]["AP"] is None


# ------------------------------------------------------------------------ label modes


def _mislabelled_scene() -> tuple[np.ndarray, list]:
    gt = gt_blocks((2001, 100), (4002, 100), (0, 100))
    preds = [
        (mask_of(gt, 2001), TABLE, 0.8),  # chair points, labelled table
        (mask_of(gt, 4002), 0, 0.7),  # table points, label 0 (not a class)
        (mask_of(gt, 0), DOOR, 0.6),  # only unannotated points
    ]
    return gt, preds


def test_pred_label_mode() -> None:
    gt, preds = _mislabelled_scene()
    # chair: GT, no prediction -> 0.  table: its only prediction lies on the chair: FP .8,
    # table GT hard FN: .8 -> p 0 r 0 -> AP 0.  door: no GT -> NaN.
    res = one(gt, preds, class_ids=(CHAIR, TABLE, DOOR))
    assert res["per_class"]["table"]["AP"] == 0.0
    assert (res["AP"], res["AP25"]) == (0.0, 0.0)


def test_agnostic_mode() -> None:
    gt, preds = _mislabelled_scene()
    # one class: both GT instances matched (.8, .7), the third prediction is all void
    # (ignored) -> AP 1 whatever the labels
    res = one(gt, preds, class_ids=(CHAIR, TABLE, DOOR), label_mode="agnostic")
    assert list(res["per_class"]) == ["object"]
    assert res["per_class"]["object"]["num_gt"] == 2
    assert (res["AP"], res["AP50"], res["AP25"]) == (1.0, 1.0, 1.0)
    # a wall instance is not an evaluated class by default: still not a GT instance
    gt2 = gt_blocks((2001, 100), (1003, 100))
    preds2 = [(mask_of(gt2, 2001), 0, 0.5), (mask_of(gt2, 1003), 0, 0.9)]
    assert one(gt2, preds2, label_mode="agnostic")["AP"] == 1.0  # wall prediction: void
    # wall evaluated: two GT instances, two TPs
    res = one(gt2, preds2, label_mode="agnostic", include_wall_floor=True)
    assert res["per_class"]["object"]["num_gt"] == 2
    assert res["AP"] == 1.0


def test_gt_label_mode() -> None:
    gt, preds = _mislabelled_scene()
    # first prediction -> chair, second -> table (majority GT label); the third touches no
    # GT instance and keeps door (no door GT: NaN).  chair 1, table 1.
    res = one(gt, preds, class_ids=(CHAIR, TABLE, DOOR), label_mode="gt")
    assert res["per_class"]["chair"]["AP"] == 1.0
    assert res["per_class"]["table"]["AP"] == 1.0
    assert res["per_class"]["door"]["AP"] is None
    assert res["AP"] == 1.0


def test_gt_label_mode_majority_and_dropped() -> None:
    gt = gt_blocks((2001, 100), (4002, 60), (1003, 200))
    # 100 chair + 60 table points: chair wins; IoU with the chair 100/160 = .625 -> TP
    # at .50 ... .60 (3 of 9), FP elsewhere (table share not ignored) -> AP 3/9
    res = one(gt, [(mask_of(gt, 2001, 4002), TABLE, 0.9)], class_ids=(CHAIR,), label_mode="gt")
    assert res["AP"] == pytest.approx(3 / 9, abs=1e-12)
    # a prediction mostly on the wall (200 wall + 100 chair points) takes label wall, which
    # is not evaluated: dropped, so chair has GT but no prediction -> AP25 0.  Kept as the
    # chair it is labelled (pred mode) it matches the chair at .25 (IoU 100/300) -> AP25 1.
    wallish = mask_of(gt, 1003) | mask_of(gt, 2001)
    res = one(gt, [(wallish, CHAIR, 0.9)], label_mode="gt")
    assert res["AP25"] == 0.0
    assert one(gt, [(wallish, CHAIR, 0.9)], label_mode="pred")["AP25"] == 1.0


# ------------------------------------------------------------------- pooled vs scenes


def test_per_scene_mean_differs_from_pooled() -> None:
    s1 = gt_blocks((2001, 100))
    s2 = gt_blocks((2001, 100), (4002, 100))
    scenes = {
        "s1": (s1, [(mask_of(s1, 2001), CHAIR, 0.9)]),
        "s2": (s2, [(mask_of(s2, 4002), TABLE, 0.8), (mask_of(s2, 4002), CHAIR, 0.95)]),
    }
    res = evaluate_arrays(scenes, EvalConfig(class_ids=(CHAIR, TABLE)))
    # s1: chair 1, table NaN -> 1.  s2: chair: FP .95 + hard FN -> 0; table 1 -> .5.
    assert res["per_scene"]["s1"]["AP"] == 1.0
    assert res["per_scene"]["s2"]["AP"] == 0.5
    assert res["scene_mean"]["AP"] == 0.75
    # pooled chair: y = [TP .9, FP .95], 1 hard FN: .9 -> p .5 r .5; .95 -> p 0 r 0;
    # w = [.25, .25, 0] -> .125; table 1 -> AP = (.125 + 1) / 2
    assert res["per_class"]["chair"]["AP"] == 0.125
    assert res["AP"] == 0.5625


# ------------------------------------------------------------------------------ files


def write_submission(folder: Path, scene: str, preds: list) -> Path:
    """Write predictions in ScanNet submission format; returns the scene txt."""
    (folder / "pred_mask").mkdir(parents=True, exist_ok=True)
    lines = []
    for i, (mask, label, conf) in enumerate(preds):
        rel = f"pred_mask/{scene}_{i:03d}.txt"
        np.savetxt(folder / rel, mask.astype(np.int64), fmt="%d")
        lines.append(f"{rel} {label} {conf:.6f}")
    txt = folder / f"{scene}.txt"
    txt.write_text("\n".join(lines) + "\n")
    return txt


def _two_scenes() -> dict[str, tuple[np.ndarray, list]]:
    a = gt_blocks((2001, 120), (4002, 130), (0, 50), (1003, 100))
    b = gt_blocks((2005, 150), (2006, 110), (4001, 200))
    return {
        "scene0001_00": (
            a,
            [
                (first(mask_of(a, 2001), 100), CHAIR, 0.7),
                (mask_of(a, 4002, 0), TABLE, 0.6),
                (mask_of(a, 1003), CHAIR, 0.9),
            ],
        ),
        "scene0002_00": (
            b,
            [(mask_of(b, 2005, 2006), CHAIR, 0.8), (first(mask_of(b, 4001), 190), TABLE, 0.5)],
        ),
    }


def test_round_trip_flat_and_nested(tmp_path: Path) -> None:
    scenes = _two_scenes()
    gt_dir, flat, nested = tmp_path / "gt", tmp_path / "flat", tmp_path / "nested"
    gt_dir.mkdir()
    for scene, (gt, preds) in scenes.items():
        np.savetxt(gt_dir / f"{scene}.txt", gt, fmt="%d")
        write_submission(flat, scene, preds)
        write_submission(nested / scene, scene, preds)
    np.savetxt(gt_dir / "scene0003_00.txt", scenes["scene0001_00"][0], fmt="%d")
    expected = evaluate_arrays(scenes, EvalConfig())
    # hand check of the pooled chair AP50: GT 2001 matched by .7 (IoU 100/120), 2005/2006
    # both lost to the union (IoU 150/260, 110/260 -> only 2005 above .5: TP .8), 2006 hard
    # FN; the wall prediction is void -> ignored.  y = [TP .7, TP .8], FN 1:
    # .7 -> p 1 r 2/3; .8 -> p 1 r 1/3; w = [1/6, 1/3, 1/6] -> 2/3
    assert expected["per_class"]["chair"]["AP50"] == pytest.approx(2 / 3, abs=1e-12)
    for pred_dir in (flat, nested):
        res = evaluate_dirs(pred_dir, gt_dir, EvalConfig())
        assert res["AP"] == expected["AP"]
        assert res["per_class"] == expected["per_class"]
        assert res["per_scene"] == expected["per_scene"]
        assert res["scenes"] == ["scene0001_00", "scene0002_00"]
        assert res["missing_scenes"] == ["scene0003_00"]
    # the missing scene counted with no predictions adds a chair and a table hard FN
    res = evaluate_dirs(flat, gt_dir, EvalConfig(include_missing_scenes=True))
    assert res["scenes"][-1] == "scene0003_00"
    assert res["per_scene"]["scene0003_00"]["AP"] == 0.0
    assert res["AP"] < expected["AP"]
    table = format_table(res)
    assert "chair (4)" in table and "table (3)" in table and "door" not in table
    assert f"{res['AP']:.3f}" in table


def test_single_scene_dir_and_read_helpers(tmp_path: Path) -> None:
    gt = gt_blocks((2001, 100), (0, 5))
    np.savetxt(tmp_path / "scene0009_00.txt", gt, fmt="%d")
    pred = tmp_path / "pred"
    write_submission(pred, "scene0009_00", [(mask_of(gt, 2001), CHAIR, 0.5)])
    assert evaluate_dirs(pred, tmp_path, EvalConfig())["AP"] == 1.0
    assert read_gt(tmp_path / "scene0009_00.txt").dtype == np.int64
    (masks, label, conf) = read_predictions(pred / "scene0009_00.txt", gt.size)[0]
    assert masks.dtype == np.bool_ and masks.sum() == 100 and label == 2 and conf == 0.5
    # general (non 0/1, CRLF, no trailing newline) and fast paths agree
    slow = tmp_path / "m.txt"
    slow.write_bytes(b"\r\n".join(b"7" if v else b"0" for v in masks))
    assert np.array_equal(read_mask(slow), masks)


def test_file_errors(tmp_path: Path) -> None:
    gt = gt_blocks((2001, 100))
    gt_dir = tmp_path / "gt"
    gt_dir.mkdir()
    np.savetxt(gt_dir / "scene0001_00.txt", gt, fmt="%d")
    pred = tmp_path / "pred"
    txt = write_submission(pred, "scene0001_00", [(np.ones(99, bool), CHAIR, 0.5)])
    with pytest.raises(SceneError, match="scene0001_00_000.txt: 99 lines but the GT has 100"):
        evaluate_dirs(pred, gt_dir)
    txt.write_text("pred_mask/scene0001_00_000.txt chair 0.5\n")
    with pytest.raises(SceneError, match=r"scene0001_00\.txt:1: expected"):
        evaluate_dirs(pred, gt_dir)
    txt.write_text("pred_mask/nope.txt 2 0.5\n")
    with pytest.raises(SceneError, match="nope.txt: cannot read"):
        evaluate_dirs(pred, gt_dir)
    (pred / "scene0404_00.txt").write_text("")
    with pytest.raises(SceneError, match="scene0404_00.txt: no GT file"):
        evaluate_dirs(pred, gt_dir)
    (gt_dir / "scene0001_00.txt").write_text("1\n2\nx\n")
    with pytest.raises(SceneError, match="expected one integer per line"):
        read_gt(gt_dir / "scene0001_00.txt")
    with pytest.raises(SceneError, match="not a directory"):
        evaluate_dirs(tmp_path / "absent", gt_dir)


# ---------------------------------------------------------------------------- classes


def test_class_table() -> None:
    ids, names = evaluated_classes(EvalConfig())
    assert len(ids) == 198 and 1 not in ids and 3 not in ids
    assert names[:2] == ["chair", "table"]
    ids, names = evaluated_classes(EvalConfig(include_wall_floor=True))
    assert len(ids) == 200 and names[0] == "wall"
    assert len(SCANNET200_CLASSES) == 200


def test_embedded_classes_match_tsv() -> None:
    tsv = Path(__file__).resolve().parents[2] / "shared" / "data" / "scannet200_classes.tsv"
    if not tsv.is_file():
        pytest.skip("shared/data/scannet200_classes.tsv not present")
    assert load_class_table(tsv) == list(SCANNET200_CLASSES)


def test_bad_config() -> None:
    with pytest.raises(ValueError, match="label_mode"):
        EvalConfig(label_mode="semantic")
    with pytest.raises(ValueError, match="class_ids"):
        evaluated_classes(EvalConfig(class_ids=(99999,)))
