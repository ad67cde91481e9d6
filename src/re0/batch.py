"""``re0 batch``: many scenes as Ray tasks, resumable, one failure never stops the rest.

Every scene folder under ROOT is one task that runs exactly what ``re0 segment`` runs
(:func:`re0.run.segment_scene` with the batch's :class:`~re0.config.RunConfig`), into
``OUTROOT/<scene>/``. A scene whose ``summary.json`` carries the same fingerprint
(its files' names and contents, the full config, the contents of the files the config's
mask provider and embedder declare they read, the re0 version) is
skipped: its status is ``cached`` and it costs no computation. Masks of model-backed
providers come from the on-disk mask cache, so a rerun after a crash recomputes only
the 3D stages of the scenes that had not finished. Outputs are committed atomically per
scene (``re0.outputs``), so a killed run leaves every scene either done or untouched.

The table of finished scenes grows in ``OUTROOT/batch.jsonl``, one line per scene as it
finishes, with the node it ran on. A scene whose worker process or node dies is run
again by Ray on a node still up (:data:`SYSTEM_RETRIES`); one lost every time is reported
failed under its own name. A local Ray instance is watched by a small process
(:func:`_watchdog`) that stops every process of that instance when ``re0 batch`` dies
without shutting Ray down (SIGKILL), which Ray's own agents would outlive by a minute.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import json
import os
import secrets
import socket
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

from re0 import __version__

# The watchdog runs this module in a fresh interpreter; module-level imports stay in the
# standard library so that it starts in milliseconds, without numpy (re0.config and
# re0.scene.types load it): they are imported where they are used.
if TYPE_CHECKING:
    from re0.config import RunConfig
    from re0.filehash import HashCache

SYSTEM_RETRIES = 3
"""Times Ray runs a scene again after its worker process or node died (OOM killer, a node
lost); an error of the scene itself is caught in :func:`process_scene` and never retried."""

TABLE = "batch.jsonl"
"""The batch table under OUTROOT: one JSON line (:class:`SceneStatus`) per finished scene."""

_TOKEN_VAR = "RE0_BATCH_RAY"
"""Environment variable that marks the processes of one run's local Ray instance
(:func:`stop_processes`)."""


@dataclass
class BatchConfig:
    """How scenes are spread over workers."""

    workers: int = 0
    """Scenes processed at once; 0 = one per CPU core."""

    ray_address: str | None = None
    """Address of an existing Ray cluster (``ray start --head`` prints it); None starts
    a local Ray instance sized for this machine."""

    object_store_mb: int = 0
    """Ray object store size in MiB for a local instance; 0 = 10 % of RAM, at most 2 GiB.
    Scenes pass only paths and small status records through it."""


@dataclass
class SceneStatus:
    """Outcome of one scene."""

    scene: str
    status: str  # "done", "cached" or "failed"
    seconds: float = 0.0
    instances: int = 0
    error: str = ""
    out: str = ""
    node: str = "local"
    """Where it ran: ``<hostname>:<first 12 hex digits of the Ray node id>`` for a Ray
    task, ``local`` in this process, ``""`` for a scene no node returned (lost)."""
    extra: dict[str, Any] = field(default_factory=dict)


def find_scenes(root: Path, fmt: str = "auto") -> list[Path]:
    """Scan folders directly under ``root``, sorted: those in a layout that
    :func:`re0.scene.readers.detect_format` recognises (or, with ``fmt``, that layout).

    A folder of another kind (``gt/``, notes) is not a scene and is left out silently.
    """
    from re0.scene.readers import detect_format
    from re0.scene.types import SceneError

    if not root.is_dir():
        raise SceneError(f"{root}: not a folder")

    def is_scan(p: Path) -> bool:
        if not p.is_dir() or p.name.startswith("."):
            return False
        try:
            kind = detect_format(p)
        except SceneError:
            return False
        return fmt in ("auto", kind)

    scenes = sorted(p for p in root.iterdir() if is_scan(p))
    if not scenes:
        what = "scan folders" if fmt == "auto" else f"{fmt} scan folders"
        raise SceneError(
            f"{root}: no {what} (each subfolder needs color/, rgb.txt + depth.txt, "
            "frame-*.pose.txt or scene.json; see docs/formats.md)"
        )
    return scenes


def config_files(config: RunConfig) -> list[Path]:
    """Files outside the scans that a run's result depends on, as the registered specs
    of its mask provider and embedder declare them."""
    from re0.masks.providers import provider_spec
    from re0.registry import EMBEDDERS, split_spec

    files: list[Path] = []
    if config.masks:
        spec, arg = provider_spec(config.masks)
        files += spec.files(arg)
    name, arg = split_spec(config.embedder)
    files += EMBEDDERS.get(name).files(arg)
    return files


def _content(memo: HashCache, path: Path) -> str:
    """The file's sha256; for one that cannot be read (no permission, a dangling link)
    its size and time, as before contents were hashed: the scan's reader, not the
    fingerprint, reports a file it needs and cannot read."""
    try:
        return memo.digest(path)
    except OSError:
        try:
            st = path.stat()
        except OSError:
            return "unreadable"
        return f"unreadable {st.st_size} {st.st_mtime_ns}"


def fingerprint(scene_dir: Path, config: RunConfig, hashes: HashCache | None = None) -> str:
    """Hash of what a scene's result depends on: the scene's files (relative names and
    the sha256 of their bytes), the config's dict, the contents of a ``--vocab`` file and
    of the files the config names (:func:`config_files`), the re0 version.

    The file hashes go through ``hashes`` (default: the on-disk memo of
    :mod:`re0.filehash`, keyed by path, size, mtime, ctime and inode), so a rerun over
    unchanged scans reads no file contents, while a file rewritten in place with its
    size and modification time restored is hashed again (its ctime moved)."""
    from re0.filehash import HashCache

    memo = hashes if hashes is not None else HashCache()
    h = hashlib.sha256()
    h.update(__version__.encode())
    h.update(json.dumps(config.to_dict(), sort_keys=True).encode())
    try:
        if config.vocab and Path(config.vocab).is_file():
            h.update(memo.digest(Path(config.vocab)).encode())
        for p in config_files(config):
            if p.is_file():
                h.update(f"{p}\0{memo.digest(p)}\n".encode())
        for dirpath, dirnames, filenames in os.walk(scene_dir):
            dirnames.sort()
            for name in sorted(filenames):
                p = Path(dirpath) / name
                h.update(f"{p.relative_to(scene_dir)}\0{_content(memo, p)}\n".encode())
    finally:
        memo.save()
    return h.hexdigest()[:32]


def _is_done(out: Path, fp: str) -> int | None:
    """The instance count of a finished scene whose fingerprint is ``fp``, else None."""
    from re0.outputs import read_summary
    from re0.scene.types import SceneError

    try:
        summary = read_summary(out)
    except SceneError:
        return None
    if summary.fingerprint != fp:
        return None
    if not all(Path(p).exists() for p in summary.outputs.values()):
        return None
    return int(summary.counts["instances"])


def process_scene(scene_dir: Path, out: Path, config: RunConfig) -> SceneStatus:
    """Segment one scene (or find it done); never raises for a bad scene."""
    from re0.run import segment_scene
    from re0.scene.types import SceneError

    name = scene_dir.name
    t0 = time.perf_counter()
    try:
        fp = fingerprint(scene_dir, config)
        done = _is_done(out, fp)
        if done is not None:
            return SceneStatus(name, "cached", 0.0, done, out=str(out))
        result = segment_scene(scene_dir, out, config, quiet=True, fingerprint=fp)
        return SceneStatus(name, "done", time.perf_counter() - t0, result.n_instances, out=str(out))
    except SceneError as err:
        return SceneStatus(name, "failed", time.perf_counter() - t0, error=str(err))
    except Exception as err:  # noqa: BLE001 - isolate any failure of one scene
        return SceneStatus(
            name, "failed", time.perf_counter() - t0, error=f"{type(err).__name__}: {err}"
        )


def _scene_task(scene_dir: Path, out: Path, config: RunConfig) -> SceneStatus:
    """:func:`process_scene` as a Ray task: its status names the node that ran it."""
    import ray

    status = process_scene(scene_dir, out, config)
    node_id = ray.get_runtime_context().get_node_id()
    status.node = f"{socket.gethostname()}:{node_id[:12]}"
    return status


def _ray_init(cfg: BatchConfig, workers: int) -> Any:
    import ray

    if cfg.ray_address:
        ray.init(address=cfg.ray_address, log_to_driver=False)
    else:
        store = cfg.object_store_mb * 2**20
        if store <= 0:
            total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
            store = int(min(2 * 2**30, max(100 * 2**20, 0.1 * total)))
        ray.init(
            # "local": a new instance even where RAY_ADDRESS or a `ray start` on this
            # machine (its /tmp/ray/ray_current_cluster) names a cluster; joining one is
            # what --ray-address is for (ray.init refuses num_cpus for an existing one).
            address="local",
            num_cpus=workers,
            object_store_memory=store,
            include_dashboard=False,
            log_to_driver=False,
            configure_logging=False,
        )
    return ray


class _Watchdog:
    """Stops this run's local Ray instance when this process dies without shutting it
    down (SIGKILL, a crash), which Ray's dashboard and runtime-env agents would outlive by
    about a minute: the GCS and raylet die with this process (Ray sets them to), the
    agents are the raylet's children and only notice later.

    A child process (:func:`_watchdog`) reads a pipe from this one until EOF, which the
    kernel delivers however this process ends; :meth:`close`, after ``ray.shutdown()``,
    writes ``done`` first, so only a death without it stops anything. Off POSIX, or
    without psutil (Ray ships it), there is no watchdog and Ray's own clean-up applies."""

    def __init__(self) -> None:
        self.token = f"{os.getpid()}-{secrets.token_hex(8)}"
        self._previous = os.environ.get(_TOKEN_VAR)
        self.proc: subprocess.Popen[bytes] | None = None
        if os.name != "posix":
            return
        import ray  # noqa: F401 - first: it puts the psutil it ships on sys.path

        if importlib.util.find_spec("psutil") is None:
            return
        env = {k: v for k, v in os.environ.items() if k != _TOKEN_VAR}
        # The modules this process sees (re0 from wherever it was imported, the psutil
        # that Ray puts on sys.path), whatever the environment says.
        env["PYTHONPATH"] = os.pathsep.join(os.path.abspath(p) for p in sys.path if p)
        code = "import sys; from re0.batch import _watchdog; _watchdog(*sys.argv[1:])"
        self.proc = subprocess.Popen(
            [sys.executable, "-c", code, str(os.getpid()), self.token],
            stdin=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            # Its own session: a Ctrl-C at the terminal or a kill of this process group
            # must leave it alive to clean up after this process.
            start_new_session=True,
            env=env,
        )
        os.environ[_TOKEN_VAR] = self.token

    def close(self) -> None:
        """After ``ray.shutdown()``: the watchdog exits without stopping anything."""
        if self._previous is None:
            os.environ.pop(_TOKEN_VAR, None)
        else:
            os.environ[_TOKEN_VAR] = self._previous
        if self.proc is None or self.proc.stdin is None:
            return
        try:
            self.proc.stdin.write(b"done")
            self.proc.stdin.close()
        except OSError:
            pass  # it is gone (killed with its session): nothing to tell
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def _watchdog(parent: str, token: str, poll: float = 1.0) -> None:
    """The watchdog process of :class:`_Watchdog` for the run ``parent`` (a pid).

    Until EOF on stdin it notes the run's descendants every ``poll`` seconds: when the
    run dies, the raylet dies with it and its agents and workers are re-parented, so
    only a list made earlier still says they were the run's. Unless the run wrote
    ``done``, it then stops those (:func:`stop_processes`)."""
    import select

    import psutil

    try:
        run: Any = psutil.Process(int(parent))
    except psutil.Error:
        run = None  # already gone: the environment token alone finds its processes
    # Ray's processes start after this one; an older child of the run (the run may be
    # a test process, with servers of its own) is none of the watchdog's business.
    since = psutil.Process().create_time()
    seen: set[Any] = set()
    said = b""
    fd = sys.stdin.fileno()
    while True:
        if select.select([fd], [], [], poll)[0]:
            chunk = os.read(fd, 64)
            if not chunk:
                break
            said += chunk
            continue
        if run is None:
            continue
        try:
            # psutil.Process compares by pid and start time: a reused pid is another.
            seen = {p for p in seen if p.is_running()}
            for p in run.children(recursive=True):
                with contextlib.suppress(psutil.Error):  # gone since it was listed
                    if p.create_time() >= since:
                        seen.add(p)
        except psutil.Error:
            run = None  # the run is gone: the EOF is on its way
    if said != b"done":
        stop_processes(seen, token)


