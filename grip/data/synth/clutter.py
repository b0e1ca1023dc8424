"""Clutter for the synthetic rooms (``grip data synth --clutter 1``): geometry a point branch can match.

The base rooms (scene.py) put most points on large planes (walls, floor, furniture faces), where an XYZ-only
branch sees nothing to tell one place from another. This module adds, after the base room is built and from a
random stream of its own (so ``clutter 0`` rooms stay byte-identical to generator 1.0.0):

- wall relief: skirting boards, dado rails, pilasters, framed wall panels, radiators with fins under windows;
- shelves: floating wall shelves and free-standing open shelf units, every board filled with standing books,
  boxes and jars of varied height and depth;
- floor objects along the walls, in the corners and around the central group: stacked cartons, each turned
  its own way, plants (pot, stem and leaf slabs), chairs and stools, bins, pipes in the corners;
- ceiling beams.

Every part has a material of its own, so texture edges follow the geometry. A part is only placed where it
intersects nothing that is already there (``Space``: separating-axis test of oriented rectangles in the floor
plane plus a z-overlap test), and everything that stands on the floor adds a camera footprint.
"""

from __future__ import annotations

import math

import numpy as np

from grip.data.synth import textures as tx
from grip.data.synth.parts import (
    WALL_BAND,
    Builder,
    Footprint,
    Material,
    WallFrame,
    chair,
    lying_book,
    rot2,
    wall_segments,
)

LEVELS = (0, 1)  # 0: the base rooms of generator 1.0.0; 1: this module's clutter


# ----------------------------------------------------------------------------- free space
def rect(center: np.ndarray, hx: float, hy: float, yaw: float) -> np.ndarray:
    """Corners (4,2) of the rectangle with centre (2,), half sizes hx, hy and yaw (rad) in the floor plane."""
    s = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]) * np.array([hx, hy])
    return np.asarray(center, dtype=np.float64)[:2] + s @ rot2(yaw).T


def rects_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether convex quadrilaterals a, b (4,2) overlap (separating-axis test; touching counts as apart)."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        for ex, ey in edges:
            axis = np.array([-ey, ex])
            pa, pb = a @ axis, b @ axis
            if pa.max() <= pb.min() or pb.max() <= pa.min():
                return False
    return True


class Space:
    """The solids of a room under construction: floor-plane rectangles (4,2) with a z range each.

    ``sync`` takes in every box and cylinder the builder gained since the last call (a cylinder as its
    bounding square), so composite parts built with the builder's helpers are tracked as they are added.
    """

    def __init__(self, b: Builder, size: tuple[float, float, float]):
        self.b, self.size = b, size
        self.solids: list[tuple[np.ndarray, float, float]] = []
        self._boxes = self._cyls = 0
        self.sync()

    def sync(self) -> None:
        for bx in self.b.boxes[self._boxes :]:
            self.solids.append(
                (
                    rect(bx.center, bx.half[0], bx.half[1], bx.yaw),
                    bx.center[2] - bx.half[2],
                    bx.center[2] + bx.half[2],
                )
            )
        for c in self.b.cylinders[self._cyls :]:
            self.solids.append((rect(c.center, c.radius, c.radius, 0.0), c.z0, c.z1))
        self._boxes, self._cyls = len(self.b.boxes), len(self.b.cylinders)

    def free(
        self, center, hx: float, hy: float, yaw: float, z0: float, z1: float, margin: float = 0.02
    ) -> bool:
        """Whether the box (centre (2,), half sizes, yaw, z0..z1) grown by ``margin`` lies inside the room and
        clear of every solid."""
        Lx, Ly, H = self.size
        corners = rect(center, hx + margin, hy + margin, yaw)
        inside = rect(center, hx, hy, yaw)
        if inside.min() < -1e-9 or inside[:, 0].max() > Lx + 1e-9 or inside[:, 1].max() > Ly + 1e-9:
            return False
        if z0 < -1e-9 or z1 > H + 1e-9:
            return False
        for poly, s0, s1 in self.solids:
            if s1 > z0 - margin and s0 < z1 + margin and rects_overlap(corners, poly):
                return False
        return True


