"""Floors, walls and ceilings named from geometry (re0.semantics.structure)."""

from __future__ import annotations

import numpy as np
from scenes import AxisEmbedder

from re0.semantics.structure import KINDS, level_up, scene_up, structure_kinds


def _plane(rng: np.random.Generator, origin, u, v, n: int) -> np.ndarray:
    """``n`` points spread uniformly over the parallelogram origin + [0,1]u + [0,1]v."""
    a, b = rng.random((2, n, 1))
    return np.asarray(origin) + a * np.asarray(u) + b * np.asarray(v)


def _room(tilt_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """A 4 x 3 x 2.5 m room: floor, four walls, a ceiling, a table top at 0.7 m, a
    whiteboard on a wall (bottom at 0.9 m), a free-standing cabinet front and a door
    (0.9 m wide, down to the floor), rotated about x by ``tilt_deg``."""
    rng = np.random.default_rng(0)
    parts = {
        "floor": _plane(rng, (0, 0, 0), (4, 0, 0), (0, 3, 0), 6000),
        "wall_a": _plane(rng, (0, 0, 0), (4, 0, 0), (0, 0, 2.5), 4000),
        "wall_b": _plane(rng, (0, 3, 0), (4, 0, 0), (0, 0, 2.5), 4000),
        "wall_c": _plane(rng, (0, 0, 0), (0, 3, 0), (0, 0, 2.5), 3000),
        "wall_d": _plane(rng, (4, 0, 0), (0, 3, 0), (0, 0, 2.5), 3000),
        "ceiling": _plane(rng, (0, 0, 2.5), (4, 0, 0), (0, 3, 0), 6000),
        "table": _plane(rng, (1, 1, 0.7), (1.6, 0, 0), (0, 1.0, 0), 1500),
        "whiteboard": _plane(rng, (1, 0.01, 0.9), (2.0, 0, 0), (0, 0, 1.2), 1500),
        "cabinet": _plane(rng, (2.5, 1.5, 0), (1.5, 0, 0), (0, 0, 2.0), 1500),
        "door": _plane(rng, (0.01, 1.0, 0), (0, 0.9, 0), (0, 0, 2.0), 1000),
    }
    ids = {name: i + 1 for i, name in enumerate(parts)}
    points = np.concatenate(list(parts.values()))
    labels = np.concatenate([np.full(len(p), ids[k]) for k, p in parts.items()])
    t = np.radians(tilt_deg)
    rot = np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])
    return points @ rot.T, labels, ids


def test_room_surfaces_named_and_objects_left_alone() -> None:
    points, labels, ids = _room()
    kinds = structure_kinds(points, labels, len(ids), np.array([0.0, 0.0, 1.0]))
    named = {name: KINDS[kinds[i - 1]] for name, i in ids.items()}
    assert named == {
        "floor": "floor",
        "wall_a": "wall",
        "wall_b": "wall",
        "wall_c": "wall",
        "wall_d": "wall",
        "ceiling": "ceiling",
        # Horizontal but at 0.7 m with room below; on the wall's plane but hung high; a
        # plane with room on both sides; down to the floor but narrower than a wall.
        "table": "",
        "whiteboard": "",
        "cabinet": "",
        "door": "",
    }


def test_leaning_camera_up_is_levelled_on_the_floor() -> None:
    # The scan is tilted by 12 degrees and the cameras' up is the untilted z: the
    # floor's own normal corrects it, and the same surfaces are named.
    points, labels, ids = _room(tilt_deg=12.0)
    kinds = structure_kinds(points, labels, len(ids), np.array([0.0, 0.0, 1.0]))
    assert [KINDS[c] for c in kinds[:6]] == ["floor", "wall", "wall", "wall", "wall", "ceiling"]
    assert not kinds[6:].any()
    # Without a horizontal plane near it, up stays as given.
    normal = np.array([[1.0, 0.0, 0.0]])
    up = level_up(np.array([0.0, 0.0, 1.0]), normal, np.array([100.0]), np.array([True]))
    np.testing.assert_allclose(up, [0.0, 0.0, 1.0])


def test_scene_up_needs_cameras_that_agree() -> None:
    up = scene_up(np.array([[0.1, 0.0, 1.0], [-0.1, 0.0, 1.0]]))
    assert up is not None
    np.testing.assert_allclose(up, [0.0, 0.0, 1.0])
    assert scene_up(np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])) is None
    assert scene_up(np.zeros((0, 3))) is None
    assert not structure_kinds(np.zeros((0, 3)), np.zeros(0, np.int64), 0, up).size


def test_named_instances_take_class_score_and_text_feature_only_in_text_space() -> None:
    from re0.semantics.fusion import Fusion
    from re0.semantics.labels import Vocabulary, label_instances
    from re0.semantics.stage import name_structure

    vocab = Vocabulary(ids=np.array([1, 2, 3]), names=("wall", "chair", "floor"), source="t")
    feats = np.array([[0, 1, 0], [0, 1, 0], [0.6, 0.8, 0]], np.float32)
    emb = AxisEmbedder()
    labels = label_instances(feats, emb, vocab)
    z = np.zeros((3, 1))
    fusion = Fusion(feats, z, z, z, z, z, z, z, True, "fake:axes")
    kinds = np.array([1, 0, 2], np.int8)  # floor, nothing, wall
    lab, fus, named = name_structure(labels, fusion, kinds, emb, vocab, 0.9)
    assert named == {"floor": 1, "wall": 1}
    assert lab.labels.tolist() == [3, 2, 1] and lab.scores[[0, 2]].tolist() == [0.9, 0.9]
    assert lab.top_ids[0, :2].tolist() == [3, 2]  # the embedder's best class second
    assert labels.labels.tolist() == [2, 2, 2]  # the input is left as it was
    np.testing.assert_array_equal(fus.features, feats)  # not a text-space embedder
    emb.image_features_in_text_space = True  # type: ignore[attr-defined]
    _, fus, _ = name_structure(labels, fusion, kinds, emb, vocab, 0.9)
    np.testing.assert_array_equal(fus.features, [[0, 0, 1], [0, 1, 0], [1, 0, 0]])
    # A vocabulary without these names leaves everything alone.
    other = Vocabulary(ids=np.array([5, 6, 7]), names=("a", "chair", "b"), source="t")
    lab2, _, named2 = name_structure(
        label_instances(feats, emb, other), fusion, kinds, emb, other, 0.9
    )
    assert named2 == {} and lab2.labels.tolist() == [6, 6, 6]