def _has_token(pid: int, needle: bytes) -> bool:
    # The raw environment block: Ray's process titles (setproctitle) zero its start,
    # where psutil's environ() stops reading; the token, set last, is further on.
    try:
        with open(f"/proc/{pid}/environ", "rb") as fh:
            return needle in b"\0" + fh.read()
    except OSError:
        return False


def stop_processes(known: set[Any], token: str | None = None, grace: float = 1.0) -> int:
    """Stop the processes of a local Ray instance: those in ``known`` (psutil
    processes) and their descendants, and every process whose environment has
    :data:`_TOKEN_VAR` = ``token``. That variable is set in the driver before
    ``ray.init`` and every process Ray starts inherits it (GCS, raylet, agents,
    workers); nothing else on the machine carries it, another Ray instance included.

    SIGTERM first, SIGKILL for those still running ``grace`` seconds later (as Ray's own
    reaper does). Returns how many were stopped."""
    import psutil

    me = os.getpid()
    # NUL before and after: the whole variable, not one whose name or value ends alike.
    needle = f"\0{_TOKEN_VAR}={token}\0".encode() if token else None

    def still_there() -> list[Any]:
        found = {p for p in known if p.is_running()}
        for p in list(found):
            with contextlib.suppress(psutil.Error):
                found.update(p.children(recursive=True))
        if needle is not None:
            found.update(p for p in psutil.process_iter() if _has_token(p.pid, needle))
        alive = []
        for p in found:
            with contextlib.suppress(psutil.Error):  # gone since, or not ours
                if p.pid != me and p.status() != psutil.STATUS_ZOMBIE:
                    alive.append(p)
        return alive

    stopped = 0
    # Again while any remain: a raylet that is stopping may still start a worker.
    for _ in range(3):
        procs = still_there()
        if not procs:
            break
        for p in procs:
            # psutil checks that the pid was not reused since the process was listed.
            with contextlib.suppress(psutil.Error):
                p.terminate()
        _, alive = psutil.wait_procs(procs, timeout=grace)
        for p in alive:
            with contextlib.suppress(psutil.Error):
                p.kill()
        psutil.wait_procs(alive, timeout=grace)
        stopped += len(procs)
    return stopped


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return f"{type(err).__name__}: {text.splitlines()[0] if text else ''}".rstrip(": ")


