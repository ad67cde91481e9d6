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
in ``instances.npz`` (``instance_scores``, ``label_scores``) for other uses. Measured
with the packaged embedder, though, the product left class-aware mAP unchanged and cost
0.01-0.03 class-agnostic AP and mAP_GT (its label scores are not yet worth ranking by),
hence the default.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from re0.semantics.embedders import Embedder
from re0.semantics.fusion import Fusion, FusionConfig, fuse_features
from re0.semantics.labels import Labels, Vocabulary, label_instances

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
    """

    fusion: Fusion
    labels: Labels
    confidence: np.ndarray
    seconds: dict[str, float]


def run_semantics(
    scene: Scene,
    result: SegmentResult,
    embedder: Embedder,
    vocab: Vocabulary,
    config: FusionConfig | None = None,
    confidence_mode: str = "instance",
) -> Semantics:
    """Fuse one feature per instance, label it, combine the confidences.

    ``confidence_mode``: ``instance`` (the 3D score) or ``product`` (times the label score).
    """
    fusion = fuse_features(scene, result, embedder, config)
    t0 = time.perf_counter()
    labels = label_instances(fusion.features, embedder, vocab, fusion.crop_features)
    t_labels = time.perf_counter() - t0
    confidence = np.asarray(result.scores, dtype=np.float64)
    if confidence_mode == "product":
        confidence = confidence * labels.scores
    return Semantics(
        fusion=fusion,
        labels=labels,
        confidence=confidence,
        seconds={"features": fusion.seconds["total"], "labels": t_labels},
    )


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
        "seconds": {key: round(v, 4) for key, v in fus.seconds.items()},
    }
    return {"semantics": info, "instances": instances}
