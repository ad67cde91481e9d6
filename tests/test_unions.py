"""Union proposals: touching, object-sized instance pairs as extra predictions."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from re0.evaluation.scannet import EvalConfig, evaluate_arrays, read_predictions
from re0.lift.merge import FrameObservation, MergeConfig, frame_table, pair_views
from re0.lift.unions import (
    UnionConfig,
    colour_agreement,
    has_colour,
    instance_moments,
    pair_spans,
    part_scores,
    touching_pairs,
    union_masks,
    union_proposals,
    union_scores,
    view_share,
)
from re0.outputs import Summary, write_segmentation


def _slab(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> np.ndarray:
    axes = [np.arange(a, b + 1e-9, 0.01) for a, b in zip(lo, hi, strict=True)]
    return np.stack(np.meshgrid(*axes), axis=-1).reshape(-1, 3)


def _chairs() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A chair split as SAM splits it (seat 1, back 2, touching along the seat's rear
    edge), a box 1 m away (3) and a 3 m long bench touching the box (4). Returns
    points, the instance labels and the truth (chair 1, box 2, bench 3)."""
    seat = _slab((0.0, 0.0, 0.45), (0.45, 0.45, 0.46))
    back = _slab((0.0, 0.46, 0.47), (0.45, 0.47, 1.0))
    box = _slab((1.5, 0.0, 0.0), (1.8, 0.3, 0.01))
    bench = _slab((1.81, 0.0, 0.0), (4.8, 0.3, 0.01))
    pts = np.concatenate([seat, back, box, bench])
    sizes = [len(seat), len(back), len(box), len(bench)]
    lab = np.repeat(np.arange(1, 5, dtype=np.int32), sizes)
    truth = np.repeat(np.array([5001, 5001, 5002, 5003]), sizes)  # class 5: chair
    return pts, lab, truth


def test_touching_pairs_finds_only_what_touches() -> None:
    pts, lab, _ = _chairs()
    pairs, cells = touching_pairs(pts, lab, 0.04)
    assert [tuple(p) for p in pairs] == [(1, 2), (3, 4)]
    assert (cells >= 5).all()
    # Unlabelled points never pair, and nothing pairs with itself.
    lab0 = lab.copy()
    lab0[lab == 2] = 0
    assert touching_pairs(pts, lab0, 0.04)[0].tolist() == [[3, 4]]


def test_union_proposals_join_object_sized_pairs_below_their_parts() -> None:
    pts, lab, truth = _chairs()
    scores = np.array([0.9, 0.8, 0.7, 0.6])
    pairs, u_scores, weights, inst = union_proposals(pts, lab, scores, UnionConfig())
    # The chair's two parts are one object-sized union; box + bench spans 3.3 m.
    assert pairs.tolist() == [[1, 2]]
    # Seat and back have one candidate neighbour each: scores / sqrt(2); box and bench
    # none. The union is scored from the new scores.
    assert np.allclose(inst, scores * np.array([2**-0.5, 2**-0.5, 1, 1]))
    assert np.allclose(u_scores, 0.1 * 0.8 * 2**-0.5)
    plain = union_proposals(pts, lab, scores, UnionConfig(neighbour_penalty=0.0))
    assert np.allclose(plain[1], 0.1 * 0.8) and np.array_equal(plain[3], scores)
    off = union_proposals(pts, lab, scores, UnionConfig(enabled=False))
    assert off[0].shape == (0, 2) and np.allclose(off[3], inst)  # still rescored
    bare = UnionConfig(enabled=False, neighbour_penalty=0.0)
    assert np.array_equal(union_proposals(pts, lab, scores, bare)[3], scores)
    assert union_proposals(pts, lab, scores, UnionConfig(max_extent=4.0))[0].shape == (2, 2)

    # The split chair's best part (its back) matches the chair at IoU 0.54 only, so
    # from IoU 0.55 up the chair is missed; the union matches it at 1.0 and AP rises.
    preds = [(lab == k + 1, 0, float(scores[k])) for k in range(4)]
    cfg = EvalConfig(label_mode="agnostic")
    base = evaluate_arrays({"s": (truth, preds)}, cfg)
    extra = [(m, 0, float(s)) for m, s in zip(union_masks(lab, pairs), u_scores, strict=True)]
    more = evaluate_arrays({"s": (truth, preds + extra)}, cfg)
    assert base["AP"] + 0.1 < more["AP"] and base["AP50"] == more["AP50"]