def _run_ray(
    scenes: list[Path],
    out_root: Path,
    config: RunConfig,
    cfg: BatchConfig,
    workers: int,
    record: Any,
) -> None:
    """The scenes as Ray tasks; ``record(status)`` as each finishes."""
    # A cluster given by --ray-address is not this run's to stop.
    watchdog = None if cfg.ray_address else _Watchdog()
    try:
        ray = _ray_init(cfg, workers)
        try:
            # max_retries: Ray runs the task again after its worker or node died, on a
            # node still up; retry_exceptions stays off, so an exception (none escapes
            # process_scene) is not retried. A retry finds the first attempt's staging
            # folders and removes them (re0.outputs), or its committed outputs (cached).
            task = ray.remote(num_cpus=1, max_retries=SYSTEM_RETRIES)(_scene_task)
            scene_of = {task.remote(s, out_root / s.name, config): s.name for s in scenes}
            pending = list(scene_of)
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                for ref in ready:
                    try:
                        status = ray.get(ref)
                    except ray.exceptions.RayTaskError as err:
                        status = SceneStatus(scene_of[ref], "failed", error=_first_line(err))
                    except Exception as err:  # noqa: BLE001 - its worker died every time
                        status = SceneStatus(
                            scene_of[ref],
                            "failed",
                            error=f"lost: its worker or node died {SYSTEM_RETRIES + 1} times "
                            f"({_first_line(err)})",
                            node="",
                        )
                    record(status)
        finally:
            ray.shutdown()
    finally:
        if watchdog is not None:
            watchdog.close()


