"""The run config: one typed tree of every setting of a run, presets, and its dict form.

:class:`RunConfig` nests one dataclass per stage (each documented field by field in its
own module). Every field is reachable by a dotted key (``sam.points_per_side``,
``merge.k_mask``): ``re0 config`` prints the tree, ``--set key.path=value`` changes one
field, ``--config FILE`` reads a whole tree (JSON or YAML, or the ``config`` of an
output's ``summary.json``, which replays that run). Unknown keys and bad values are
one-line errors naming the nearest keys.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import types
import typing
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from re0.checks import RangeError
from re0.lift.affinity import AffinityConfig
from re0.lift.align import AlignConfig
from re0.lift.filter import FilterConfig
from re0.lift.merge import MergeConfig
from re0.lift.planes import PlaneConfig
from re0.lift.projection import ProjectionConfig
from re0.lift.registration import RegistrationConfig
from re0.lift.superpoints import SuperpointConfig
from re0.lift.unions import UnionConfig
from re0.live_config import LiveConfig
from re0.masks.hygiene import HygieneConfig
from re0.masks.providers import ClassicalConfig, NoiseConfig
from re0.masks.sam import SamConfig
from re0.pictures import ViewsConfig
from re0.scene.config import ReadConfig, SourceConfig
from re0.scene.types import SceneError
from re0.semantics.fusion import FusionConfig
from re0.semantics.structure import StructureConfig

PRESETS = ("re0", "paper")
"""``re0``: the improved pipeline (the default); ``paper``: the RE0 paper's text."""


