"""Random indoor scenes: a room (floor, four walls, ceiling) with furniture and tabletop objects.

World frame: metres, z up, the room is the box [0, Lx] x [0, Ly] x [0, H] (floor at z = 0). Geometry is made
of analytic primitives only: yawed boxes (furniture parts, slabs, posters, doors, books) and vertical
cylinders (pots, cups, cans, lamps); every face carries a texture-mapped material.

Layout: wall furniture stands in a band along the walls (at most ``WALL_BAND`` deep, kept out of the
corners), a central group (table, chairs, rug) stays inside the room shrunk by ``CENTRE_MARGIN``; the band in
between is free for the camera (see trajectory.py). Tabletop objects sit on the tops of tables, desks and
cabinets.
"""

from __future__ import annotations

import math

import numpy as np

from grip.data.synth import textures as tx
from grip.data.synth.clutter import add_clutter
from grip.data.synth.parts import (
    CAMERA_CLEARANCE,
    CENTRE_MARGIN,
    CORNER,
    WALL_BAND,
    Builder,
    Footprint,
    Light,
    Material,
    Scene,
    WallFrame,
    chair,
    lying_book,
    rot2,
    wall_segments,
)


def _front_mats(face: int, body: int) -> tuple[int, int, int, int, int, int]:
    """Materials with ``face`` on the local +y face (the one looking into the room) and ``body`` elsewhere."""
    return (body, body, face, body, body, body)


# ----------------------------------------------------------------------------- furniture
def _cabinet(b: Builder, w: WallFrame, a0: float, width: float) -> None:
    r = b.rng
    d = r.uniform(0.4, 0.55)
    h = r.uniform(0.7, 1.0)
    body = b.material("furniture", scale=(0.5, 1.0))
    front = b.material(r.choice(["furniture", "object"]), mode="fit" if r.uniform() < 0.5 else "tile")
    w.box(a0 + width / 2, d / 2, h / 2, width / 2, d / 2, h / 2, _front_mats(front, body), "cabinet")
    w.footprint(a0 + width / 2, d / 2, width / 2, d / 2, h)
    w.support(a0 + width / 2, d / 2, width / 2, d / 2, h)


def _bookshelf(b: Builder, w: WallFrame, a0: float, width: float) -> None:
    r = b.rng
    d = r.uniform(0.28, 0.4)
    h = r.uniform(1.5, 2.1)
    body = b.material("furniture", scale=(0.5, 1.0))
    front = b.mat(Material(b.pick("shelf"), b.tint(False), "fit", 1.0))
    w.box(a0 + width / 2, d / 2, h / 2, width / 2, d / 2, h / 2, _front_mats(front, body), "bookshelf")
    w.footprint(a0 + width / 2, d / 2, width / 2, d / 2, h)
    b.interest.append(np.append(w.xy(a0 + width / 2, d), h * 0.5))


def _desk(b: Builder, w: WallFrame, a0: float, width: float) -> None:
    r = b.rng
    d = r.uniform(0.55, 0.65)
    h = r.uniform(0.72, 0.77)
    top_t = r.uniform(0.025, 0.045)
    mat = b.material("furniture", scale=(0.5, 1.0))
    leg = b.material("furniture", scale=(0.3, 0.6))
    w.box(a0 + width / 2, d / 2, h - top_t / 2, width / 2, d / 2, top_t / 2, mat, "desk-top")
    lw = r.uniform(0.025, 0.04)
    for sa in (a0 + lw + 0.02, a0 + width - lw - 0.02):
        for sn in (lw + 0.02, d - lw - 0.02):
            w.box(sa, sn, (h - top_t) / 2, lw, lw, (h - top_t) / 2, leg, "leg")
    w.footprint(a0 + width / 2, d / 2, width / 2, d / 2, h)
    if r.uniform() < 0.6 and width > 0.9:  # a monitor with a picture on its screen
        mw, mh = r.uniform(0.45, 0.6), r.uniform(0.28, 0.36)
        am = a0 + r.uniform(mw / 2 + 0.05, width - mw / 2 - 0.05)
        frame = b.mat(Material(b.pick("furniture"), (0.15, 0.15, 0.16), "tile", 0.5))
        screen = b.mat(
            Material(b.pick("poster"), b.tint(False), "fit", 1.0, emissive=float(r.uniform(0.5, 0.9)))
        )
        w.box(am, 0.12, h + 0.08, 0.04, 0.03, 0.08, frame, "stand")
        w.box(am, 0.17, h + 0.14 + mh / 2, mw / 2, 0.02, mh / 2, _front_mats(screen, frame), "monitor")
        b.interest.append(np.append(w.xy(am, 0.2), h + 0.14 + mh / 2))
        w.support(a0 + width / 2, d * 0.7, width / 2 - 0.05, d * 0.25, h)
    else:
        w.support(a0 + width / 2, d / 2, width / 2, d / 2, h)


