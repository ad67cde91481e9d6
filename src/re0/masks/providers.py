"""Weight-free mask providers (precomputed label images, oracle, noisy oracle,
classical), the registration of every built-in provider, and :func:`make_provider`.

A provider spec is a string ``NAME[:ARG]``: ``precomputed:DIR``, ``oracle``,
``oracle-noisy``, ``classical``, ``sam`` (:mod:`re0.masks.sam`), or a name a plug-in
registered (:mod:`re0.registry`).
"""

from __future__ import annotations

import hashlib
import json
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from re0.checks import check_ranges
from re0.lift.merge import union_min
from re0.masks.base import MaskProvider, ProviderBase
from re0.masks.cache import CachedProvider, read_label_png, write_label_png
from re0.masks.formats import is_transposed, list_mask_files, mask_files, read_mask_file
from re0.registry import DEFAULT_MASKS, MASK_PROVIDERS, MaskProviderSpec, split_spec
from re0.scene.pixels import resize_nearest, warp_labels
from re0.scene.point_render import close_labels
from re0.scene.types import Frame, Scene, SceneError


def _key(name: str, cfg: object) -> str:
    payload = json.dumps({"name": name, "cfg": asdict(cfg) if cfg is not None else None})  # type: ignore[call-overload]
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def fit_labels(
    labels: np.ndarray, frame: Frame, path: Path, depth_grid: bool = False
) -> np.ndarray:
    """A precomputed label image brought into ``frame``'s processing pixels.

    At the processing size it is used as it is. At the full colour image's size (and not
    ``depth_grid``) it goes through the colour-to-depth map of :func:`warp_labels`: a
    plain resize would shift masks wherever the colour and depth cameras differ in
    field of view or centre (raw ScanNet's 1296x968 colour against 640x480 depth). With
    the processing frame's aspect ratio (within 2 %) it is the depth camera at another
    resolution, resized nearest-neighbour. Any other size is a SceneError naming
    ``path``: a transposed or cropped mask resized without a word would be wrong
    everywhere.
    """
    size = (int(labels.shape[0]), int(labels.shape[1]))
    h, w = frame.shape
    if size == (h, w):
        return labels
    ck = frame.color_intrinsics
    if ck is not None and not depth_grid and size == (ck.height, ck.width):
        return warp_labels(labels, ck, frame.intrinsics)
    if size[0] > 0 and size[1] > 0 and abs((size[0] / size[1]) / (h / w) - 1) < 0.02:
        return resize_nearest(labels, (h, w))
    sizes = [f"{h}x{w} (the processing frame)", f"any size of aspect {h}:{w} (depth camera)"]
    if ck is not None and not depth_grid:
        sizes.insert(1, f"{ck.height}x{ck.width} (the colour image)")
    hint = " (height and width swapped?)" if is_transposed(size, frame.shape) else ""
    raise SceneError(
        f"{path}: masks are {size[0]}x{size[1]} (HxW){hint}; expected {' or '.join(sizes)}"
    )