def test_view_weight_counts_frames_together_and_apart() -> None:
    pts, lab, _ = _chairs()
    everything = np.arange(lab.size, dtype=np.int32)
    seat_back = lab <= 2

    def frame(pos: int, masks: np.ndarray) -> FrameObservation:
        pix = np.zeros((lab.size, 2), np.int16)
        return FrameObservation(pos, everything, masks.astype(np.int32), pix)

    one = np.where(seat_back, 9, lab + 10)  # seat and back on one mask
    apart = lab + 10  # every instance on its own mask
    obs = [frame(0, one), frame(1, apart), frame(2, one), frame(3, apart), frame(4, apart)]
    tab = frame_table(lab, obs)
    together, against = pair_views(tab, MergeConfig(), np.array([0, 2]), np.array([1, 3]))
    assert together.tolist() == [2, 0] and against.tolist() == [3, 5]
    assert np.allclose(view_share(together, against), [2.5 / 6, 0.5 / 6])

    scores = np.array([0.9, 0.8, 0.7, 0.6])

    def views(pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return pair_views(tab, MergeConfig(), pairs[:, 0] - 1, pairs[:, 1] - 1)

    cfg = UnionConfig(max_extent=4.0, neighbour_penalty=0.0)
    pairs, u, w, inst = union_proposals(pts, lab, scores, cfg, views)
    # Both unions are object-sized here; the chair's, seen together twice, now ranks
    # far above the box + bench, seen together never (before: 0.08 against 0.06).
    assert pairs.tolist() == [[1, 2], [3, 4]]
    assert np.allclose(w, [2.5 / 6, 0.5 / 6]) and np.allclose(u, 0.1 * np.array([0.8, 0.6]) * w)
    assert np.array_equal(inst, scores)
    plain = union_proposals(
        pts, lab, scores, UnionConfig(max_extent=4.0, view_weight=False, neighbour_penalty=0), views
    )
    assert np.allclose(plain[2], 1.0) and np.allclose(plain[1], [0.08, 0.06])

    # The part penalty: seat and back, joined in 2 of 5 views, lose 5/12 of their
    # scores; box and bench, never joined, 1/12; the unions follow the new scores.
    cfg = UnionConfig(max_extent=4.0, part_penalty=1.0, neighbour_penalty=0.0)
    pairs, u, w, inst = union_proposals(pts, lab, scores, cfg, views)
    expect = scores * (1 - np.array([2.5, 2.5, 0.5, 0.5]) / 6)
    assert np.allclose(inst, expect)
    assert np.allclose(u, 0.1 * np.array([expect[1], expect[3]]) * w)
    assert np.allclose(part_scores(pairs, scores, w, 0.5), scores * (1 - 0.5 * w[[0, 0, 1, 1]]))
    assert np.array_equal(part_scores(pairs[:0], scores, w[:0], 1.0), scores)


def test_unions_written_to_the_submission(tmp_path: Path) -> None:
    pts, lab, _ = _chairs()
    out = write_segmentation(
        tmp_path / "out", "s", pts.astype(np.float32), lab, np.array([0.9, 0.8, 0.7, 0.6]),
        np.array([5, 5, 7, 8]), {}, Summary(scene="s"),
        unions=np.array([[1, 2]]), union_scores=np.array([0.08]),
    )  # fmt: skip
    lines = Path(out["submission"]).read_text().splitlines()
    assert len(lines) == 5 and lines[-1] == "pred_mask/s_u001.txt 5 0.080000"
    preds = read_predictions(Path(out["submission"]), lab.size)
    assert preds[-1][0].sum() == ((lab == 1) | (lab == 2)).sum()
    npz = np.load(tmp_path / "out" / "instances.npz")
    assert npz["unions"].tolist() == [[1, 2]] and npz["union_scores"].shape == (1,)
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["scene"] == "s"


def test_pair_spans_match_the_union_computed_from_its_points() -> None:
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(3000, 3)) * [1.0, 0.2, 0.05] + rng.integers(0, 3, (3000, 1))
    lab = rng.integers(1, 5, 3000).astype(np.int32)
    pairs = np.array([[1, 2], [2, 4], [3, 4]])
    n, mean, scatter = instance_moments(pts, lab, 4)
    spans = pair_spans(pairs, n, mean, scatter)
    for (a, b), got in zip(pairs, spans, strict=True):
        u = pts[(lab == a) | (lab == b)]
        want = np.sqrt(12 * np.linalg.eigvalsh(np.cov(u.T, bias=True))[-1])
        assert abs(got - want) < 1e-9 * max(want, 1.0)
    # A uniform 1.5 m segment spans 1.5 m.
    seg = np.c_[np.linspace(0, 1.5, 2001), np.zeros((2001, 2))]
    n, mean, scatter = instance_moments(seg, np.r_[np.ones(1000), np.full(1001, 2)].astype(int), 2)
    assert abs(pair_spans(np.array([[1, 2]]), n, mean, scatter)[0] - 1.5) < 0.01


