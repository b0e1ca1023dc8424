"""CPU ray-caster for the synthetic scenes: analytic primitives, vectorised over pixels with NumPy.

Pass 1 (``cast``) intersects every pixel ray with the room box and, per primitive, with the pixels of the
primitive's projected bounding rectangle, keeping the nearest hit: camera depth z (H,W) and primitive id.
Camera rays are d = (x_n, y_n, 1) in the camera frame, so the ray parameter IS the depth z, and the world
direction R d is separable in (row, column), which keeps the per-primitive cost at a few array operations.

Pass 2 (``Renderer.render``) groups the pixels by primitive (a radix sort of the ids), computes hit points,
face normals and texture coordinates per primitive, samples the mip-mapped textures with ``cv2.remap``
(bilinear, wrapped for tiled materials) and shades them: Lambertian point lights with soft shadows from
exponential shadow maps (rendered once per scene from each shadowing light), directional daylight and a
hemispherical ambient term. The output is linear RGB; sensor.py turns it into a camera image.

Conventions: camera frame x right, y down, z forward (OpenCV); world z up; ``T_world_from_camera`` poses.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import cv2
import numpy as np

from grip.data.synth import textures as tx
from grip.data.synth.parts import Scene

NEAR = 0.02
ESM_K = 20.0  # exponential shadow map sharpness (1/m)
SHADOW_RES = 512
SHADOW_FOV_DEG = 150.0


@dataclass
class Rays:
    """Separable pixel rays of a pinhole K: x_n (W,) and y_n (H,) with d_cam = (x_n[u], y_n[v], 1)."""

    K: np.ndarray
    width: int
    height: int
    xn: np.ndarray
    yn: np.ndarray

    @staticmethod
    def of(K: np.ndarray, width: int, height: int) -> Rays:
        K = np.asarray(K, dtype=np.float64)
        u = np.arange(width, dtype=np.float64)
        v = np.arange(height, dtype=np.float64)
        yn = (v - K[1, 2]) / K[1, 1]
        xn = (u - K[0, 2]) / K[0, 0]  # the generator's K has no skew
        return Rays(K, width, height, xn.astype(np.float32), yn.astype(np.float32))


def _rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class _Prim:
    kind: str  # "box" | "cyl"
    index: int
    corners: np.ndarray  # (8,3) world corners of a bounding box, for screen-space culling
    # box: centre, half, R_world_from_local; cylinder: centre xy, radius, z0, z1
    center: np.ndarray
    half: np.ndarray
    R: np.ndarray
    radius: float = 0.0
    z0: float = 0.0
    z1: float = 0.0
    materials: tuple[int, ...] = ()


def _box_corners(center: np.ndarray, half: np.ndarray, R: np.ndarray) -> np.ndarray:
    s = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=np.float64)
    return center + (s * half) @ R.T


_CORNERS: dict[int, tuple[list, np.ndarray]] = {}


def _all_corners(prims: list[_Prim]) -> np.ndarray:
    """Stacked bounding-box corners (P,8,3) of a primitive list (cached per list object)."""
    hit = _CORNERS.get(id(prims))
    if hit is None or hit[0] is not prims:
        if len(_CORNERS) > 16:
            _CORNERS.clear()
        hit = (prims, np.stack([p.corners for p in prims]) if prims else np.zeros((0, 8, 3)))
        _CORNERS[id(prims)] = hit
    return hit[1]


def build_prims(scene: Scene) -> list[_Prim]:
    """Primitive list in id order (id 0 is the room; prims[i] has id i + 1)."""
    out: list[_Prim] = []
    for i, b in enumerate(scene.boxes):
        R = _rz(b.yaw)
        out.append(
            _Prim("box", i, _box_corners(b.center, b.half, R), b.center, b.half, R, materials=b.materials)
        )
    for i, c in enumerate(scene.cylinders):
        center = np.array([c.center[0], c.center[1], (c.z0 + c.z1) / 2])
        half = np.array([c.radius, c.radius, (c.z1 - c.z0) / 2])
        out.append(
            _Prim(
                "cyl",
                i,
                _box_corners(center, half, np.eye(3)),
                center,
                half,
                np.eye(3),
                c.radius,
                c.z0,
                c.z1,
                c.materials,
            )
        )
    return out


# ----------------------------------------------------------------------------- pass 1
def _screen_rects(corners: np.ndarray, R: np.ndarray, c: np.ndarray, rays: Rays) -> np.ndarray:
    """Pixel rectangles (P,4) = (v0, v1, u0, u1) covering the projections of corners (P,8,3); empty
    (v0 >= v1) when a box is fully behind the camera; a box that straddles the near plane is clipped first."""
    H, W = rays.height, rays.width
    pc = (corners - c) @ R  # camera frame (P,8,3)
    z = pc[..., 2]
    K = rays.K
    with np.errstate(divide="ignore", invalid="ignore"):
        zs = np.where(z > NEAR, z, 1.0)
        u = K[0, 0] * pc[..., 0] / zs + K[0, 2]
        v = K[1, 1] * pc[..., 1] / zs + K[1, 2]
    out = np.empty((len(corners), 4), dtype=np.int64)
    out[:, 0] = np.clip(np.floor(v.min(axis=1)) - 1, 0, H)
    out[:, 1] = np.clip(np.ceil(v.max(axis=1)) + 2, 0, H)
    out[:, 2] = np.clip(np.floor(u.min(axis=1)) - 1, 0, W)
    out[:, 3] = np.clip(np.ceil(u.max(axis=1)) + 2, 0, W)
    straddle = np.flatnonzero(np.any(z <= NEAR, axis=1) & np.any(z > NEAR, axis=1))
    for i in straddle:  # clip the box edges at the near plane and bound what is in front of it
        a, b = pc[i, _EDGES[:, 0]], pc[i, _EDGES[:, 1]]  # (12,3) edge end points
        za, zb = a[:, 2] - NEAR, b[:, 2] - NEAR
        cross = (za > 0) != (zb > 0)
        lam = za[cross] / (za[cross] - zb[cross])
        q = np.concatenate([pc[i][z[i] > NEAR], a[cross] + lam[:, None] * (b[cross] - a[cross])])
        qz = np.maximum(q[:, 2], NEAR)
        uu = K[0, 0] * q[:, 0] / qz + K[0, 2]
        vv = K[1, 1] * q[:, 1] / qz + K[1, 2]
        out[i] = (
            np.clip(np.floor(vv.min()) - 1, 0, H),
            np.clip(np.ceil(vv.max()) + 2, 0, H),
            np.clip(np.floor(uu.min()) - 1, 0, W),
            np.clip(np.ceil(uu.max()) + 2, 0, W),
        )
    out[np.all(z <= NEAR, axis=1)] = (0, 0, 0, 0)
    return out


# the 12 edges of a box whose corners are ordered as in _box_corners (index bits: x, y, z)
_EDGES = np.array([(a, a | bit) for bit in (4, 2, 1) for a in range(8) if not a & bit])


def _dir(M: np.ndarray, k: int, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Component k of M @ (x_n, y_n, 1) over a pixel rectangle: (h, w) float32."""
    return (np.float32(M[k, 0]) * xs + np.float32(M[k, 2]))[None, :] + (np.float32(M[k, 1]) * ys)[:, None]


