"""Config ranges are checked when the config is built: through the CLI flags, ``--set``,
``--config`` and the Python API alike, one ``re0: error:`` line naming the key, exit 2;
every numeric field documents its range (``Range: ...`` in its docstring, so ``--help``
shows it) and the check refuses a value just outside it."""

from __future__ import annotations

import dataclasses
import json
import math
import re
import types
import typing
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import re0
from re0.checks import RangeError, check_range
from re0.cli import main
from re0.config import RunConfig
from re0.configdoc import field_docs
from re0.lift.projection import ProjectionConfig
from re0.scene.types import SceneError

BAD_FLAGS = [
    (["--depth-tol=-0.1"], "projection.depth_tol = -0.1: must be > 0"),
    (["--k-align", "2"], "align.k_align = 2.0: must be in [0, 1]"),
    (["--merge-ratio", "nan"], "merge.min_support_ratio = nan: must be >= 0"),
    (["--min-points=-5"], "filter.min_points = -5: must be >= 0"),
    (["--frame-step", "0"], "read.frame_step = 0: must be >= 1"),
    (["--k-proj", "inf"], "merge.k_proj = inf: must be in [0, 1]"),
    (["--size", "0x320"], "--size '0x320': height and width must be positive"),
]


def _numeric_fields() -> list[tuple[str, type, Any]]:
    """(dotted key, owning class, field type) of every numeric config field."""
    out = []

    def walk(cls: type, prefix: str) -> None:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            typ = hints[f.name]
            if dataclasses.is_dataclass(typ):
                walk(typing.cast(type, typ), f"{prefix}{f.name}.")
                continue
            inner = [a for a in typing.get_args(typ) if a is not type(None)] or [typ]
            base = typing.get_args(inner[0]) if typing.get_origin(inner[0]) is tuple else inner
            if base and all(b in (int, float) or b is Ellipsis for b in base):
                out.append((prefix + f.name, cls, typ))

    walk(RunConfig, "")
    return out


NUMERIC = _numeric_fields()


def _rule(cls: type, name: str) -> str:
    text = field_docs(cls).get(name, "")
    m = re.search(r"Range: (.+?)\.$", text)
    assert m, (
        f"{cls.__name__}.{name}: no 'Range: ...' in its docstring (write one, and the same "
        "rule into the class's __post_init__ check_ranges)"
    )
    return m.group(1)


def _outside(rule: str) -> list[float]:
    """Values just outside a rule (and NaN, which every rule refuses)."""
    bad = [math.nan]
    if "or inf" not in rule:
        bad.append(math.inf)
    rule = rule.replace(" or inf", "")
    if m := re.fullmatch(r"(>=|>) (\S+)", rule):
        bound = float(m.group(2))
        bad.append(bound if m.group(1) == ">" else bound - 1)
    elif m := re.fullmatch(r"<= (\S+)", rule):
        bad.append(float(m.group(1)) + 1)
    elif m := re.fullmatch(r"in ([\[(])(\S+), (\S+)([\])])", rule):
        low, high = float(m.group(2)), float(m.group(3))
        bad += [low - 0.5, high + 0.5]
    else:
        assert rule == "finite", rule
    return bad


def _value_for(typ: Any, x: float) -> Any:
    """``x`` in the shape of the field: a tuple field gets it in every place."""
    if typing.get_origin(typ) in (typing.Union, types.UnionType):
        typ = next(a for a in typing.get_args(typ) if a is not type(None))
    if typing.get_origin(typ) is tuple:
        args = typing.get_args(typ)
        n, item = (2, args[0]) if args[-1] is Ellipsis else (len(args), args[0])
        return [_value_for(item, x)] * n
    if typ is int:  # NaN and inf are no integers: the type check refuses them (elsewhere)
        return math.floor(x) if math.isfinite(x) else -(10**400)
    return x


def _default(key: str) -> Any:
    node: Any = RunConfig()
    for part in key.split("."):
        node = getattr(node, part)
    return node


# --------------------------------------------------------------------------- the CLI