def test_rescoring_only_reorders_and_unions_follow(tmp_path: Path) -> None:
    """The visibility weight and the neighbour penalty change scores, never the
    labelling: the same point groups come out, renumbered by the new scores, and the
    unions name the same groups and are scored from the new instance scores (as the
    submission recomputes them)."""
    from re0.config import RunConfig
    from re0.masks.providers import make_provider
    from re0.pipeline import segment
    from re0.scene.config import ReadConfig, SourceConfig
    from re0.scene.readers import open_scene
    from re0.scene.synth import SynthConfig, write_scene

    root = tmp_path / "room"
    cfg_s = SynthConfig(seed=0, frames=40, color_size=(120, 160), depth_size=(60, 80))
    write_scene(root, cfg_s)
    read = ReadConfig(frame_step=1)
    sc = open_scene(root, read, SourceConfig())

    def run(new: bool):  # noqa: ANN202
        cfg = RunConfig(embedder="none")
        cfg.read = read
        cfg.superpoints.cache = False
        cfg.filter.visibility_weight = new
        cfg.unions.neighbour_penalty = 0.5 if new else 0.0
        return segment(sc, make_provider("oracle-noisy", sc), cfg, progress=False)

    new, old = run(True), run(False)
    assert (np.diff(new.scores) <= 0).all() and not np.allclose(new.scores, old.scores)
    # Same partition: each new id maps to exactly one old id and back.
    pairs = np.unique(np.stack([new.point_instance, old.point_instance], 1), axis=0)
    assert len(pairs) == len(np.unique(new.point_instance)) == len(np.unique(old.point_instance))
    to_old = np.zeros(new.n_instances + 1, np.int64)
    to_old[pairs[:, 0]] = pairs[:, 1]
    assert new.unions.shape[0] > 0
    assert {tuple(sorted(p)) for p in to_old[new.unions].tolist()} == {
        tuple(p) for p in old.unions.tolist()
    }
    assert (new.unions[:, 0] < new.unions[:, 1]).all()
    u = union_scores(new.unions, new.scores, UnionConfig().score_factor, new.union_weights)
    np.testing.assert_allclose(new.union_scores, u)


