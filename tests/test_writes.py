"""Never writing where it must not: ``re0 synth`` into a non-empty folder, ``--out`` in
the scan, another scene's outputs, an input error (no empty OUT left behind), SIGTERM
in the middle of writing (the staging folder removed, as with Ctrl-C)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from scenes import sigint_delivered

from re0.cli import main
from re0.scene.synth import SynthConfig, write_scene

BASE = ["--masks", "oracle", "--embedder", "none", "--quiet", "--views", "0", "--min-frames", "0"]
SMALL = SynthConfig(seed=3, frames=12, color_size=(60, 80), depth_size=(60, 80))


def _tree(root: Path) -> dict[str, int]:
    """Every file under ``root`` with its size."""
    return {p.relative_to(root).as_posix(): p.stat().st_size for p in root.rglob("*")}


@pytest.fixture(scope="module")
def rooms(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("writes")
    return write_scene(base / "roomA", SMALL), write_scene(base / "roomB", SMALL)


def _error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if line.startswith("re0: error: ")]
    assert len(errors) == 1 and "Traceback" not in err, err
    return errors[0]


# --------------------------------------------------------------------------- re0 synth


def test_synth_refuses_a_non_empty_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scan = tmp_path / "scan"
    scan.mkdir()
    (scan / "mine.txt").write_text("keep me")
    assert main(["synth", str(scan), "--frames", "2"]) == 2
    err = _error(capsys)
    assert "folder not empty" in err and "--force replaces the folder whole" in err
    assert _tree(scan) == {"mine.txt": 7}
    # --force replaces it whole: the old file is gone, a complete scan is there.
    assert main(["synth", str(scan), "--frames", "2", "--force"]) == 0
    assert not (scan / "mine.txt").exists() and (scan / "scan_vh_clean_2.ply").is_file()
    assert sorted(p.name for p in scan.glob("*.ply")) == ["scan_vh_clean_2.ply"]
    # ...a second --force with another layout leaves no file of the first.
    assert main(["synth", str(scan), "--frames", "2", "--force", "--format", "tum"]) == 0
    assert (scan / "rgb.txt").is_file() and not (scan / "scan_vh_clean_2.ply").exists()
    assert not (scan / "color").exists() and not (scan / "pose").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging left


def test_synth_into_an_empty_or_new_folder(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    assert main(["synth", str(tmp_path / "empty"), "--frames", "2"]) == 0
    assert main(["synth", str(tmp_path / "new" / "deep"), "--frames", "2"]) == 0
    assert (tmp_path / "new" / "deep" / "deep_vh_clean_2.ply").is_file()


def test_synth_refuses_bad_arguments(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "file").write_text("x")
    assert main(["synth", str(tmp_path / "file")]) == 2
    assert "is not a folder" in _error(capsys)
    assert main(["synth", str(tmp_path / "s"), "--frames", "0"]) == 2
    assert "--frames 0" in _error(capsys)
    assert main(["synth", str(tmp_path / "s"), "--holes", "1.5"]) == 2
    assert "--holes" in _error(capsys)
    assert not (tmp_path / "s").exists()


def test_synth_force_never_replaces_the_working_directory(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "precious.txt").write_text("x")
    monkeypatch.chdir(tmp_path)
    assert main(["synth", ".", "--force", "--frames", "2"]) == 2
    assert "--force will not replace" in _error(capsys)
    assert (tmp_path / "precious.txt").exists()


# --------------------------------------------------------------------------- re0 segment


def test_out_in_the_scan_is_refused(
    rooms: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    room = rooms[0]
    before = _tree(room)
    assert main(["segment", str(room), "--out", str(room), *BASE]) == 2
    assert "is the scan folder" in _error(capsys)
    assert main(["segment", str(room), "--out", str(room / "out"), *BASE]) == 2
    assert "inside the scan folder" in _error(capsys)
    assert _tree(room) == before  # nothing written, not even an empty folder


def test_another_scenes_outputs_are_refused(
    rooms: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    assert main(["segment", str(rooms[0]), "--out", str(out), *BASE]) == 0
    before = {p: (out / p).read_bytes() for p in _tree(out) if (out / p).is_file()}
    assert main(["segment", str(rooms[1]), "--out", str(out), *BASE]) == 2
    err = _error(capsys)
    assert "another scene ('roomA'" in err and "use another --out folder" in err
    assert {p: (out / p).read_bytes() for p in _tree(out) if (out / p).is_file()} == before
    # The same scene again: its own outputs are replaced.
    assert main(["segment", str(rooms[0]), "--out", str(out), *BASE]) == 0


@pytest.mark.parametrize(
    "bad",
    [
        ["--masks", "nosuchprovider"],
        ["--vocab", "MISSING_VOCAB.txt"],
        ["--depth-tol=-1"],
        ["--ply", "missing.ply"],
    ],
    ids=["provider", "vocab", "range", "ply"],
)
def test_an_input_error_creates_no_out(
    bad: list[str], rooms: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "new" / "out"
    args = ["segment", str(rooms[0]), "--out", str(out), *BASE, *bad]
    assert main(args) == 2
    _error(capsys)
    assert list(tmp_path.iterdir()) == []  # neither OUT nor its parent


def test_a_missing_scan_creates_no_out(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["segment", str(tmp_path / "nothing"), "--out", str(tmp_path / "o"), *BASE]) == 2
    _error(capsys)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="needs a non-root POSIX user")
def test_an_unwritable_out_is_refused_early(
    rooms: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        assert main(["segment", str(rooms[0]), "--out", str(locked / "out"), *BASE]) == 2
        assert "no permission" in _error(capsys)
        assert list(locked.iterdir()) == []
    finally:
        locked.chmod(0o700)


# --------------------------------------------------------------------------- signals

SCRIPT = """
import sys, time
from pathlib import Path
import re0.outputs
from re0.cli import main

ready = Path(sys.argv[1])
real = re0.outputs.write_ply

def slow_write_ply(path, *a, **k):
    real(path, *a, **k)
    ready.write_text(str(path))  # inside the staging folder now: the test signals
    time.sleep(60)

re0.outputs.write_ply = slow_write_ply
sys.exit(main(sys.argv[2:]))
"""


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_while_writing_removes_the_staging_folder(
    sig: int, code: int, rooms: tuple[Path, Path], tmp_path: Path
) -> None:
    out, ready = tmp_path / "out", tmp_path / "ready"
    script = tmp_path / "run.py"
    script.write_text(textwrap.dedent(SCRIPT))
    cmd = [sys.executable, str(script), str(ready), "segment", str(rooms[0]), "--out", str(out)]
    with sigint_delivered():
        proc = subprocess.Popen([*cmd, *BASE], stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120  # a generous bound: a loaded machine
        while not ready.exists():
            assert proc.poll() is None, proc.communicate()[1]
            assert time.monotonic() < deadline, "the run never reached the writing"
            time.sleep(0.05)
        assert list(out.glob(".re0-stage-*"))  # the staging folder is there...
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == code, err
    assert "Traceback" not in err and err.strip().splitlines()[-1].startswith("re0: ")
    assert list(out.iterdir()) == []  # ...and gone; no outputs half-written
