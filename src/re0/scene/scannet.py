"""Reader for scans in ScanNet's export layout.

::

    SCENE/color/N.jpg                 colour frames (any size)
    SCENE/depth/N.png                 uint16 depth, millimetres, 0 = invalid
    SCENE/pose/N.txt                  4 x 4 camera-to-world
    SCENE/intrinsic/intrinsic_color.txt, intrinsic_depth.txt   4 x 4 (ScanNet format)
    SCENE/<scene>_vh_clean_2.ply      the point cloud (or the one .ply present)

Colour and depth may differ in size and intrinsics (raw ScanNet: 1296 x 968 colour,
640 x 480 depth). Both are brought to one processing resolution in the *depth*
camera's geometry: depth is resized nearest-neighbour (blending depths across an
edge invents surfaces), colour is resampled through the affine map between the two
pinhole models, which is exact for co-located, undistorted cameras such as
ScanNet's registered exports.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from re0.scene.config import ReadConfig
from re0.scene.ply import read_mesh
from re0.scene.types import Frame, Intrinsics, Scene, SceneError


def read_matrix(path: Path, shape: tuple[int, int] = (4, 4)) -> np.ndarray:
    """Read a whitespace-separated matrix (ScanNet pose / intrinsic files), float64."""
    try:
        values = np.array(path.read_text().split(), dtype=np.float64)
    except FileNotFoundError as err:
        raise SceneError(f"{path}: missing") from err
    except (ValueError, UnicodeDecodeError) as err:
        raise SceneError(f"{path}: not a whitespace-separated matrix of numbers") from err
    if values.size != shape[0] * shape[1]:
        raise SceneError(f"{path}: expected {shape[0]}x{shape[1]} numbers, found {values.size}")
    return values.reshape(shape)


def read_intrinsics(path: Path, width: int, height: int) -> Intrinsics:
    """ScanNet 4 x 4 intrinsic matrix -> :class:`Intrinsics` for an image of the given size.

    The 4th column (ScanNet's zeros, the paper's (bx, by)) is not distortion and is
    ignored.
    """
    k = read_matrix(path)
    if not np.isfinite(k).all() or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise SceneError(f"{path}: focal lengths must be finite and positive")
    return Intrinsics(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), width, height)


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) from the image header, without decoding pixels."""
    try:
        with Image.open(path) as im:
            return im.size
    except (OSError, UnidentifiedImageError) as err:
        raise SceneError(f"{path}: not a readable image") from err


_image_size = image_size  # the former private name


def _numeric_stems(folder: Path, suffixes: tuple[str, ...]) -> dict[int, Path]:
    """Files named ``<integer><suffix>`` in a folder, by integer."""
    out: dict[int, Path] = {}
    if not folder.is_dir():
        return out
    for p in folder.iterdir():
        if p.suffix.lower() in suffixes and p.stem.isdigit():
            out[int(p.stem)] = p
    return out


def find_point_cloud(root: Path, name: str, ply: str | None = None) -> Path:
    """The scene's point cloud: ``ply`` if given, else ``<name>_vh_clean_2.ply``, else the
    only ``.ply`` in the folder (ignoring ``*.labels.ply``)."""
    if ply is not None:
        p = root / ply
        if not p.is_file():
            raise SceneError(f"{p}: point cloud not found")
        return p
    p = root / f"{name}_vh_clean_2.ply"
    if p.is_file():
        return p
    cands = sorted(q for q in root.glob("*.ply") if not q.name.endswith(".labels.ply"))
    if len(cands) == 1:
        return cands[0]
    if not cands:
        raise SceneError(f"{root}: no .ply point cloud in the scene folder")
    names = ", ".join(q.name for q in cands)
    raise SceneError(f"{root}: several .ply files ({names}); say which with --ply")


def point_cloud_or_none(root: Path, name: str, ply: str | None = None) -> Path | None:
    """Like :func:`find_point_cloud`, but None when the folder simply has no cloud.

    A named ``ply`` that is missing, or several candidates, are still errors: only the
    mesh-free case (nothing to pick from) is left for the caller to fuse.
    """
    if ply is None and not any(not q.name.endswith(".labels.ply") for q in root.glob("*.ply")):
        return None
    return find_point_cloud(root, name, ply)


