"""Views drawn from points: detected by their pinholes, closed from the nearest dots."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from re0.evaluation.scannet import read_gt
from re0.masks.providers import OracleProvider
from re0.scene.config import ReadConfig, SourceConfig
from re0.scene.ply import read_ply
from re0.scene.point_render import (
    close_labels,
    close_view,
    front_source,
    render_points,
    thin_hole_share,
)
from re0.scene.readers import open_scene
from re0.scene.synth import SynthConfig, write_scene

K = np.array([[200.0, 0.0, 80.0], [0.0, 200.0, 60.0], [0.0, 0.0, 1.0]])


def _lattice(z: float, half: float, step: float) -> np.ndarray:
    g = np.arange(-half, half + 1e-9, step)
    x, y = np.meshgrid(g, g)
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=1)


def test_closing_takes_the_nearest_surface_through_the_pinholes() -> None:
    """A square 1 m away in front of a wall 2 m away, both drawn as sparse dots: the
    wall shows through the square's gaps. Closed, the square's pixels are the square
    (depth and colour) and the wall's the wall."""
    square = _lattice(1.0, 0.15, 0.02)
    wall = _lattice(2.0, 1.5, 0.02)
    points = np.concatenate([square, wall])
    colour = np.concatenate(
        [np.tile([250.0, 0, 0], (len(square), 1)), np.tile([0, 0, 250.0], (len(wall), 1))]
    )
    depth, image = render_points(points, colour, np.eye(4), K, (120, 160), np.zeros(len(points)))
    inside = (slice(40, 80), slice(60, 100))  # well inside the square's 60 x 60 pixels
    raw = depth[inside]
    assert (raw == 0).mean() > 0.2 and (raw > 1.5).mean() > 0.05  # pinholes, see-through dots
    assert thin_hole_share(depth) > 0.1

    closed_image, closed_depth, source = close_view(image.astype(np.uint8), depth, 6, 1.1)
    assert np.allclose(closed_depth[inside], 1.0, atol=0.01)
    assert (closed_image[inside] == [250, 0, 0]).all()
    far = (slice(0, 20), slice(0, 30))  # wall only
    assert np.allclose(closed_depth[far], 2.0, atol=0.05)
    assert (closed_image[far] == [0, 0, 250]).all()
    # Masks drawn on the raw view close the same way: the square's label fills it.
    labels = np.where(depth > 1.5, 2, np.where(depth > 0, 1, 0))
    closed_labels = close_labels(labels, source)
    assert (closed_labels[inside] == 1).all() and (closed_labels[far] == 2).all()
    assert np.array_equal(close_labels(labels[:60], source), labels[:60])  # another size


def test_the_border_closes_from_its_own_dots() -> None:
    """Pixels near the image border take a dot near them (the filters' fill value once
    overflowed, and every border pixel took the top-left pixel instead)."""
    depth = np.zeros((60, 80))
    depth[1::3, 1::3] = (
        2.0 + np.arange(20 * 27).reshape(20, 27)[: depth[1::3, 1::3].shape[0]] * 1e-3
    )
    h, w = depth.shape
    source = front_source(depth, 6, 1.1)
    sy, sx = np.divmod(source, w)
    y, x = np.divmod(np.arange(h * w), w)
    assert (depth.ravel()[source] > 0).all()  # every pixel from a dot
    assert (np.hypot(sy - y, sx - x) <= 6).all()  # and a dot near it


