"""re0 batch (Ray, resumable, isolated failures, the batch table, a lost worker),
SIGKILL-and-rerun, determinism."""

from __future__ import annotations

import filecmp
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from re0.batch import BatchConfig, SceneStatus, format_status, run_batch
from re0.cli import main
from re0.config import RunConfig
from re0.scene.synth import SynthConfig, write_scene

SMALL = {"frames": 60, "color_size": (120, 160), "depth_size": (60, 80)}
SEG = ["--masks", "oracle", "--frame-step", "3", "--size", "60x80", "--quiet"]
# Without semantics where they add only time (loading torch in every worker and every
# killed run); the determinism test keeps them, features included.
SEG_3D = [*SEG, "--embedder", "none"]


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    r = tmp_path_factory.mktemp("batch")
    for seed in (1, 2, 3):
        write_scene(r / f"room{seed}", SynthConfig(seed=seed, **SMALL))  # type: ignore[arg-type]
    bad = r / "broken"
    write_scene(bad, SynthConfig(seed=4, **SMALL))  # type: ignore[arg-type]
    (bad / "depth" / "30.png").write_bytes(b"\x89PNG truncated")
    return r


def _outputs(out: Path, scene: str) -> list[Path]:
    return [out / "instances.npz", out / f"{scene}.txt", out / f"{scene}_instances.ply",
            *sorted((out / "pred_mask").iterdir())]  # fmt: skip


def test_batch_isolates_failures_then_skips_finished(
    root: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "out"
    argv = ["batch", str(root), "--out", str(out), "--workers", "2", *SEG_3D,
            "--gt", str(root), "--agnostic"]  # fmt: skip
    assert main(argv) == 1  # one scene failed
    text = capsys.readouterr().out
    assert "broken" in text and "depth/30.png" in text and "3 computed" in text
    # The batch table, a line per scene as it finished, with the Ray node that ran it.
    table = [json.loads(line) for line in (out / "batch.jsonl").read_text().splitlines()]
    assert sorted(r["scene"] for r in table) == ["broken", "room1", "room2", "room3"]
    assert {r["status"] for r in table} == {"done", "failed"}
    assert all(re.fullmatch(r".+:[0-9a-f]{12}", r["node"]) for r in table), table
    assert table[0]["node"] in text and "node" in text.splitlines()[0]
    ev = json.loads((out / "eval.json").read_text())
    assert sorted(ev["per_scene"]) == ["room1", "room2", "room3"]
    assert ev["AP50"] > 0.8
    stamp = (out / "room1" / "instances.npz").stat().st_mtime_ns
    assert main(argv) == 1
    text = capsys.readouterr().out
    assert "0 computed, 3 cached" in text
    assert (out / "room1" / "instances.npz").stat().st_mtime_ns == stamp


def test_one_worker_and_two_give_identical_bytes(root: Path, tmp_path: Path) -> None:
    good = tmp_path / "good"
    good.mkdir()
    for s in ("room1", "room2"):
        os.symlink(root / s, good / s)
    assert main(["batch", str(good), "--out", str(tmp_path / "a"), "--workers", "1", *SEG]) == 0
    assert main(["batch", str(good), "--out", str(tmp_path / "b"), "--workers", "2", *SEG]) == 0
    table = (tmp_path / "a" / "batch.jsonl").read_text().splitlines()
    assert [json.loads(line)["node"] for line in table] == ["local", "local"]
    for s in ("room1", "room2"):
        for fa in _outputs(tmp_path / "a" / s, s):
            fb = tmp_path / "b" / s / fa.relative_to(tmp_path / "a" / s)
            assert filecmp.cmp(fa, fb, shallow=False), fa.name


def test_sigkill_at_any_point_then_rerun_gives_identical_outputs(
    root: Path, tmp_path: Path
) -> None:
    scene = root / "room2"
    cmd = [sys.executable, "-m", "re0.cli", "segment", str(scene), *SEG_3D]
    ref = tmp_path / "ref"
    subprocess.run([*cmd, "--out", str(ref)], check=True, capture_output=True)
    t_full = json.loads((ref / "summary.json").read_text())["seconds"]
    total = sum(t_full.values()) + 1.0  # interpreter start-up
    for k, frac in enumerate((0.15, 0.45, 0.75, 0.95)):
        out = tmp_path / f"run{k}"
        proc = subprocess.Popen([*cmd, "--out", str(out)], stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)  # fmt: skip
        time.sleep(frac * total)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        # Whatever the moment: either a complete, consistent set or no summary at all.
        if (out / "summary.json").exists():
            for f in _outputs(out, "room2"):
                assert filecmp.cmp(f, ref / f.relative_to(out), shallow=False)
        else:
            assert not (out / "instances.npz").exists() or np.load(out / "instances.npz")
        subprocess.run([*cmd, "--out", str(out)], check=True, capture_output=True)
        for f in _outputs(ref, "room2"):
            assert filecmp.cmp(f, out / f.relative_to(ref), shallow=False), f.name
        assert not [p for p in out.iterdir() if p.name.startswith(".re0-")]


def test_a_scene_lost_with_its_worker_is_reported_under_its_own_name(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Ray raises for a task whose worker died more often than it retries: the scene
    keeps its name in the table (it was "?"). Ray's calls are stood in for, so that no
    worker has to be killed four times over."""
    import ray.exceptions

    names = ["a", "b", "c"]
    options: dict[str, Any] = {}

    def remote(**opts: Any) -> Any:
        options.update(opts)
        return lambda fn: SimpleNamespace(remote=lambda scene, out, config: scene.name)

    def get(ref: str) -> SceneStatus:
        if ref == "b":
            raise ray.exceptions.WorkerCrashedError()
        return SceneStatus(ref, "done", node="host:0123456789ab")

    fake = SimpleNamespace(
        remote=remote,
        wait=lambda pending, num_returns: (pending[:1], pending[1:]),
        get=get,
        shutdown=lambda: None,
        exceptions=ray.exceptions,
    )
    monkeypatch.setattr("re0.batch._ray_init", lambda cfg, workers: fake)
    scenes = [tmp_path / n for n in names]
    cfg = BatchConfig(ray_address="stand-in:1")  # a cluster's: no watchdog either
    results = run_batch(scenes, tmp_path / "out", RunConfig(), cfg)
    assert options["max_retries"] >= 2  # Ray runs a scene again after its worker died
    assert [r.scene for r in results] == names
    lost = results[1]
    assert lost.status == "failed" and lost.node == "" and "WorkerCrashedError" in lost.error
    lines = (tmp_path / "out" / "batch.jsonl").read_text().splitlines()
    assert [json.loads(line)["scene"] for line in lines] == names
    table = format_status(results)
    assert "host:0123456789ab" in table and re.search(r"^b +failed .* - +lost", table, re.M)