def _sofa(b: Builder, w: WallFrame, a0: float, width: float) -> None:
    r = b.rng
    d = r.uniform(0.6, WALL_BAND)
    fabric = b.material("fabric", scale=(0.4, 0.9))
    seat_h = r.uniform(0.38, 0.46)
    arm = r.uniform(0.14, 0.2)
    back_t = r.uniform(0.15, 0.22)
    back_h = r.uniform(0.75, 0.9)
    w.box(
        a0 + width / 2,
        d / 2 + back_t / 2,
        seat_h / 2,
        width / 2 - arm,
        d / 2 - back_t / 2,
        seat_h / 2,
        fabric,
        "sofa-seat",
    )
    w.box(a0 + width / 2, back_t / 2, back_h / 2, width / 2, back_t / 2, back_h / 2, fabric, "sofa-back")
    for sa in (a0 + arm / 2, a0 + width - arm / 2):
        w.box(
            sa,
            d / 2 + back_t / 2,
            seat_h * 0.8,
            arm / 2,
            d / 2 - back_t / 2,
            seat_h * 0.8,
            fabric,
            "sofa-arm",
        )
    w.footprint(a0 + width / 2, d / 2, width / 2, d / 2, back_h)
    b.interest.append(np.append(w.xy(a0 + width / 2, d / 2), seat_h))


def _plant(b: Builder, w: WallFrame, a0: float, width: float) -> None:
    """A narrow item: a floor lamp (pole and glowing shade), a bin, or a stack of boxes."""
    r = b.rng
    c = w.xy(a0 + width / 2, 0.28)
    kind = r.choice(["lamp", "bin", "boxes"])
    if kind == "lamp":
        pole = b.mat(Material(b.pick("furniture"), (0.3, 0.3, 0.32), "tile", 0.3))
        shade = b.mat(
            Material(b.pick("fabric"), b.tint(True), "tile", 0.4, emissive=float(r.uniform(0.6, 0.9)))
        )
        h = r.uniform(1.3, 1.7)
        b.cylinder(c[0], c[1], 0.14, 0.0, 0.03, pole, "lamp-base")
        b.cylinder(c[0], c[1], 0.015, 0.03, h, pole, "lamp-pole")
        b.cylinder(c[0], c[1], r.uniform(0.15, 0.2), h, h + r.uniform(0.2, 0.3), shade, "lamp-shade")
        b.footprints.append(Footprint(c, 0.2, 0.0, 0.0, True, h + 0.3))
    elif kind == "bin":
        rad = min(width / 2 - 0.02, r.uniform(0.14, 0.2))
        h = r.uniform(0.35, 0.6)
        side = b.material("object", scale=(0.3, 0.8))
        b.cylinder(c[0], c[1], rad, 0.0, h, (side, side, side), "bin")
        b.footprints.append(Footprint(c, rad, 0.0, 0.0, True, h))
        b.interest.append(np.array([c[0], c[1], h / 2]))
    else:
        z = 0.0
        for _ in range(int(r.integers(1, 4))):
            s = r.uniform(0.15, min(0.24, width / 2 - 0.02))
            h = r.uniform(0.15, 0.4)
            f = b.material("object", mode="fit")
            t = b.material("object", mode="fit")
            b.box(
                [c[0], c[1], z + h / 2],
                [s, s * r.uniform(0.7, 1.0), h / 2],
                w.yaw + r.uniform(-0.3, 0.3),
                (f, f, t, t, t, t),
                "carton",
            )
            z += h
        b.footprints.append(Footprint(c, 0.25, 0.0, 0.0, True, z))
        b.interest.append(np.array([c[0], c[1], z / 2]))