# ----------------------------------------------------------------------------- materials
def _green(b: Builder) -> int:
    r = b.rng
    tint = tx.hsv_color(r.uniform(0.22, 0.4), r.uniform(0.45, 0.8), r.uniform(0.35, 0.75))
    name = b.pick(r.choice(["fabric", "floor"]))
    return b.mat(
        Material(name, (float(tint[0]), float(tint[1]), float(tint[2])), "tile", float(r.uniform(0.1, 0.3)))
    )


# ----------------------------------------------------------------------------- wall relief
def _free_runs(space: Space, w: WallFrame, length: float, n0: float, n1: float, z0: float, z1: float):
    """Intervals (a0, a1) along a wall, at least 0.15 m long, where the strip n0..n1 x z0..z1 is free."""
    step = 0.05
    runs, start = [], None
    for a in np.arange(step / 2, length, step):
        ok = space.free(w.xy(a, (n0 + n1) / 2), step / 2, (n1 - n0) / 2, w.yaw, z0, z1, margin=0.004)
        if ok and start is None:
            start = a - step / 2
        if not ok and start is not None:
            runs.append((start, a - step / 2))
            start = None
    if start is not None:
        runs.append((start, length - 0.002))
    return [(a0, a1) for a0, a1 in runs if a1 - a0 >= 0.15]


def _strip(b: Builder, space: Space, walls, z0: float, z1: float, depth: float, kind: str) -> None:
    """A board along every wall at height z0..z1 and ``depth`` deep, interrupted by whatever stands there."""
    mat = b.material(b.rng.choice(["furniture", "wall"]), scale=(0.3, 0.6))
    for w, length in walls:
        for a0, a1 in _free_runs(space, w, length, 0.0, depth, z0, z1):
            w.box((a0 + a1) / 2, depth / 2, (z0 + z1) / 2, (a1 - a0) / 2, depth / 2, (z1 - z0) / 2, mat, kind)
        space.sync()


def _pilaster(b: Builder, space: Space, w: WallFrame, length: float, H: float) -> None:
    r = b.rng
    ha, hn = r.uniform(0.12, 0.25), r.uniform(0.03, 0.08)
    for _ in range(12):
        a = r.uniform(0.3 + ha, length - 0.3 - ha)
        if space.free(w.xy(a, hn), ha, hn, w.yaw, 0.0, H, margin=0.01):
            w.box(a, hn, H / 2, ha, hn, H / 2, b.material("wall", scale=(0.8, 1.6)), "pilaster")
            w.footprint(a, hn, ha, hn, H)
            space.sync()
            return


def _panel(b: Builder, space: Space, w: WallFrame, length: float, H: float) -> None:
    """A framed panel: a slab 1.5-4 cm proud of the wall with a 2-cm frame standing 1 cm further out."""
    r = b.rng
    ha, hz = r.uniform(0.2, 0.6), r.uniform(0.15, 0.45)
    t = r.uniform(0.015, 0.04)
    for _ in range(12):
        a, z = r.uniform(0.2 + ha, length - 0.2 - ha), r.uniform(0.25 + hz, H - 0.25 - hz)
        if not space.free(w.xy(a, t / 2 + 0.005), ha, t / 2 + 0.005, w.yaw, z - hz, z + hz, margin=0.02):
            continue
        face = b.material(r.choice(["wall", "poster", "furniture"]), mode=r.choice(["tile", "fit"]))
        frame = b.material("furniture", scale=(0.2, 0.5))
        w.box(a, t / 2, z, ha - 0.02, t / 2, hz - 0.02, face, "panel")
        f = 0.01
        for dz in (-1, 1):
            w.box(a, t / 2 + f / 2, z + dz * (hz - 0.01), ha, t / 2 + f / 2, 0.01, frame, "panel-frame")
        for da in (-1, 1):
            w.box(
                a + da * (ha - 0.01), t / 2 + f / 2, z, 0.01, t / 2 + f / 2, hz - 0.02, frame, "panel-frame"
            )
        space.sync()
        return


