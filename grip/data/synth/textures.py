"""Texture bank of the synthetic generator: real photographs bundled with scikit-image plus procedural ones.

Every texture has a name, a split (``train`` or ``test``) and the surface roles it may be used for. Scenes
with the ``test`` role draw only from ``test`` textures, the others only from ``train`` textures, so test
scenes show appearance never seen in training. The two sets are disjoint by construction:

- photographs: each scikit-image sample file belongs to exactly one split (``PHOTOS``);
- procedural textures: ``<kind>-<variant>`` with variants ``0..7`` for training and ``8..10`` for test
  (different random fields and palettes); ``extra_textures`` N > 0 (``grip data synth --extra-textures N``)
  gives the training rooms N more variants of every kind, ``11..10+N`` (the test set is unchanged).

Photographs are read straight from the files inside the installed ``skimage/data`` folder (the ones shipped
in the wheel); nothing is downloaded and ``skimage`` itself is not imported. A texture is an sRGB uint8
mip pyramid (level 0 is at most 512 px a side).
"""

from __future__ import annotations

import importlib.util
import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from grip.errors import GripInputError

TEX_SIZE = 512

# name -> (file in skimage/data, split, roles). Gray photographs get a colour tint from the material.
PHOTOS: dict[str, tuple[str, str, tuple[str, ...]]] = {
    # training photographs
    "brick": ("brick.png", "train", ("wall", "furniture")),
    "grass": ("grass.png", "train", ("floor", "fabric")),
    "coffee": ("coffee.png", "train", ("poster", "object")),
    "chelsea": ("chelsea.png", "train", ("poster", "object")),
    "astronaut": ("astronaut.png", "train", ("poster", "object")),
    "rocket": ("rocket.jpg", "train", ("poster", "object")),
    "motorcycle": ("motorcycle_left.png", "train", ("poster", "object")),
    "coins": ("coins.png", "train", ("poster", "object")),
    "camera": ("camera.png", "train", ("poster", "object")),
    "page": ("page.png", "train", ("poster", "object", "book")),
    # test photographs (never used by training scenes)
    "gravel": ("gravel.png", "test", ("floor", "wall", "fabric")),
    "moon": ("moon.png", "test", ("wall", "poster")),
    "text": ("text.png", "test", ("poster", "object", "book")),
    "clock": ("clock_motion.png", "test", ("poster", "object")),
    "ihc": ("ihc.png", "test", ("poster", "object")),
    "retina": ("retina.jpg", "test", ("poster", "object")),
    "hubble": ("hubble_deep_field.jpg", "test", ("poster", "object")),
    "cell": ("cell.png", "test", ("poster", "object")),
    "color": ("color.png", "test", ("poster", "object")),
}

# procedural kind -> roles
PROCEDURAL: dict[str, tuple[str, ...]] = {
    "noise": ("wall", "ceiling", "floor", "furniture", "fabric"),
    "stripes": ("wall", "furniture", "fabric", "object"),
    "checkers": ("floor", "object", "fabric"),
    "gradient": ("wall", "object", "poster"),
    "marks": ("poster", "object", "book", "wall"),
    "wood": ("floor", "furniture"),
    "shelf": ("shelf",),
    "window": ("window",),
}
TRAIN_VARIANTS = tuple(range(0, 8))
TEST_VARIANTS = tuple(range(8, 11))
EXTRA_VARIANT_START = 11  # extra training variants (extra_textures) follow the test ones
MAX_EXTRA_TEXTURES = 200


def train_variants(extra_textures: int = 0) -> tuple[int, ...]:
    """The procedural variants of the training textures: 0..7, then 11..10+extra_textures."""
    if not 0 <= extra_textures <= MAX_EXTRA_TEXTURES:
        raise GripInputError("--extra-textures", f"must lie in 0..{MAX_EXTRA_TEXTURES}, got {extra_textures}")
    return TRAIN_VARIANTS + tuple(range(EXTRA_VARIANT_START, EXTRA_VARIANT_START + extra_textures))


