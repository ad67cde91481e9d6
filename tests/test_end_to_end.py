"""The foundation's acceptance path through the CLI on a synthetic room (seed 3):
synth -> segment (oracle / oracle-noisy, default frame step) -> eval, class-agnostic."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from re0.cli import main


@pytest.fixture(scope="module")
def room(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("e2e") / "room3"
    assert main(["synth", str(root), "--seed", "3"]) == 0
    return root


def _segment_eval(room: Path, tmp: Path, *extra: str) -> dict:
    out = tmp / "out"
    # The 3D stage alone (docs/quality.md ranks by the instance score): no semantics.
    argv = ["segment", str(room), "--out", str(out), "--quiet", "--embedder", "none", *extra]
    assert main(argv) == 0
    js = tmp / "eval.json"
    assert main(["eval", "--pred", str(out), "--gt", str(room / "gt"), "--agnostic",
                 "--json", str(js)]) == 0  # fmt: skip
    return json.loads(js.read_text())


def test_oracle_masks_recover_the_instances(room: Path, tmp_path: Path) -> None:
    res = _segment_eval(room, tmp_path, "--masks", "oracle")
    assert res["AP"] >= 0.80 and res["AP50"] >= 0.95
    assert set(res) >= {"AP", "AP50", "AP25", "per_class", "per_scene"}
    assert res["per_scene"]["room3"]["AP50"] == res["AP50"]


def test_noisy_masks_re0_beats_the_paper_rule(room: Path, tmp_path: Path) -> None:
    re0 = _segment_eval(room, tmp_path / "a", "--masks", "oracle-noisy")
    paper = _segment_eval(room, tmp_path / "b", "--masks", "oracle-noisy", "--method", "paper")
    # The foundation issue's bar. Measured (docs/quality.md): re0 AP50 0.917 with the
    # default noise draw (0.892-0.962 over draws 0-3), the paper's rule 0.44.
    assert re0["AP50"] >= 0.90
    assert re0["AP50"] >= paper["AP50"] + 0.2


def test_sam_masks_end_to_end(room: Path, tmp_path: Path) -> None:
    from re0.models import list_models

    if not all(m["sha_ok"] for m in list_models()):
        pytest.skip("SAM models not fetched (run `re0 models --fetch`)")
    # The mask issue's bar, with the real model (no mask cache, so it really runs).
    # Measured (README, as shipped): AP50 0.883; the paper's 3D rule on the same masks 0.358.
    res = _segment_eval(room, tmp_path, "--masks", "sam", "--no-cache")
    assert res["AP50"] >= 0.70
