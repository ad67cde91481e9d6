"""The Python API, the run config from the command line, and plug-ins from outside the
package (a script's decorators and an installed distribution's entry points)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import re0
from re0.cli import main
from re0.evaluation.scannet import EvalConfig, evaluate_dirs
from re0.scene.synth import SynthConfig, write_scene
from re0.scene.types import SceneError

BASE = ["--masks", "oracle", "--embedder", "none", "--quiet", "--views", "0"]


@pytest.fixture(scope="module")
def room(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg = SynthConfig(seed=3, frames=40, color_size=(120, 160), depth_size=(60, 80))
    return write_scene(tmp_path_factory.mktemp("api") / "room3", cfg)


@pytest.fixture(scope="module")
def cli_out(room: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("api-cli") / "out"
    assert main(["segment", str(room), "--out", str(out), *BASE]) == 0
    return out


def _files(out: Path) -> dict[str, bytes]:
    """instances.npz and the submission (its list and every mask file)."""
    names = ["instances.npz", *(p.relative_to(out).as_posix() for p in out.rglob("*.txt"))]
    return {n: (out / n).read_bytes() for n in sorted(names)}


def test_api_segments_as_the_cli_does(room: Path, cli_out: Path, tmp_path: Path) -> None:
    config = re0.RunConfig(masks="oracle", embedder="none")
    config.views.frames = 0
    result = re0.segment_scene(room, tmp_path / "api", config, quiet=True)
    cli = re0.read_result(cli_out)
    assert result.n_instances == cli.n_instances > 3
    assert np.array_equal(result.point_instance, cli.point_instance)
    assert np.array_equal(result.scores, cli.scores)
    # read_result gives back an equal Result; evaluate matches re0 eval on the folder.
    again = re0.read_result(tmp_path / "api")
    assert again == result and again.summary.masks == "oracle"
    scores = re0.evaluate(result, room / "gt", agnostic=True)
    ref = evaluate_dirs(cli_out, room / "gt", EvalConfig(label_mode="agnostic"))
    assert scores["AP"] == pytest.approx(ref["AP"]) and 0.3 < scores["AP50"] <= 1.0
    # A Scene object works as well as a path.
    scene = re0.open_scene(room, config)
    from_scene = re0.segment_scene(scene, tmp_path / "scene", config, quiet=True)
    assert np.array_equal(from_scene.point_instance, result.point_instance)


def test_replay_from_summary_is_byte_identical(cli_out: Path, tmp_path: Path) -> None:
    replay = tmp_path / "replay"
    assert main(["segment", "--config", str(cli_out / "summary.json"), "--out", str(replay),
                 "--quiet"]) == 0  # fmt: skip
    assert _files(replay) == _files(cli_out)
    # A setting changed on top of the replayed one changes the result.
    other = tmp_path / "other"
    assert main(["segment", "--config", str(cli_out / "summary.json"), "--out", str(other),
                 "--quiet", "--set", "merge.enabled=false"]) == 0  # fmt: skip
    assert _files(other)["instances.npz"] != _files(cli_out)["instances.npz"]


def _leaves(tree: object) -> int:
    return sum(_leaves(v) for v in tree.values()) if isinstance(tree, dict) else 1


def test_config_command(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["config"]) == 0
    tree = json.loads(capsys.readouterr().out)
    assert _leaves(tree) >= 100 and tree["sam"]["grid"] == list(re0.RunConfig().sam.grid)
    assert main(["config", "--method", "paper", "--set", "sam.grid=[8, 6]", "--k-mask", "0.7"]) == 0
    tree = json.loads(capsys.readouterr().out)
    assert tree["sam"]["grid"] == [8, 6] and tree["merge"]["k_mask"] == 0.7
    assert tree["superpoints"]["enabled"] is False  # the paper preset
    # A YAML file: a partial tree on top of the preset, flags and --set after it.
    (tmp_path / "c.yaml").write_text("merge:\n  k_mask: 0.8\nsam:\n  threads: 1\n")
    assert main(["config", "--config", str(tmp_path / "c.yaml"), "--k-mask", "0.65"]) == 0
    tree = json.loads(capsys.readouterr().out)
    assert tree["merge"]["k_mask"] == 0.65 and tree["sam"]["threads"] == 1
    for bad, says in (
        (["--set", "merge.k_msk=1"], "nearest: merge.k_mask"),
        (["--set", "merge.k_mask=abc"], "merge.k_mask: expected a number"),
        (["--set", "nokey"], "expected KEY.PATH=VALUE"),
    ):
        assert main(["config", *bad]) == 2
        err = capsys.readouterr().err.strip()
        assert says in err and "\n" not in err


PLUGIN = '''
"""A mask provider and a scan layout from outside re0."""
from pathlib import Path

import numpy as np

import re0
from re0.scene.files import read_matrix
from re0.scene.listing import FrameEntry, FrameListing, depth_camera


@re0.mask_provider("stripes", cache=True)
def stripes(frame):
    """Four vertical bands where there is depth."""
    h, w = frame.shape
    labels = np.broadcast_to(1 + np.arange(w) * 4 // w, (h, w)).astype(np.int32)
    return np.where(frame.depth > 0, labels, 0)


@re0.scan_layout("flat", help="frame_N.jpg / .png / .pose.txt and camera.txt in one folder")
class Flat:
    def detect(self, root):
        return (Path(root) / "camera.txt").is_file()

    def list_frames(self, root, read, source):
        root = Path(root)
        ids = sorted(int(p.stem.split("_")[1]) for p in root.glob("frame_*.jpg"))
        entries = [
            FrameEntry(i, root / f"frame_{i}.jpg", root / f"frame_{i}.png",
                       read_matrix(root / f"frame_{i}.pose.txt"))
            for i in ids
        ]
        fx, fy, cx, cy = np.loadtxt(root / "camera.txt")
        return FrameListing(root, root.name, entries, depth_camera(fx, fy, cx, cy), 1000.0,
                            cloud=root / "cloud.ply")
'''


def _flat_copy(room: Path, root: Path) -> Path:
    """The room in the plug-in's layout: same images, poses, cloud and gt masks."""
    root.mkdir(parents=True)
    for f in (room / "color").glob("*.jpg"):
        shutil.copy(f, root / f"frame_{f.stem}.jpg")
        shutil.copy(room / "depth" / f"{f.stem}.png", root / f"frame_{f.stem}.png")
        shutil.copy(room / "pose" / f"{f.stem}.txt", root / f"frame_{f.stem}.pose.txt")
    k = np.loadtxt(room / "intrinsic" / "intrinsic_depth.txt")
    np.savetxt(root / "camera.txt", [k[0, 0], k[1, 1], k[0, 2], k[1, 2]])
    shutil.copy(room / f"{room.name}_vh_clean_2.ply", root / "cloud.ply")
    shutil.copytree(room / "gt_masks", root / "gt_masks")
    return root


