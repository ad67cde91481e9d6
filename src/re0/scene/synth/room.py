"""Room layout: colour palettes, the wall frames, rejection sampling of furniture
groups on the floor plan (:class:`_Layout`, :func:`_layout`), and the primitive
table and instance list of the furnished room (:func:`_room_table`: floor = 1,
walls 2..5, then the objects).
"""

from __future__ import annotations

import math

import numpy as np

from re0.scene.synth.config import CLASS_NAMES, SynthObject
from re0.scene.synth.furniture import (
    _bed,
    _bookshelf,
    _cabinet,
    _cardboard,
    _chair,
    _couch,
    _desk,
    _door,
    _floor_lamp,
    _monitor,
    _nightstand,
    _office_chair,
    _picture,
    _plant,
    _table,
    _table_lamp,
    _trash_can,
)
from re0.scene.synth.primitives import _BOX, _box, _Obj, _place, _Placed, _PrimTable


def _palette(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """``n`` distinct colours: golden-ratio hue steps, so consecutive ones differ most."""
    h0 = float(rng.random())
    out = []
    for i in range(n):
        hue = (h0 + 0.618034 * i) % 1.0
        sat = float(rng.uniform(0.35, 0.8))
        val = float(rng.uniform(0.45, 0.9))
        k = (np.array([5.0, 3.0, 1.0]) + hue * 6.0) % 6.0
        rgb = val - val * sat * np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)
        out.append(rgb)
    return out