def _door(b: Builder, w: WallFrame, a0: float, width: float, H: float) -> None:
    r = b.rng
    h = min(H - 0.2, r.uniform(2.0, 2.15))
    wood = b.material("furniture", scale=(0.8, 1.5))
    w.box(a0 + width / 2, 0.02, h / 2, width / 2, 0.02, h / 2, wood, "door")
    knob = b.mat(Material(b.pick("object"), (0.7, 0.65, 0.5), "tile", 0.2))
    w.box(a0 + width - 0.1, 0.06, 1.0, 0.03, 0.03, 0.01, knob, "knob")


def _wall_decor(b: Builder, w: WallFrame, a: float, z: float, kind: str) -> None:
    """A poster / picture, a whiteboard or a window centred at (a, z) on the wall."""
    r = b.rng
    if kind == "window":
        ww, wh = r.uniform(0.8, 1.4), r.uniform(0.9, 1.3)
        glass = b.mat(Material(b.pick("window"), b.tint(False, 0.5), "fit", 1.0, float(r.uniform(1.1, 1.5))))
        frame = b.material("furniture", scale=(0.3, 0.6))
        w.box(a, 0.02, z, ww / 2, 0.02, wh / 2, _front_mats(glass, frame), "window")
    else:
        name = b.pick("poster") if kind == "poster" else b.pick("book")
        tex = tx.get_texture(name)
        th, tw = tex.shape
        width = r.uniform(0.4, 1.0) if kind == "poster" else r.uniform(1.0, 1.4)
        height = width * th / tw
        if height > 1.0:
            width, height = width / height, 1.0
        art = b.mat(Material(name, b.tint(tx.is_gray(name), 0.4), "fit", 1.0))
        frame = b.material("furniture", scale=(0.3, 0.6))
        w.box(a, 0.015, z, width / 2, 0.015, height / 2, _front_mats(art, frame), kind)
    b.interest.append(np.append(w.xy(a, 0.03), z))


# ----------------------------------------------------------------------------- tabletop objects
def _tabletop(b: Builder, support, count: int) -> None:
    center, hx, hy, yaw, z = support
    r = b.rng
    R = rot2(yaw)
    placed: list[tuple[np.ndarray, float]] = []
    for _ in range(count * 6):
        if len(placed) >= count:
            break
        kind = r.choice(["box", "book", "cylinder", "cylinder", "stack"])
        if kind == "cylinder":
            rad = r.uniform(0.03, 0.09)
            extent = rad
        else:
            sx, sy = r.uniform(0.05, 0.16), r.uniform(0.04, 0.12)
            if kind in ("book", "stack"):
                sx, sy = r.uniform(0.07, 0.15), r.uniform(0.05, 0.11)
            extent = math.hypot(sx, sy)
        if hx - extent < 0.02 or hy - extent < 0.02:
            continue
        local = np.array(
            [
                r.uniform(-hx + extent + 0.01, hx - extent - 0.01),
                r.uniform(-hy + extent + 0.01, hy - extent - 0.01),
            ]
        )
        if any(np.linalg.norm(local - p) < extent + e + 0.02 for p, e in placed):
            continue
        placed.append((local, extent))
        c = center + R @ local
        oyaw = yaw + r.uniform(-0.6, 0.6)
        if kind == "cylinder":
            h = r.uniform(0.08, 0.3)
            side = b.material("object", mode=r.choice(["tile", "fit"]), scale=(0.15, 0.4))
            top = b.material("object", scale=(0.1, 0.3))
            b.cylinder(c[0], c[1], rad, z, z + h, (side, top, top), "cup")
            b.interest.append(np.array([c[0], c[1], z + h / 2]))
        elif kind == "box":
            h = r.uniform(0.05, 0.3)
            f1 = b.material("object", mode="fit")
            f2 = b.material("object", mode="fit")
            top = b.material("object", mode="fit")
            b.box([c[0], c[1], z + h / 2], [sx, sy, h / 2], oyaw, (f2, f2, f1, f1, top, top), "package")
            b.interest.append(np.array([c[0], c[1], z + h / 2]))
        else:
            n = 1 if kind == "book" else int(r.integers(2, 4))
            zz = z
            for _k in range(n):
                zz += lying_book(b, c, sx, sy, zz, oyaw, 0.2)
            b.interest.append(np.array([c[0], c[1], zz]))