def _radiators(b: Builder, space: Space, walls) -> None:
    """A radiator with fins under every window (where the wall below it is free)."""
    r = b.rng
    for w, _length in walls:
        for bx in [x for x in b.boxes if x.kind == "window"]:
            local = w.R.T @ (bx.center[:2] - w.origin)
            if abs(local[1]) > 0.1:
                continue
            ha = min(bx.half[0], r.uniform(0.3, 0.6))
            z0, hz, d = r.uniform(0.1, 0.18), r.uniform(0.2, 0.32), r.uniform(0.07, 0.11)
            if z0 + 2 * hz > bx.center[2] - bx.half[2] - 0.05:
                continue
            if not space.free(w.xy(local[0], 0.03 + d / 2), ha, d / 2, w.yaw, z0, z0 + 2 * hz, margin=0.01):
                continue
            grey = float(r.uniform(0.7, 0.95))
            metal = b.mat(Material(b.pick("furniture"), (grey, grey, grey), "tile", 0.2))
            w.box(local[0], 0.035, z0 + hz, ha, 0.01, hz, metal, "radiator")
            fins = int(np.clip(round(2 * ha / r.uniform(0.06, 0.1)), 5, 14))
            for k in range(fins):
                a = local[0] - ha + (k + 0.5) * 2 * ha / fins
                w.box(
                    a,
                    0.03 + d / 2,
                    z0 + hz,
                    min(0.015, ha / fins * 0.6),
                    d / 2 - 0.005,
                    hz,
                    metal,
                    "radiator-fin",
                )
            w.footprint(local[0], 0.03 + d / 2, ha, d / 2, z0 + 2 * hz)
            space.sync()


# ----------------------------------------------------------------------------- shelves
def _shelf_items(b: Builder, w: WallFrame, a0: float, a1: float, n1: float, z: float, max_h: float) -> None:
    """Fill a board (along-wall a0..a1, from the wall to depth n1, top at z) with standing books, boxes and
    jars of varied height and depth, no taller than ``max_h``."""
    r = b.rng
    a = a0 + r.uniform(0.0, 0.06)
    while a < a1 - 0.04:
        kind = r.choice(["books", "books", "box", "jar", "gap"])
        if kind == "gap":
            a += r.uniform(0.04, 0.18)
            continue
        if kind == "books":
            covers = [b.material("book", mode="fit") for _ in range(int(r.integers(2, 4)))]
            pages = b.material("object", scale=(0.2, 0.4))
            for _ in range(int(r.integers(3, 11))):
                t = r.uniform(0.015, 0.05)
                if a + t > a1:
                    break
                h = r.uniform(0.55, 0.98) * max_h
                d = min(n1 - 0.01, r.uniform(0.12, 0.24))
                cover = covers[int(r.integers(len(covers)))]
                lean = r.uniform(-0.05, 0.05) if r.uniform() < 0.3 else 0.0
                w.box(
                    a + t / 2,
                    d / 2 + 0.005,
                    z + h / 2,
                    t / 2,
                    d / 2,
                    h / 2,
                    (cover, cover, pages, pages, pages, pages),
                    "shelf-book",
                    dyaw=lean,
                )
                a += t + (0.002 if r.uniform() < 0.8 else r.uniform(0.01, 0.04))
        elif kind == "box":
            s = r.uniform(0.04, 0.12)
            h = r.uniform(0.3, 0.9) * max_h
            d = min(n1 - 0.02, r.uniform(0.08, 0.25)) / 2
            turn = r.uniform(-0.3, 0.3)
            ea = s * math.cos(turn) + d * abs(math.sin(turn))  # half extents of the turned box
            en = d * math.cos(turn) + s * abs(math.sin(turn))
            if a + 2 * ea > a1 or 2 * en > n1:
                break
            face, other = b.material("object", mode="fit"), b.material("object", mode="fit")
            w.box(
                a + ea,
                en + r.uniform(0.0, max(0.0, n1 - 2 * en - 0.005)),
                z + h / 2,
                s,
                d,
                h / 2,
                (other, other, face, other, other, other),
                "shelf-box",
                dyaw=turn,
            )
            a += 2 * ea + 0.01
        else:
            rad = min(r.uniform(0.03, 0.07), (n1 - 0.02) / 2)
            h = r.uniform(0.3, 0.9) * max_h
            if a + 2 * rad > a1:
                break
            c = w.xy(a + rad, rad + r.uniform(0.005, max(0.006, n1 - 2 * rad - 0.01)))
            side, top = (
                b.material("object", mode=r.choice(["tile", "fit"]), scale=(0.15, 0.4)),
                b.material("object"),
            )
            b.cylinder(c[0], c[1], rad, z, z + h, (side, top, top), "jar")
            a += 2 * rad + 0.01
    b.interest.append(np.append(w.xy((a0 + a1) / 2, n1 / 2), z + max_h / 2))


