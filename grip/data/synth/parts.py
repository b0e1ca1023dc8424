"""The building blocks of a synthetic room, shared by grip.data.synth.scene (the room and its furniture) and
grip.data.synth.clutter (shelves, relief, floor objects): the scene description (materials, boxes, cylinders,
lights, footprints, the Scene), the Builder that accumulates primitives, the wall frames and two pieces both
place (a chair, a lying book). World frame: metres, z up, the room is [0, Lx] x [0, Ly] x [0, H]."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from grip.data.synth import textures as tx

WALL_BAND = 0.66  # wall furniture depth limit (m)
CORNER = 0.7  # wall furniture keeps this far from the corners (m)
CENTRE_MARGIN = 1.65  # central furniture keeps this far from the walls (m)
CAMERA_CLEARANCE = 0.3  # camera keeps this far from furniture footprints (m)


@dataclass(frozen=True)
class Material:
    texture: str
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    mode: str = "tile"  # "tile": repeat every ``scale`` metres; "fit": one copy stretched over the face
    scale: float = 1.0
    emissive: float = 0.0  # > 0: the surface glows (lamps, screens, windows) instead of being shaded


@dataclass
class Box:
    """An oriented box: centre (3,), half extents (3,) along its local axes, yaw about z (rad).

    Faces (+x, -x, +y, -y, +z, -z) in local axes carry ``materials`` (6 indices into Scene.materials).
    """

    center: np.ndarray
    half: np.ndarray
    yaw: float
    materials: tuple[int, int, int, int, int, int]
    kind: str = "box"


@dataclass
class Cylinder:
    """A vertical cylinder: axis at ``center`` (x, y), radius, z from z0 to z1.

    ``materials`` are (side, top, bottom) indices into Scene.materials.
    """

    center: np.ndarray
    radius: float
    z0: float
    z1: float
    materials: tuple[int, int, int]
    kind: str = "cylinder"


@dataclass
class Light:
    """A point light (position (3,)) or a directional light (direction (3,), pointing where light goes)."""

    kind: str
    color: tuple[float, float, float]
    intensity: float
    position: np.ndarray | None = None
    direction: np.ndarray | None = None
    shadows: bool = False


@dataclass
class Footprint:
    """An obstacle in the floor plane: an oriented rectangle (centre, half sizes, yaw) or a disc (hy = 0)."""

    center: np.ndarray
    hx: float
    hy: float
    yaw: float
    disc: bool = False
    top: float = 1.0


@dataclass
class Scene:
    name: str
    seed: int
    role: str  # "train" | "test"
    size: tuple[float, float, float]  # Lx, Ly, H
    room_materials: tuple[int, int, int, int, int, int]  # walls x=0, x=Lx, y=0, y=Ly, floor, ceiling
    materials: list[Material] = field(default_factory=list)
    boxes: list[Box] = field(default_factory=list)
    cylinders: list[Cylinder] = field(default_factory=list)
    lights: list[Light] = field(default_factory=list)
    ambient: tuple[float, float, float] = (0.2, 0.2, 0.2)
    footprints: list[Footprint] = field(default_factory=list)
    interest: list[np.ndarray] = field(default_factory=list)  # points worth looking at
    centre_box: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # x0, y0, x1, y1 of the central area

    def texture_names(self) -> list[str]:
        return sorted({m.texture for m in self.materials})

    def summary(self) -> dict:
        """A small JSON-friendly description (used for scene.json and the preview)."""
        return {
            "room": {"size": [round(float(v), 4) for v in self.size]},
            "num_boxes": len(self.boxes),
            "num_cylinders": len(self.cylinders),
            "num_lights": len(self.lights),
            "footprints": [
                {
                    "center": [round(float(f.center[0]), 4), round(float(f.center[1]), 4)],
                    "half": [round(float(f.hx), 4), round(float(f.hy), 4)],
                    "yaw": round(float(f.yaw), 5),
                    "disc": f.disc,
                    "top": round(float(f.top), 4),
                }
                for f in self.footprints
            ],
        }


# ----------------------------------------------------------------------------- builder
class Builder:
    def __init__(self, rng: np.random.Generator, split: str, extra_textures: int = 0):
        self.rng = rng
        self.split = split
        self.extra_textures = extra_textures  # more procedural variants for training rooms (textures.py)
        self.materials: list[Material] = []
        self.index: dict[Material, int] = {}
        self.boxes: list[Box] = []
        self.cylinders: list[Cylinder] = []
        self.footprints: list[Footprint] = []
        self.supports: list[tuple[np.ndarray, float, float, float, float]] = []  # centre, hx, hy, yaw, z
        self.interest: list[np.ndarray] = []

    # materials
    def mat(self, m: Material) -> int:
        if m not in self.index:
            self.index[m] = len(self.materials)
            self.materials.append(m)
        return self.index[m]

    def pick(self, role: str) -> str:
        names = tx.textures_for(self.split, role, self.extra_textures)
        return names[int(self.rng.integers(len(names)))]

    def tint(self, gray: bool, strength: float = 1.0) -> tuple[float, float, float]:
        """A random colour tint: strong for gray textures, mild for coloured ones."""
        r = self.rng
        if gray:
            h = r.uniform(0, 1)
            s = r.uniform(0.05, 0.55) * strength
            v = r.uniform(0.55, 1.0)
            c = tx.hsv_color(h, s, v)
        else:
            c = np.clip(1.0 + r.normal(0, 0.06, size=3) * strength, 0.75, 1.15) * r.uniform(0.8, 1.05)
        return (float(c[0]), float(c[1]), float(c[2]))

    def material(
        self,
        role: str,
        mode: str = "tile",
        scale: tuple[float, float] = (0.6, 1.4),
        emissive: float = 0.0,
        texture: str | None = None,
    ) -> int:
        name = texture or self.pick(role)
        gray = tx.is_gray(name)
        return self.mat(
            Material(name, self.tint(gray), mode, float(self.rng.uniform(*scale)), float(emissive))
        )

    # geometry
    def box(self, center, half, yaw, mats, kind="box") -> Box:
        if isinstance(mats, int):
            mats = (mats,) * 6
        b = Box(
            np.asarray(center, dtype=np.float64),
            np.asarray(half, dtype=np.float64),
            float(yaw),
            tuple(int(m) for m in mats),
            kind,
        )
        self.boxes.append(b)
        return b

    def cylinder(self, cx, cy, r, z0, z1, mats, kind="cylinder") -> Cylinder:
        if isinstance(mats, int):
            mats = (mats,) * 3
        c = Cylinder(
            np.array([cx, cy], dtype=np.float64),
            float(r),
            float(z0),
            float(z1),
            tuple(int(m) for m in mats),
            kind,
        )
        self.cylinders.append(c)
        return c


def rot2(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


def wall_segments(Lx: float, Ly: float) -> list[tuple[np.ndarray, float, float]]:
    """(origin (2,), yaw, length) of the four walls, counter-clockwise.

    Local x runs along the wall, local y points into the room.
    """
    return [
        (np.array([0.0, 0.0]), 0.0, Lx),
        (np.array([Lx, 0.0]), math.pi / 2, Ly),
        (np.array([Lx, Ly]), math.pi, Lx),
        (np.array([0.0, Ly]), -math.pi / 2, Ly),
    ]


class WallFrame:
    """Places parts given in wall coordinates (a along the wall, n inward from it, z up)."""

    def __init__(self, b: Builder, origin: np.ndarray, yaw: float):
        self.b, self.origin, self.yaw = b, origin, yaw
        self.R = rot2(yaw)

    def xy(self, a: float, n: float) -> np.ndarray:
        return self.origin + self.R @ np.array([a, n])

    def box(self, a, n, z, ha, hn, hz, mats, kind="box", dyaw=0.0) -> Box:
        c = self.xy(a, n)
        return self.b.box([c[0], c[1], z], [ha, hn, hz], self.yaw + dyaw, mats, kind)

    def footprint(self, a, n, ha, hn, top):
        self.b.footprints.append(Footprint(self.xy(a, n), ha, hn, self.yaw, False, top))

    def support(self, a, n, ha, hn, z):
        self.b.supports.append((self.xy(a, n), ha, hn, self.yaw, z))


def lying_book(b: Builder, c: np.ndarray, sx: float, sy: float, z: float, yaw: float, jitter: float) -> float:
    """One book lying flat on z at c (2,), half sizes sx, sy, turned up to ``jitter`` rad from ``yaw``;
    returns its thickness (1.5-5 cm)."""
    r = b.rng
    t = r.uniform(0.015, 0.05)
    cover = b.material("book", mode="fit")
    pages = b.material("object", scale=(0.2, 0.4))
    b.box(
        [c[0], c[1], z + t / 2],
        [sx, sy, t / 2],
        yaw + r.uniform(-jitter, jitter),
        (pages, pages, pages, pages, cover, cover),
        "book",
    )
    return t


def chair(b: Builder, p: np.ndarray, yaw: float, seat: int, frame: int) -> None:
    r = b.rng
    s = r.uniform(0.2, 0.23)
    sh = r.uniform(0.43, 0.48)
    R = rot2(yaw)
    b.box([p[0], p[1], sh], [s, s, 0.025], yaw, seat, "chair-seat")
    for lx in (-1, 1):
        for ly in (-1, 1):
            q = p + R @ np.array([lx * (s - 0.03), ly * (s - 0.03)])
            b.box([q[0], q[1], (sh - 0.025) / 2], [0.018, 0.018, (sh - 0.025) / 2], yaw, frame, "leg")
    bh = r.uniform(0.35, 0.45)
    q = p + R @ np.array([-s + 0.02, 0.0])
    b.box([q[0], q[1], sh + 0.025 + bh / 2], [0.02, s, bh / 2], yaw, seat, "chair-back")
    b.footprints.append(Footprint(p.copy(), s, s, yaw, False, sh + bh))