class PrecomputedProvider(ProviderBase):
    """Masks made elsewhere (CropFormer, SAM exports, ``re0 masks``), one file per frame:
    ``DIR/N.png`` label images, ``DIR/N.json`` SAM COCO RLE masks, or ``DIR/N.npy`` /
    ``DIR/N.npz`` boolean stacks (:mod:`re0.masks.formats`: which, and how overlapping
    masks are painted).

    A mask may have one of three sizes (:func:`fit_labels`): the processing frame's; the
    full colour image's (CropFormer or SAM run on the raw colour), which is brought into
    the processing frame by the colour-to-depth map the colour itself goes through; or
    the depth camera's at another resolution (the processing frame's aspect ratio),
    resized nearest-neighbour. Any other size, a transposed one included, is an error
    naming the sizes it could have had. They are not cached: they are files already.
    """

    depth_grid = False
    """Masks are drawn on the depth camera's pixels, never the colour camera's (the
    oracle's ``gt_masks`` hold the instance seen at each depth pixel)."""

    def __init__(self, folder: Path, scene: Scene | None = None) -> None:
        self.folder = Path(folder)
        self.name = f"precomputed:{self.folder}"
        if not self.folder.is_dir():
            raise SceneError(f"{self.folder}: mask folder not found")
        self.files = mask_files(self.folder)
        if not self.files:
            raise SceneError(
                f"{self.folder}: no mask files (expected N.png, N.json, N.npy or N.npz per frame)"
            )
        if scene is not None:
            missing = [f for f in scene.frame_ids if f not in self.files]
            if missing:
                raise SceneError(
                    f"{self.folder}: no mask for {len(missing)} of {len(scene.frame_ids)} frames "
                    f"(first: {missing[0]}.png; write them with re0 masks and the same "
                    "--frame-step / --min-frames; --method paper uses --min-frames 0)"
                )

    def __call__(self, frame: Frame) -> np.ndarray:
        path = self.files.get(frame.index)
        if path is None:
            raise SceneError(f"{self.folder / f'{frame.index}.png'}: mask image missing")
        # Masks drawn on a raw point-rendered view are closed as the view was.
        labels = close_labels(read_mask_file(path, frame.shape), frame.closing)
        return fit_labels(labels, frame, path, self.depth_grid)

    def cache_key(self) -> str:
        return _key(self.name, None)


class OracleProvider(PrecomputedProvider):
    """The ground-truth instance images of a synthetic (or annotated) scene: ``gt_masks/N.png``."""

    def __init__(self, scene: Scene) -> None:
        super().__init__(scene.root / "gt_masks", scene)
        self.name = "oracle"

    depth_grid = True


@dataclass
class NoiseConfig:
    """Per-frame perturbations of the oracle masks, as real 2D segmenters make them."""

    seed: int = 0
    """Seed; each frame's perturbation is a function of (seed, frame index). Range: >= 0."""

    p_split: float = 0.15
    """Probability that a mask is split in two across its major axis. Range: in [0, 1]."""

    p_merge: float = 0.10
    """Probability that a mask is merged with one (random) touching neighbour. Range: in [0, 1]."""

    p_drop: float = 0.10
    """Probability that a mask is dropped (becomes background). Range: in [0, 1]."""

    erode: int = 1
    """Pixels of border eroded from every mask (boundaries are where masks are wrong).
    Range: >= 0."""

    def __post_init__(self) -> None:
        check_ranges(
            self,
            {
                "seed": ">= 0",
                "p_split": "in [0, 1]",
                "p_merge": "in [0, 1]",
                "p_drop": "in [0, 1]",
                "erode": ">= 0",
            },
        )


def _neighbour_pairs(labels: np.ndarray) -> np.ndarray:
    """(P, 2) unique pairs (a < b) of nonzero labels that touch horizontally or vertically."""
    a = np.concatenate([labels[:, :-1].ravel(), labels[:-1, :].ravel()])
    b = np.concatenate([labels[:, 1:].ravel(), labels[1:, :].ravel()])
    keep = (a != b) & (a > 0) & (b > 0)
    pairs = np.sort(np.stack([a[keep], b[keep]], axis=1), axis=1)
    return np.unique(pairs, axis=0) if len(pairs) else pairs.reshape(0, 2)


def erode_labels(labels: np.ndarray, r: int) -> np.ndarray:
    """Set to 0 every pixel within ``r`` (4-neighbour steps) of a different label."""
    out = labels.copy()
    for _ in range(r):
        p = np.pad(out, 1, mode="edge")
        same = (
            (p[1:-1, :-2] == out)
            & (p[1:-1, 2:] == out)
            & (p[:-2, 1:-1] == out)
            & (p[2:, 1:-1] == out)
        )
        out = np.where(same, out, 0)
    return out