def _wall_shelf(b: Builder, space: Space, w: WallFrame, length: float, H: float) -> None:
    r = b.rng
    ha, d, t = r.uniform(0.3, 0.8), r.uniform(0.18, 0.3), r.uniform(0.02, 0.04)
    clear = 0.3
    for _ in range(12):
        a, z = r.uniform(0.2 + ha, length - 0.2 - ha), r.uniform(1.0, min(1.9, H - 0.5))
        if not space.free(w.xy(a, d / 2), ha, d / 2, w.yaw, z - t - 0.1, z + clear, margin=0.02):
            continue
        wood = b.material("furniture", scale=(0.3, 0.7))
        w.box(a, d / 2, z - t / 2, ha, d / 2, t / 2, wood, "wall-shelf")
        for da in (-0.7, 0.7):  # brackets
            w.box(a + da * ha, 0.06, z - t - 0.05, 0.012, 0.06, 0.05, wood, "bracket")
        _shelf_items(b, w, a - ha + 0.02, a + ha - 0.02, d, z, clear - 0.04)
        w.footprint(a, d / 2, ha, d / 2, z + clear)
        space.sync()
        return


def _open_shelf(b: Builder, space: Space, w: WallFrame, length: float, H: float) -> None:
    """A free-standing open shelf unit (sides, 3-5 boards, sometimes a back) against the wall, filled."""
    r = b.rng
    ha, d = r.uniform(0.3, 0.55), r.uniform(0.28, 0.4)
    h = min(r.uniform(0.9, 1.9), H - 0.3)
    for _ in range(10):
        a = r.uniform(0.05 + ha, length - 0.05 - ha)
        if not space.free(w.xy(a, d / 2 + 0.01), ha, d / 2, w.yaw, 0.0, h, margin=0.02):
            continue
        wood = b.material("furniture", scale=(0.3, 0.7))
        side, t = 0.018, 0.022
        for da in (-1, 1):
            w.box(a + da * (ha - side / 2), d / 2 + 0.01, h / 2, side / 2, d / 2, h / 2, wood, "shelf-side")
        if r.uniform() < 0.5:
            w.box(
                a,
                0.015,
                h / 2,
                ha - side,
                0.005,
                h / 2,
                b.material("furniture", scale=(0.3, 0.7)),
                "shelf-back",
            )
        boards = int(r.integers(3, 6))
        gap = (h - 0.06) / boards
        for k in range(boards + 1):
            zt = 0.06 + k * gap
            w.box(a, d / 2 + 0.01, zt - t / 2, ha - side, d / 2, t / 2, wood, "shelf-board")
            if k < boards:
                _shelf_items(b, w, a - ha + side + 0.01, a + ha - side - 0.01, d, zt, gap - t - 0.03)
        w.footprint(a, d / 2 + 0.01, ha, d / 2, h)
        space.sync()
        return