def _wall_frames(width: float, depth: float) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Per wall: origin, direction along the wall (x of the group frame) and length.

    A group's y axis points into the room; frames are right-handed with z up.
    """
    return [
        (np.array([0.0, 0.0]), np.array([1.0, 0.0]), width),
        (np.array([width, 0.0]), np.array([0.0, 1.0]), depth),
        (np.array([width, depth]), np.array([-1.0, 0.0]), width),
        (np.array([0.0, depth]), np.array([0.0, -1.0]), depth),
    ]


class _Layout:
    """Rejection sampling of object groups on the floor plan (axis-aligned footprints)."""

    def __init__(self, width: float, depth: float, rng: np.random.Generator) -> None:
        self.width, self.depth, self.rng = width, depth, rng
        self.placed: list[_Placed] = []
        self.blocked: list[np.ndarray] = []  # footprints kept free (door swing)

    def fits(self, items: list[_Placed], margin: float = 0.06) -> bool:
        for it in items:
            x0, x1, y0, y1 = it.aabb[:4]
            if x0 < 0.0 or y0 < 0.0 or x1 > self.width or y1 > self.depth:
                return False
            for other in [p.aabb for p in self.placed] + self.blocked:
                if (
                    x0 < other[1] + margin
                    and other[0] < x1 + margin
                    and y0 < other[3] + margin
                    and other[2] < y1 + margin
                ):
                    return False
        return True

    def on_wall(self, group: list[_Obj], span: float, tries: int = 60) -> list[_Placed] | None:
        """Place a group (x in [0, span] along a wall, y into the room) on some wall."""
        frames = _wall_frames(self.width, self.depth)
        for w in self.rng.permutation(4):
            origin, ex, length = frames[int(w)]
            if span > length - 0.1:
                continue
            yaw = math.atan2(ex[1], ex[0])
            for _ in range(tries):
                s = float(self.rng.uniform(0.05, length - span - 0.05))
                o = origin + s * ex
                items = [_place(obj, float(o[0]), float(o[1]), yaw) for obj in group]
                if self.fits(items):
                    self.placed += items
                    return items
        return None


def _layout(
    rng: np.random.Generator,
    width: float,
    depth: float,
    clutter: np.random.Generator | None = None,
) -> list[_Placed]:
    """Furnish the room: wall groups first, then the dining set, door, extras, pictures;
    with ``clutter`` (its own random stream, so the room around stays the same) small
    things on and beside the furniture too (:func:`_clutter_lounge`, :func:`_place_shoes`)."""
    pal = iter(_palette(rng, 40))
    lay = _Layout(width, depth, rng)
    u = rng.uniform

    def jitter(a: float = 0.06) -> float:
        return float(u(-a, a))

    groups: list[tuple[list[_Obj], float]] = []

    # Sleeping corner: bed along the wall, nightstand at its head with a lamp, a pillow.
    length, bw = float(u(1.9, 2.05)), float(u(0.9, 1.25))
    nw, nd, nh = float(u(0.4, 0.5)), float(u(0.35, 0.42)), float(u(0.5, 0.6))
    head = -1 if rng.random() < 0.5 else 1
    bed_x = nw + 0.03 + length / 2 if head < 0 else length / 2
    ns_x = nw / 2 if head < 0 else length + 0.03 + nw / 2
    bed = _Obj(11, _bed(rng, length, bw, head, next(pal)), bed_x, 0.03 + bw / 2)
    pw = min(0.65, bw - 0.25)
    pillow = _Obj(
        13,
        [_box((0, 0, 0.06), (0.36, pw, 0.12), next(pal), (0.1, 0, 0.0, 0.05))],
        bed_x + head * (length / 2 - 0.3),
        0.03 + bw / 2 + jitter(0.05),
        0.5,
        jitter(0.15),
    )
    stand = _Obj(34, _nightstand(rng, nw, nd, nh, next(pal)), ns_x, 0.03 + nd / 2)
    lamp = _Obj(28, _table_lamp(rng, next(pal)), ns_x + jitter(0.05), 0.03 + nd / 2, nh)
    groups.append(([bed, pillow, stand, lamp], nw + 0.03 + length))

    # Lounge: couch with a floor lamp beside it and a coffee table in front.
    cl, cd = float(u(1.7, 2.0)), float(u(0.8, 0.9))
    couch = _Obj(6, _couch(rng, cl, cd, next(pal)), 0.45 + cl / 2, 0.03 + cd / 2)
    flamp = _Obj(28, _floor_lamp(rng, next(pal)), 0.2, 0.25)
    tl, tw = float(u(0.8, 1.1)), float(u(0.45, 0.55))
    ct_h = float(u(0.38, 0.45))
    ctable = _Obj(
        24,
        _table(rng, tl, tw, ct_h, next(pal)),
        0.45 + cl / 2 + jitter(0.1),
        0.03 + cd + float(u(0.3, 0.4)) + tw / 2,
        0.0,
        jitter(0.08),
    )
    lounge = [couch, flamp, ctable]
    if clutter is not None:
        lounge += _clutter_lounge(clutter, couch, cl, cd, ctable, ct_h)
    groups.append((lounge, 0.45 + cl))

    # Work corner: desk, monitor, office chair in front of it, a bin beside it.
    dw, dd, dh = float(u(1.1, 1.4)), float(u(0.6, 0.7)), float(u(0.73, 0.77))
    desk = _Obj(9, _desk(rng, dw, dd, dh, next(pal)), dw / 2, 0.03 + dd / 2)
    monitor = _Obj(19, _monitor(rng, next(pal)), dw / 2 + jitter(0.15), 0.03 + 0.2, dh)
    chair = _Obj(
        10,
        _office_chair(rng, next(pal)),
        dw / 2 + jitter(0.2),
        dd + float(u(0.2, 0.35)),
        0.0,
        math.pi + jitter(0.4),
    )
    trash = _Obj(56, _trash_can(rng, next(pal)), dw + 0.25, 0.25)
    groups.append(([desk, monitor, chair, trash], dw + 0.45))

    # Storage: two cabinets side by side (touching), then a bookshelf.
    cw, cdp, ch = float(u(0.5, 0.65)), float(u(0.42, 0.5)), float(u(0.8, 1.0))
    cab1 = _Obj(7, _cabinet(rng, cw, cdp, ch, next(pal)), cw / 2, 0.03 + cdp / 2)
    cab2 = _Obj(7, _cabinet(rng, cw, cdp, ch, next(pal)), cw * 1.5 + 0.005, 0.03 + cdp / 2)
    gap = float(u(0.1, 0.3))
    sw, sd, sh = float(u(0.7, 0.95)), float(u(0.28, 0.36)), float(u(1.6, 1.95))
    shelf = _Obj(18, _bookshelf(rng, sw, sd, sh, next(pal)), 2 * cw + gap + sw / 2, 0.03 + sd / 2)
    groups.append(([cab1, cab2, shelf], 2 * cw + gap + sw))

    # Big groups first: they are the hardest to fit.
    groups.sort(key=lambda g: -g[1])
    for group, span in groups:
        lay.on_wall(group, span)

    # Dining set in the middle: table, chairs pushed in (touching it), a box on top.
    for n_chairs in (4, 3, 2, 0):
        tl, tw, th = float(u(1.1, 1.45)), float(u(0.78, 0.95)), float(u(0.72, 0.77))
        objs = [_Obj(4, _table(rng, tl, tw, th, next(pal)))]
        spots = [(0.0, -1.0, 0.0), (0.0, 1.0, math.pi), (-1.0, 0.0, -math.pi / 2)]
        spots.append((1.0, 0.0, math.pi / 2))
        for sx, sy, yaw in spots[:n_chairs]:
            parts, sd = _chair(rng, next(pal))
            tuck = float(u(0.05, 0.12))  # the seat's front slides under the table top
            cx = sx * (tl / 2 + sd / 2 - tuck) + jitter(0.03)
            cy = sy * (tw / 2 + sd / 2 - tuck) + jitter(0.03)
            objs.append(_Obj(2, parts, cx, cy, 0.0, yaw + jitter(0.12)))
        bs = (float(u(0.2, 0.35)), float(u(0.2, 0.3)), float(u(0.12, 0.25)))
        objs.append(
            _Obj(
                26,
                _cardboard(rng, bs, next(pal)),
                jitter(tl / 2 - 0.25),
                jitter(tw / 2 - 0.2),
                th,
                jitter(0.6),
            )
        )
        done = False
        for _ in range(80):
            yaw = (0.0 if width >= depth else math.pi / 2) + jitter(0.15)
            if rng.random() < 0.25:
                yaw += math.pi / 2
            cx, cy = width / 2 + jitter(0.5), depth / 2 + jitter(0.4)
            items = [_place(o, cx, cy, yaw) for o in objs]
            if lay.fits(items):
                lay.placed += items
                done = True
                break
        if done:
            break

    frames = _wall_frames(width, depth)

    # Door: flat on a wall, with its swing area kept free of other objects.
    parts, dwid = _door(rng, next(pal))
    for _ in range(200):
        w = int(rng.integers(4))
        origin, ex, length = frames[w]
        s = float(u(0.1 + dwid / 2, length - 0.1 - dwid / 2))
        o = origin + s * ex
        yaw = math.atan2(ex[1], ex[0])
        item = _place(_Obj(5, parts), float(o[0]), float(o[1]), yaw)
        swing = _place(
            _Obj(0, [_box((0, 0.45, 0.5), (dwid, 0.9, 1.0), np.zeros(3), (0, 0, 0, 1))]),
            float(o[0]),
            float(o[1]),
            yaw,
        )
        if lay.fits([swing], margin=0.02):
            lay.placed.append(item)
            lay.blocked.append(swing.aabb)
            break

    # Extras near the walls: a stack of two boxes (touching), a plant.
    b1 = (float(u(0.35, 0.55)), float(u(0.3, 0.45)), float(u(0.25, 0.4)))
    b2 = (b1[0] * float(u(0.6, 0.85)), b1[1] * float(u(0.6, 0.85)), float(u(0.15, 0.3)))
    box1 = _Obj(26, _cardboard(rng, b1, next(pal)), 0.0, 0.0)
    box2 = _Obj(
        26, _cardboard(rng, b2, next(pal)), jitter(0.04), jitter(0.04), b1[2] + 0.004, jitter(0.3)
    )
    plant = _Obj(40, _plant(rng, next(pal)))
    for group, reach in (([box1, box2], 0.3), ([plant], 0.3)):
        for _ in range(200):
            w = int(rng.integers(4))
            origin, ex, length = frames[w]
            s = float(u(0.3, length - 0.3))
            o = origin + s * ex + np.array([-ex[1], ex[0]]) * float(u(0.3, 0.3 + reach))
            yaw = math.atan2(ex[1], ex[0]) + jitter(0.3)
            items = [_place(obj, float(o[0]), float(o[1]), yaw) for obj in group]
            if lay.fits(items):
                lay.placed += items
                break

    if clutter is not None:
        _place_shoes(clutter, lay, frames)

    # Pictures: on a wall above whatever is lower than them.
    for _ in range(2):
        parts, pw, ph = _picture(rng, next(pal))
        for _ in range(200):
            w = int(rng.integers(4))
            origin, ex, length = frames[w]
            s = float(u(0.1 + pw / 2, length - 0.1 - pw / 2))
            zc = float(u(1.35, 1.75))
            o = origin + s * ex
            yaw = math.atan2(ex[1], ex[0])
            item = _place(_Obj(15, parts, 0.0, 0.0, zc), float(o[0]), float(o[1]), yaw)
            x0, x1, y0, y1 = item.aabb[:4]
            clash = any(
                x0 < b[1] + 0.05
                and b[0] < x1 + 0.05
                and y0 < b[3] + 0.3
                and b[2] < y1 + 0.3
                and b[5] > zc - ph / 2 - 0.1
                for b in [p.aabb for p in lay.placed]
            )
            if not clash:
                lay.placed.append(item)
                break
    return lay.placed


def _clutter_lounge(
    rng: np.random.Generator, couch: _Obj, cl: float, cd: float, ctable: _Obj, ct_h: float
) -> list[_Obj]:
    """Two pillows against the couch's back (half the time in the couch's own fabric, as
    often in real living rooms, else a colour of their own) and a book on the coffee
    table: small objects lying on larger ones."""
    pal = _palette(rng, 4)
    fabric = couch.parts[1].color
    out = []
    for side in (-1.0, 1.0):
        same = rng.random() < 0.5
        color = np.clip(fabric * rng.uniform(1.05, 1.2), 0, 1) if same else pal[int(side > 0)]
        size = (float(rng.uniform(0.38, 0.45)), 0.14, float(rng.uniform(0.34, 0.42)))
        part = _box((0, 0, size[2] / 2), size, color, (0.1, 0, 0.0, 0.05))
        x = couch.x + side * (cl / 2 - 0.45) + float(rng.uniform(-0.05, 0.05))
        y = couch.y - cd / 2 + 0.28
        out.append(_Obj(13, [part], x, y, 0.42, float(rng.uniform(-0.15, 0.15))))
    size = (float(rng.uniform(0.2, 0.26)), float(rng.uniform(0.15, 0.19)), 0.035)
    book = _box((0, 0, size[2] / 2), size, pal[2], (0.05, 0.0, 0.0, 0.05))
    bx = ctable.x + float(rng.uniform(-0.2, 0.2))
    out.append(_Obj(22, [book], bx, ctable.y, ct_h, float(rng.uniform(-0.6, 0.6))))
    return out


def _place_shoes(
    rng: np.random.Generator, lay: _Layout, frames: list[tuple[np.ndarray, np.ndarray, float]]
) -> None:
    """A pair of shoes on the floor near a wall: two small, dark objects side by side
    (none where no free spot is found, as for the other extras)."""
    dark = _palette(rng, 1)[0] * 0.35
    pair = []
    for side in (-1.0, 1.0):
        parts = [
            _box((0, 0, 0.01), (0.1, 0.28, 0.02), np.full(3, 0.85), (0.03, 0, 0, 0.05)),
            _box((0, -0.04, 0.05), (0.095, 0.2, 0.06), dark, (0.08, 0, 0, 0.05)),
            _box((0, 0.03, 0.085), (0.09, 0.1, 0.05), dark * 0.9, (0.08, 0, 0, 0.05)),
        ]
        pair.append(_Obj(63, parts, side * 0.065, 0.0, 0.0, float(rng.uniform(-0.1, 0.1))))
    for _ in range(200):
        origin, ex, length = frames[int(rng.integers(4))]
        o = origin + float(rng.uniform(0.4, length - 0.4)) * ex
        o = o + np.array([-ex[1], ex[0]]) * float(rng.uniform(0.25, 0.6))
        yaw = math.atan2(ex[1], ex[0]) + float(rng.uniform(-0.5, 0.5))
        items = [_place(obj, float(o[0]), float(o[1]), yaw) for obj in pair]
        if lay.fits(items, margin=0.04):
            lay.placed += items
            return


def _room_table(
    rng: np.random.Generator, width: float, depth: float, height: float, placed: list[_Placed]
) -> tuple[_PrimTable, list[SynthObject]]:
    """Primitive arrays and the instance list: floor = 1, walls 2..5, then the objects."""
    t = 0.1
    floor_color = _palette(rng, 1)[0] * 0.6 + 0.15
    wall_base = np.clip(_palette(rng, 1)[0] * 0.25 + 0.6, 0, 1)
    floor_tex = (0.08, 0.0, 0.18, float(rng.uniform(0.3, 0.6)))
    rows: list[tuple[int, np.ndarray, np.ndarray, np.ndarray, int, np.ndarray, tuple]] = []
    eye = np.eye(3)
    rows.append(
        (
            _BOX,
            np.array([width / 2, depth / 2, -t / 2]),
            eye,
            np.array([width / 2, depth / 2, t / 2]),
            1,
            floor_color,
            floor_tex,
        )
    )
    # The ceiling closes the room for the ray caster but is no instance (id 0): the
    # trajectory never looks up enough to see it.
    rows.append(
        (
            _BOX,
            np.array([width / 2, depth / 2, height + t / 2]),
            eye,
            np.array([width / 2, depth / 2, t / 2]),
            0,
            np.full(3, 0.9),
            (0.0, 0.0, 0.0, 1.0),
        )
    )
    walls = [
        (np.array([-t / 2, depth / 2, height / 2]), np.array([t / 2, depth / 2, height / 2])),
        (
            np.array([width + t / 2, depth / 2, height / 2]),
            np.array([t / 2, depth / 2, height / 2]),
        ),
        (np.array([width / 2, -t / 2, height / 2]), np.array([width / 2, t / 2, height / 2])),
        (
            np.array([width / 2, depth + t / 2, height / 2]),
            np.array([width / 2, t / 2, height / 2]),
        ),
    ]
    for k, (c, h) in enumerate(walls):
        # Each wall its own slightly different paint, so walls meet at visible seams.
        shade = wall_base * float(rng.uniform(0.85, 1.05)) + rng.uniform(-0.04, 0.04, 3)
        rows.append((_BOX, c, eye, h, 2 + k, np.clip(shade, 0, 1), (0.07, 0.0, 0.0, 0.05)))
    objects = [SynthObject(1, 3, CLASS_NAMES[3])]
    objects += [SynthObject(2 + k, 1, CLASS_NAMES[1]) for k in range(4)]
    for obj in placed:
        inst = len(objects) + 1
        objects.append(SynthObject(inst, obj.class_id, CLASS_NAMES[obj.class_id]))
        for kind, center, rot, half, color, tex in obj.prims:
            rows.append((kind, center, rot, half, inst, color, tex))
    table = _PrimTable(
        kind=np.array([r[0] for r in rows], dtype=np.int8),
        center=np.array([r[1] for r in rows], dtype=np.float32),
        rot=np.array([r[2] for r in rows], dtype=np.float32),
        half=np.array([r[3] for r in rows], dtype=np.float32),
        instance=np.array([r[4] for r in rows], dtype=np.int32),
        color=np.array([r[5] for r in rows], dtype=np.float32),
        tex=np.array([r[6] for r in rows], dtype=np.float32),
        salt=(np.arange(len(rows), dtype=np.uint32) + np.uint32(1)) * np.uint32(0x27D4EB2F),
    )
    return table, objects
