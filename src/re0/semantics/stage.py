"""The semantics stage of ``re0 segment``: fused features, labels and final confidences.

Runs after the 3D stages on their :class:`~re0.pipeline.SegmentResult`: aligned feature
fusion (:mod:`re0.semantics.fusion`), then open-vocabulary labels
(:mod:`re0.semantics.labels`). What it adds to the outputs is built here as plain
arrays and JSON, so :mod:`re0.outputs` stays a writer.

Confidence written to the ScanNet submission (and ``instances.npz["scores"]``): the 3D
instance score by default (``SegmentConfig.confidence = "instance"``), or with
``"product"``

``confidence_k = instance_score_k * label_score_k``

The ScanNet AP ranks the predictions of one class by confidence. The 3D instance score
says how sure the segmentation is of the mask; the label score how sure the embedder is
of the class (softmax over the vocabulary times multi-view agreement). A large, clean
instance with a doubtful label and a small fragment with a sure one should both rank
below a clean instance with a sure label: the product does that, and each factor stays
in ``instances.npz`` (``instance_scores``, ``label_scores``) for other uses. With the
packaged embedder, though, the product did not help (its label scores are not yet worth
ranking by; docs/semantics.md), hence the default.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from re0.arrays import l2_normalise
from re0.semantics.embedders import Embedder
from re0.semantics.fusion import Fusion, FusionConfig, fuse_features
from re0.semantics.labels import Labels, Vocabulary, label_instances, vocab_embeddings
from re0.semantics.structure import KINDS, StructureConfig, scene_up, structure_kinds

if TYPE_CHECKING:
    from re0.pipeline import SegmentResult
    from re0.scene.types import Scene


@dataclass
class Semantics:
    """Features, labels and confidences of one segmentation.

    Attributes
    ----------
    fusion : Fusion
    labels : Labels
    confidence : (K,) float64
        The submission confidence: the instance score, or ``instance score * label
        score`` (``confidence_mode = "product"``).
    seconds : dict
        ``features`` (the fusion, Eq. 6-7) and ``labels``.
    structure : dict
        How many instances were named floor / wall / ceiling from their geometry.
    """

    fusion: Fusion
    labels: Labels
    confidence: np.ndarray
    seconds: dict[str, float]
    structure: dict[str, int] = dataclasses.field(default_factory=dict)


def run_semantics(
    scene: Scene,
    result: SegmentResult,
    embedder: Embedder,
    vocab: Vocabulary,
    config: FusionConfig | None = None,
    confidence_mode: str = "instance",
    structure: StructureConfig | None = None,
) -> Semantics:
    """Fuse one feature per instance, label it, combine the confidences.

    ``confidence_mode``: ``instance`` (the 3D score) or ``product`` (times the label score).
    ``structure``: name floors, walls and ceilings from their geometry
    (:mod:`re0.semantics.structure`; None or disabled: the embedder names everything).
    """
    fusion = fuse_features(scene, result, embedder, config)
    t0 = time.perf_counter()
    labels = label_instances(fusion.features, embedder, vocab, fusion.crop_features)
    named: dict[str, int] = {}
    if structure is not None and structure.enabled:
        ups = [o.up for o in result.observations if o.up is not None]
        up = scene_up(np.asarray(ups)) if ups else None
        if up is not None:
            k = int(labels.labels.shape[0])
            kinds = structure_kinds(scene.points, result.point_instance, k, up, structure)
            labels, fusion, named = name_structure(
                labels, fusion, kinds, embedder, vocab, structure.score
            )
    t_labels = time.perf_counter() - t0
    confidence = np.asarray(result.scores, dtype=np.float64)
    if confidence_mode == "product":
        confidence = confidence * labels.scores
    return Semantics(
        fusion=fusion,
        labels=labels,
        confidence=confidence,
        seconds={"features": fusion.seconds["total"], "labels": t_labels},
        structure=named,
    )


def name_structure(
    labels: Labels,
    fusion: Fusion,
    kinds: np.ndarray,
    embedder: Embedder,
    vocab: Vocabulary,
    score: float,
) -> tuple[Labels, Fusion, dict[str, int]]:
    """Labels and features with the instances of ``kinds`` (codes of
    :data:`re0.semantics.structure.KINDS`) named floor / wall / ceiling: the vocabulary's
    class of that name (kinds it lacks are left alone), confidence ``score`` and the
    embedder's best class second in ``top_ids``. With an embedder whose image features
    are mixtures of text embeddings (``image_features_in_text_space``: the packaged one)
    the feature becomes the text embedding of the name, so text queries see them as what
    they are; a CLIP feature stays the image's (CLIP's text-to-text cosines are far
    higher than its image-to-text ones, so a text feature would top every query).
    Returns copies and the counts."""
    lower = [n.lower() for n in vocab.names]
    lab = dataclasses.replace(
        labels,
        labels=labels.labels.copy(),
        scores=labels.scores.copy(),
        top_ids=labels.top_ids.copy(),
        top_scores=labels.top_scores.copy(),
        agreement=labels.agreement.copy(),
    )
    features = fusion.features.copy()
    as_text = bool(getattr(embedder, "image_features_in_text_space", False))
    named: dict[str, int] = {}
    text: np.ndarray | None = None
    for code, kind in enumerate(KINDS[1:], start=1):
        rows = np.flatnonzero(kinds == code)
        if rows.size == 0 or kind not in lower:
            continue
        j = lower.index(kind)
        if text is None and as_text:
            text = l2_normalise(vocab_embeddings(embedder, vocab).astype(np.float32))
        lab.top_ids[rows, 1:] = labels.top_ids[rows, :2]
        lab.top_scores[rows, 1:] = labels.top_scores[rows, :2]
        lab.top_ids[rows, 0] = vocab.ids[j]
        lab.top_scores[rows, 0] = score
        lab.labels[rows] = vocab.ids[j]
        lab.scores[rows] = score
        lab.agreement[rows] = 1.0
        if text is not None:
            features[rows] = text[j]
        named[kind] = int(rows.size)
    return lab, dataclasses.replace(fusion, features=features), named


def semantic_arrays(sem: Semantics, instance_scores: np.ndarray) -> dict[str, np.ndarray]:
    """The arrays ``instances.npz`` gains (besides ``labels`` and ``scores``).

    Returns
    -------
    dict
        ``features`` (K, D) float32, ``instance_scores`` and ``label_scores`` (K,)
        float32, ``top_labels`` (K, 3) int32 and ``top_scores`` (K, 3) float32,
        ``view_frames`` (K, k_scale) int32 and ``view_boxes`` (K, k_scale, L, 4) int32
        (the frames and crop boxes the features came from, -1 unused).
    """
    lab = sem.labels
    return {
        "features": sem.fusion.features.astype(np.float32),
        "instance_scores": np.asarray(instance_scores, dtype=np.float32),
        "label_scores": lab.scores.astype(np.float32),
        "top_labels": lab.top_ids.astype(np.int32),
        "top_scores": lab.top_scores.astype(np.float32),
        "view_frames": sem.fusion.frames.astype(np.int32),
        "view_boxes": sem.fusion.boxes.astype(np.int32),
    }


def semantic_summary(
    sem: Semantics, spec: str, point_instance: np.ndarray, instance_scores: np.ndarray
) -> dict[str, Any]:
    """``summary.json["semantics"]`` and ``["instances"]`` (one entry per instance).

    Parameters
    ----------
    sem : Semantics
    spec : str
        ``--embedder`` as given (``re0 query`` rebuilds the embedder from it).
    point_instance : (N,) int
    instance_scores : (K,) float
    """
    lab, fus = sem.labels, sem.fusion
    k = int(lab.labels.shape[0])
    points = np.bincount(np.asarray(point_instance, dtype=np.int64), minlength=k + 1)[1:]
    instances = [
        {
            "id": i + 1,
            "points": int(points[i]),
            "label": int(lab.labels[i]),
            "name": lab.vocab.name_of(int(lab.labels[i])),
            "confidence": round(float(sem.confidence[i]), 6),
            "instance_score": round(float(instance_scores[i]), 6),
            "label_score": round(float(lab.scores[i]), 6),
            "top3": lab.top3(i),
            "best_frame": int(fus.frames[i, 0]),
        }
        for i in range(k)
    ]
    info = {
        "embedder": spec,
        "model": fus.embedder,
        "vocab": lab.vocab.source,
        "classes": len(lab.vocab),
        "full_res_crops": bool(fus.full_res),
        "counts": dict(fus.counts),
        "structure": dict(sem.structure),
        "seconds": {key: round(v, 4) for key, v in fus.seconds.items()},
    }
    return {"semantics": info, "instances": instances}