# ----------------------------------------------------------------------------- floor objects
def _cartons(b: Builder, c: np.ndarray, s: float, yaw: float) -> float:
    """A stack of 1-4 cartons (bottom half size ``s``), each turned its own way; returns the top height."""
    r = b.rng
    z = 0.0
    for _ in range(int(r.integers(1, 5))):
        hx, hy, h = s * r.uniform(0.7, 1.0), s * r.uniform(0.55, 1.0), r.uniform(0.12, 0.38)
        f, t = b.material("object", mode="fit"), b.material("object", mode="fit")
        off = r.uniform(-0.25, 0.25, size=2) * s
        b.box(
            [c[0] + off[0], c[1] + off[1], z + h / 2],
            [hx, hy, h / 2],
            yaw + r.uniform(-0.8, 0.8),
            (f, f, t, t, t, t),
            "carton",
        )
        z += h
        s *= r.uniform(0.6, 0.9)
    return z


def _plant(b: Builder, c: np.ndarray, spread: float) -> float:
    """A pot, a stem and leaf slabs around it up to 0.5-1.5 m; returns the height."""
    r = b.rng
    pr, ph = r.uniform(0.09, 0.16), r.uniform(0.18, 0.4)
    pot = b.material(r.choice(["object", "furniture"]), scale=(0.2, 0.5))
    b.cylinder(c[0], c[1], pr, 0.0, ph, (pot, pot, pot), "pot")
    soil = b.mat(Material(b.pick("floor"), (0.35, 0.25, 0.18), "tile", 0.2))
    b.cylinder(c[0], c[1], pr * 0.92, ph, ph + 0.012, (soil, soil, soil), "soil")
    top = ph + r.uniform(0.3, 1.1)
    leaf = _green(b)
    b.cylinder(c[0], c[1], r.uniform(0.008, 0.02), ph, top, (leaf, leaf, leaf), "stem")
    for _ in range(int(r.integers(5, 12))):
        z = r.uniform(ph + 0.35 * (top - ph), top)
        L = r.uniform(0.35, 0.5) * spread
        yaw = r.uniform(0, 2 * math.pi)
        p = c + rot2(yaw) @ np.array([L, 0.0])
        b.box([p[0], p[1], z], [L, r.uniform(0.025, 0.07), r.uniform(0.004, 0.012)], yaw, leaf, "leaf")
    return top


def _stool(b: Builder, c: np.ndarray, yaw: float) -> float:
    r = b.rng
    rad, h = r.uniform(0.14, 0.2), r.uniform(0.42, 0.65)
    seat, leg = (
        b.material(r.choice(["furniture", "fabric"]), scale=(0.3, 0.6)),
        b.material("furniture", scale=(0.3, 0.6)),
    )
    b.cylinder(c[0], c[1], rad, h - 0.035, h, (seat, seat, seat), "stool-seat")
    for k in range(int(r.integers(3, 5))):
        p = c + rot2(yaw + k * 2 * math.pi / 4) @ np.array([rad * 0.7, 0.0])
        b.box([p[0], p[1], (h - 0.035) / 2], [0.014, 0.014, (h - 0.035) / 2], yaw, leg, "leg")
    return h