def run_batch(
    scenes: list[Path],
    out_root: Path,
    config: RunConfig,
    cfg: BatchConfig,
    progress: Any = None,
) -> list[SceneStatus]:
    """Process scenes as Ray tasks (or in this process when one worker suffices).

    ``progress(done, running, failed, total)`` is called whenever a scene finishes, after
    its line is written to ``out_root/batch.jsonl`` (:data:`TABLE`, rewritten by every
    run). Returns the statuses in the order of ``scenes``.
    """
    workers = cfg.workers or os.cpu_count() or 1
    workers = min(workers, len(scenes)) if not cfg.ray_address else workers
    results: list[SceneStatus] = []
    total = len(scenes)
    out_root.mkdir(parents=True, exist_ok=True)

    def report() -> None:
        if progress is not None:
            failed = sum(r.status == "failed" for r in results)
            running = min(workers, total - len(results))
            progress(len(results) - failed, running, failed, total)

    with open(out_root / TABLE, "w", encoding="utf-8") as table:

        def record(status: SceneStatus) -> None:
            results.append(status)
            _append_line(table, status)
            report()

        if workers <= 1 and not cfg.ray_address:
            for s in scenes:
                record(process_scene(s, out_root / s.name, config))
        else:
            _run_ray(scenes, out_root, config, cfg, workers, record)
    order = {s.name: i for i, s in enumerate(scenes)}
    return sorted(results, key=lambda r: order.get(r.scene, len(order)))