def cast(
    scene: Scene, prims: list[_Prim], R: np.ndarray, c: np.ndarray, rays: Rays
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit for every pixel: depth along the camera z (H,W) float32 and primitive id (H,W) int16.

    ``R`` (3,3) is R_world_from_camera and ``c`` (3,) the camera centre in the world. Id 0 is the room.
    """
    H, W = rays.height, rays.width
    Lx, Ly, Hz = scene.size
    lo = np.array([0.0, 0.0, 0.0])
    hi = np.array([Lx, Ly, Hz])
    # room: exit distance of the box the camera stands in
    t = np.full((H, W), np.inf, dtype=np.float32)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for k in range(3):
            d = _dir(R, k, rays.xn, rays.yn)
            bound = np.where(d > 0, np.float32(hi[k] - c[k]), np.float32(lo[k] - c[k]))
            np.minimum(t, bound / d, out=t)
        pid = np.zeros((H, W), dtype=np.int16)
        corners = _all_corners(prims)
        rects = _screen_rects(corners, R, c, rays).tolist() if len(prims) else []
        for i, p in enumerate(prims, start=1):
            v0, v1, u0, u1 = rects[i - 1]
            if v0 >= v1 or u0 >= u1:
                continue
            xs, ys = rays.xn[u0:u1], rays.yn[v0:v1]
            tt = _hit_box(p, R, c, xs, ys) if p.kind == "box" else _hit_cyl(p, R, c, xs, ys)
            ts = t[v0:v1, u0:u1]
            closer = tt < ts
            np.copyto(ts, tt, where=closer)
            np.copyto(pid[v0:v1, u0:u1], np.int16(i), where=closer)
    return t, pid


def _hit_box(p: _Prim, R: np.ndarray, c: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    M = p.R.T @ R  # local-from-camera rotation
    o = p.R.T @ (c - p.center)
    tn = tf = None
    for k in range(3):
        inv = 1.0 / _dir(M, k, xs, ys)
        t1 = np.float32(-p.half[k] - o[k]) * inv
        t2 = np.float32(p.half[k] - o[k]) * inv
        a, b = np.minimum(t1, t2), np.maximum(t1, t2)
        tn = a if tn is None else np.maximum(tn, a)
        tf = b if tf is None else np.minimum(tf, b)
    hit = (tn <= tf) & (tn > NEAR)
    return np.where(hit, tn, np.float32(np.inf))


def _hit_cyl(p: _Prim, R: np.ndarray, c: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    dx, dy, dz = _dir(R, 0, xs, ys), _dir(R, 1, xs, ys), _dir(R, 2, xs, ys)
    ox, oy, oz = np.float32(c[0] - p.center[0]), np.float32(c[1] - p.center[1]), np.float32(c[2])
    a = dx * dx + dy * dy
    b = ox * dx + oy * dy
    cc = ox * ox + oy * oy - np.float32(p.radius**2)
    disc = b * b - a * cc
    ts = (-b - np.sqrt(np.maximum(disc, 0))) / a
    z = oz + ts * dz
    ok = (disc > 0) & (z >= p.z0) & (z <= p.z1) & (ts > NEAR)
    tt = np.where(ok, ts, np.float32(np.inf))
    if c[2] > p.z1 or c[2] < p.z0:
        zc = p.z1 if c[2] > p.z1 else p.z0
        tc = np.float32(zc - c[2]) / dz
        px, py = ox + tc * dx, oy + tc * dy
        okc = (px * px + py * py <= np.float32(p.radius**2)) & (tc > NEAR) & (tc < tt)
        tt = np.where(okc, tc, tt)
    return tt


# ----------------------------------------------------------------------------- shadows
@dataclass
class ShadowMap:
    position: np.ndarray  # light centre (3,)
    f: float
    c: float
    esm: np.ndarray  # (S,S) float32: exp(k (d - dmax)), blurred
    dmax: float


def _light_rotation() -> np.ndarray:
    """R_world_from_lightcam of a camera looking straight down (x = world x, y = -world y, z = -world z)."""
    return np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


def shadow_map(scene: Scene, prims: list[_Prim], position: np.ndarray, res: int = SHADOW_RES) -> ShadowMap:
    f = (res / 2) / math.tan(math.radians(SHADOW_FOV_DEG / 2))
    cpx = (res - 1) / 2
    K = np.array([[f, 0, cpx], [0, f, cpx], [0, 0, 1.0]])
    d, _ = cast(scene, prims, _light_rotation(), position, Rays.of(K, res, res))
    d = np.where(np.isfinite(d), d, 0).astype(np.float32)
    dmax = float(d.max()) + 0.1
    esm = np.exp(np.float32(ESM_K) * (d - np.float32(dmax))).astype(np.float32)
    esm = cv2.GaussianBlur(esm, (0, 0), 1.2)
    return ShadowMap(np.asarray(position, dtype=np.float64), float(f), float(cpx), esm, dmax)


def shadow_factor(sm: ShadowMap, px: np.ndarray, py: np.ndarray, pz: np.ndarray) -> np.ndarray:
    """Fraction of the light reaching world points (px, py, pz) (N,) float32 each, in [0, 1]."""
    z = np.float32(sm.position[2]) - pz
    ok = z > 0.05
    zs = np.where(ok, z, np.float32(1.0))
    u = np.float32(sm.f) * (px - np.float32(sm.position[0])) / zs + np.float32(sm.c)
    v = np.float32(sm.f) * (np.float32(sm.position[1]) - py) / zs + np.float32(sm.c)
    e = _remap_flat(sm.esm, u, v, cv2.BORDER_CONSTANT, border_value=1.0)[:, 0]
    bias = np.float32(0.03)
    s = e * np.exp(np.float32(ESM_K) * (np.float32(sm.dmax) - z + bias))
    return np.where(ok, np.minimum(s, 1.0), np.float32(1.0))


# ----------------------------------------------------------------------------- texture sampling
_REMAP_COLS = 1024


def _remap_flat(
    img: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    border: int,
    border_value: float = 0.0,
    lut: np.ndarray | None = None,
) -> np.ndarray:
    """Bilinear samples of img at (u, v) pixel coordinates (N,) -> (N, C) (cv2.remap on a padded block),
    optionally passed through a per-channel look-up table ``lut`` (1,256,C) (cv2.LUT)."""
    n = u.shape[0]
    rows = max(1, -(-n // _REMAP_COLS))
    mu = np.zeros(rows * _REMAP_COLS, dtype=np.float32)
    mv = np.zeros(rows * _REMAP_COLS, dtype=np.float32)
    mu[:n] = u
    mv[:n] = v
    out = cv2.remap(
        img,
        mu.reshape(rows, _REMAP_COLS),
        mv.reshape(rows, _REMAP_COLS),
        cv2.INTER_LINEAR,
        borderMode=border,
        borderValue=border_value,
    )
    if lut is not None:
        out = cv2.LUT(out, lut)
    return out.reshape(rows * _REMAP_COLS, -1)[:n]


def mip_level(ratio: np.ndarray) -> np.ndarray:
    """floor(log2(ratio) + 0.25) for positive float32 ``ratio`` (N,), via the float exponent bits; >= 0."""
    r = np.maximum(ratio, np.float32(1.0)) * np.float32(2.0**0.25)
    return (r.astype(np.float32).view(np.int32) >> 23) - 127


def sample_texture(
    tex: tx.Texture,
    U: np.ndarray,
    V: np.ndarray,
    level: np.ndarray,
    wrap: bool,
    lut: np.ndarray | None = None,
) -> np.ndarray:
    """Texture samples (N,3) at level-0 texel coordinates (U, V) (N,) with a per-pixel mip ``level`` (N,) int
    (bilinear within the level): uint8 sRGB, or float32 through ``lut`` (1,256,3) when given."""
    h0, w0 = tex.shape
    border = cv2.BORDER_WRAP if wrap else cv2.BORDER_REFLECT
    level = np.minimum(level, len(tex.levels) - 1)
    lo, hi = int(level.min()), int(level.max())
    if lo == hi:
        img = tex.levels[lo]
        sy, sx = np.float32(img.shape[0] / h0), np.float32(img.shape[1] / w0)
        return _remap_flat(img, U * sx + (sx * 0.5 - 0.5), V * sy + (sy * 0.5 - 0.5), border, lut=lut)
    out = np.empty((U.shape[0], 3), dtype=np.uint8 if lut is None else lut.dtype)
    for lv in range(lo, hi + 1):
        sel = np.flatnonzero(level == lv)
        if len(sel) == 0:
            continue
        img = tex.levels[lv]
        sy, sx = np.float32(img.shape[0] / h0), np.float32(img.shape[1] / w0)
        out[sel] = _remap_flat(
            img, U[sel] * sx + (sx * 0.5 - 0.5), V[sel] * sy + (sy * 0.5 - 0.5), border, lut=lut
        )
    return out


# ----------------------------------------------------------------------------- renderer
@dataclass
class Frame:
    """Per-pixel render output: depth z (H,W) float32 (inf: nothing), linear colour (H,W,3) float32,
    |cos| of the incidence angle (H,W), primitive id (H,W) int16, a no-depth mask (H,W) (glass) and the
    surface's linear albedo luminance (H,W) float32."""

    depth: np.ndarray
    color: np.ndarray
    cos: np.ndarray
    prim: np.ndarray
    no_depth: np.ndarray
    albedo: np.ndarray


@dataclass
class _Hits:
    """Hit data of one primitive's pixels (all (n,) float32): normal, face index, face coords (m), extents."""

    nx: np.ndarray
    ny: np.ndarray
    nz: np.ndarray
    face: np.ndarray
    U: np.ndarray
    V: np.ndarray
    eu: np.ndarray
    ev: np.ndarray


class Renderer:
    """Renders one scene with one camera model; textures and shadow maps are prepared once."""

    def __init__(self, scene: Scene, K: np.ndarray, width: int, height: int, *, shadows: bool = True):
        self.scene = scene
        self.rays = Rays.of(K, width, height)
        self.prims = build_prims(scene)
        self.textures: dict[str, tx.Texture] = {}
        for m in scene.materials:
            key = m.texture + ("@tile" if m.mode == "tile" else "")
            if key not in self.textures:
                self.textures[key] = tx.get_texture(m.texture, tileable=m.mode == "tile")
        self.tint = np.array([m.tint for m in scene.materials], dtype=np.float32)
        self.shadow_maps: list[ShadowMap | None] = []
        for light in scene.lights:
            if shadows and light.kind == "point" and light.shadows:
                self.shadow_maps.append(shadow_map(scene, self.prims, light.position))
            else:
                self.shadow_maps.append(None)
        self.f = float(np.sqrt(K[0, 0] * K[1, 1]))
        self.xn_full = np.tile(self.rays.xn, height)  # x_n of every pixel in row-major order (H*W,)
        self.yn_full = np.repeat(self.rays.yn, width)
        self.timings: dict[str, float] | None = None  # set to {} to accumulate per-part seconds
        # per material: sRGB -> linear (gamma 2 approximation, matching sensor.expose) times the tint
        ramp = (np.arange(256, dtype=np.float32) / np.float32(255.0)) ** 2
        self.luts = [
            np.ascontiguousarray((ramp[None, :, None] * t[None, None, :]).astype(np.float32))
            for t in self.tint
        ]

    def render(self, T_world_from_camera: np.ndarray) -> Frame:
        """Render the view of camera pose ``T_world_from_camera`` (4,4).

        Pixels are processed in the order of their primitive id (a radix sort), so that every primitive's
        pixels are one contiguous slice; results are scattered back to image order once at the end.
        """
        T = np.asarray(T_world_from_camera, dtype=np.float64)
        R, c = T[:3, :3], T[:3, 3]
        rays = self.rays
        H, W = rays.height, rays.width
        N = H * W
        t0 = time.process_time()
        t, pid = cast(self.scene, self.prims, R, c, rays)
        t1 = time.process_time()
        pf = pid.reshape(N)
        order = np.argsort(pf, kind="stable")  # radix sort of int16 ids
        counts = np.bincount(pf, minlength=len(self.prims) + 1)
        starts = np.concatenate([[0], np.cumsum(counts)])
        ts = np.take(t.reshape(N), order)
        ts[~np.isfinite(ts)] = 0.0
        xs = np.take(self.xn_full, order)
        ys = np.take(self.yn_full, order)
        Rf = R.astype(np.float32)
        d = [Rf[k, 0] * xs + Rf[k, 1] * ys + Rf[k, 2] for k in range(3)]
        dn = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        p = [np.float32(c[k]) + d[k] * ts for k in range(3)]
        nrm = [np.empty(N, np.float32) for _ in range(3)]
        cos_s = np.empty(N, np.float32)
        ray_len = ts * dn
        albedo = np.empty((N, 3), np.float32)
        emit = np.zeros(N, np.float32)
        for i in np.flatnonzero(counts):
            sl = slice(int(starts[i]), int(starts[i + 1]))
            px, py, pz = p[0][sl], p[1][sl], p[2][sl]
            if i == 0:
                h = self._room_hits(px, py, pz, (d[0][sl], d[1][sl], d[2][sl]))
                mats = np.asarray(self.scene.room_materials, dtype=np.int32)
            else:
                prim = self.prims[i - 1]
                h = _box_hits(prim, px, py, pz) if prim.kind == "box" else _cyl_hits(prim, px, py, pz)
                mats = np.asarray(prim.materials, dtype=np.int32)
            nrm[0][sl], nrm[1][sl], nrm[2][sl] = h.nx, h.ny, h.nz
            cg = np.abs(h.nx * d[0][sl] + h.ny * d[1][sl] + h.nz * d[2][sl]) / dn[sl]
            cos_s[sl] = cg
            self._albedo(sl, mats, h, ray_len[sl], cg, albedo, emit)
        t2 = time.process_time()
        color_s = self._shade(p, nrm, albedo, emit)
        inv = np.empty(N, np.int64)
        inv[order] = np.arange(N)
        color = np.take(color_s, inv, axis=0)
        cos = np.take(cos_s, inv)
        no_depth = np.take(emit > 1.0, inv)
        albedo_lum = np.take(albedo @ np.array([0.2126, 0.7152, 0.0722], np.float32), inv)
        t3 = time.process_time()
        if self.timings is not None:
            for key, dt in (("raycast", t1 - t0), ("surfaces+textures", t2 - t1), ("lighting", t3 - t2)):
                self.timings[key] = self.timings.get(key, 0.0) + dt
        return Frame(t, color.reshape(H, W, 3), cos.reshape(H, W), pid, no_depth.reshape(H, W),
                     albedo_lum.reshape(H, W))  # fmt: skip

    def _room_hits(self, px: np.ndarray, py: np.ndarray, pz: np.ndarray, d) -> _Hits:
        Lx, Ly, Hz = (np.float32(v) for v in self.scene.size)
        # faces: 0 wall x=0, 1 wall x=Lx, 2 wall y=0, 3 wall y=Ly, 4 floor, 5 ceiling; the exit face is the
        # nearest of the three planes the ray heads for
        hx, hy, hz = d[0] > 0, d[1] > 0, d[2] > 0
        ex = np.where(hx, Lx - px, px)
        ey = np.where(hy, Ly - py, py)
        ez = np.where(hz, Hz - pz, pz)
        ax0 = (ex <= ey) & (ex <= ez)
        ax1 = ~ax0 & (ey <= ez)
        ax2 = ~(ax0 | ax1)
        face = np.where(ax0, hx.astype(np.int32), np.where(ax1, 2 + hy, 4 + hz))
        one, zero = np.float32(1), np.float32(0)
        nx = np.where(ax0, np.where(hx, -one, one), zero)
        ny = np.where(ax1, np.where(hy, -one, one), zero)
        nz = np.where(ax2, np.where(hz, -one, one), zero)
        # u along the viewer's right, v downwards on walls
        U = np.where(ax0, np.where(hx, Ly - py, py), np.where(ax1 & ~hy, Lx - px, px))
        V = np.where(ax2, np.where(hz, Ly - py, py), Hz - pz)
        eu = np.where(ax0, Ly, Lx)
        ev = np.where(ax2, Ly, Hz)
        return _Hits(nx, ny, nz, face, U, V, eu, ev)

    def _albedo(
        self, sl: slice, mats: np.ndarray, h: _Hits, ray_len: np.ndarray, cg: np.ndarray, albedo, emit
    ) -> None:
        """Sample the textures of one primitive's pixels (slice ``sl`` of the sorted arrays) into albedo."""
        # pixel footprint on the surface (m): grows with distance and (softly) with obliquity
        foot = ray_len / (np.float32(self.f) * np.sqrt(np.maximum(cg, np.float32(0.05))))
        m_of = np.take(mats, h.face)
        present = np.flatnonzero(np.bincount(m_of))
        a_view = albedo[sl]
        e_view = emit[sl]
        for m in present:
            sel = None if len(present) == 1 else np.flatnonzero(m_of == m)
            mat = self.scene.materials[int(m)]
            tex = self.textures[mat.texture + ("@tile" if mat.mode == "tile" else "")]

            def pick(a, sel=sel):
                return a if sel is None else a[sel]

            th, tw = tex.shape
            U, V = pick(h.U), pick(h.V)
            if mat.mode == "tile":
                s = np.float32(tw / mat.scale)
                Ut, Vt = U * s, V * s
                texel = np.float32(mat.scale / tw)
                wrap = True
            else:
                eu, ev = pick(h.eu), pick(h.ev)
                Ut = U / eu * np.float32(tw - 1)
                Vt = V / ev * np.float32(th - 1)
                texel = np.sqrt(eu * ev / np.float32(tw * th))
                wrap = False
            col = sample_texture(tex, Ut, Vt, mip_level(pick(foot) / texel), wrap, self.luts[int(m)])
            if sel is None:
                a_view[:] = col
                if mat.emissive > 0:
                    e_view[:] = mat.emissive
            else:
                a_view[sel] = col
                if mat.emissive > 0:
                    e_view[sel] = mat.emissive

    def _shade(self, p, n, albedo: np.ndarray, emit: np.ndarray) -> np.ndarray:
        """Linear radiance (N,3) of points p (3 arrays (N,)) with normals n (3 arrays) and albedo (N,3)."""
        sc = self.scene
        hemi = np.float32(1.0) - np.float32(0.15) * n[2]  # down-facing surfaces get the bounce from the floor
        E = [hemi * np.float32(a) for a in sc.ambient]
        for light, sm in zip(sc.lights, self.shadow_maps):
            col = np.asarray(light.color, dtype=np.float32) * np.float32(light.intensity)
            if light.kind == "point":
                lx, ly, lz = (np.float32(v) - p[k] for k, v in enumerate(light.position))
                d2 = lx * lx + ly * ly + lz * lz
                ndl = n[0] * lx + n[1] * ly + n[2] * lz
                w = np.maximum(ndl, np.float32(0)) / (d2 * np.sqrt(d2))
                if sm is not None:
                    w *= shadow_factor(sm, p[0], p[1], p[2])
            else:
                dv = light.direction.astype(np.float32)
                w = np.maximum(-(n[0] * dv[0] + n[1] * dv[1] + n[2] * dv[2]), np.float32(0))
            for k in range(3):
                E[k] += w * col[k]
        out = albedo * np.stack(E, axis=1)
        glow = np.flatnonzero(emit > 0)
        out[glow] = albedo[glow] * emit[glow, None]
        return out


def _box_hits(prim: _Prim, px: np.ndarray, py: np.ndarray, pz: np.ndarray) -> _Hits:
    cs, sn = np.float32(prim.R[0, 0]), np.float32(prim.R[1, 0])
    ex, ey = px - np.float32(prim.center[0]), py - np.float32(prim.center[1])
    qx, qy, qz = cs * ex + sn * ey, -sn * ex + cs * ey, pz - np.float32(prim.center[2])
    hx, hy, hz = (np.float32(v) for v in prim.half)
    rx, ry, rz = np.abs(qx) / hx, np.abs(qy) / hy, np.abs(qz) / hz
    ax0 = (rx >= ry) & (rx >= rz)
    ax1 = ~ax0 & (ry >= rz)
    ax2 = ~(ax0 | ax1)
    one, zero = np.float32(1), np.float32(0)
    nlx = np.where(ax0, np.where(qx < 0, -one, one), zero)
    nly = np.where(ax1, np.where(qy < 0, -one, one), zero)
    nlz = np.where(ax2, np.where(qz < 0, -one, one), zero)
    face = np.where(ax0, (qx < 0).astype(np.int32), np.where(ax1, 2 + (qy < 0), 4 + (qz < 0)))
    ux, uy, uz = qx + hx, qy + hy, qz + hz  # coordinates from the (-,-,-) corner
    # u along the viewer's right (cross(-n, z)), v down on vertical faces
    U = np.where(ax0, np.where(qx < 0, 2 * hy - uy, uy), np.where(ax1 & (qy >= 0), 2 * hx - ux, ux))
    V = np.where(ax2, np.where(qz >= 0, 2 * hy - uy, uy), 2 * hz - uz)
    eu = np.where(ax0, 2 * hy, 2 * hx)
    ev = np.where(ax2, 2 * hy, 2 * hz)
    return _Hits(cs * nlx - sn * nly, sn * nlx + cs * nly, nlz, face, U, V, eu, ev)


def _cyl_hits(prim: _Prim, px: np.ndarray, py: np.ndarray, pz: np.ndarray) -> _Hits:
    r = np.float32(prim.radius)
    qx = px - np.float32(prim.center[0])
    qy = py - np.float32(prim.center[1])
    rad = np.sqrt(qx * qx + qy * qy)
    hz = np.float32((prim.z1 - prim.z0) / 2)
    zc = pz - np.float32((prim.z0 + prim.z1) / 2)
    side = rad / r >= np.abs(zc) / hz
    face = np.where(side, 0, np.where(zc > 0, 1, 2))
    inv = 1.0 / np.maximum(rad, np.float32(1e-6))
    zero, one = np.float32(0), np.float32(1)
    nx = np.where(side, qx * inv, zero)
    ny = np.where(side, qy * inv, zero)
    nz = np.where(side, zero, np.where(zc > 0, one, -one))
    ang = (np.arctan2(qy, qx) + np.float32(math.pi)) * r
    U = np.where(side, ang, qx + r)
    V = np.where(side, hz - zc, qy + r)
    eu = np.where(side, np.float32(2 * math.pi) * r, 2 * r)
    ev = np.where(side, 2 * hz, 2 * r)
    return _Hits(nx, ny, nz, face, U, V, eu, ev)