def _floor_object(b: Builder, space: Space, c: np.ndarray, yaw: float, kinds: list[str]) -> bool:
    """One floor object of a random kind at ``c`` (2,) if its bounding box is free; adds its footprint."""
    r = b.rng
    kind = str(r.choice(kinds))
    half, top = {
        "cartons": (0.24, 1.2),
        "plant": (0.3, 1.6),
        "stool": (0.2, 0.65),
        "chair": (0.24, 0.95),
        "bin": (0.17, 0.55),
    }[kind]
    if not space.free(c, half, half, yaw, 0.0, top, margin=0.03):
        return False
    if kind == "cartons":
        h = _cartons(b, c, r.uniform(0.09, 0.13), yaw)
    elif kind == "plant":
        h = _plant(b, c, r.uniform(0.18, 0.25))
    elif kind == "stool":
        h = _stool(b, c, yaw)
    elif kind == "chair":
        chair(
            b,
            c,
            yaw,
            b.material(r.choice(["fabric", "furniture"]), scale=(0.3, 0.6)),
            b.material("furniture", scale=(0.3, 0.6)),
        )
        space.sync()
        return True
    else:
        rad, h = r.uniform(0.12, 0.17), r.uniform(0.3, 0.55)
        side = b.material("object", scale=(0.3, 0.8))
        b.cylinder(c[0], c[1], rad, 0.0, h, (side, side, side), "bin")
    b.footprints.append(Footprint(np.asarray(c, dtype=np.float64), half, 0.0, 0.0, True, h))
    b.interest.append(np.array([c[0], c[1], h / 2]))
    space.sync()
    return True


def _more_on_support(b: Builder, space: Space, support, count: int) -> None:
    """Up to ``count`` more objects (boxes, jars, book piles, each its own yaw) on a table / desk / cabinet
    top, each placed only where nothing stands yet."""
    center, hx, hy, yaw, z = support
    r = b.rng
    R = rot2(yaw)
    for _ in range(count):
        for _try in range(8):
            sx, sy, h = r.uniform(0.03, 0.12), r.uniform(0.03, 0.1), r.uniform(0.04, 0.32)
            if hx < sx + 0.03 or hy < sy + 0.03:
                break
            c = center + R @ np.array([r.uniform(-hx + sx, hx - sx), r.uniform(-hy + sy, hy - sy)])
            oyaw = yaw + r.uniform(-0.8, 0.8)
            if not space.free(c, sx, sy, oyaw, z, z + h, margin=0.01):
                continue
            kind = r.choice(["box", "jar", "pile"])
            if kind == "jar":
                rad = min(sx, sy)
                side, top = (
                    b.material("object", mode=r.choice(["tile", "fit"]), scale=(0.15, 0.4)),
                    b.material("object"),
                )
                b.cylinder(c[0], c[1], rad, z, z + h, (side, top, top), "jar")
            elif kind == "box":
                f1, f2 = b.material("object", mode="fit"), b.material("object", mode="fit")
                b.box([c[0], c[1], z + h / 2], [sx, sy, h / 2], oyaw, (f2, f2, f1, f1, f2, f2), "package")
            else:
                zz = z
                while zz < z + h:
                    zz += lying_book(b, c, sx, sy, zz, oyaw, 0.25)
            b.interest.append(np.array([c[0], c[1], z + h / 2]))
            space.sync()
            break


def _ceiling_beams(b: Builder, space: Space, Lx: float, Ly: float, H: float) -> None:
    r = b.rng
    along_x = r.uniform() < 0.5
    span, across = (Lx, Ly) if along_x else (Ly, Lx)
    wid, dep = r.uniform(0.08, 0.15), r.uniform(0.12, 0.3)
    mat = b.material(r.choice(["ceiling", "furniture", "wall"]), scale=(0.5, 1.0))
    for _ in range(int(r.integers(1, 4))):
        for _try in range(8):
            t = r.uniform(0.5, across - 0.5)
            c = np.array([span / 2, t]) if along_x else np.array([t, span / 2])
            hx, hy = (span / 2, wid) if along_x else (wid, span / 2)
            if space.free(c, hx - 0.001, hy, 0.0, H - dep, H, margin=0.05):
                b.box([c[0], c[1], H - dep / 2], [hx - 0.001, hy, dep / 2], 0.0, mat, "beam")
                space.sync()
                break