@dataclass(frozen=True)
class TextureSpec:
    name: str
    split: str  # "train" | "test"
    roles: tuple[str, ...]
    gray: bool  # True: a gray image that takes the material tint


@dataclass
class Texture:
    name: str
    levels: list[np.ndarray]  # mip pyramid, (h_l, w_l, 3) uint8 sRGB each
    gray: bool

    @property
    def shape(self) -> tuple[int, int]:
        return self.levels[0].shape[:2]


_GRAY_PHOTOS = {"brick", "grass", "coins", "camera", "page", "gravel", "moon", "text", "clock", "cell"}


def texture_specs(extra_textures: int = 0) -> list[TextureSpec]:
    """All textures of the bank (photographs first, then procedural variants), train and test;
    ``extra_textures`` more training variants of every procedural kind."""
    out = [TextureSpec(n, s, r, n in _GRAY_PHOTOS) for n, (_, s, r) in PHOTOS.items()]
    for kind, roles in PROCEDURAL.items():
        for v in train_variants(extra_textures):
            out.append(TextureSpec(f"{kind}-{v:02d}", "train", roles, kind in ("noise",)))
        for v in TEST_VARIANTS:
            out.append(TextureSpec(f"{kind}-{v:02d}", "test", roles, kind in ("noise",)))
    return out


def textures_for(split: str, role: str, extra_textures: int = 0) -> list[str]:
    """Names of the textures of ``split`` usable for ``role`` (sorted, deterministic)."""
    return sorted(s.name for s in texture_specs(extra_textures) if s.split == split and role in s.roles)


def texture_split(name: str) -> str:
    for s in texture_specs(MAX_EXTRA_TEXTURES):
        if s.name == name:
            return s.split
    raise GripInputError("texture", f"unknown texture {name!r}", field="name")


def is_gray(name: str) -> bool:
    return name in _GRAY_PHOTOS or name.startswith("noise-")


def skimage_data_dir() -> Path:
    """The installed ``skimage/data`` folder (found without importing scikit-image)."""
    spec = importlib.util.find_spec("skimage")
    if spec is None or not spec.submodule_search_locations:
        raise GripInputError("skimage", "scikit-image is not installed (pip install 'grip-i2p[synth]')")
    return Path(next(iter(spec.submodule_search_locations))) / "data"


# ----------------------------------------------------------------------------- loading / generation
_CACHE: dict[str, Texture] = {}


def get_texture(name: str, tileable: bool = False) -> Texture:
    """The texture ``name`` (photo or procedural), built once per process and cached.

    ``tileable`` photographs are mirrored into a 2x2 tile so that repeating them leaves no seams.
    """
    key = name + ("@tile" if tileable and name in PHOTOS else "")
    tex = _CACHE.get(key)
    if tex is None:
        if name in PHOTOS:
            img = _load_photo(name)
            if tileable:
                top = np.concatenate([img, img[:, ::-1]], axis=1)
                img = np.concatenate([top, top[::-1]], axis=0)
        else:
            img = _procedural(name)
        tex = Texture(name, mip_pyramid(img), is_gray(name))
        if len(_CACHE) > 96:
            _CACHE.clear()
        _CACHE[key] = tex
    return tex


def mip_pyramid(img: np.ndarray, min_size: int = 8) -> list[np.ndarray]:
    """(h,w,3) uint8 -> [level0, level1, ...] halving until the short side is below ``min_size``."""
    levels = [np.ascontiguousarray(img)]
    while min(levels[-1].shape[:2]) >= 2 * min_size:
        levels.append(cv2.pyrDown(levels[-1], borderType=cv2.BORDER_REFLECT101))
    return levels


