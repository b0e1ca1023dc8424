"""Handheld-like camera trajectories that stay in the free band of the room and look at its content.

A path is a rounded loop (superellipse) inset from the walls, with a slowly wandering inset and height; the
camera looks at a target that drifts over the central furniture and the interest points of the scene
(objects, shelves, posters), with a slowly varying yaw offset, a little roll and a high-frequency hand
shake. The path is sampled densely (1 mm) and then re-timed: frame k+1 is the first dense sample whose
step from frame k reaches ``max(translation / T, rotation / R) >= g`` (T, R drawn per sequence, g a smooth
speed factor), which keeps every step within about 1-3 cm and 0.5-2 degrees.

A candidate path is rejected (and a new one drawn from the same random stream) if it comes closer than
``CAMERA_CLEARANCE`` to furniture, if a step leaves the stated ranges, or if a low-resolution depth check
finds a frame that looks at a nearby blank surface.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from grip.data.synth.parts import CAMERA_CLEARANCE, Scene
from grip.data.synth.scene import clearance
from grip.geometry import rotation_angle_deg

STEP_T = (0.010, 0.030)  # metres per frame
STEP_R = (0.5, 2.0)  # degrees per frame
DENSE = 0.001  # m
MAX_LEAD_DEG = 90.0  # how far the view may run ahead of / behind its look-at schedule


@dataclass
class _Smooth:
    """A smooth random function of arc length: sum of sinusoids with wavelengths in [lo, hi] metres."""

    freqs: np.ndarray
    phases: np.ndarray
    amps: np.ndarray

    @staticmethod
    def make(rng: np.random.Generator, lo: float, hi: float, n: int = 3) -> _Smooth:
        wl = np.exp(rng.uniform(np.log(lo), np.log(hi), size=n))
        amps = rng.uniform(0.5, 1.0, size=n)
        return _Smooth(2 * np.pi / wl, rng.uniform(0, 2 * np.pi, size=n), amps / amps.sum())

    def __call__(self, s: np.ndarray) -> np.ndarray:
        """Values in [-1, 1] at arc lengths s (M,)."""
        return np.sin(s[:, None] * self.freqs[None, :] + self.phases[None, :]) @ self.amps


def look_rotation(forward: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """R_world_from_camera (M,3,3) for forward directions (M,3) (camera z), world z up, roll (M,) rad."""
    f = forward / np.linalg.norm(forward, axis=1, keepdims=True)
    up = np.array([0.0, 0.0, 1.0])
    right = np.cross(f, up)
    right /= np.linalg.norm(right, axis=1, keepdims=True)
    down = np.cross(f, right)
    cr, sr = np.cos(roll)[:, None], np.sin(roll)[:, None]
    x = cr * right + sr * down
    y = -sr * right + cr * down
    return np.stack([x, y, f], axis=2)


def _resample(points: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Re-sample a polyline (M,k) at uniform arc length ``step``; returns (points (N,k), arc length (N,))."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    sn = np.arange(0.0, s[-1], step)
    out = np.stack([np.interp(sn, s, points[:, k]) for k in range(points.shape[1])], axis=1)
    return out, sn


def _candidate(scene: Scene, rng: np.random.Generator, frames: int):
    Lx, Ly, H = scene.size
    inset0 = rng.uniform(0.95, 1.2)
    expo = rng.uniform(2.6, 5.0)
    direction = rng.choice([-1.0, 1.0])
    phi0 = rng.uniform(0, 2 * np.pi)
    t_step = rng.uniform(0.014, 0.021)
    need = frames * t_step * 1.25 + 1.5
    # base loop in the floor plane, sampled finely in angle, then at uniform arc length
    inset_f = _Smooth.make(rng, 1.5, 6.0)
    a, b = Lx / 2 - inset0, Ly / 2 - inset0
    perim = 2 * np.pi * math.sqrt((a * a + b * b) / 2)
    turns = need / perim * 1.2 + 0.05
    phi = phi0 + direction * np.linspace(0, 2 * np.pi * turns, max(2000, int(need / DENSE * 2)))
    ell = (phi - phi0) * direction * perim / (2 * np.pi)
    inset = inset0 + 0.07 * inset_f(ell)
    c, s = np.cos(phi), np.sin(phi)
    ex = 2.0 / expo
    x = Lx / 2 + (Lx / 2 - inset) * np.sign(c) * np.abs(c) ** ex
    y = Ly / 2 + (Ly / 2 - inset) * np.sign(s) * np.abs(s) ** ex
    xy, sl = _resample(np.stack([x, y], axis=1), DENSE / 2)
    # height, look target, yaw offset, roll and shake as smooth functions of arc length
    h0 = rng.uniform(1.25, min(1.65, H - 0.6))
    z = h0 + 0.08 * _Smooth.make(rng, 1.0, 4.0)(sl)
    pos, sd = _resample(np.concatenate([xy, z[:, None]], axis=1), DENSE)
    x0, y0, x1, y1 = scene.centre_box
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    hx, hy = max((x1 - x0) / 2, 0.2), max((y1 - y0) / 2, 0.2)
    tx_f, ty_f = _Smooth.make(rng, 1.5, 5.0), _Smooth.make(rng, 1.5, 5.0)
    tz_f = _Smooth.make(rng, 2.0, 6.0)
    target = np.stack([cx + hx * 1.2 * tx_f(sd), cy + hy * 1.2 * ty_f(sd), 0.65 + 0.3 * tz_f(sd)], axis=1)
    # now and then pull the target towards an interest point (object, shelf, poster) near the camera
    pts = np.asarray(scene.interest)
    if len(pts):
        w_f = _Smooth.make(rng, 3.0, 10.0)
        mix = np.clip(0.5 + 0.9 * w_f(sd), 0.0, 0.8)[:, None]
        seg = 2.5
        nseg = int(sd[-1] // seg) + 2
        chosen = np.empty((nseg, 3))
        for j in range(nseg):
            here = pos[min(len(pos) - 1, int(j * seg / DENSE))]
            dist = np.linalg.norm(pts[:, :2] - here[:2], axis=1)
            near = np.flatnonzero((dist > 0.8) & (dist < 2.8))
            chosen[j] = pts[rng.choice(near)] if len(near) else pts[int(np.argmin(np.abs(dist - 1.8)))]
        j = (sd // seg).astype(np.int64)
        frac = ((sd % seg) / seg)[:, None]
        frac = frac * frac * (3 - 2 * frac)
        poi = chosen[j] * (1 - frac) + chosen[j + 1] * frac
        target = target * (1 - mix) + poi * mix
    fwd = target - pos
    yaw_off = np.radians(rng.uniform(25, 45)) * _Smooth.make(rng, 2.0, 5.0)(sd)
    cy_, sy_ = np.cos(yaw_off), np.sin(yaw_off)
    fwd = np.stack([cy_ * fwd[:, 0] - sy_ * fwd[:, 1], sy_ * fwd[:, 0] + cy_ * fwd[:, 1], fwd[:, 2]], axis=1)
    horiz = np.linalg.norm(fwd[:, :2], axis=1)
    pitch = np.arctan2(fwd[:, 2], horiz) + np.radians(rng.uniform(6, 12)) * _Smooth.make(rng, 1.5, 4.0)(sd)
    pitch = np.clip(pitch, np.radians(-45), np.radians(10))
    fwd = np.stack(
        [fwd[:, 0] / horiz * np.cos(pitch), fwd[:, 1] / horiz * np.cos(pitch), np.sin(pitch)], axis=1
    )
    # low-pass the viewing direction (about 0.3 m of path) so that it turns without jerks
    fwd = gaussian_filter1d(fwd, sigma=0.3 / DENSE, axis=0, mode="nearest")
    roll = np.radians(rng.uniform(1.0, 4.0)) * _Smooth.make(rng, 1.5, 5.0)(sd)
    R = look_rotation(fwd, roll)
    g = 1.0 + 0.18 * _Smooth.make(rng, 1.0, 4.0)(sd)
    # hand tremor: a small rotation that depends on the frame index (applied after re-timing)
    shake = (_Smooth.make(rng, 7.0, 20.0), _Smooth.make(rng, 7.0, 20.0), np.radians(rng.uniform(0.05, 0.15)))
    return pos, R, g, t_step, shake


def _frames(
    pos: np.ndarray,
    R: np.ndarray,
    g: np.ndarray,
    t_step: float,
    frames: int,
    r_lo: float = 0.7,
    r_hi: float = 1.7,
):
    """Pick frame samples on the dense path: (position indices (F,), orientation indices (F,), max lead deg).

    Positions advance by ``t_step * g`` metres per frame. Orientations follow the path's own orientation
    curve by its rotation arc length: each frame moves along it by the amount the path rotated over the
    frame's translation, clamped to [r_lo, r_hi] degrees, so the view runs slightly ahead of (or behind) the
    look-at schedule where the path turns too slowly (or too fast). None if the dense path is too short.
    """
    tr = np.einsum("kab,kab->k", R[1:], R[:-1])
    dang = np.degrees(np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)))
    sig = np.concatenate([[0.0], np.cumsum(dang)])
    m = len(pos)
    ell = np.zeros(frames)
    for k in range(1, frames):
        i = min(m - 1, int(round(ell[k - 1] / DENSE)))
        ell[k] = ell[k - 1] + t_step * g[i]
    ip = np.rint(ell / DENSE).astype(np.int64)
    if ip[-1] >= m:
        return None
    target = sig[ip]
    hat = np.zeros(frames)
    for k in range(1, frames):
        hat[k] = hat[k - 1] + float(np.clip(target[k] - hat[k - 1], r_lo, r_hi))
    if hat[-1] > sig[-1]:
        return None
    io = np.minimum(np.searchsorted(sig, hat), m - 1)
    return ip, io, float(np.max(np.abs(hat - target)))


def _tremor(shake, frames: int) -> np.ndarray:
    """Small rotations (frames,3,3) about the camera x and y axes (to right-multiply R_world_from_camera)."""
    fx, fy, amp = shake
    k = np.arange(frames, dtype=np.float64)
    ax, ay = amp * fx(k), amp * fy(k)
    cx, sx, cy, sy = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay)
    out = np.zeros((frames, 3, 3))
    # R_x(ax) @ R_y(ay)
    out[:, 0, 0], out[:, 0, 2] = cy, sy
    out[:, 1, 0], out[:, 1, 1], out[:, 1, 2] = sx * sy, cx, -sx * cy
    out[:, 2, 0], out[:, 2, 1], out[:, 2, 2] = -cx * sy, sx, cx * cy
    return out


def step_sizes(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-step translation (m) and rotation (deg) of consecutive T_world_from_camera poses (F,4,4)."""
    dt = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    dr = np.array(
        [rotation_angle_deg(poses[k, :3, :3].T @ poses[k + 1, :3, :3]) for k in range(len(poses) - 1)]
    )
    return dt, dr


