"""re0 batch (Ray, resumable, isolated failures, the batch table), SIGKILL-and-rerun,
determinism, no Ray process left by a killed run. On a cluster: test_batch_cluster.py."""

from __future__ import annotations

import filecmp
import importlib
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

from re0.batch import BatchConfig, SceneStatus, format_status, run_batch, stop_processes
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


def _psutil() -> Any:
    """psutil, as Ray ships it: importing Ray puts it on sys.path."""
    import ray  # noqa: F401

    return importlib.import_module("psutil")


def _proc_title(p: Any) -> str:
    try:
        return " ".join(p.cmdline())
    except Exception:  # noqa: BLE001 - gone or a zombie: no title
        return ""


def test_sigkill_of_batch_leaves_no_ray_process_of_its_run(root: Path, tmp_path: Path) -> None:
    """Ray's agents outlived a SIGKILLed re0 batch by about a minute; its watchdog now
    stops every process of the run's Ray instance within seconds."""
    psutil = _psutil()
    many = tmp_path / "many"
    many.mkdir()
    for k in range(6):  # enough work that the run is still going when it is killed
        os.symlink(root / f"room{k % 3 + 1}", many / f"scene{k}")
    cmd = [sys.executable, "-m", "re0.cli", "batch", str(many), "--out", str(tmp_path / "out"),
           "--workers", "2", *SEG_3D]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        # Ray names the session folder after the driver's pid: session_<date>_<time>_<pid>.
        session = re.compile(rf"session_[0-9_-]+_{proc.pid}(?![0-9])")
        run = psutil.Process(proc.pid)
        deadline = time.monotonic() + 90
        tree: list[Any] = []
        # Up: a scene of this run running in a Ray worker (a descendant of the run).
        while not any(_proc_title(p).startswith("ray::_scene_task") for p in tree):
            assert proc.poll() is None, "re0 batch ended before Ray was up"
            assert time.monotonic() < deadline, "no scene started within 90 s"
            time.sleep(0.1)
            tree = run.children(recursive=True)
        names = {session.search(_proc_title(p)) for p in tree} - {None}
        assert names, "no process names the run's Ray session"
        name = next(iter(names)).group()  # type: ignore[union-attr]
        proc.kill()
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()

    def running(p: Any) -> bool:
        try:
            return bool(p.is_running() and p.status() != psutil.STATUS_ZOMBIE)
        except psutil.Error:  # gone while asked
            return False

    def left() -> list[str]:
        # What the run had started (the agents and workers included, whose titles do not
        # name the session), and anything naming its session.
        alive = [p for p in tree if running(p)]
        alive += [p for p in psutil.process_iter() if name in _proc_title(p) and running(p)]
        return sorted({f"{p.pid} {_proc_title(p)[:80]}" for p in alive})

    deadline = time.monotonic() + 10
    while left() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not left()


def test_stop_processes_touches_only_its_own_run() -> None:
    """The watchdog's sweep goes by the run's token: a process of another run (another
    token, or one that merely starts alike) is left alone."""
    psutil = _psutil()

    def sleeper(token: str) -> subprocess.Popen[bytes]:
        return subprocess.Popen(["sleep", "60"], env={**os.environ, "RE0_BATCH_RAY": token})

    mine, other, alike = sleeper("1-aa"), sleeper("2-bb"), sleeper("1-aa0")
    try:
        deadline = time.monotonic() + 10  # until the sleeps have exec'd (their environ)
        while not all(psutil.Process(p.pid).name() == "sleep" for p in (mine, other, alike)):
            assert time.monotonic() < deadline
            time.sleep(0.05)
        assert stop_processes(set(), "1-aa") == 1
        mine.wait(timeout=10)  # reaped already by the sweep's wait: no status to read
        assert other.poll() is None and alike.poll() is None
    finally:
        for p in (mine, other, alike):
            p.kill()
            p.wait()