def _append_line(table: TextIO, status: SceneStatus) -> None:
    # Flushed and synced as each scene finishes, so that the table can be watched, from
    # another node of a shared file system too, and lists every finished scene after a
    # crash of this process.
    table.write(json.dumps(asdict(status), default=str) + "\n")
    table.flush()
    os.fsync(table.fileno())


def format_status(results: list[SceneStatus]) -> str:
    """A table of scenes with their status, instances, seconds, node and errors."""
    width = max([len("node"), *(len(r.node or "-") for r in results)])
    head = f"{'scene':<24}{'status':<8}{'instances':>10}{'seconds':>9}  {'node':<{width}}  error"
    lines = [head, "-" * max(60, len(head))]
    for r in results:
        lines.append(
            f"{r.scene:<24}{r.status:<8}{r.instances:>10d}{r.seconds:>9.1f}  "
            f"{r.node or '-':<{width}}  {r.error}".rstrip()
        )
    n = {s: sum(r.status == s for r in results) for s in ("done", "cached", "failed")}
    nodes = sorted({r.node for r in results if r.node})
    lines.append(
        f"{len(results)} scenes: {n['done']} computed, {n['cached']} cached (unchanged "
        f"inputs and options: nothing recomputed), {n['failed']} failed"
        + (f"; on {len(nodes)} nodes" if len(nodes) > 1 else "")
    )
    return "\n".join(lines)