def make_trajectory(
    scene: Scene,
    rng: np.random.Generator,
    frames: int,
    view_check: Callable[[np.ndarray], bool] | None = None,
    attempts: int = 40,
) -> np.ndarray:
    """Camera poses T_world_from_camera (frames,4,4) float64 for ``scene``.

    ``view_check(pose) -> bool`` (e.g. a low-resolution depth test) may veto individual frames; a candidate
    path is kept only if every check passes. After ``attempts`` candidates the best one is returned.
    """
    best, best_bad = None, None
    for _ in range(attempts):
        pos, R, g, t_step, shake = _candidate(scene, rng, frames)
        sel = _frames(pos, R, g, t_step, frames)
        if sel is None:
            continue
        ip, io, lead = sel
        poses = np.tile(np.eye(4), (frames, 1, 1))
        poses[:, :3, :3] = R[io] @ _tremor(shake, frames)
        poses[:, :3, 3] = pos[ip]
        bad = int(lead > MAX_LEAD_DEG)
        clear = clearance(scene, pos[ip[0] : ip[-1] + 1 : 10, :2])
        bad += int(np.sum(clear < CAMERA_CLEARANCE))
        if frames > 1:
            dt, dr = step_sizes(poses)
            bad += int(np.sum((dt < STEP_T[0]) | (dt > STEP_T[1]) | (dr < STEP_R[0]) | (dr > STEP_R[1])))
        if bad == 0 and view_check is not None:
            stride = max(1, frames // 40)
            bad += sum(0 if view_check(poses[k]) else 1 for k in range(0, frames, stride))
        if bad == 0:
            return poses
        if best_bad is None or bad < best_bad:
            best, best_bad = poses, bad
    if best is None:
        raise RuntimeError("could not build a camera path for this room")  # pragma: no cover
    return best