def perturb_labels(labels: np.ndarray, rng: np.random.Generator, cfg: NoiseConfig) -> np.ndarray:
    """Split, merge, drop and erode the masks of one label image (vectorised over labels)."""
    labels = labels.astype(np.int64)
    n = int(labels.max(initial=0)) + 1
    ids = np.arange(n)
    # Merge: each chosen mask joins one of its touching neighbours (picked at random), so
    # the rate is per mask, not per contact: a floor touching twenty objects is not
    # merged in every frame.
    remap = ids.copy()
    pairs = _neighbour_pairs(labels)
    if len(pairs):
        both = np.concatenate([pairs, pairs[:, ::-1]])  # (mask, neighbour), both ways
        key = rng.random(len(both))
        order = np.lexsort((key, both[:, 0]))
        first = np.r_[True, both[order][1:, 0] != both[order][:-1, 0]]
        pick = both[order][first]  # one random neighbour per mask
        pick = pick[rng.random(len(pick)) < cfg.p_merge]
        remap = union_min(ids, pick[:, 0], pick[:, 1])  # each group takes its smallest id
    drop = rng.random(n) < cfg.p_drop
    remap[drop] = 0
    remap[0] = 0
    out = remap[labels]
    # Split: pixels of a chosen mask on the positive side of its major axis get a new id.
    split = rng.random(n) < cfg.p_split
    split[0] = False
    if split.any():
        h, w = out.shape
        yy, xx = np.mgrid[0:h, 0:w]
        flat = out.ravel()
        cnt = np.bincount(flat, minlength=n).astype(np.float64)
        cnt[cnt == 0] = 1
        mx = np.bincount(flat, xx.ravel(), n) / cnt
        my = np.bincount(flat, yy.ravel(), n) / cnt
        dx = xx.ravel() - mx[flat]
        dy = yy.ravel() - my[flat]
        sxx = np.bincount(flat, dx * dx, n)
        syy = np.bincount(flat, dy * dy, n)
        sxy = np.bincount(flat, dx * dy, n)
        # Major-axis angle of each mask's pixel covariance.
        theta = 0.5 * np.arctan2(2 * sxy, sxx - syy)
        side = dx * np.cos(theta[flat]) + dy * np.sin(theta[flat]) > 0
        move = split[flat] & side
        flat = np.where(move, flat + n, flat)
        out = flat.reshape(h, w)
    if cfg.erode > 0:
        out = erode_labels(out, cfg.erode)
    return out.astype(np.int32)


class NoisyOracleProvider(OracleProvider):
    """The oracle masks, perturbed per frame (split, merged, dropped, eroded)."""

    def __init__(self, scene: Scene, config: NoiseConfig | None = None) -> None:
        super().__init__(scene)
        self.config = config or NoiseConfig()
        self.name = "oracle-noisy"

    def __call__(self, frame: Frame) -> np.ndarray:
        clean = super().__call__(frame)
        rng = np.random.default_rng([self.config.seed, frame.index])
        return perturb_labels(clean, rng, self.config)

    def cache_key(self) -> str:
        return _key(self.name, self.config)


@dataclass
class ClassicalConfig:
    """Felzenszwalb graph segmentation on colour + depth (no weights)."""

    scale: float = 200.0
    """Felzenszwalb's scale: larger gives larger segments. Range: > 0."""

    sigma: float = 0.8
    """Gaussian pre-smoothing (pixels). Range: >= 0."""

    min_size: int = 150
    """Smallest segment, pixels at the processing resolution. Range: >= 0."""

    depth_weight: float = 60.0
    """How many colour levels (0..255) one metre of depth difference counts as. Range: >= 0."""

    def __post_init__(self) -> None:
        check_ranges(
            self, {"scale": "> 0", "sigma": ">= 0", "min_size": ">= 0", "depth_weight": ">= 0"}
        )