# ----------------------------------------------------------------------------- entry point
def add_clutter(b: Builder, size: tuple[float, float, float], centre_box, seed: int, level: int = 1) -> None:
    """Add the clutter of ``level`` (see LEVELS) to the room in ``b`` (room box ``size``, central area
    ``centre_box`` = x0, y0, x1, y1), drawing from a random stream of its own seeded by ``seed``."""
    if level not in LEVELS:
        raise ValueError(f"clutter level must be one of {LEVELS}, got {level}")
    if level == 0:
        return
    Lx, Ly, H = size
    main_rng = b.rng
    b.rng = r = np.random.default_rng(np.random.SeedSequence([int(seed), 0xC1A77E, level]))
    try:
        space = Space(b, size)
        walls = [(WallFrame(b, o, y), length) for o, y, length in wall_segments(Lx, Ly)]
        _radiators(b, space, walls)
        for w, length in walls:
            for _ in range(int(r.integers(1, 4))):
                _open_shelf(b, space, w, length, H)
            for _ in range(int(r.integers(1, 5))):
                _wall_shelf(b, space, w, length, H)
            if r.uniform() < 0.35:
                _pilaster(b, space, w, length, H)
            for _ in range(int(r.integers(0, 3))):
                _panel(b, space, w, length, H)
        # floor objects: corners, along the walls, around the central group
        for cx, cy in ((0, 0), (Lx, 0), (Lx, Ly), (0, Ly)):
            u = r.uniform()
            if u < 0.2:  # a pipe in the corner
                rad = r.uniform(0.03, 0.06)
                p = np.array([abs(cx - rad - 0.02), abs(cy - rad - 0.02)])
                if space.free(p, rad, rad, 0.0, 0.0, H, margin=0.005):
                    pipe = b.material("furniture", scale=(0.2, 0.4))
                    b.cylinder(p[0], p[1], rad, 0.0, H, (pipe, pipe, pipe), "pipe")
                    space.sync()
            elif u < 0.8:
                c = np.array([abs(cx - r.uniform(0.33, 0.4)), abs(cy - r.uniform(0.33, 0.4))])
                _floor_object(b, space, c, r.uniform(0, 2 * math.pi), ["cartons", "plant", "plant", "bin"])
        for w, length in walls:
            for _ in range(int(r.integers(3, 9))):
                kind = (
                    ["chair"]
                    if r.uniform() < 0.2
                    else ["cartons", "cartons", "plant", "plant", "stool", "bin"]
                )
                for _try in range(6):
                    c = w.xy(r.uniform(0.3, length - 0.3), r.uniform(0.22, WALL_BAND - 0.2))
                    yaw = w.yaw + math.pi / 2 + r.uniform(-0.4, 0.4)  # chairs face into the room
                    if _floor_object(b, space, c, yaw, kind):
                        break
        x0, y0, x1, y1 = centre_box
        if x1 - x0 > 0.7 and y1 - y0 > 0.7:
            for _ in range(int(r.integers(3, 9))):
                for _try in range(6):
                    c = np.array([r.uniform(x0 + 0.3, x1 - 0.3), r.uniform(y0 + 0.3, y1 - 0.3)])
                    if _floor_object(
                        b, space, c, r.uniform(0, 2 * math.pi), ["cartons", "plant", "stool", "bin"]
                    ):
                        break
        for support in list(b.supports):
            _more_on_support(b, space, support, int(r.integers(1, 5)))
        if r.uniform() < 0.7:
            _strip(b, space, walls, 0.0, r.uniform(0.06, 0.12), r.uniform(0.012, 0.02), "skirting")
        if r.uniform() < 0.3:
            z = r.uniform(0.8, 1.0)
            _strip(b, space, walls, z, z + r.uniform(0.035, 0.06), r.uniform(0.015, 0.03), "dado-rail")
        if r.uniform() < 0.35:
            _ceiling_beams(b, space, Lx, Ly, H)
    finally:
        b.rng = main_rng
