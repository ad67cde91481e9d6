"""Every command, given bad arguments or files, says one ``re0: error:`` line and exits 2:
never a traceback, never a usage dump."""

from __future__ import annotations

import traceback
from pathlib import Path

import pytest

from re0.cli import main
from re0.scene.synth import SynthConfig, write_scene


@pytest.fixture(scope="module")
def scan(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg = SynthConfig(seed=0, frames=12, color_size=(60, 80), depth_size=(60, 80))
    return write_scene(tmp_path_factory.mktemp("tb") / "room", cfg)


def _cases(scan: Path, tmp: Path) -> list[list[str]]:
    afile = tmp / "afile"
    afile.write_text("")
    none = str(tmp / "none")
    seg = ["segment", str(scan), "--out", str(tmp / "o"), "--masks", "oracle", "--quiet"]
    return [
        ["segment", none, "--out", str(tmp / "o")],
        [*seg, "--frame-step", "0"],
        [*seg, "--key-motion", "a,b"],
        [*seg, "--intrinsics", "1,2"],
        [*seg, "--vocab", none],
        [*seg, "--ply", none + ".ply"],
        [*seg, "--size", "0x10"],
        [*seg, "--k-mask", "abc"],
        [*seg, "--set", "merge.nokey=1"],
        [*seg, "--config", none + ".yaml"],
        [*seg, "--embedder", "nope"],
        ["segment", str(scan), "--out", str(afile), "--masks", "oracle"],
        ["masks", none, "--out", str(tmp / "m")],
        ["masks", str(scan), "--out", str(tmp / "m"), "--masks", "nope"],
        ["batch", none, "--out", str(tmp / "b")],
        ["eval", "--pred", none, "--gt", none],
        ["eval", "--pred", str(scan), "--gt", str(afile)],
        ["view", none],
        ["query", none, "chair"],
        ["export", none, "--glb", str(tmp / "a.glb")],
        ["config", "--config", none + ".json"],
        ["synth", str(scan)],
        ["synth", str(tmp / "s"), "--frames", "0"],
        ["demo", "--out", str(afile)],
        ["live", none, "--out", str(tmp / "l")],
        ["live", str(scan), "--out", str(scan / "out")],
        ["live", str(scan), "--out", str(afile)],
        ["live", str(scan), "--out", str(tmp / "l"), "--every", "-1"],
        ["live", str(scan), "--out", str(tmp / "l"), "--idle", "-1"],
        ["live", str(scan), "--out", str(tmp / "l"), "--set", "live.revisit=[1]"],
        ["live", str(afile), "--out", str(tmp / "l")],
        ["synth", str(tmp / "bag"), "--format", "rosbag", "--frames", "0"],
        ["segmnt"],
        [],
    ]


def test_bad_arguments_give_one_line(
    scan: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for argv in _cases(scan, tmp_path):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse's own errors
            code = int(exc.code or 0)
        except Exception:  # noqa: BLE001 - the assertion says which command
            pytest.fail(f"re0 {' '.join(argv)}: traceback\n{traceback.format_exc()}")
        err = capsys.readouterr().err.strip().splitlines()
        errors = [line for line in err if not line.startswith("re0: warning:")]
        assert code == 2, (argv, err)
        assert len(errors) == 1 and errors[0].startswith("re0: error:"), (argv, err)
    assert not (tmp_path / "o").exists() and not (tmp_path / "m").exists()
    assert not (tmp_path / "l").exists()