class ClassicalProvider(ProviderBase):
    """A weight-free segmenter so any scan can be run without a model."""

    #: What the masks depend on (the mask cache's frame key): colour and depth in metres.
    frame_inputs = ("color", "depth")

    def __init__(self, config: ClassicalConfig | None = None) -> None:
        self.config = config or ClassicalConfig()
        self.name = "classical"

    def __call__(self, frame: Frame) -> np.ndarray:
        from skimage.segmentation import felzenszwalb

        c = self.config
        img = np.concatenate(
            [frame.color.astype(np.float32), (frame.depth * c.depth_weight)[..., None]], axis=2
        )
        with warnings.catch_warnings():
            # skimage warns about 4 channels; colour + depth is exactly what we mean.
            warnings.simplefilter("ignore", RuntimeWarning)
            seg = felzenszwalb(
                img, scale=c.scale, sigma=c.sigma, min_size=c.min_size, channel_axis=-1
            ).astype(np.int32)
        seg += 1
        seg[frame.depth <= 0] = 0  # no depth: nothing to lift, keep it out of the masks
        return seg

    def cache_key(self) -> str:
        return _key(self.name, self.config)


def _sam(arg: str | None, scene: Scene, cfg: Any) -> MaskProvider:
    from re0.masks.sam import make_sam_provider

    provider = make_sam_provider(cfg.sam if cfg is not None else None)
    if provider.config.prompts == "scene":
        provider.use_scene(scene.points)
    return provider


def _sam_present() -> bool:
    from re0.models import list_models

    return all(m["present"] and m["sha_ok"] for m in list_models())


def _precomputed_files(arg: str | None) -> list[Path]:
    return list_mask_files(Path(arg or ""))


for _spec in (
    MaskProviderSpec(
        "sam",
        _sam,
        cache=True,
        available=_sam_present,
        help="MobileSAM automatic masks on ONNX (re0 models --fetch)",
    ),
    MaskProviderSpec(
        "classical",
        lambda a, scene, cfg: ClassicalProvider(cfg.classical if cfg else None),
        cache=True,
        help="Felzenszwalb segments of colour + depth, no model",
    ),
    MaskProviderSpec(
        "oracle",
        lambda a, scene, cfg: OracleProvider(scene),
        help="the scan's ground-truth gt_masks/N.png",
    ),
    MaskProviderSpec(
        "oracle-noisy",
        lambda a, scene, cfg: NoisyOracleProvider(scene, cfg.noise if cfg else None),
        help="the ground-truth masks split, merged, dropped and eroded (noise.*)",
    ),
    MaskProviderSpec(
        "precomputed",
        lambda a, scene, cfg: PrecomputedProvider(Path(a or ""), scene),
        arg="DIR",
        files=_precomputed_files,
        help="masks made elsewhere: DIR/N.png label images (re0 masks writes them), "
        "N.json SAM COCO RLE, N.npy / N.npz boolean stacks",
    ),
):
    MASK_PROVIDERS.add(_spec.name, _spec)


def provider_spec(spec: str) -> tuple[MaskProviderSpec, str | None]:
    """The registered spec of ``NAME[:ARG]`` and its argument; one-line errors for an
    unknown name or a missing argument."""
    name, arg = split_spec(spec)
    found = MASK_PROVIDERS.get(name)
    if found.arg is not None and not arg:
        raise SceneError(f"--masks {spec!r}: {name} needs {found.usage}")
    return found, arg


def default_masks() -> str:
    """The first of :data:`re0.registry.DEFAULT_MASKS` that can run here."""
    for name in DEFAULT_MASKS:
        if MASK_PROVIDERS.get(name).available():
            return name
    return DEFAULT_MASKS[-1]


def make_provider(
    spec: str, scene: Scene, config: Any = None, *, cache: bool = True
) -> MaskProvider:
    """Build the provider of ``spec`` for ``scene`` with the run's ``config``
    (:class:`re0.config.RunConfig`; None: each provider's defaults), wrapped in the
    on-disk mask cache where its spec asks for one (``cache=False`` recomputes and
    overwrites the entries)."""
    found, arg = provider_spec(spec)
    provider: MaskProvider = found.build(arg, scene, config)
    if found.cache:
        return CachedProvider(provider, enabled=cache)
    return provider


__all__ = ["read_label_png", "write_label_png"]