@dataclass
class RunConfig:
    """Every setting of one run of re0 on one scan, one dataclass per stage.

    Examples
    --------
    >>> from re0 import RunConfig
    >>> cfg = RunConfig(masks="oracle", embedder="none")
    >>> RunConfig.preset("paper").superpoints.enabled
    False
    >>> cfg.with_values({"merge.k_mask": 0.7}).merge.k_mask
    0.7
    """

    method: str = "re0"
    """Preset the settings started from: ``re0`` (improved defaults) or ``paper`` (the
    paper's text). Use :meth:`preset` to get one; the pose check runs for ``re0``."""

    masks: str | None = None
    """2D mask provider (``re0 config --list`` names the registered ones): sam, classical,
    oracle, oracle-noisy, precomputed:DIR, or a plug-in's name. None: sam when its model
    is present, else classical."""

    embedder: str = "packaged"
    """Image-text embedder for instance features and labels: ``packaged`` (offline,
    ImageNet classifier bridged into MiniLM text space), ``clip:NAME_OR_DIR`` (a Hugging
    Face CLIP from a local folder; needs ``pip install 're0[clip]'``) or ``none`` (no
    semantics, labels 0)."""

    vocab: str | None = None
    """Class names for labels, one per line or ``id<TAB>name``; plain names get ids
    1..C in file order (None: ScanNet200's 200 classes with their ids)."""

    confidence: str = "instance"
    """Submission confidence (the score every ScanNet AP ranks by): ``instance`` (the 3D
    instance score) or ``product`` (instance score x label score), for an embedder whose
    label scores are worth ranking by (CLIP)."""

    refine_poses: str = "auto"
    """Per-frame pose refinement: ``auto`` (re0 aligns a few frames first and refines
    every frame when the poses sit off the cloud), ``on`` (always) or ``off`` (never)."""

    cache: bool = True
    """Read and write the on-disk caches of masks and superpoints (``$RE0_CACHE_DIR``)."""

    export_instances: bool = False
    """Also write one PLY per instance (``instances/<scene>_NNN.ply``)."""

    read: ReadConfig = field(default_factory=ReadConfig)
    source: SourceConfig = field(default_factory=SourceConfig)
    sam: SamConfig = field(default_factory=SamConfig)
    classical: ClassicalConfig = field(default_factory=ClassicalConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    registration: RegistrationConfig = field(default_factory=RegistrationConfig)
    projection: ProjectionConfig = field(default_factory=ProjectionConfig)
    align: AlignConfig = field(default_factory=AlignConfig)
    merge: MergeConfig = field(default_factory=MergeConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    superpoints: SuperpointConfig = field(default_factory=SuperpointConfig)
    affinity: AffinityConfig = field(default_factory=AffinityConfig)
    hygiene: HygieneConfig = field(default_factory=HygieneConfig)
    planes: PlaneConfig = field(default_factory=PlaneConfig)
    unions: UnionConfig = field(default_factory=UnionConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    structure: StructureConfig = field(default_factory=StructureConfig)
    views: ViewsConfig = field(default_factory=ViewsConfig)
    live: LiveConfig = field(default_factory=LiveConfig)

    def __post_init__(self) -> None:
        if self.method not in PRESETS:
            raise SceneError(f"method {self.method!r}: choose from {', '.join(PRESETS)}")
        if self.confidence not in ("instance", "product"):
            raise SceneError(f"confidence {self.confidence!r}: choose instance or product")
        if self.refine_poses not in ("auto", "on", "off"):
            raise SceneError(f"refine_poses {self.refine_poses!r}: choose auto, on or off")

    @classmethod
    def preset(cls, name: str = "re0", **fields: Any) -> RunConfig:
        """The settings of a method: ``re0`` (the defaults) or ``paper`` (the paper's
        text: merge on any single frame, none of re0's additions), with top-level
        ``fields`` (``masks=``, ``embedder=``...) set on top."""
        if name not in PRESETS:
            raise SceneError(f"--method {name!r}: choose from {', '.join(PRESETS)}")
        cfg = cls(method=name, **fields)
        if name == "paper":
            cfg.merge.min_support_ratio = 0.0
            cfg.merge.min_support = 1
            cfg.align.exclusive = False
            cfg.align.min_labelled = -1.0
            cfg.align.k_cover = 0.0
            cfg.align.passes = 1
            cfg.filter.fill_radius = 0.0
            cfg.filter.size_scale = 0.0
            cfg.filter.visibility_weight = False
            cfg.superpoints.enabled = False
            cfg.affinity.enabled = False
            cfg.hygiene.split_depth_edges = False
            cfg.hygiene.split_corners = False
            cfg.planes.enabled = False
            cfg.unions.enabled = False
            cfg.unions.neighbour_penalty = 0.0
            cfg.unions.part_penalty = 0.0
            cfg.unions.colour_boost = 0.0
            cfg.unions.colour_penalty = 0.0
            cfg.structure.enabled = False
            cfg.read.min_frames = 0
            cfg.read.point_render = "off"
        return cfg

    def to_dict(self) -> dict[str, Any]:
        """The tree as plain JSON values (tuples as lists)."""
        return json.loads(json.dumps(asdict(self)))

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, strict: bool = True) -> RunConfig:
        """Build from a (partial) dict as :meth:`to_dict` writes it: missing fields keep
        their defaults; unknown keys are an error (``strict``) or dropped (reading the
        config of an older version's ``summary.json``)."""
        return typing.cast(RunConfig, _build(cls, data, "", strict))

    def with_values(self, values: dict[str, Any]) -> RunConfig:
        """A copy with dotted keys set: ``{"sam.points_per_side": 16}``."""
        data = self.to_dict()
        for key, value in values.items():
            _set_path(data, key, value)
        return RunConfig.from_dict(data)


# --------------------------------------------------------------------------- dict <-> tree


def keys(cls: type = RunConfig, prefix: str = "") -> list[str]:
    """Every dotted key of a config class, depth first."""
    out: list[str] = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        sub = hints[f.name]
        if dataclasses.is_dataclass(sub):
            out += keys(typing.cast(type, sub), f"{prefix}{f.name}.")
        else:
            out.append(prefix + f.name)
    return out


def _unknown(key: str, known: list[str]) -> SceneError:
    section, _, last = key.rpartition(".")
    # A known section: the nearest of its own fields or subsections; else the nearest
    # keys anywhere.
    depth = section.count(".") + 1 if section else 0
    siblings = {
        k.split(".")[depth]: ".".join(k.split(".")[: depth + 1])
        for k in known
        if (k.startswith(section + ".") or not section) and k.count(".") >= depth
    }
    near = [siblings[n] for n in difflib.get_close_matches(last, siblings, n=3, cutoff=0.5)]
    if not near:
        near = difflib.get_close_matches(key, known, n=3, cutoff=0.6)
    if not near:  # a wrong section: the same field name elsewhere
        near = [k for k in known if k.rpartition(".")[2] == last][:3]
    hint = f" (nearest: {', '.join(near)})" if near else ""
    return SceneError(f"unknown config key {key!r}{hint}; `re0 config` lists them all")


def _build(cls: type, data: Any, prefix: str, strict: bool) -> Any:
    if not isinstance(data, dict):
        raise SceneError(f"config {prefix.rstrip('.') or 'root'}: expected a mapping")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        key = prefix + str(name)
        if name not in names:
            if strict:
                raise _unknown(key, keys(RunConfig))
            continue
        typ = hints[name]
        if dataclasses.is_dataclass(typ):
            kwargs[name] = _build(typing.cast(type, typ), value, key + ".", strict)
        else:
            kwargs[name] = coerce(value, typ, f"config {key}")
    try:
        return cls(**kwargs)
    except RangeError as err:  # a field outside its range: name its whole key
        raise SceneError(f"config {prefix}{err}") from err
    except (ValueError, TypeError) as err:  # a config's own checks (__post_init__)
        raise SceneError(f"config {prefix.rstrip('.') or 'root'}: {err}") from err


def coerce(value: Any, typ: Any, key: str) -> Any:
    """``value`` as the type ``typ`` (a field's annotation), or a one-line SceneError
    starting with ``key`` (what to name: ``config merge.k_mask``, a file's field)."""
    origin, args = typing.get_origin(typ), typing.get_args(typ)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in (a for a in args if a is not type(None)):
            try:
                return coerce(value, a, key)
            except SceneError as err:
                errors.append(str(err))
        raise SceneError(errors[0] if errors else f"{key}: bad value {value!r}")
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise SceneError(f"{key}: expected a list, got {value!r}")
        items = args if not (len(args) == 2 and args[1] is Ellipsis) else [args[0]] * len(value)
        if len(items) != len(value):
            raise SceneError(f"{key}: expected {len(items)} values, got {value!r}")
        return tuple(coerce(v, t, key) for v, t in zip(value, items, strict=True))
    if origin is typing.Literal:
        if value not in args:
            raise SceneError(f"{key}: {value!r} is not one of {list(args)}")
        return value
    if origin is dict:
        if not isinstance(value, dict):
            raise SceneError(f"{key}: expected a mapping, got {value!r}")
        return {k: coerce(v, args[1], f"{key}.{k}") for k, v in value.items()} if args else value
    if origin is list:
        if not isinstance(value, list):
            raise SceneError(f"{key}: expected a list, got {value!r}")
        return [coerce(v, args[0], key) for v in value] if args else value
    if typ is bool:
        if isinstance(value, bool):
            return value
        raise SceneError(f"{key}: expected true or false, got {value!r}")
    if typ is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise SceneError(f"{key}: expected an integer, got {value!r}")
    if typ is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
        raise SceneError(f"{key}: expected a number, got {value!r}")
    if typ is str:
        if isinstance(value, str):
            return value
        raise SceneError(f"{key}: expected a string, got {value!r}")
    return value


def _set_path(data: dict[str, Any], key: str, value: Any) -> None:
    node: Any = data
    parts = key.split(".")
    for part in parts[:-1]:
        if not isinstance(node, dict) or not isinstance(node.get(part), dict):
            raise _unknown(key, keys(RunConfig))
        node = node[part]
    if parts[-1] not in node or isinstance(node[parts[-1]], dict):
        raise _unknown(key, keys(RunConfig))
    node[parts[-1]] = value


def parse_assignment(text: str) -> tuple[str, Any]:
    """``"sam.points_per_side=16"`` -> ("sam.points_per_side", 16): the value is read as
    YAML (``true``, ``null``, ``[240, 320]``, numbers; anything else a string)."""
    import yaml

    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise SceneError(f"--set {text!r}: expected KEY.PATH=VALUE, e.g. merge.k_mask=0.7")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return key.strip(), value


def read_config_file(path: Path) -> tuple[dict[str, Any], str | None]:
    """The config tree in a JSON or YAML file, and the re0 version that wrote it when the
    file is an output's ``summary.json`` (its ``config`` entry replays that run)."""
    import yaml

    try:
        text = path.read_text()
    except OSError as err:
        raise SceneError(f"{path}: cannot read config ({err.strerror or err})") from err
    try:
        data = json.loads(text) if path.suffix.lower() == ".json" else yaml.safe_load(text)
    except (ValueError, yaml.YAMLError) as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}: " if mark is not None else ""
        what = getattr(err, "problem", None) or str(err).split("\n", 1)[0]
        kind = "JSON" if path.suffix.lower() == ".json" else "YAML"
        raise SceneError(f"{path}: not valid {kind} ({where}{what})") from err
    if not isinstance(data, dict):
        raise SceneError(f"{path}: a config file holds a mapping of settings")
    if isinstance(data.get("config"), dict) and "re0_version" in data:
        config = dict(data["config"])
        if data.get("masks") is not None:  # summaries record the provider actually used
            config["masks"] = data["masks"]
        return config, str(data["re0_version"])
    return data, None