def color_to_depth_affine(color: Intrinsics, proc: Intrinsics) -> tuple[float, ...]:
    """PIL affine coefficients mapping a processing pixel to the colour image pixel.

    Both cameras share the optical centre, so a ray through processing pixel (u, v)
    hits colour pixel ``u_c = fx_c / fx_p * (u - cx_p) + cx_c`` (same for v). PIL
    samples at pixel centres offset by 0.5, hence the half-pixel terms.
    """
    ax = color.fx / proc.fx
    ay = color.fy / proc.fy
    bx = color.cx + 0.5 - ax * (proc.cx + 0.5)
    by = color.cy + 0.5 - ay * (proc.cy + 0.5)
    return (ax, 0.0, bx, 0.0, ay, by)


def load_color(path: Path, color_k: Intrinsics, proc_k: Intrinsics) -> np.ndarray:
    """Decode a colour image and resample it into the processing camera, (H, W, 3) uint8."""
    try:
        with Image.open(path) as im:
            if im.size != (color_k.width, color_k.height):
                raise SceneError(
                    f"{path}: size {im.size[0]}x{im.size[1]} differs from the scene's colour "
                    f"size {color_k.width}x{color_k.height}"
                )
            coeffs = color_to_depth_affine(color_k, proc_k)
            # JPEG draft decoding at a reduced DCT scale is several times faster and
            # loses nothing once we downsample anyway.
            scale = min(color_k.width / proc_k.width, color_k.height / proc_k.height)
            if scale >= 2 and im.format == "JPEG":
                want = (
                    max(1, int(color_k.width / scale * 1.01)),
                    max(1, int(color_k.height / scale * 1.01)),
                )
                im.draft("RGB", want)
                fx = im.size[0] / color_k.width
                fy = im.size[1] / color_k.height
                coeffs = (
                    coeffs[0] * fx,
                    0.0,
                    coeffs[2] * fx,
                    0.0,
                    coeffs[4] * fy,
                    coeffs[5] * fy,
                )
            rgb = im.convert("RGB")
            out = rgb.transform(
                (proc_k.width, proc_k.height),
                Image.Transform.AFFINE,
                coeffs,
                resample=Image.Resampling.BILINEAR,
            )
            return np.asarray(out, dtype=np.uint8)
    except SceneError:
        raise
    except (OSError, UnidentifiedImageError, SyntaxError, ValueError) as err:
        raise SceneError(f"{path}: corrupt or unreadable colour image ({err})") from err