# ----------------------------------------------------------------------------- central group
def _central(b: Builder, x0: float, y0: float, x1: float, y1: float) -> None:
    r = b.rng
    cw, ch = x1 - x0, y1 - y0
    if cw < 0.5 or ch < 0.4:
        return
    cx, cy = (x0 + x1) / 2 + r.uniform(-0.1, 0.1) * cw, (y0 + y1) / 2 + r.uniform(-0.1, 0.1) * ch
    chairs = cw > 1.6 and ch > 1.4 and r.uniform() < 0.75
    room_w = cw - (1.0 if chairs else 0.1)
    room_h = ch - (1.0 if chairs else 0.1)
    tw = min(r.uniform(0.8, 1.8), room_w)
    td = min(r.uniform(0.6, 1.0), room_h)
    if tw < 0.4 or td < 0.35:
        chairs = False
        tw, td = min(cw - 0.1, 0.9), min(ch - 0.1, 0.6)
    cx = float(np.clip(cx, x0 + tw / 2 + (0.5 if chairs else 0.05), x1 - tw / 2 - (0.5 if chairs else 0.05)))
    cy = float(np.clip(cy, y0 + td / 2 + (0.5 if chairs else 0.05), y1 - td / 2 - (0.5 if chairs else 0.05)))
    coffee = not chairs and r.uniform() < 0.5
    h = r.uniform(0.4, 0.5) if coffee else r.uniform(0.72, 0.78)
    top_t = r.uniform(0.03, 0.05)
    top_mat = b.material("furniture", scale=(0.6, 1.2))
    leg_mat = b.material("furniture", scale=(0.3, 0.6))
    yaw = r.uniform(-0.12, 0.12)
    R = rot2(yaw)
    # rug under the group
    rug = b.material(r.choice(["fabric", "floor"]), scale=(0.8, 1.6))
    rw, rd = min(cw / 2, tw / 2 + r.uniform(0.3, 0.8)), min(ch / 2, td / 2 + r.uniform(0.3, 0.8))
    b.box([cx, cy, 0.004], [rw, rd, 0.004], yaw, rug, "rug")
    round_top = r.uniform() < 0.25
    if round_top:
        rad = min(tw, td) / 2
        b.cylinder(cx, cy, rad, h - top_t, h, top_mat, "table-top")
        b.cylinder(cx, cy, r.uniform(0.04, 0.07), 0.0, h - top_t, leg_mat, "pedestal")
        b.footprints.append(Footprint(np.array([cx, cy]), rad, 0.0, 0.0, True, h))
        b.supports.append((np.array([cx, cy]), rad * 0.7, rad * 0.7, yaw, h))
    else:
        b.box([cx, cy, h - top_t / 2], [tw / 2, td / 2, top_t / 2], yaw, top_mat, "table-top")
        lw = r.uniform(0.025, 0.045)
        for sx in (-1, 1):
            for sy in (-1, 1):
                p = np.array([cx, cy]) + R @ np.array([sx * (tw / 2 - lw - 0.03), sy * (td / 2 - lw - 0.03)])
                b.box([p[0], p[1], (h - top_t) / 2], [lw, lw, (h - top_t) / 2], yaw, leg_mat, "leg")
        b.footprints.append(Footprint(np.array([cx, cy]), tw / 2, td / 2, yaw, False, h))
        b.supports.append((np.array([cx, cy]), tw / 2, td / 2, yaw, h))
    b.interest.append(np.array([cx, cy, h]))
    if chairs:
        seat = b.material(r.choice(["fabric", "furniture"]), scale=(0.3, 0.6))
        frame = b.material("furniture", scale=(0.3, 0.6))
        sides = [(0, 1), (0, -1), (1, 0), (-1, 0)]
        r.shuffle(sides)
        for sx, sy in sides[: int(r.integers(1, 5))]:
            off = (tw / 2 + 0.22) if sx else (td / 2 + 0.22)
            p = np.array([cx, cy]) + R @ np.array([sx * off, sy * off])
            cyaw = yaw + math.atan2(-sy, -sx) + r.uniform(-0.25, 0.25)  # local +x faces the table
            chair(b, p, cyaw, seat, frame)


