"""Object builders: one function per furniture class (table, chair, bed, cabinet,
bookshelf, desk, monitor, couch, lamps, nightstand, trash can, box, plant, door,
picture), each returning the parts of one randomly proportioned and textured object
in its object frame (origin on the floor under the footprint centre).
"""

from __future__ import annotations

import numpy as np

from re0.scene.synth.primitives import _box, _cyl, _Part


def _style(rng: np.random.Generator) -> tuple[float, float, float, float]:
    """A random surface texture: wood-like grain, checker, or mottled noise."""
    kind = rng.integers(3)
    scale = float(rng.uniform(0.06, 0.2))
    if kind == 0:
        return (0.06, 0.14, 0.0, scale)
    if kind == 1:
        return (0.05, 0.0, 0.16, scale)
    return (0.2, 0.0, 0.0, scale)


def _table(
    rng: np.random.Generator, length: float, width: float, height: float, color: np.ndarray
) -> list[_Part]:
    tex = _style(rng)
    top = float(rng.uniform(0.03, 0.05))
    leg = float(rng.uniform(0.04, 0.06))
    parts = [_box((0, 0, height - top / 2), (length, width, top), color, tex)]
    lx, ly, lh = length / 2 - 0.05 - leg / 2, width / 2 - 0.05 - leg / 2, height - top
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(_box((sx * lx, sy * ly, lh / 2), (leg, leg, lh), color * 0.75, tex))
    return parts


def _chair(rng: np.random.Generator, color: np.ndarray) -> tuple[list[_Part], float]:
    """A chair facing +y; returns its parts and seat depth."""
    tex = _style(rng)
    sw, sd = float(rng.uniform(0.42, 0.48)), float(rng.uniform(0.42, 0.48))
    sh, st = float(rng.uniform(0.44, 0.48)), 0.04
    bh, bt = float(rng.uniform(0.38, 0.48)), 0.04
    leg = 0.035
    parts = [
        _box((0, 0, sh - st / 2), (sw, sd, st), color, tex),
        _box((0, -sd / 2 + bt / 2, sh + bh / 2), (sw, bt, bh), color * 0.9, tex),
    ]
    for sx in (-1, 1):
        for sy in (-1, 1):
            c = (sx * (sw / 2 - leg / 2), sy * (sd / 2 - leg / 2), (sh - st) / 2)
            parts.append(_box(c, (leg, leg, sh - st), color * 0.6, tex))
    return parts, sd


def _office_chair(rng: np.random.Generator, color: np.ndarray) -> list[_Part]:
    tex = _style(rng)
    sh = float(rng.uniform(0.46, 0.52))
    sw = float(rng.uniform(0.46, 0.52))
    dark = np.array([0.15, 0.15, 0.17])
    return [
        _cyl(0, 0, 0.0, 0.06, 0.3, dark, (0.05, 0, 0, 0.05)),
        _cyl(0, 0, 0.06, sh - 0.07, 0.03, dark * 1.5, (0.05, 0, 0, 0.05)),
        _box((0, 0, sh - 0.035), (sw, sw, 0.07), color, tex),
        _box((0, -sw / 2 + 0.03, sh + 0.08 + 0.25), (sw * 0.95, 0.06, 0.5), color * 0.85, tex),
    ]


def _bed(
    rng: np.random.Generator, length: float, width: float, head: int, color: np.ndarray
) -> list[_Part]:
    tex = _style(rng)
    sheet = np.clip(color * 0.5 + 0.45, 0, 1)  # bedding: a light tint of the frame colour
    hb = 0.06
    hh = float(rng.uniform(0.75, 0.9))  # headboard: low, so that it hides little behind it
    return [
        _box((0, 0, 0.15), (length, width, 0.3), color, tex),
        _box((0, 0, 0.4), (length - 0.06, width - 0.04, 0.2), sheet, (0.1, 0, 0, 0.05)),
        _box((head * (length / 2 - hb / 2), 0, hh / 2), (hb, width + 0.02, hh), color * 0.8, tex),
    ]


def _cabinet(
    rng: np.random.Generator, w: float, d: float, h: float, color: np.ndarray
) -> list[_Part]:
    tex = _style(rng)
    parts = [_box((0, -0.01, h / 2), (w, d - 0.02, h), color, tex)]
    door_w = (w - 0.03) / 2
    for sx in (-1, 1):
        cx = sx * (door_w / 2 + 0.005)
        parts.append(
            _box((cx, d / 2 - 0.01, h / 2 + 0.02), (door_w, 0.02, h - 0.1), color * 1.1, tex)
        )
        parts.append(
            _box((sx * 0.04, d / 2 + 0.005, h * 0.6), (0.02, 0.02, 0.12), np.full(3, 0.8), tex)
        )
    return parts


