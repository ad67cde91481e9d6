"""Open-vocabulary labels and text queries over fused instance features.

Confidence of instance k for its label c (what the ScanNet AP ranks by):

``score_k = softmax_c(cos(f_k, t_c) / T)[c] * agreement_k``

- ``T`` is the embedder's ``temperature`` (CLIP: 1 / its trained logit scale, 0.01;
  the packaged MiniLM bridge: 0.05, whose centred cosines spread over about [-0.1, 0.7]).
  The softmax makes the score relative to the rest of the vocabulary: an instance that
  is as much "chair" as "armchair" gets about half.
- ``agreement_k`` (the multi-view factor) is the weighted share of the instance's crops
  (``Fusion.crop_features``, every view and scale) whose own best class is ``c``, with
  a floor of ``1 / n_crops`` so a single crop still counts. A label that only the
  averaged feature supports, but that most views disagree with, is ranked lower. Without
  crop features the factor is 1.
- An instance without any view (feature all zero) scores 0 and gets label 0.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from re0.arrays import l2_normalise
from re0.evaluation.classes import SCANNET200_CLASSES
from re0.scene.types import SceneError
from re0.semantics.embedders import Embedder


@dataclass(frozen=True)
class Vocabulary:
    """Class names with their label ids.

    Attributes
    ----------
    ids : (C,) int64
        Label id of each class (ScanNet200 ids for the built-in vocabulary).
    names : tuple of str
    source : str
        ``scannet200`` or the file it was read from.
    """

    ids: np.ndarray
    names: tuple[str, ...]
    source: str = "scannet200"

    def __len__(self) -> int:
        return len(self.names)

    def name_of(self, label_id: int) -> str:
        """Name of a label id ('' when it is not in the vocabulary)."""
        hit = np.flatnonzero(self.ids == label_id)
        return self.names[int(hit[0])] if hit.size else ""


def scannet200_vocab() -> Vocabulary:
    """The 200 ScanNet200 classes with their ids (embedded in :mod:`re0.evaluation.classes`)."""
    ids = np.array([i for i, _ in SCANNET200_CLASSES], dtype=np.int64)
    return Vocabulary(ids=ids, names=tuple(n for _, n in SCANNET200_CLASSES))


def read_vocab(path: str | os.PathLike[str]) -> Vocabulary:
    """Read a vocabulary: one name per line, or ``id<TAB>name`` per line.

    Blank lines and lines starting with ``#`` are skipped, as is a header line such as
    ``id<TAB>name`` (the ScanNet200 tsv). Plain names get ids 1..C in file order.

    Raises
    ------
    SceneError
        Unreadable or empty file, a mix of the two forms, bad or repeated ids.
    """
    file = Path(path)
    try:
        lines = file.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise SceneError(f"{file}: cannot read vocabulary ({err})") from None
    ids: list[int | None] = []
    names: list[str] = []
    first = True
    for number, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if "\t" in line:
            head, name = (x.strip() for x in line.split("\t", 1))
            try:
                ids.append(int(head))
            except ValueError:
                if first:  # a header row
                    first = False
                    continue
                raise SceneError(f"{file}:{number}: {head!r} is not an integer label id") from None
        else:
            name = line
            ids.append(None)
        first = False
        if not name:
            raise SceneError(f"{file}:{number}: empty class name")
        names.append(name)
    if not names:
        raise SceneError(f"{file}: empty vocabulary (expected one class name per line)")
    given = [i is not None for i in ids]
    if any(given) and not all(given):
        raise SceneError(f"{file}: mixes 'id<TAB>name' lines with plain names")
    arr = (
        np.array(ids, dtype=np.int64)
        if all(given)
        else np.arange(1, len(names) + 1, dtype=np.int64)
    )
    uniq, counts = np.unique(arr, return_counts=True)
    if (counts > 1).any():
        raise SceneError(f"{file}: label id {int(uniq[counts > 1][0])} appears twice")
    return Vocabulary(ids=arr, names=tuple(names), source=str(file))


def make_vocab(path: str | os.PathLike[str] | None) -> Vocabulary:
    """``--vocab FILE`` or, for None, the built-in ScanNet200 names."""
    return scannet200_vocab() if path is None else read_vocab(path)


@dataclass
class Labels:
    """Best classes and confidences of every instance.

    Attributes
    ----------
    labels : (K,) int64
        Label id (``vocab.ids``) of each instance.
    scores : (K,) float64
        Confidence in [0, 1] (see the module docstring).
    top_ids : (K, 3) int64
        The three best label ids, best first.
    top_scores : (K, 3) float64
        Their softmax probabilities (before the multi-view factor).
    agreement : (K,) float64
        The multi-view factor.
    names : tuple of str
        ``vocab.names`` (to print ``top_ids``).
    """

    labels: np.ndarray
    scores: np.ndarray
    top_ids: np.ndarray
    top_scores: np.ndarray
    agreement: np.ndarray
    vocab: Vocabulary

    def top3(self, k: int) -> list[tuple[str, float]]:
        """``[(name, probability), ...]`` of instance row k, for summaries."""
        return [
            (self.vocab.name_of(int(i)), round(float(s), 4))
            for i, s in zip(self.top_ids[k], self.top_scores[k], strict=True)
        ]


#: Vocabulary embeddings per (embedder name, names), for this process: a batch worker
#: labels many scenes with one vocabulary (embedders are deterministic, so reuse is exact).
_VOCAB_MEMO: dict[tuple[str, tuple[str, ...]], np.ndarray] = {}


def vocab_embeddings(embedder: Embedder, vocab: Vocabulary) -> np.ndarray:
    """(C, D) float32 text embeddings of ``vocab.names``, computed once per process."""
    key = (str(embedder.name), vocab.names)
    if key not in _VOCAB_MEMO:
        if len(_VOCAB_MEMO) >= 8:
            _VOCAB_MEMO.clear()
        _VOCAB_MEMO[key] = embedder.embed_texts(list(vocab.names))
    return _VOCAB_MEMO[key]


def _softmax(x: np.ndarray, axis: int = -1) -> np.ndarray:
    z = x - x.max(axis=axis, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=axis, keepdims=True)


def label_instances(
    features: np.ndarray,
    embedder: Embedder,
    vocab: Vocabulary,
    crop_features: np.ndarray | None = None,
    temperature: float | None = None,
) -> Labels:
    """Label each instance with its best-matching vocabulary class.

    Parameters
    ----------
    features : (K, D) float
        Fused instance features (unit rows; zero rows = no view).
    embedder : Embedder
        Embeds the vocabulary names (same space as ``features``).
    vocab : Vocabulary
    crop_features : (K, S, D) float, optional
        Per-crop embeddings (``Fusion.crop_features``) for the multi-view factor.
    temperature : float, optional
        Overrides ``embedder.temperature``.

    Returns
    -------
    Labels
    """
    feats = np.asarray(features, dtype=np.float32)
    k = feats.shape[0]
    text = vocab_embeddings(embedder, vocab)  # (C, D)
    t = float(temperature if temperature is not None else getattr(embedder, "temperature", 0.01))
    # float64: float32 BLAS results depend on the thread count (see embed_images).
    text64 = text.astype(np.float64)
    sim = feats.astype(np.float64) @ text64.T  # (K, C) cosines
    prob = _softmax(sim / t, axis=1) if k else np.zeros((0, len(vocab)))
    best = np.argmax(sim, axis=1) if k else np.zeros(0, dtype=np.int64)
    n_top = min(3, len(vocab))
    top = np.argsort(-prob, axis=1, kind="stable")[:, :n_top]
    top_ids = np.full((k, 3), -1, dtype=np.int64)
    top_scores = np.zeros((k, 3))
    top_ids[:, :n_top] = vocab.ids[top]
    top_scores[:, :n_top] = np.take_along_axis(prob, top, axis=1)
    agreement = np.ones(k)
    if crop_features is not None and k:
        crops = np.asarray(crop_features, dtype=np.float32)
        present = np.linalg.norm(crops, axis=2) > 0  # (K, S)
        crop_best = np.argmax(crops.astype(np.float64) @ text64.T, axis=2)  # (K, S)
        agree = (crop_best == best[:, None]) & present
        n = present.sum(axis=1)
        agreement = np.where(
            n > 0, np.maximum(agree.sum(axis=1), 1) / np.maximum(n, 1), 1.0
        ).astype(np.float64)
    has_view = np.linalg.norm(feats, axis=1) > 0
    scores = np.where(has_view, prob[np.arange(k), best] * agreement, 0.0)
    # No view, no evidence: label 0 (unknown) rather than the argmax of a zero vector.
    top_ids[~has_view] = -1
    top_scores[~has_view] = 0.0
    return Labels(
        labels=np.where(has_view, vocab.ids[best], 0).astype(np.int64),
        scores=scores,
        top_ids=top_ids,
        top_scores=top_scores,
        agreement=agreement,
        vocab=vocab,
    )


def query(
    features: np.ndarray, embedder: Embedder, text: str | Sequence[str], top: int = 10
) -> list[tuple[int, float]]:
    """Rank instances by cosine similarity to a text (``re0 query``).

    Parameters
    ----------
    features : (K, D) float
    embedder : Embedder
    text : str or sequence of str
        Several texts are averaged (normalised) into one query.
    top : int
        How many to return (<= 0: all).

    Returns
    -------
    list of (int, float)
        ``(instance row, cosine)`` best first; row k is instance k + 1. Instances
        without a feature are left out.
    """
    texts = [text] if isinstance(text, str) else list(text)
    q = l2_normalise(embedder.embed_texts(texts).mean(axis=0))
    rows, sims = rank_features(features, q, top)
    return [(int(i), float(v)) for i, v in zip(rows, sims, strict=True)]


def rank_features(
    features: np.ndarray, query_vec: np.ndarray, top: int
) -> tuple[np.ndarray, np.ndarray]:
    """Rows of ``features`` by cosine similarity to a unit vector, best first.

    Instances without a feature (zero rows) are left out; ties keep row order.
    ``top <= 0`` returns all. Returns ``(rows int64, similarities float32)``.
    """
    feats = np.asarray(features, dtype=np.float32)
    sim = feats @ np.asarray(query_vec, np.float32).reshape(-1)
    rows = np.flatnonzero(np.linalg.norm(feats, axis=1) > 0)
    order = rows[np.argsort(-sim[rows], kind="stable")]
    if top > 0:
        order = order[:top]
    return order.astype(np.int64), sim[order].astype(np.float32)