# ----------------------------------------------------------------------------- scene
def make_scene(
    seed: int, name: str = "synth-000", role: str = "train", clutter: int = 0, extra_textures: int = 0
) -> Scene:
    """A random room for ``seed``; ``role`` "test" uses only the test textures (see textures.py);
    ``clutter`` > 0 adds the shelves, relief and floor objects of grip.data.synth.clutter (its own random
    stream: the base room is the same for every level); ``extra_textures`` N > 0 lets a training room draw
    from N more procedural variants of every kind (a test room ignores it)."""
    split = "test" if role == "test" else "train"
    r = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5CE2E]))
    b = Builder(r, split, extra_textures if split == "train" else 0)
    Lx, Ly = r.uniform(4.4, 6.8), r.uniform(3.9, 5.8)
    if r.uniform() < 0.5:
        Lx, Ly = Ly, Lx
    H = r.uniform(2.45, 3.0)

    wall_tex = b.pick("wall")
    wall = b.mat(Material(wall_tex, b.tint(tx.is_gray(wall_tex)), "tile", float(r.uniform(0.9, 1.8))))
    accent = b.material("wall", scale=(0.8, 1.6)) if r.uniform() < 0.6 else wall
    walls = [wall] * 4
    walls[int(r.integers(4))] = accent
    floor = b.material("floor", scale=(0.9, 2.2))
    ceiling = b.material("ceiling", scale=(1.0, 2.0))
    room_mats = (
        walls[3],
        walls[1],
        walls[0],
        walls[2],
        floor,
        ceiling,
    )  # x=0, x=Lx, y=0, y=Ly, floor, ceiling

    # wall furniture and decorations
    frames = wall_segments(Lx, Ly)
    door_wall = int(r.integers(4))
    window_wall = int(r.integers(4)) if r.uniform() < 0.6 else -1
    for wi, (origin, yaw, length) in enumerate(frames):
        w = WallFrame(b, origin, yaw)
        tall: list[tuple[float, float, float]] = []  # (a0, a1, top) of items standing on this wall
        a = CORNER + r.uniform(0.0, 0.3)
        end = length - CORNER
        door_at = r.uniform(CORNER, end - 1.0) if wi == door_wall else None
        while a < end - 0.4:
            if door_at is not None and a + 0.2 > door_at:
                dw = r.uniform(0.85, 1.0)
                _door(b, w, door_at, dw, H)
                tall.append((door_at, door_at + dw, 2.2))
                a = door_at + dw + r.uniform(0.2, 0.5)
                door_at = None
                continue
            kind = r.choice(
                ["cabinet", "bookshelf", "desk", "sofa", "plant", "gap"], p=[0.25, 0.2, 0.2, 0.12, 0.1, 0.13]
            )
            width = {
                "cabinet": (0.6, 1.4),
                "bookshelf": (0.6, 1.2),
                "desk": (1.0, 1.6),
                "sofa": (1.4, 2.0),
                "plant": (0.4, 0.5),
                "gap": (0.3, 0.9),
            }[kind]
            wdt = r.uniform(*width)
            limit = (door_at if door_at is not None else end) - a
            if wdt > limit:
                if limit < 0.45:
                    if door_at is not None:
                        a = door_at
                        continue
                    break
                kind, wdt = ("plant", min(limit, 0.5)) if limit < 0.6 else ("cabinet", limit)
            if kind != "gap":
                {"cabinet": _cabinet, "bookshelf": _bookshelf, "desk": _desk, "sofa": _sofa, "plant": _plant}[
                    kind
                ](b, w, a, wdt)
                top = {"cabinet": 1.0, "bookshelf": 2.1, "desk": 1.2, "sofa": 0.95, "plant": 1.4}[kind]
                tall.append((a, a + wdt, top))
            a += wdt + r.uniform(0.05, 0.6)
        # decorations on the free wall above the furniture
        for _ in range(int(r.integers(1, 4))):
            kind = "window" if wi == window_wall else r.choice(["poster", "poster", "whiteboard"])
            width = 1.4 if kind != "poster" else 1.0
            ad = r.uniform(0.5 + width / 2, length - 0.5 - width / 2)
            below = max([t for a0, a1, t in tall if a0 < ad + width / 2 and a1 > ad - width / 2], default=0.0)
            z_lo = below + 0.15 + 0.5
            if z_lo > H - 0.65:
                continue
            zd = r.uniform(z_lo, max(z_lo, min(H - 0.65, 1.9)))
            _wall_decor(b, w, ad, zd, kind)
            tall.append((ad - width / 2, ad + width / 2, H))
            if kind == "window":
                window_wall = -2  # one window per room

    # central group
    x0, y0, x1, y1 = CENTRE_MARGIN, CENTRE_MARGIN, Lx - CENTRE_MARGIN, Ly - CENTRE_MARGIN
    _central(b, x0, y0, x1, y1)

    # tabletop objects on every support
    for sup in b.supports:
        _tabletop(b, sup, int(r.integers(1, 5)))

    # lights: ceiling lamps (emissive discs) and sometimes daylight from the window side
    lights: list[Light] = []
    n_lamps = int(r.integers(1, 4))
    lamp_mat = b.mat(Material(b.pick("ceiling"), (1.0, 0.97, 0.9), "tile", 0.5, emissive=1.6))
    warm = r.uniform(0, 1)
    for _k in range(n_lamps):
        px, py = r.uniform(1.0, Lx - 1.0), r.uniform(1.0, Ly - 1.0)
        col = (1.0, 0.92 - 0.12 * warm, 0.8 - 0.25 * warm) if r.uniform() < 0.8 else (0.92, 0.96, 1.0)
        drop = r.uniform(0.0, 0.3) if H > 2.6 else 0.0  # pendant lamps in high rooms, flush ones otherwise
        z1 = H - drop
        b.cylinder(px, py, r.uniform(0.12, 0.25), z1 - 0.04, z1, lamp_mat, "lamp")
        if drop > 0.02:
            b.cylinder(px, py, 0.006, z1, H, lamp_mat, "cord")
        inten = r.uniform(2.0, 4.5) * (H / 2.6) ** 2 / math.sqrt(n_lamps)
        lights.append(Light("point", col, float(inten), position=np.array([px, py, z1 - 0.07]), shadows=True))
    if window_wall == -2 or r.uniform() < 0.4:
        d = np.array([r.uniform(-1, 1), r.uniform(-1, 1), -r.uniform(0.5, 1.2)])
        lights.append(
            Light(
                "directional",
                (0.9, 0.95, 1.05),
                float(r.uniform(0.15, 0.45)),
                direction=d / np.linalg.norm(d),
            )
        )
    amb = r.uniform(0.08, 0.2)
    ambient = (amb * r.uniform(0.95, 1.05), amb, amb * r.uniform(0.95, 1.1))

    if clutter:
        add_clutter(b, (Lx, Ly, H), (x0, y0, x1, y1), seed, clutter)
    interest = b.interest or [np.array([Lx / 2, Ly / 2, 0.8])]
    return Scene(
        name=name,
        seed=int(seed),
        role=role,
        size=(float(Lx), float(Ly), float(H)),
        room_materials=room_mats,
        materials=b.materials,
        boxes=b.boxes,
        cylinders=b.cylinders,
        lights=lights,
        ambient=(float(ambient[0]), float(ambient[1]), float(ambient[2])),
        footprints=b.footprints,
        interest=interest,
        centre_box=(x0, y0, x1, y1),
    )


def clearance(scene: Scene, xy: np.ndarray) -> np.ndarray:
    """Distance (M,) from floor-plane points xy (M,2) to the nearest furniture footprint or wall."""
    xy = np.asarray(xy, dtype=np.float64)
    Lx, Ly, _ = scene.size
    d = np.minimum.reduce([xy[:, 0], Lx - xy[:, 0], xy[:, 1], Ly - xy[:, 1]])
    for f in scene.footprints:
        q = xy - f.center
        if f.disc:
            df = np.linalg.norm(q, axis=1) - f.hx
        else:
            c, s = math.cos(f.yaw), math.sin(f.yaw)
            lx = np.abs(c * q[:, 0] + s * q[:, 1]) - f.hx
            ly = np.abs(-s * q[:, 0] + c * q[:, 1]) - f.hy
            out = np.hypot(np.maximum(lx, 0), np.maximum(ly, 0))
            df = out + np.minimum(np.maximum(lx, ly), 0)
        d = np.minimum(d, df)
    return d