def _bookshelf(
    rng: np.random.Generator, w: float, d: float, h: float, color: np.ndarray
) -> list[_Part]:
    tex = _style(rng)
    t = 0.025
    parts = [
        _box((-w / 2 + t / 2, 0, h / 2), (t, d, h), color, tex),
        _box((w / 2 - t / 2, 0, h / 2), (t, d, h), color, tex),
        _box((0, 0, h - t / 2), (w - 2 * t, d, t), color, tex),
        _box((0, 0, 0.05), (w - 2 * t, d, 0.1), color * 0.8, tex),
        _box((0, -d / 2 + 0.005, h / 2), (w - 2 * t, 0.01, h - 0.02), color * 0.6, tex),
    ]
    n_shelves = int(rng.integers(3, 6))
    for k in range(1, n_shelves):
        z = 0.1 + (h - 0.1) * k / n_shelves
        parts.append(_box((0, 0.005, z), (w - 2 * t, d - 0.01, t), color * 0.95, tex))
    return parts


def _desk(rng: np.random.Generator, w: float, d: float, h: float, color: np.ndarray) -> list[_Part]:
    tex = _style(rng)
    t = 0.03
    dw = float(rng.uniform(0.35, 0.45))
    side = 1 if rng.random() < 0.5 else -1
    return [
        _box((0, 0, h - t / 2), (w, d, t), color, tex),
        _box((-side * (w / 2 - 0.015), 0, (h - t) / 2), (0.03, d - 0.02, h - t), color * 0.8, tex),
        _box((side * (w / 2 - dw / 2), 0, (h - t) / 2), (dw, d - 0.02, h - t), color * 0.9, tex),
        _box((0, -d / 2 + 0.06, (h - t) * 0.6), (w - 0.1, 0.02, (h - t) * 0.6), color * 0.7, tex),
    ]


def _monitor(rng: np.random.Generator, color: np.ndarray) -> list[_Part]:
    w = float(rng.uniform(0.5, 0.62))
    sh = float(rng.uniform(0.3, 0.36))
    tex = (0.04, 0.0, 0.0, 0.05)
    screen = np.array([0.05, 0.06, 0.09])
    return [
        _box((0, 0, 0.01), (0.22, 0.16, 0.02), color * 0.6, tex),
        _box((0, -0.03, 0.02 + 0.06), (0.05, 0.03, 0.12), color * 0.6, tex),
        _box((0, 0, 0.12 + sh / 2), (w, 0.035, sh), color, tex),
        _box((0, 0.018, 0.12 + sh / 2), (w - 0.03, 0.004, sh - 0.03), screen, tex),
    ]


def _couch(rng: np.random.Generator, length: float, d: float, color: np.ndarray) -> list[_Part]:
    tex = _style(rng)
    arm = float(rng.uniform(0.14, 0.2))
    seat_h, back_h, arm_h = 0.42, float(rng.uniform(0.8, 0.9)), float(rng.uniform(0.58, 0.66))
    inner = length - 2 * arm
    parts = [
        _box((0, 0, 0.15), (length, d, 0.3), color * 0.8, tex),
        _box((0, -d / 2 + 0.1, (back_h + 0.3) / 2), (inner, 0.2, back_h - 0.3), color, tex),
        _box((-length / 2 + arm / 2, 0, arm_h / 2), (arm, d, arm_h), color * 0.9, tex),
        _box((length / 2 - arm / 2, 0, arm_h / 2), (arm, d, arm_h), color * 0.9, tex),
    ]
    n = 2 if inner < 1.5 else 3
    cw = inner / n
    for k in range(n):
        cx = -inner / 2 + cw * (k + 0.5)
        parts.append(
            _box(
                (cx, 0.1, (0.3 + seat_h) / 2), (cw - 0.01, d - 0.2, seat_h - 0.3), color * 1.1, tex
            )
        )
    return parts


def _floor_lamp(rng: np.random.Generator, color: np.ndarray) -> list[_Part]:
    h = float(rng.uniform(1.35, 1.6))
    r = float(rng.uniform(0.16, 0.21))
    metal = np.array([0.25, 0.25, 0.27])
    tex = (0.05, 0.0, 0.0, 0.05)
    return [
        _cyl(0, 0, 0.0, 0.03, 0.15, metal, tex),
        _cyl(0, 0, 0.03, h - 0.3, 0.015, metal, tex),
        _cyl(0, 0, h - 0.3, h, r, color, (0.08, 0.1, 0.0, 0.04)),
    ]