def _run(code_or_args: list[str], site: Path, cwd: Path) -> str:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), *sys.path])}
    done = subprocess.run([sys.executable, *code_or_args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_plugins_from_outside_the_package(room: Path, cli_out: Path, tmp_path: Path) -> None:
    # An installed distribution: a module and its entry points, found by the CLI.
    site = tmp_path / "site"
    site.mkdir()
    (site / "re0_stripes.py").write_text(PLUGIN)
    info = site / "re0_stripes-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: re0-stripes\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[re0.mask_providers]\nstripes = re0_stripes\n[re0.scan_layouts]\nflat = re0_stripes\n"
    )
    flat = _flat_copy(room, tmp_path / "flatscan")
    listed = _run(["-m", "re0.cli", "config", "--list"], site, tmp_path)
    assert "stripes" in listed and "flat " in listed
    # The plug-in layout reads the same scan: the same instances as the ScanNet copy.
    out = tmp_path / "flat_oracle"
    _run(["-m", "re0.cli", "segment", str(flat), "--out", str(out), *BASE], site, tmp_path)
    res = re0.read_result(out)
    assert res.summary.format == "flat"
    assert np.array_equal(res.point_instance, re0.read_result(cli_out).point_instance)
    # The plug-in provider through the CLI...
    out = tmp_path / "flat_stripes"
    args = ["--masks", "stripes", "--embedder", "none", "--quiet", "--views", "0"]
    _run(["-m", "re0.cli", "segment", str(flat), "--out", str(out), *args], site, tmp_path)
    by_cli = re0.read_result(out)
    assert by_cli.n_instances >= 2 and by_cli.summary.masks == "stripes"
    # ...and a provider a plain script registers, through segment_scene: the same result.
    script = tmp_path / "script.py"
    script.write_text(textwrap.dedent(f'''
        import numpy as np
        import re0

        @re0.mask_provider("stripes2")
        def stripes(frame):
            h, w = frame.shape
            labels = np.broadcast_to(1 + np.arange(w) * 4 // w, (h, w)).astype(np.int32)
            return np.where(frame.depth > 0, labels, 0)

        config = re0.RunConfig(masks="stripes2", embedder="none")
        config.views.frames = 0
        result = re0.segment_scene({str(room)!r}, {str(tmp_path / "script_out")!r}, config,
                                   quiet=True)
        print(result.n_instances)
    '''))  # fmt: skip
    printed = _run([str(script)], tmp_path / "nothing-here", tmp_path)
    by_api = re0.read_result(tmp_path / "script_out")
    assert int(printed) == by_api.n_instances == by_cli.n_instances
    assert np.array_equal(by_api.point_instance, by_cli.point_instance)


def test_readme_python_example_runs_as_written() -> None:
    """README's Python example, run from the repository root as a reader would."""
    root = Path(__file__).resolve().parents[1]
    text = (root / "README.md").read_text()
    block = text.split("<!-- python-example -->", 1)[1].split("<!-- /python-example -->", 1)[0]
    code = block.split("```python", 1)[1].split("```", 1)[0]
    assert len(code.strip().splitlines()) <= 15
    printed = _run(["-c", code], root / "nothing-here", root)
    assert "instances over" in printed and "AP50" in printed


def test_read_result_of_older_versions(cli_out: Path, tmp_path: Path) -> None:
    old = tmp_path / "old"
    shutil.copytree(cli_out, old)
    summary = json.loads((old / "summary.json").read_text())
    del summary["schema"]
    summary["re0_version"] = "0.13.1"
    summary["config"]["sam"]["consensus_votes"] = 0  # a setting 0.14 removed
    (old / "summary.json").write_text(json.dumps(summary))
    res = re0.read_result(old)
    assert np.array_equal(res.point_instance, re0.read_result(cli_out).point_instance)
    assert res.summary.run_config().masks == "oracle"
    for version, schema, says in (("0.12.0", None, "re0 0.12.0"), ("9.0.0", 7, "schema 7")):
        summary["re0_version"] = version
        if schema is not None:
            summary["schema"] = schema
        (old / "summary.json").write_text(json.dumps(summary))
        with pytest.raises(SceneError, match=says):
            re0.read_result(old)