@pytest.mark.parametrize(("flags", "message"), BAD_FLAGS)
def test_bad_flags_are_one_line_errors(
    flags: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["config", *flags]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("re0: error: ") and message in err


def test_set_and_config_file_are_checked(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["config", "--set", "merge.k_mask=1.5"]) == 2
    assert "merge.k_mask = 1.5: must be in [0, 1]" in capsys.readouterr().err
    assert main(["config", "--set", "source.fuse.voxel=0"]) == 2
    assert "source.fuse.voxel = 0.0: must be > 0" in capsys.readouterr().err
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"align": {"k_align": -1}}))
    assert main(["config", "--config", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(path) in err and "align.k_align = -1.0" in err
    path = tmp_path / "bad.yaml"
    path.write_text("superpoints:\n  k: 0\n")
    assert main(["config", "--config", str(path)]) == 2
    assert "superpoints.k = 0: must be >= 1" in capsys.readouterr().err


def test_segment_refuses_a_bad_range_before_anything_is_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    code = main(["segment", str(tmp_path / "none"), "--out", str(out), "--depth-tol=-0.1"])
    assert code == 2 and not out.exists()
    assert "projection.depth_tol" in capsys.readouterr().err


def test_help_shows_the_ranges(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["segment", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for flag in ("--depth-tol", "--k-align", "--merge-ratio", "--min-points", "--frame-step"):
        assert re.search(re.escape(flag) + r" \S+ .*?Range: ", text), flag


# --------------------------------------------------------------------------- the API


def test_defaults_and_presets_pass() -> None:
    for cfg in (RunConfig(), RunConfig.preset("re0"), RunConfig.preset("paper")):
        assert RunConfig.from_dict(cfg.to_dict()) == cfg


def test_api_checks_alike() -> None:
    with pytest.raises(SceneError, match=r"config merge\.k_mask = 2\.0: must be in \[0, 1\]"):
        RunConfig().with_values({"merge.k_mask": 2})
    with pytest.raises(SceneError, match=r"config filter\.min_points = -5"):
        RunConfig.from_dict({"filter": {"min_points": -5}})
    # A stage's own dataclass: a ValueError naming the field (RangeError).
    with pytest.raises(RangeError, match=r"depth_tol = -0\.1: must be > 0"):
        ProjectionConfig(depth_tol=-0.1)
    with pytest.raises(TypeError, match="depth_tol"):
        ProjectionConfig(depth_tol="far")  # type: ignore[arg-type]


def test_segment_scene_rechecks_a_config_changed_after_it_was_built(tmp_path: Path) -> None:
    cfg = RunConfig(masks="oracle", embedder="none")
    cfg.merge.k_mask = 2.0  # set on the built config: no __post_init__ ran
    with pytest.raises(SceneError, match=r"merge\.k_mask = 2\.0"):
        re0.segment_scene(tmp_path / "scan", tmp_path / "out", cfg, quiet=True)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("key", "cls", "typ"), NUMERIC, ids=[k for k, _, _ in NUMERIC])
def test_every_numeric_field_documents_and_checks_its_range(key: str, cls: type, typ: Any) -> None:
    rule = _rule(cls, key.rpartition(".")[2])
    default = _default(key)
    check_range(key, default, rule)  # the default is inside
    for x in _outside(rule):
        value = _value_for(typ, x)
        with pytest.raises(SceneError, match=re.escape(f"config {key} = ")):
            RunConfig().with_values({key: value})


def test_rule_parser() -> None:
    check_range("a", 0.0, ">= 0")
    check_range("a", (1, 2), "> 0")
    check_range("a", None, "> 0")
    check_range("a", math.inf, ">= 0 or inf")
    check_range("a", 1.0, "in (0, 1]")
    for value, rule in [(0.0, "in (0, 1]"), (1.0, "in [0, 1)"), (math.inf, "finite"),
                        (10**400, ">= 0"), ((1, 0), "> 0")]:  # fmt: skip
        with pytest.raises(RangeError):
            check_range("a", value, rule)
    with pytest.raises(TypeError):
        check_range("a", True, ">= 0")


# --------------------------------------------------------------------------- properties

FIELDS = ["projection.depth_tol", "align.k_align", "merge.k_mask", "merge.min_support_ratio",
          "filter.min_points", "read.frame_step", "superpoints.fused_max_color_diff",
          "fusion.lambdas", "read.size"]  # fmt: skip

values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.booleans(),
    st.none(),
    st.text(max_size=5),
    st.lists(st.floats(allow_nan=True) | st.integers(), max_size=3),
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(st.sampled_from(FIELDS), values, min_size=1, max_size=4))
def test_random_values_build_or_raise_scene_error(assigned: dict[str, Any]) -> None:
    try:
        cfg = RunConfig().with_values(assigned)
    except SceneError as err:
        assert "\n" not in str(err)
        return
    # Built: every value is inside its documented range.
    for key in assigned:
        section, _, name = key.rpartition(".")
        node: Any = getattr(cfg, section)
        check_range(key, getattr(node, name), _rule(type(node), name))
