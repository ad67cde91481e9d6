"""The Python API's functions beyond the run itself: open a scan, evaluate a result,
search it by text. Exported from :mod:`re0` (``re0.open_scene``, ``re0.evaluate``,
``re0.query``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from re0.config import RunConfig
from re0.outputs import Result, read_result
from re0.scene.types import Scene, SceneError


def open_scene(path: Path | str, config: RunConfig | None = None, *, cloud: bool = True) -> Scene:
    """Open a scan in any registered layout, frames read lazily.

    Examples
    --------
    >>> import re0
    >>> scene = re0.open_scene("../shared/data/scene0470_00")  # doctest: +SKIP
    >>> scene.n_points, len(scene.frame_ids)  # doctest: +SKIP
    (237360, 30)
    """
    from re0.run import open_scan

    scene: Scene = open_scan(path, config, cloud=cloud)
    return scene


def _result(result_or_out: Result | Path | str) -> Result:
    return result_or_out if isinstance(result_or_out, Result) else read_result(result_or_out)


def evaluate(
    result_or_out: Result | Path | str,
    gt: Path | str,
    *,
    agnostic: bool = False,
    label_mode: str | None = None,
) -> dict[str, Any]:
    """ScanNet-protocol AP of one result: ``AP``, ``AP50``, ``AP25``, per class
    (``classes``) and per scene, as ``re0 eval`` prints it.

    ``gt`` is the ground-truth file ``<scene>.txt`` or a folder holding it;
    ``agnostic`` counts every instance as one class; ``label_mode="gt"`` is the paper's
    mAP_GT.

    Examples
    --------
    >>> import re0
    >>> gt = "../shared/data/scene0470_00/gt"
    >>> scores = re0.evaluate("out/s470", gt, agnostic=True)  # doctest: +SKIP
    >>> round(scores["AP50"], 3)  # doctest: +SKIP
    0.9
    """
    from re0.evaluation.scannet import EvalConfig, evaluate_arrays, read_gt, read_predictions

    res = _result(result_or_out)
    gt_path = Path(gt)
    if gt_path.is_dir():
        gt_path = gt_path / f"{res.scene}.txt"
    if not gt_path.is_file():
        raise SceneError(f"{gt_path}: ground truth not found")
    truth = read_gt(gt_path)
    pred = read_predictions(res.out / f"{res.scene}.txt", truth.size)
    mode = label_mode or ("agnostic" if agnostic else "pred")
    return evaluate_arrays({res.scene: (truth, pred)}, EvalConfig(label_mode=mode))


def query(
    result_or_out: Result | Path | str, text: str, *, top: int = 5, embedder: str | None = None
) -> list[Any]:
    """The ``top`` instances most like ``text`` (``re0 query``): a list of
    :class:`re0.semantics.search.Hit` (rank, instance, score, points, label, best frame).

    Examples
    --------
    >>> import re0
    >>> [h.label for h in re0.query("out/s470", "chair", top=2)]  # doctest: +SKIP
    ['chair', 'office chair']
    """
    from re0.run import load_embedder
    from re0.semantics import search

    seg = search.load_output(_result(result_or_out).out)
    return search.rank_instances(
        seg, text, load_embedder(embedder or search.embedder_spec(seg)), top
    )
