"""Planar-instance cleanup and the benchmark's diagnostics."""

from __future__ import annotations

import numpy as np

from re0.evaluation.diagnostics import diagnose
from re0.lift.planes import PlaneConfig, detach_from_planes, fit_plane


def _grid(x0: float, x1: float, y0: float, y1: float, z: float, step: float = 0.02) -> np.ndarray:
    xs, ys = np.meshgrid(np.arange(x0, x1, step), np.arange(y0, y1, step))
    return np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)], axis=1)


def _box(c: np.ndarray, half: float, step: float = 0.02) -> np.ndarray:
    """Points on the surface of an axis-aligned cube (filled grid, then the shell)."""
    r = np.arange(-half, half + 1e-9, step)
    g = np.stack(np.meshgrid(r, r, r), axis=-1).reshape(-1, 3)
    shell = (np.abs(g) > half - step / 2).any(axis=1)
    return g[shell] + c


def _room() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 3 x 3 m floor with a 40 cm box standing on it, a 1.2 m table top with a leg
    below it. Returns points, the glued labelling (floor + box = 1, table top + leg = 2)
    and the truth (floor 1, box 3, table 2)."""
    rng = np.random.default_rng(0)
    floor = _grid(0, 3, 0, 3, 0.0)
    box = _box(np.array([1.0, 1.0, 0.21]), 0.2)
    box = box[box[:, 2] > 0.02]  # standing on the floor: no bottom face
    top = _grid(1.8, 3.0, 1.8, 3.0, 0.75)
    leg = _grid(2.35, 2.45, 2.35, 2.45, 0.0, 0.01)[:, :2]
    leg = np.concatenate([np.c_[leg, np.full(len(leg), z)] for z in np.arange(0.05, 0.72, 0.02)])
    pts = np.concatenate([floor, box, top, leg])
    pts += rng.normal(0, 0.003, pts.shape)  # scan noise, well inside the inlier band
    glued = np.concatenate(
        [np.ones(len(floor) + len(box)), np.full(len(top) + len(leg), 2)]
    ).astype(np.int32)
    truth = np.concatenate(
        [np.ones(len(floor)), np.full(len(box), 3), np.full(len(top) + len(leg), 2)]
    ).astype(np.int32)
    return pts.astype(np.float32), glued, truth


CAMERAS = np.array([[0.5, 0.5, 1.5], [2.5, 0.5, 1.4], [1.5, 2.5, 1.6]])


def test_fit_plane_finds_the_dominant_plane() -> None:
    pts, glued, _ = _room()
    floor_and_box = pts[glued == 1].astype(np.float64)
    n, d, inl = fit_plane(floor_and_box, PlaneConfig(), np.random.default_rng(0))
    assert abs(abs(n[2]) - 1.0) < 1e-3 and abs(d) < 0.01
    assert 0.85 < inl.mean() < 0.99  # the floor, not the box


def test_box_is_cut_off_the_floor_and_the_table_keeps_its_leg() -> None:
    pts, glued, truth = _room()
    out, new = detach_from_planes(pts, glued, CAMERAS, PlaneConfig())
    assert new == 1
    box = truth == 3
    # The box (but its bottom 6 cm rim) becomes one fresh instance...
    ids, counts = np.unique(out[box], return_counts=True)
    main = ids[np.argmax(counts)]
    assert main > 2 and counts.max() > 0.8 * box.sum()
    assert not np.isin(main, out[~box])
    # ...while the leg below the table top is on the far side from the cameras: kept.
    assert np.all(out[truth == 2] == 2)
    # Off: nothing changes.
    same, none = detach_from_planes(pts, glued, CAMERAS, PlaneConfig(enabled=False))
    assert none == 0 and np.array_equal(same, glued)


def test_collinear_instance_is_not_a_plane() -> None:
    line = np.c_[np.linspace(0, 3, 3000), np.zeros(3000), np.zeros(3000)].astype(np.float32)
    labels = np.ones(3000, np.int32)
    out, new = detach_from_planes(line, labels, CAMERAS, PlaneConfig())
    assert new == 0 and np.array_equal(out, labels)


def test_non_planar_instances_are_left_alone() -> None:
    pts, _, truth = _room()
    box_only = np.where(truth == 3, 5, 0).astype(np.int32)
    out, new = detach_from_planes(pts, box_only, CAMERAS, PlaneConfig(min_points=100))
    assert new == 0 and np.array_equal(out, box_only)


def test_diagnostics_count_splits_and_merges() -> None:
    # GT: three chairs (2001..2003) of 100 points and a floor (3004) of 100.
    gt = np.repeat([2001, 2002, 2003, 3004], 100)
    pred = np.zeros(400, np.int64)
    pred[:50], pred[50:100] = 1, 2  # chair 1 split in halves
    pred[100:300] = 3  # chairs 2 and 3 merged
    pred[300:] = 3  # ...with the floor too (not evaluated)
    d = diagnose(gt, pred)
    assert list(d.gt_ids) == [2001, 2002, 2003]
    assert list(d.split) == [True, False, False]
    assert list(d.merged) == [False, True, True]
    np.testing.assert_allclose(d.best_iou, [0.5, 100 / 300, 100 / 300])
    assert d.unassigned == 0.0
    pred[:50] = 0
    assert abs(diagnose(gt, pred).unassigned - 50 / 300) < 1e-12


def test_paper_method_and_flag_switch_it_off() -> None:
    from re0.cli import build_parser
    from re0.cli.options import run_config
    from re0.config import RunConfig

    assert RunConfig().planes.enabled
    assert not RunConfig.preset("paper").planes.enabled
    args = build_parser().parse_args(["segment", "S", "--out", "O", "--no-planes"])
    assert not run_config(args).planes.enabled


def test_min_frames_flag_holds_for_both_methods() -> None:
    """--method paper reads exactly every frame-step-th frame unless --min-frames is
    given; given, it holds, so both methods can be timed on the same views."""
    from re0.cli import build_parser
    from re0.cli.options import run_config

    def read_min(*extra: str) -> int:
        args = build_parser().parse_args(["segment", "S", "--out", "O", *extra])
        return int(run_config(args).read.min_frames)

    assert read_min() == 50
    assert read_min("--method", "paper") == 0
    assert read_min("--method", "paper", "--min-frames", "50") == 50
    assert read_min("--min-frames", "0") == 0