def resize_nearest(arr: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize on pixel centres of a (h, w) array to ``size`` = (H, W).

    Used for depth: blending depths across an edge would invent surfaces.
    """
    h, w = size
    if arr.shape[:2] == (h, w):
        return arr
    rows = ((np.arange(h) + 0.5) * arr.shape[0] / h).astype(np.int64)
    cols = ((np.arange(w) + 0.5) * arr.shape[1] / w).astype(np.int64)
    return arr[rows[:, None], cols[None, :]]


def depth_to_metres(
    arr: np.ndarray,
    path: Path,
    depth_size: tuple[int, int],
    size: tuple[int, int],
    scale: float,
    max_depth: float,
    invalid: float | None = None,
) -> np.ndarray:
    """Raw depth values (h, w) -> (H, W) float32 metres at the processing size, 0 = invalid.

    Parameters
    ----------
    arr : (h, w) numeric
        Decoded depth image in sensor units.
    path : Path
        The file it came from, for error messages.
    depth_size : (int, int)
        The scene's depth size (h, w); ``arr`` must have it.
    size : (int, int)
        Processing size (H, W).
    scale : float
        Sensor units per metre.
    max_depth : float
        Depth beyond this many metres becomes 0; 0 keeps everything.
    invalid : float, optional
        A sensor value that also means "no depth" (7-Scenes: 65535), besides 0 and
        non-finite values.
    """
    if arr.ndim != 2:
        raise SceneError(f"{path}: depth must be a single-channel image, got shape {arr.shape}")
    if arr.shape != depth_size:
        raise SceneError(
            f"{path}: depth is {arr.shape[1]}x{arr.shape[0]}, the scene's depth frames are "
            f"{depth_size[1]}x{depth_size[0]}"
        )
    arr = resize_nearest(arr, size)
    depth = arr.astype(np.float32) / np.float32(scale)
    if arr.dtype.kind != "u":  # only float/signed arrays (.npy) can hold NaN or negatives
        depth[~np.isfinite(depth) | (depth < 0)] = 0.0
    if invalid is not None:
        depth[arr == invalid] = 0.0
    if max_depth > 0:
        depth[depth > max_depth] = 0.0
    return depth


def load_depth(
    path: Path,
    depth_size: tuple[int, int],
    size: tuple[int, int],
    scale: float,
    max_depth: float,
    invalid: int | None = None,
) -> np.ndarray:
    """Decode a uint16 depth PNG into metres at the processing size, (H, W) float32.

    ``invalid`` is a raw value that means "no depth" besides 0 (7-Scenes: 65535).
    """
    try:
        with Image.open(path) as im:
            im.load()
            arr = np.asarray(im)
    except (OSError, UnidentifiedImageError, SyntaxError, ValueError) as err:
        raise SceneError(f"{path}: corrupt or unreadable depth image ({err})") from err
    if arr.ndim != 2 or arr.dtype.kind not in "ui":
        raise SceneError(f"{path}: depth must be a single-channel integer PNG, got {arr.dtype}")
    return depth_to_metres(arr, path, depth_size, size, scale, max_depth, invalid)


def pose_problem(pose: np.ndarray) -> str | None:
    """Why a camera-to-world pose is unusable, or None if it is a rigid transform."""
    if not np.isfinite(pose).all():
        return "non-finite pose"
    r = pose[:3, :3]
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-2) or np.linalg.det(r) <= 0:
        return "pose is not a rotation"
    if not np.allclose(pose[3], [0, 0, 0, 1], atol=1e-6):
        return "pose's last row is not 0 0 0 1"
    return None


def select_keyframes(poses: np.ndarray, key_motion: tuple[float, float] | None) -> np.ndarray:
    """Indices of the key frames among camera-to-world ``poses`` (F, 4, 4), in order: the
    first frame, then each frame that moved ``key_motion[0]`` metres or turned
    ``key_motion[1]`` degrees from the last kept one. All frames when ``key_motion`` is None.

    The choice is sequential (each depends on the last kept frame), so it loops over kept
    frames; the next one is searched in a window ahead that doubles until it is found, so
    the work follows the frames scanned, not (kept x all) frames.
    """
    n = len(poses)
    if key_motion is None or n == 0:
        return np.arange(n)
    move, turn = key_motion
    cos_turn = np.cos(np.radians(turn))
    t = poses[:, :3, 3]
    r = poses[:, :3, :3]
    kept = [0]
    lo, width = 1, 16
    while lo < n:
        last = kept[-1]
        rest = np.arange(lo, min(n, lo + width))
        dist = np.linalg.norm(t[rest] - t[last], axis=1)
        # cos of the relative rotation angle: (trace(R_last^T R_i) - 1) / 2.
        cos = (np.einsum("ij,kij->k", r[last], r[rest]) - 1.0) / 2.0
        far = np.flatnonzero((dist >= move) | (cos <= cos_turn))
        if far.size:
            kept.append(int(rest[far[0]]))
            lo, width = kept[-1] + 1, 16
        else:
            lo, width = int(rest[-1]) + 1, width * 2
    return np.asarray(kept)


def frame_stride(n_frames: int, cfg: ReadConfig, where: object = None) -> int:
    """The step between used frames: ``cfg.frame_step``, or smaller so that at least
    ``cfg.min_frames`` of ``n_frames`` are used (one line of warning says so, naming
    ``where``)."""

    def views(step: int) -> int:
        return -(-n_frames // step)

    step = cfg.frame_step
    if cfg.min_frames <= 0 or views(step) >= cfg.min_frames:
        return step
    smaller = max(1, n_frames // cfg.min_frames)
    if views(smaller) == views(step):
        return step  # no more views either way (a scan of a few frames)
    warnings.warn(
        f"{where or 'scan'}: {n_frames} frames: frame step {smaller} instead of {step}, to "
        f"keep {views(smaller)} views (--min-frames {cfg.min_frames}; 0 keeps the step)",
        stacklevel=3,
    )
    return smaller


def warn_skipped(root: Path, skipped: dict[int, str], total: int, stacklevel: int = 3) -> None:
    """One warning counting the frames dropped while listing (nothing if none were)."""
    if skipped:
        first = next(iter(skipped.values()))
        warnings.warn(
            f"{root}: skipped {len(skipped)} of {total} frames (first: {first})",
            stacklevel=stacklevel,
        )


def read_scannet(
    root: Path | str,
    config: ReadConfig | None = None,
    *,
    intrinsics: tuple[float, float, float, float] | None = None,
    allow_missing_cloud: bool = False,
) -> Scene:
    """Open a scan in ScanNet layout. Frames are listed now and decoded lazily.

    Frames are those with a colour image, a depth image and a pose, in numeric order,
    every ``frame_step``-th of them. Frames whose pose is non-finite or not rigid, or
    whose depth or pose file is missing, are skipped and counted in one warning.

    Parameters
    ----------
    root : Path or str
        The scene folder.
    config : ReadConfig, optional
        Frame selection and sizes.
    intrinsics : (fx, fy, cx, cy), optional
        Replaces the intrinsic files: the colour camera at the colour image's size; the
        depth camera is taken to share its field of view (scaled to the depth size).
    allow_missing_cloud : bool
        Return an empty point cloud (0 points) instead of failing when the folder holds
        no ``.ply`` (the caller fuses one, see :func:`re0.scene.readers.read_scene`).

    Raises
    ------
    SceneError
        One line naming the file, for anything that stops the scene from being read.
    """
    cfg = config or ReadConfig()
    root = Path(root)
    if not root.is_dir():
        raise SceneError(f"{root}: not a folder")
    if cfg.frame_step < 1:
        raise SceneError(f"--frame-step {cfg.frame_step}: must be at least 1")
    name = root.name
    colors = _numeric_stems(root / "color", (".jpg", ".jpeg", ".png"))
    if not colors:
        raise SceneError(f"{root / 'color'}: no frames (expected color/N.jpg)")
    depths = _numeric_stems(root / "depth", (".png",))
    poses = _numeric_stems(root / "pose", (".txt",))

    skipped: dict[int, str] = {}
    ids = sorted(colors)[:: frame_stride(len(colors), cfg, root)]
    kept: list[int] = []
    pose_cache: dict[int, np.ndarray] = {}
    for fid in ids:
        if fid not in depths:
            skipped[fid] = f"missing {root / 'depth' / f'{fid}.png'}"
            continue
        if fid not in poses:
            skipped[fid] = f"missing {root / 'pose' / f'{fid}.txt'}"
            continue
        pose = read_matrix(poses[fid])
        why = pose_problem(pose)
        if why:
            skipped[fid] = f"{poses[fid]}: {why}"
            continue
        pose_cache[fid] = pose
        kept.append(fid)
    if not kept:
        reasons = "; ".join(list(skipped.values())[:3])
        raise SceneError(f"{root}: no usable frames ({reasons})")
    warn_skipped(root, skipped, len(ids))
    if cfg.key_motion is not None:
        keys = select_keyframes(np.stack([pose_cache[f] for f in kept]), cfg.key_motion)
        kept = [kept[k] for k in keys]

    cw, ch = image_size(colors[kept[0]])
    dw, dh = image_size(depths[kept[0]])
    intr = root / "intrinsic"
    depth_path = intr / "intrinsic_depth.txt"
    if intrinsics is not None:
        fx, fy, cx, cy = (float(v) for v in intrinsics)
        color_k = Intrinsics(fx, fy, cx, cy, cw, ch)
        depth_k = color_k.scaled(dw, dh)
    else:
        color_k = read_intrinsics(intr / "intrinsic_color.txt", cw, ch)
        depth_k = (
            read_intrinsics(depth_path, dw, dh) if depth_path.exists() else color_k.scaled(dw, dh)
        )
    h, w = cfg.size
    proc_k = depth_k.scaled(w, h)

    cloud = (
        point_cloud_or_none(root, name, cfg.ply)
        if allow_missing_cloud
        else find_point_cloud(root, name, cfg.ply)
    )
    faces = None
    if cloud is None:
        points, pcolors = np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)
    else:
        points, pcolors, faces = read_mesh(cloud)

    def load(fid: int) -> Frame:
        color = load_color(colors[fid], color_k, proc_k)
        depth = load_depth(depths[fid], (dh, dw), (h, w), cfg.depth_scale, cfg.max_depth)
        return Frame(
            index=fid,
            color=color,
            depth=depth,
            pose=pose_cache[fid],
            intrinsics=proc_k,
            color_path=colors[fid],
            color_intrinsics=color_k,
        )

    return Scene(
        name=name,
        root=root,
        points=points,
        colors=pcolors,
        frame_ids=kept,
        load_frame=load,
        skipped=skipped,
        faces=faces,
        poses={fid: pose_cache[fid] for fid in kept},
    )


def fov_degrees(k: Intrinsics) -> float:
    """Horizontal field of view, for messages and sanity checks."""
    return math.degrees(2 * math.atan(k.width / (2 * k.fx)))