def _table_lamp(rng: np.random.Generator, color: np.ndarray) -> list[_Part]:
    h = float(rng.uniform(0.38, 0.48))
    r = float(rng.uniform(0.1, 0.14))
    tex = (0.05, 0.0, 0.0, 0.05)
    return [
        _cyl(0, 0, 0.0, 0.03, 0.08, color * 0.5, tex),
        _cyl(0, 0, 0.03, h - 0.18, 0.015, color * 0.5, tex),
        _cyl(0, 0, h - 0.18, h, r, color, (0.08, 0.1, 0.0, 0.04)),
    ]


def _nightstand(
    rng: np.random.Generator, w: float, d: float, h: float, color: np.ndarray
) -> list[_Part]:
    tex = _style(rng)
    parts = [_box((0, -0.01, h / 2), (w, d - 0.02, h), color, tex)]
    dh = (h - 0.08) / 2
    for k in range(2):
        z = 0.04 + dh * (k + 0.5)
        parts.append(_box((0, d / 2 - 0.01, z), (w - 0.04, 0.02, dh - 0.02), color * 1.12, tex))
    return parts


def _trash_can(rng: np.random.Generator, color: np.ndarray) -> list[_Part]:
    r = float(rng.uniform(0.13, 0.18))
    h = float(rng.uniform(0.35, 0.5))
    tex = _style(rng)
    # An open bin: a dark disc just below the rim reads as the inside from above.
    return [
        _cyl(0, 0, 0.0, h, r, color, tex),
        _cyl(0, 0, h, h + 0.004, r - 0.012, color * 0.3, (0.05, 0, 0, 0.05)),
    ]


def _cardboard(
    rng: np.random.Generator, size: tuple[float, float, float], color: np.ndarray
) -> list[_Part]:
    tape = np.clip(color * 0.6 + 0.35, 0, 1)
    tex = (0.12, 0.0, 0.0, 0.06)
    return [
        _box((0, 0, size[2] / 2), size, color, tex),
        _box((0, 0, size[2] + 0.002), (0.05, size[1] + 0.004, 0.004), tape, tex),
    ]


def _plant(rng: np.random.Generator, color: np.ndarray) -> list[_Part]:
    r = float(rng.uniform(0.12, 0.16))
    ph = float(rng.uniform(0.25, 0.35))
    fh = float(rng.uniform(0.35, 0.55))
    pot = np.array([0.7, 0.38, 0.25])
    leaves = np.clip(color * 0.4 + np.array([0.05, 0.35, 0.08]), 0, 1)
    tex = (0.35, 0.0, 0.0, 0.08)
    return [
        _cyl(0, 0, 0.0, ph, r, pot, (0.08, 0.0, 0.0, 0.05)),
        _cyl(0, 0, ph, ph + fh, r * 1.7, leaves, tex),
        _cyl(0, 0, ph + fh, ph + fh * 1.35, r * 1.1, leaves * 0.85, tex),
    ]


def _door(rng: np.random.Generator, color: np.ndarray) -> tuple[list[_Part], float]:
    w = float(rng.uniform(0.82, 0.95))
    h = float(rng.uniform(2.0, 2.1))
    tex = _style(rng)
    side = 1 if rng.random() < 0.5 else -1
    return [
        _box((0, 0.02, h / 2), (w, 0.04, h), color, tex),
        _box((side * (w / 2 - 0.08), 0.05, 1.0), (0.12, 0.03, 0.03), np.full(3, 0.75), tex),
    ], w


def _picture(rng: np.random.Generator, color: np.ndarray) -> tuple[list[_Part], float, float]:
    w = float(rng.uniform(0.4, 0.9))
    h = float(rng.uniform(0.3, 0.7))
    frame = np.clip(color * 0.35, 0, 1)
    canvas = np.clip(1.0 - color * 0.6, 0, 1)  # contrasts with the frame
    return (
        [
            _box((0, 0.0125, 0), (w, 0.025, h), frame, (0.05, 0, 0, 0.05)),
            _box((0, 0.027, 0), (w - 0.08, 0.004, h - 0.08), canvas, (0.15, 0.0, 0.25, 0.06)),
        ],
        w,
        h,
    )