def _load_photo(name: str) -> np.ndarray:
    fname = PHOTOS[name][0]
    path = skimage_data_dir() / fname
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise GripInputError(
            str(path), f"bundled scikit-image sample missing: {exc.strerror or exc}"
        ) from None
    raw = cv2.imdecode(np.frombuffer(_strip_png_iccp(data), dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise GripInputError(str(path), "bundled scikit-image sample could not be read")
    if raw.dtype != np.uint8:
        raw = (raw / 257.0 + 0.5).astype(np.uint8)
    if raw.ndim == 2:
        rgb = np.repeat(raw[:, :, None], 3, axis=2)
    else:
        rgb = cv2.cvtColor(raw[:, :, :3], cv2.COLOR_BGR2RGB)
    h, w = rgb.shape[:2]
    s = TEX_SIZE / max(h, w)
    if s < 1.0:
        rgb = cv2.resize(rgb, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)
    return rgb


def _strip_png_iccp(data: bytes) -> bytes:
    """Drop iCCP chunks from PNG bytes (one sample has a profile libpng warns about); other data unchanged."""
    if not data.startswith(b"\x89PNG\r\n\x1a\n"):
        return data
    out, pos = [data[:8]], 8
    while pos + 8 <= len(data):
        length = int.from_bytes(data[pos : pos + 4], "big")
        end = pos + 12 + length
        if data[pos + 4 : pos + 8] != b"iCCP":
            out.append(data[pos:end])
        pos = end
    return b"".join(out)


def _rng_for(name: str) -> np.random.Generator:
    return np.random.default_rng(zlib.crc32(name.encode("utf-8")))


def _procedural(name: str) -> np.ndarray:
    kind, _, var = name.rpartition("-")
    if kind not in PROCEDURAL or not var.isdigit():
        raise GripInputError("texture", f"unknown texture {name!r}", field="name")
    rng = _rng_for(name)
    img = _GENERATORS[kind](rng, TEX_SIZE)
    return np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)


def fbm(rng: np.random.Generator, n: int, beta: float, aniso: float = 1.0) -> np.ndarray:
    """Periodic fractal noise (n,n) in [0,1] with a 1/f^beta spectrum; ``aniso`` > 1 stretches it along x."""
    white = rng.standard_normal((n, n))
    fy = np.fft.fftfreq(n)[:, None]
    fx = np.fft.fftfreq(n)[None, :] * aniso
    r = np.sqrt(fx * fx + fy * fy)
    r[0, 0] = 1.0
    amp = r ** (-beta / 2.0 - 0.5)
    amp[0, 0] = 0.0
    out = np.real(np.fft.ifft2(np.fft.fft2(white) * amp))
    lo, hi = np.percentile(out, [1, 99])
    return np.clip((out - lo) / max(hi - lo, 1e-9), 0.0, 1.0)


def hsv_color(h: float, s: float, v: float) -> np.ndarray:
    """HSV (each in [0, 1]) -> RGB (3,) float in [0, 1]."""
    px = np.array([[[h * 179.0, s * 255.0, v * 255.0]]], dtype=np.float32).astype(np.uint8)
    return cv2.cvtColor(px, cv2.COLOR_HSV2RGB)[0, 0].astype(np.float64) / 255.0


def _palette(
    rng: np.random.Generator, k: int, sat: tuple[float, float], val: tuple[float, float]
) -> np.ndarray:
    h0 = rng.uniform(0, 1)
    cols = [
        hsv_color((h0 + rng.normal(0, 0.12)) % 1.0, rng.uniform(*sat), rng.uniform(*val)) for _ in range(k)
    ]
    return np.array(cols)


def _mix(c0: np.ndarray, c1: np.ndarray, t: np.ndarray) -> np.ndarray:
    return c0[None, None, :] * (1.0 - t[..., None]) + c1[None, None, :] * t[..., None]


def _gen_noise(rng, n):
    # gray-ish plaster / stone / carpet (tinted by the material); large blotches plus fine grain
    big = fbm(rng, n, rng.uniform(1.6, 2.4))
    fine = fbm(rng, n, rng.uniform(0.2, 0.8))
    spots = (fbm(rng, n, 1.2) > rng.uniform(0.8, 0.9)).astype(np.float64)
    g = 0.55 + 0.3 * (big - 0.5) + 0.25 * (fine - 0.5) - 0.15 * spots
    return np.repeat(np.clip(g, 0, 1)[..., None], 3, axis=2)


def _gen_stripes(rng, n):
    pal = _palette(rng, 3, (0.15, 0.6), (0.45, 0.95))
    widths = []
    while sum(widths) < n:
        widths.append(int(rng.integers(6, 48)))
    widths[-1] -= sum(widths) - n
    cols = np.concatenate([np.full(w, i % len(pal)) for i, w in enumerate(widths) if w > 0])
    img = pal[cols][None, :, :].repeat(n, axis=0)
    # motif: a periodic lattice of small diamonds / dots for matchable structure
    period = int(rng.choice([32, 64]))
    yy, xx = np.mgrid[0:n, 0:n]
    dx = np.abs(((xx + period // 2) % period) - period / 2)
    dy = np.abs(((yy + period // 4) % period) - period / 2)
    motif = (dx + dy) < rng.uniform(4, 9)
    img[motif] = img[motif] * 0.6 + 0.4 * pal[(cols[xx[motif]] + 1) % len(pal)]
    img *= (0.85 + 0.3 * fbm(rng, n, 1.8))[..., None]
    return img


def _gen_checkers(rng, n):
    pal = _palette(rng, 2, (0.0, 0.5), (0.3, 0.95))
    tiles = int(rng.choice([4, 8]))
    t = n // tiles
    yy, xx = np.mgrid[0:n, 0:n]
    ty, tx = yy // t, xx // t
    which = ((tx + ty) % 2).astype(np.float64)
    shade = rng.uniform(0.85, 1.15, size=(tiles, tiles))[ty, tx]
    img = _mix(pal[0], pal[1], which) * shade[..., None]
    img *= (0.8 + 0.4 * fbm(rng, n, 1.4))[..., None]
    grout = (np.minimum(yy % t, xx % t) < 3) | (np.maximum(yy % t, xx % t) > t - 3)
    img[grout] = rng.uniform(0.2, 0.8)
    return img


def _gen_gradient(rng, n):
    yy, xx = np.mgrid[0:n, 0:n] * (2 * np.pi / n)
    pal = _palette(rng, 3, (0.2, 0.8), (0.4, 1.0))
    f = np.zeros((n, n))
    for _ in range(3):
        kx, ky = rng.integers(-2, 3, size=2)
        f += np.cos(kx * xx + ky * yy + rng.uniform(0, 2 * np.pi))
    f = (f - f.min()) / max(np.ptp(f), 1e-9)
    img = _mix(pal[0], pal[1], f)
    # semi-transparent blobs, wrapped so the texture tiles
    canvas = np.zeros((3 * n, 3 * n, 3))
    alpha = np.zeros((3 * n, 3 * n))
    for _ in range(int(rng.integers(20, 40))):
        c = (int(rng.integers(n, 2 * n)), int(rng.integers(n, 2 * n)))
        ax = (int(rng.integers(6, 40)), int(rng.integers(6, 40)))
        col = _palette(rng, 1, (0.3, 0.9), (0.2, 1.0))[0]
        cv2.ellipse(canvas, c, ax, float(rng.uniform(0, 180)), 0, 360, col.tolist(), -1, cv2.LINE_AA)
        cv2.ellipse(alpha, c, ax, 0.0, 0, 360, 1.0, -1, cv2.LINE_AA)
    a = np.zeros((n, n))
    cv = np.zeros((n, n, 3))
    for oy in range(3):
        for ox in range(3):
            sl = (slice(oy * n, (oy + 1) * n), slice(ox * n, (ox + 1) * n))
            a = np.maximum(a, alpha[sl])
            cv = np.where(alpha[sl][..., None] > 0, canvas[sl], cv)
    a *= rng.uniform(0.5, 0.9)
    return img * (1 - a[..., None]) + cv * a[..., None]


_LETTERS = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789"


def _gen_marks(rng, n):
    # text-like marks: a paper background, coloured blocks, lines of random words (drawn on uint8: putText)
    paper = _palette(rng, 1, (0.0, 0.25), (0.75, 1.0))[0]
    ink = _palette(rng, 2, (0.0, 0.9), (0.0, 0.45))
    canvas = np.full((n, n, 3), 255, dtype=np.uint8)
    y = int(rng.integers(20, 50))
    fonts = [
        cv2.FONT_HERSHEY_SIMPLEX,
        cv2.FONT_HERSHEY_DUPLEX,
        cv2.FONT_HERSHEY_COMPLEX,
        cv2.FONT_HERSHEY_TRIPLEX,
    ]
    while y < n - 20:
        if rng.uniform() < 0.2:  # a coloured block (picture / headline band)
            h = int(rng.integers(30, 90))
            x0 = int(rng.integers(10, n // 2))
            col = (_palette(rng, 1, (0.4, 1.0), (0.3, 0.9))[0] * 255).astype(int).tolist()
            cv2.rectangle(canvas, (x0, y), (min(n - 10, x0 + int(rng.integers(60, 300))), y + h), col, -1)
            y += h + 14
            continue
        scale = float(rng.uniform(0.45, 1.3))
        font = fonts[int(rng.integers(len(fonts)))]
        x = int(rng.integers(8, 30))
        col = (ink[int(rng.integers(2))] * 255).astype(int).tolist()
        thick = int(rng.integers(1, 3))
        while x < n - 30:
            word = "".join(rng.choice(list(_LETTERS), size=int(rng.integers(2, 9))))
            (tw, _th), _ = cv2.getTextSize(word, font, scale, thick)
            if x + tw > n - 8:
                break
            cv2.putText(canvas, word, (x, y), font, scale, col, thick, cv2.LINE_AA)
            x += tw + int(rng.integers(8, 20))
        y += int(30 * scale) + int(rng.integers(6, 16))
    img = canvas.astype(np.float64) / 255.0
    img *= paper[None, None, :] * (0.92 + 0.08 * fbm(rng, n, 1.6))[..., None]
    return img


def _gen_wood(rng, n):
    hue = rng.uniform(0.04, 0.11)
    base = hsv_color(hue, rng.uniform(0.35, 0.75), rng.uniform(0.35, 0.8))
    dark = base * rng.uniform(0.45, 0.7)
    boards = int(rng.choice([4, 8]))
    bh = n // boards
    grain = fbm(rng, n, 2.2, aniso=12.0)
    rings = 0.5 + 0.5 * np.sin(grain * rng.uniform(20, 40))
    yy, xx = np.mgrid[0:n, 0:n]
    b = yy // bh
    tone = rng.uniform(0.8, 1.2, size=boards)[b]
    t = 0.35 * grain + 0.35 * rings + 0.3 * fbm(rng, n, 1.0, aniso=4.0)
    img = _mix(base, dark, t) * tone[..., None]
    seam = (yy % bh) < 2
    ends = rng.integers(0, n, size=boards)
    joint = np.abs(xx - ends[b]) < 2
    img[seam | joint] *= 0.45
    return img


def _gen_shelf(rng, n):
    # the front of a bookshelf: rows of book spines with title marks, dark gaps above the books
    wood = hsv_color(rng.uniform(0.05, 0.1), rng.uniform(0.3, 0.6), rng.uniform(0.3, 0.7))
    img = np.ones((n, n, 3)) * (wood * 0.35)[None, None, :]
    rows = int(rng.integers(3, 6))
    rh = n // rows
    for r in range(rows):
        y_shelf = (r + 1) * rh
        img[y_shelf - 10 : y_shelf] = wood
        x = 12
        while x < n - 12:
            w = int(rng.integers(8, 30))
            h = int(rng.integers(int(rh * 0.55), rh - 16))
            col = _palette(rng, 1, (0.2, 0.9), (0.2, 0.9))[0]
            x1 = min(n - 12, x + w)
            cv2.rectangle(img, (x, y_shelf - 10 - h), (x1, y_shelf - 10), col.tolist(), -1)
            for k in range(int(rng.integers(0, 4))):
                yb = y_shelf - 10 - h + int(rng.integers(4, max(5, h - 6)))
                cv2.line(img, (x + 2, yb), (max(x + 2, x1 - 3), yb), (col * 0.4 + 0.55).tolist(), 1 + k % 2)
            x = x1 + int(rng.integers(0, 3))
            if rng.uniform() < 0.06:
                x += int(rng.integers(20, 60))
    img *= (0.9 + 0.2 * fbm(rng, n, 1.5))[..., None]
    return img


def _gen_window(rng, n):
    # the view through a window: sky with clouds, a skyline or tree line, a frame with mullions
    yy, xx = np.mgrid[0:n, 0:n] / n
    top = hsv_color(rng.uniform(0.55, 0.62), rng.uniform(0.3, 0.7), rng.uniform(0.8, 1.0))
    low = hsv_color(rng.uniform(0.5, 0.6), rng.uniform(0.05, 0.3), 1.0)
    img = _mix(top, low, yy)
    clouds = np.clip((fbm(rng, n, 2.2, aniso=0.4) - rng.uniform(0.4, 0.6)) * 3.0, 0, 1)
    img = img * (1 - clouds[..., None] * 0.8) + 0.8 * clouds[..., None]
    horizon = rng.uniform(0.5, 0.75)
    if rng.uniform() < 0.5:  # buildings
        x = 0
        while x < n:
            w = int(rng.integers(20, 90))
            h = rng.uniform(0.1, 0.45)
            col = hsv_color(rng.uniform(0, 1), rng.uniform(0, 0.3), rng.uniform(0.3, 0.8))
            y0 = int((horizon - h) * n)
            img[y0:, x : x + w] = col
            for wy in range(y0 + 6, n - 6, 14):  # lit windows
                for wx in range(x + 4, min(n, x + w) - 6, 11):
                    if rng.uniform() < 0.6:
                        img[wy : wy + 6, wx : wx + 5] = col * rng.uniform(0.5, 1.4)
            x += w + int(rng.integers(0, 12))
    else:  # tree line and lawn
        line = horizon - 0.15 * fbm(rng, n, 1.5)[0] - 0.05
        tree = yy > line[None, :]
        leaves = hsv_color(rng.uniform(0.2, 0.35), rng.uniform(0.4, 0.8), rng.uniform(0.25, 0.5))
        img[tree] = (leaves[None, :] * (0.6 + 0.6 * fbm(rng, n, 1.0)[..., None]))[tree]
    ground = yy > horizon + 0.05
    grass = hsv_color(rng.uniform(0.15, 0.3), rng.uniform(0.3, 0.7), rng.uniform(0.35, 0.6))
    img[ground] = (grass[None, :] * (0.7 + 0.5 * fbm(rng, n, 1.2)[..., None]))[ground]
    frame = hsv_color(rng.uniform(0, 1), rng.uniform(0, 0.1), rng.uniform(0.75, 0.95))
    bar = max(4, n // 40)
    cols = int(rng.integers(1, 4))
    for k in range(cols + 1):
        x = int(k * (n - bar) / cols)
        img[:, x : x + bar] = frame
    for y in (0, int(rng.uniform(0.25, 0.45) * n), n - bar):
        img[y : y + bar] = frame
    return img


_GENERATORS = {
    "noise": _gen_noise,
    "stripes": _gen_stripes,
    "checkers": _gen_checkers,
    "gradient": _gen_gradient,
    "marks": _gen_marks,
    "wood": _gen_wood,
    "shelf": _gen_shelf,
    "window": _gen_window,
}
