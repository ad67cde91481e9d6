"""re0 batch on a Ray cluster of two nodes on this machine (head and worker, one CPU
each): the worker node is killed while it runs a scene, and no scene is lost; every
scene's outputs are byte-identical to a single-process run's."""

from __future__ import annotations

import filecmp
import importlib
import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, cast

import pytest

from re0.batch import stop_processes
from re0.cli import main
from re0.scene.synth import SynthConfig, write_scene

SMALL = {"frames": 60, "color_size": (120, 160), "depth_size": (60, 80)}
# Oracle masks and no semantics: a scene is a few seconds of the 3D stages on a worker.
SEG_3D = ["--masks", "oracle", "--frame-step", "3", "--size", "60x80", "--quiet",
          "--embedder", "none"]  # fmt: skip
SCENES = [f"scene{k}" for k in range(6)]


def _psutil() -> Any:
    """psutil, as Ray ships it: importing Ray puts it on sys.path."""
    import ray  # noqa: F401

    return importlib.import_module("psutil")


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Six scenes, three scans written once and each under two names: scenes enough that
    the worker node is still busy when one of its scenes has finished."""
    r = tmp_path_factory.mktemp("cluster")
    for seed in (1, 2, 3):
        scan = r / "scans" / f"scan{seed}"
        write_scene(scan, SynthConfig(seed=seed, **SMALL))
    (r / "batch").mkdir()
    for k, name in enumerate(SCENES):
        os.symlink(r / "scans" / f"scan{k % 3 + 1}", r / "batch" / name)
    return r / "batch"


class TwoNodes:
    """A head and a worker node, one CPU each; :meth:`kill_worker` loses the worker."""

    def __init__(self) -> None:
        from ray.cluster_utils import Cluster

        self.psutil = _psutil()
        cluster = Cluster(
            initialize_head=True,
            head_node_args={"num_cpus": 1, "include_dashboard": False},
            enable_token_auth=False,  # a token would be written to ~/.ray
        )
        self.cluster: Any = cast(Any, cluster)  # untyped: head_node reads as None
        self.started: set[Any] = set()
        try:
            self.worker: Any = self.cluster.add_node(num_cpus=1)
            self.cluster.wait_for_nodes()
        except BaseException:
            self.shutdown()  # the head is up: the fixture's finaliser will not run
            raise
        self._note_started()
        self.address = self.cluster.address
        self.head_id = self.cluster.head_node.node_id
        self.worker_id = self.worker.node_id

    def _note_started(self) -> None:
        # What the cluster started, the raylets' agents included: those outlive a killed
        # raylet (re-parented, no longer this process's descendants) by about a minute.
        self.started |= set(self.psutil.Process().children(recursive=True))

    def worker_raylet(self) -> Any:
        from ray._private import ray_constants

        info = self.worker.all_processes[ray_constants.PROCESS_TYPE_RAYLET][0]
        return self.psutil.Process(info.process.pid)

    def worker_running_a_scene(self) -> bool:
        try:
            children = self.worker_raylet().children(recursive=True)
        except self.psutil.Error:
            return False
        return any(_title(p).startswith("ray::_scene_task") for p in children)

    def kill_worker(self) -> None:
        self._note_started()
        self.cluster.remove_node(self.worker, allow_graceful=False)  # SIGKILL, no goodbye

    def shutdown(self) -> None:
        self._note_started()
        try:
            self.cluster.shutdown()
        finally:
            stop_processes(self.started)  # what is left of the killed node, if anything


def _title(p: Any) -> str:
    try:
        return " ".join(p.cmdline())
    except Exception:  # noqa: BLE001 - gone or a zombie
        return ""


@pytest.fixture
def two_nodes(monkeypatch: pytest.MonkeyPatch) -> Iterator[TwoNodes]:
    import ray._private.utils

    # Cluster writes its address to /tmp/ray/ray_current_cluster, which any ray.init()
    # without an address on this machine would join (another user's, another test's).
    monkeypatch.setattr(ray._private.utils, "write_ray_address", lambda *a, **k: None)
    nodes = TwoNodes()
    try:
        yield nodes
    finally:
        nodes.shutdown()


def _table(out: Path) -> list[dict[str, Any]]:
    try:
        text = (out / "batch.jsonl").read_text()
    except FileNotFoundError:
        return []
    # A line being written has no newline yet: only complete lines count.
    return [json.loads(line) for line in text.splitlines(keepends=True) if line.endswith("\n")]


def _outputs(out: Path, scene: str) -> list[Path]:
    return [out / "instances.npz", out / f"{scene}.txt", out / f"{scene}_instances.ply",
            *sorted((out / "pred_mask").iterdir())]  # fmt: skip


def test_losing_a_worker_node_loses_no_scene(
    two_nodes: TwoNodes, root: Path, tmp_path: Path
) -> None:
    ref = tmp_path / "ref"
    assert main(["batch", str(root), "--out", str(ref), "--workers", "1", *SEG_3D]) == 0

    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "re0.cli", "batch", str(root), "--out", str(out),
           "--ray-address", two_nodes.address, *SEG_3D]  # fmt: skip
    log = tmp_path / "batch.log"
    with open(log, "wb") as fh:
        proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT)
    worker = two_nodes.worker_id[:12]
    try:
        # A scene finished on the worker and the worker runs the next: kill it then.
        deadline = time.monotonic() + 120
        while not (
            any(worker in r["node"] for r in _table(out)) and two_nodes.worker_running_a_scene()
        ):
            assert proc.poll() is None, f"re0 batch ended first:\n{log.read_text()[-3000:]}"
            assert time.monotonic() < deadline, f"no scene on the worker:\n{_table(out)}"
            time.sleep(0.1)
        two_nodes.kill_worker()
        rc = proc.wait(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == 0, log.read_text()[-3000:]

    table = _table(out)
    assert sorted(r["scene"] for r in table) == SCENES
    # "cached": the killed attempt had committed its outputs, and the retry found them.
    assert all(r["status"] in ("done", "cached") for r in table), table
    nodes = {r["node"] for r in table}
    assert any(two_nodes.head_id[:12] in n for n in nodes), nodes
    assert any(worker in n for n in nodes), nodes
    for scene in SCENES:
        for f in _outputs(ref / scene, scene):
            g = out / scene / f.relative_to(ref / scene)
            assert filecmp.cmp(f, g, shallow=False), f"{scene}: {f.name}"
        assert not [p for p in (out / scene).iterdir() if p.name.startswith(".re0-")]