def test_touching_pairs_on_a_prebuilt_grid_of_the_whole_cloud() -> None:
    from re0.arrays import point_grid

    pts, lab, _ = _chairs()
    lab0 = lab.copy()
    lab0[lab == 2] = 0
    grid = point_grid(pts, 0.04)
    for labels in (lab, lab0):
        want = touching_pairs(pts, labels, 0.04)
        got = touching_pairs(pts, labels, 0.04, grid)
        assert all(np.array_equal(a, b) for a, b in zip(got, want, strict=True))


def test_colour_boost_lifts_unions_of_one_hue_above_their_parts() -> None:
    """A chair's seat and its darker back share one chromaticity, the box and the bench
    it touches do not: with colours, the chair's union ranks above both its parts (and
    the AP rises, the parts now ranked as the false positives they are), the box +
    bench stays below everything; the colour penalty lowers the chair's parts."""
    pts, lab, truth = _chairs()
    rgb = np.array([[0, 0, 0], [200, 100, 50], [140, 70, 35], [40, 80, 200], [150, 110, 60]])
    colors = rgb[lab].astype(np.uint8)
    scores = np.array([0.9, 0.8, 0.7, 0.6])
    cfg = UnionConfig(max_extent=4.0, neighbour_penalty=0.0, colour_penalty=0.0)
    pairs, plain, _, _ = union_proposals(pts, lab, scores, cfg)
    assert pairs.tolist() == [[1, 2], [3, 4]]
    pairs_c, boosted, w, inst = union_proposals(pts, lab, scores, cfg, colors=colors)
    assert pairs_c.tolist() == pairs.tolist() and np.array_equal(inst, scores)
    same = colour_agreement(pairs, lab, colors, 4, cfg.colour_scale)
    assert np.isclose(same[0], 1.0) and same[1] < 0.01  # brightness does not count
    assert np.allclose(w, 1 + cfg.colour_boost * same)
    assert np.allclose(boosted, plain * w)
    assert boosted[0] > scores.max() and boosted[1] < scores.min()

    ev = EvalConfig(label_mode="agnostic")
    preds = [(lab == k + 1, 0, float(scores[k])) for k in range(4)]

    def ap(u: np.ndarray) -> float:
        extra = [(m, 0, float(s)) for m, s in zip(union_masks(lab, pairs), u, strict=True)]
        return float(evaluate_arrays({"s": (truth, preds + extra)}, ev)["AP"])

    assert ap(boosted) > ap(plain) + 0.05

    # The penalty: seat and back (one hue with their neighbour) lose 0.3 of their
    # scores, box and bench almost nothing; the union follows the new scores.
    pen = UnionConfig(max_extent=4.0, neighbour_penalty=0.0)
    _, u, _, inst = union_proposals(pts, lab, scores, pen, colors=colors)
    expect = scores * (1 - pen.colour_penalty * same[[0, 0, 1, 1]])
    assert np.allclose(inst, expect) and np.allclose(inst[:2], 0.7 * scores[:2])
    assert np.allclose(u, 0.1 * np.minimum(expect[[0, 2]], expect[[1, 3]]) * w)

    # One grey throughout (a cloud read without colours), or both off: as before.
    grey = np.full_like(colors, 128)
    assert not has_colour(grey) and has_colour(colors) and not has_colour(None)
    got = union_proposals(pts, lab, scores, pen, colors=grey)
    assert np.allclose(got[1], plain) and np.array_equal(got[3], scores)
    off = UnionConfig(max_extent=4.0, neighbour_penalty=0.0, colour_boost=0.0, colour_penalty=0.0)
    assert np.allclose(union_proposals(pts, lab, scores, off, colors=colors)[1], plain)
    # A black instance has no measurable hue: it reads as grey, never as 0 / 0.
    dark = rgb[lab].astype(np.float64)
    dark[lab == 1] = 0.0
    dark[lab == 2] = 90.0
    assert np.isclose(colour_agreement(pairs[:1], lab, dark, 4, 0.05)[0], 1.0)