def test_a_dot_render_is_told_at_any_width() -> None:
    """The hole test's radius follows the image width: the same dots drawn at twice and
    four times the size (the focal length too: holes as many times wider) still read as
    drawn from points, a depth camera's frame at any size does not."""
    rng = np.random.default_rng(0)
    wall = np.c_[rng.uniform(-2, 2, (120000, 2)), np.full(120000, 2.0)]  # ~1.2 cm apart
    k640 = np.array([[577.0, 0.0, 319.5], [0.0, 577.0, 239.5], [0.0, 0.0, 1.0]])
    for scale in (0.5, 1, 2, 4):
        k = k640.copy()
        k[:2] *= scale
        shape = (int(480 * scale), int(640 * scale))
        depth, _ = render_points(wall, np.zeros((len(wall), 1)), np.eye(4), k, shape,
                                 np.zeros(len(wall)))  # fmt: skip
        assert thin_hole_share(depth) > ReadConfig().point_render_share, scale
        camera = np.full(shape, 2.0)
        camera[: shape[0] // 3, : shape[1] // 4] = 0.0  # a window
        assert thin_hole_share(camera) < 0.01, scale


def test_a_depth_cameras_holes_are_not_thin() -> None:
    """Shadows and glass leave blobs: a closing fills almost nothing."""
    depth = np.full((120, 160), 2.0)
    depth[30:70, 40:90] = 0.0  # a window
    depth[100:, :20] = 0.0  # out of range
    rng = np.random.default_rng(0)
    depth[rng.integers(0, 120, 40), rng.integers(0, 160, 40)] = 0.0  # a few dropouts
    assert thin_hole_share(depth) < 0.01


@pytest.fixture(scope="module")
def rooms(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A small synthetic room, and the same room with its views drawn again from a
    third of its cloud's points as dots (its cloud and poses kept)."""
    base = tmp_path_factory.mktemp("point_render")
    cfg = SynthConfig(seed=1, frames=12, color_size=(240, 320), depth_size=(240, 320))
    room = write_scene(base / "room", cfg)
    dots = base / "dots"
    shutil.copytree(room, dots)
    (dots / "room_vh_clean_2.ply").rename(dots / "dots_vh_clean_2.ply")
    (dots / "gt" / "room.txt").rename(dots / "gt" / "dots.txt")
    points, colours = read_ply(dots / "dots_vh_clean_2.ply")
    gt = read_gt(dots / "gt" / "dots.txt")
    k = np.loadtxt(room / "intrinsic" / "intrinsic_depth.txt")
    sub = slice(None, None, 3)
    # Colour and a ground-truth instance per point, drawn together (as the masks of a
    # scan published with its views would be).
    ids = np.unique(gt, return_inverse=True)[1].ravel() + 1
    values = np.concatenate([colours, ids[:, None]], axis=1).astype(np.float64)
    for pose_file in sorted((room / "pose").glob("*.txt")):
        depth, image = render_points(
            points[sub], values[sub], np.loadtxt(pose_file), k, (240, 320),
            np.zeros(len(points[sub])),
        )  # fmt: skip
        fid = pose_file.stem
        rgb, drawn = image[..., :3].astype(np.uint8), image[..., 3].astype(np.uint16)
        Image.fromarray(rgb).save(dots / "color" / f"{fid}.jpg", quality=95)
        mm = np.round(depth * 1000).astype(np.uint16)
        Image.fromarray(mm).save(dots / "depth" / f"{fid}.png")
        Image.fromarray(drawn).save(dots / "gt_masks" / f"{fid}.png")
    return room, dots


def _open(folder: Path, mode: str = "auto") -> tuple[object, list[str]]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scene = open_scene(folder, ReadConfig(frame_step=1, point_render=mode), SourceConfig())
    return scene, [str(w.message) for w in caught if "drawn from points" in str(w.message)]


def test_a_dot_rendered_scan_is_closed_once_found(rooms: tuple[Path, Path]) -> None:
    room, dots = rooms
    scene, said = _open(dots)
    assert len(said) == 1 and str(dots) in said[0]
    off, said_off = _open(dots, "off")
    assert not said_off
    fid = scene.frame_ids[5]
    closed, raw = scene.load_frame(fid), off.load_frame(fid)
    assert (raw.depth == 0).mean() > 0.15
    assert (closed.depth == 0).mean() < 0.5 * (raw.depth == 0).mean()
    # Where the raw view had a dot, nearer than anything around it, the closing kept it.
    assert np.isin(closed.depth[closed.depth > 0], raw.depth[raw.depth > 0]).all()


def test_masks_drawn_on_the_raw_views_are_closed_with_them(rooms: tuple[Path, Path]) -> None:
    """The scan's own ground-truth masks, drawn on the dotted views, come out closed
    like the views: an object's label reaches the pixels its closed depth covers."""
    _, dots = rooms
    scene, _ = _open(dots)
    off, _ = _open(dots, "off")
    fid = scene.frame_ids[5]
    closed, raw = (
        OracleProvider(scene)(scene.load_frame(fid)),
        OracleProvider(off)(off.load_frame(fid)),
    )
    frame = scene.load_frame(fid)
    assert (raw == 0).mean() > 0.15
    assert (closed == 0).mean() < 0.5 * (raw == 0).mean()
    # Where the closed view has depth, it has a mask (the two came from the same dots).
    assert (closed[frame.depth > 0] > 0).mean() > 0.97


def test_colour_of_another_size_is_taken_from_the_cloud(
    rooms: tuple[Path, Path], tmp_path: Path
) -> None:
    """A ScanNet-layout scan drawn from points: colour dots at twice the depth's size
    (their own pinholes, which no depth tells apart). Closed, every pixel with depth has
    the colour of the cloud point its dot was drawn from: the same colour as the scan
    whose colour was drawn with its depth, and nothing like the raw dotted colour."""
    _, dots = rooms
    big = tmp_path / "dotsc"
    shutil.copytree(dots, big)
    (big / "dots_vh_clean_2.ply").rename(big / "dotsc_vh_clean_2.ply")
    (big / "gt" / "dots.txt").rename(big / "gt" / "dotsc.txt")
    points, colours = read_ply(big / "dotsc_vh_clean_2.ply")
    k2 = np.loadtxt(big / "intrinsic" / "intrinsic_depth.txt")
    k2[:2, :3] *= 2
    k2[:2, 2] += 0.5
    np.savetxt(big / "intrinsic" / "intrinsic_color.txt", k2)
    sub = slice(None, None, 3)
    for pose_file in sorted((big / "pose").glob("*.txt")):
        _, rgb = render_points(points[sub], colours[sub].astype(np.float64),
                               np.loadtxt(pose_file), k2, (480, 640),
                               np.zeros(len(points[sub])))  # fmt: skip
        Image.fromarray(rgb.astype(np.uint8)).save(big / "color" / f"{pose_file.stem}.jpg")
    scene, said = _open(big)
    same, _ = _open(dots)
    raw, _ = _open(big, "off")
    assert len(said) == 1
    fid = scene.frame_ids[5]
    a, b, c = scene.load_frame(fid), same.load_frame(fid), raw.load_frame(fid)
    assert np.array_equal(a.depth, b.depth)  # the depth closes as before
    on = a.depth > 0
    # JPEG and the resampling to 240 x 320 blur both a little.
    diff = np.abs(a.color.astype(int) - b.color.astype(int))[on].mean()
    assert diff < 12
    assert np.abs(c.color.astype(int) - b.color.astype(int))[on].mean() > 3 * diff
    assert a.color_intrinsics == b.color_intrinsics  # the depth camera's


def test_a_depth_camera_scan_is_read_as_it_was(rooms: tuple[Path, Path]) -> None:
    room, _ = rooms
    scene, said = _open(room)
    assert not said
    off, _ = _open(room, "off")
    for fid in scene.frame_ids[::4]:
        a, b = scene.load_frame(fid), off.load_frame(fid)
        assert np.array_equal(a.depth, b.depth) and np.array_equal(a.color, b.color)


def test_point_render_setting_is_checked() -> None:
    with pytest.raises(Exception, match="point_render"):
        ReadConfig(point_render="sometimes")
