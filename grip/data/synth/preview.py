"""``grip data preview DIR --out sheet.png``: a contact sheet of an RGB-D dataset in the 7-Scenes layout.

One row per scene and sequence: a label, a few frames as colour and colourised depth (turbo colour map on a
common range, invalid depth black, per-frame depth range printed on the tile), and a top-down plot of the
camera path (time-coloured, with viewing directions) over the floor-plane projection of the back-projected
depth of a few frames. The "up" axis is estimated from the cameras (minus the mean camera y axis); for
synthetic scenes with a scene.json the room outline and furniture footprints are drawn as well.
Drawing uses OpenCV and NumPy only.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import cv2
import numpy as np

from grip.data.datasets import RGBDSequence, Scene, read_7scenes
from grip.geometry import backproject_depth, transform_points
from grip.io import read_depth, read_image, write_image

FONT = cv2.FONT_HERSHEY_SIMPLEX


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("root", help="dataset folder (scenes with seq-XX folders, or one scene folder)")
    parser.add_argument("--out", required=True, help="output PNG")
    parser.add_argument("--frames", type=int, default=4, help="frames shown per sequence (default 4)")
    parser.add_argument("--thumb", type=int, default=200, help="thumbnail width in pixels (default 200)")
    parser.add_argument("--max-rows", type=int, default=40, help="at most this many sequence rows")
    parser.add_argument("--depth-scale", type=float, default=1000.0, help="depth PNG units per metre")


def run(args: argparse.Namespace) -> int:
    sheet = contact_sheet(
        args.root, frames=args.frames, thumb=args.thumb, max_rows=args.max_rows, depth_scale=args.depth_scale
    )
    out = Path(args.out)
    if out.suffix.lower() == ".png":  # small files matter more than speed here
        if not cv2.imwrite(
            str(out), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9]
        ):
            write_image(out, sheet)  # raises a clear error
    else:
        write_image(out, sheet)
    print(f"wrote {args.out} ({sheet.shape[1]}x{sheet.shape[0]})")
    return 0


# ----------------------------------------------------------------------------- drawing helpers
def _text(img: np.ndarray, s: str, org: tuple[int, int], scale: float = 0.45, color=(255, 255, 255)) -> None:
    """Text at ``org``; light colours get a dark outline so that they read on any image."""
    if sum(color) > 300:
        cv2.putText(img, s, org, FONT, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, s, org, FONT, scale, color, 1, cv2.LINE_AA)


def colorize_depth(depth: np.ndarray, dmax: float) -> np.ndarray:
    """Depth (H,W) metres -> (H,W,3) uint8 RGB (turbo on [0, dmax], invalid black)."""
    v = np.clip(depth / max(dmax, 1e-6) * 255.0, 0, 255).astype(np.uint8)
    rgb = cv2.cvtColor(cv2.applyColorMap(v, cv2.COLORMAP_TURBO), cv2.COLOR_BGR2RGB)
    rgb[depth <= 0] = 0
    return rgb


def _legend(width: int, height: int, dmax: float) -> np.ndarray:
    bar = np.linspace(0, dmax, width, dtype=np.float32)[None, :].repeat(height, axis=0)
    img = colorize_depth(bar + 1e-6, dmax)
    step = 1.0 if dmax > 3 else 0.5
    for m in np.arange(0.0, dmax + 1e-6, step):
        x = int(round(m / dmax * (width - 1)))
        cv2.line(img, (x, height - 6), (x, height - 1), (0, 0, 0), 1)
        _text(img, f"{m:g}", (min(x + 2, width - 24), height - 6), 0.38)
    return img


def _pick(n: int, k: int) -> list[int]:
    if n <= k:
        return list(range(n))
    return [int(round(i * (n - 1) / (k - 1))) for i in range(k)] if k > 1 else [0]


# ----------------------------------------------------------------------------- top-down plot
def _plane_basis(poses: np.ndarray, z_up_hint: bool) -> np.ndarray:
    """(3,3) rows e1, e2, up: up is minus the mean camera y axis; e1/e2 span the floor plane."""
    up = -np.nanmean(poses[:, :3, 1], axis=0)
    up /= max(np.linalg.norm(up), 1e-9)
    if z_up_hint or abs(up[2]) > 0.97:
        up = np.array([0.0, 0.0, 1.0]) if up[2] > 0 else up
    ref = np.eye(3)[int(np.argmin(np.abs(up)))]
    if abs(up[2]) > 0.97:
        ref = np.array([1.0, 0.0, 0.0])
    e1 = ref - up * (ref @ up)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    return np.stack([e1, e2, up])


def topdown(
    seq: RGBDSequence,
    K: np.ndarray,
    size: int,
    meta: dict | None,
    depth_scale: float,
    cloud_frames: list[int],
) -> np.ndarray:
    """Square (size,size,3) uint8 plot of the camera path in the floor plane."""
    n = len(seq.frames)
    poses = np.stack([f.T_world_from_camera for f in seq.frames])
    ok = np.all(np.isfinite(poses.reshape(n, -1)), axis=1)
    img = np.full((size, size, 3), 245, np.uint8)
    if not ok.any():
        _text(img, "no valid poses", (8, size // 2), 0.45, (200, 0, 0))
        return img
    synthetic = meta is not None and "room" in meta
    B = _plane_basis(poses[ok], synthetic)
    cams = poses[ok, :3, 3] @ B[:2].T  # (M,2)
    fwd = poses[ok, :3, 2] @ B[:2].T
    # floor-plane projection of a few back-projected depth frames
    pts = []
    for i in cloud_frames:
        if not ok[i]:
            continue
        try:
            d = read_depth(seq.frames[i].depth_path, scale=depth_scale, max_depth=8.0)
        except Exception:  # noqa: BLE001 - a preview skips unreadable frames
            continue
        p, _ = backproject_depth(d[::6, ::6], _scale_K(K, 6))
        if len(p):
            pts.append(transform_points(poses[i], p) @ B[:2].T)
    cloud = np.concatenate(pts) if pts else np.zeros((0, 2))
    # view box: cameras, cloud (robust), room outline when known
    allp = [cams]
    if len(cloud):
        lo, hi = np.percentile(cloud, [1, 99], axis=0)
        allp.append(np.stack([lo, hi]))
    if synthetic:
        Lx, Ly = meta["room"]["size"][:2]
        allp.append(np.array([[0.0, 0.0], [Lx, Ly]]))
    box = np.concatenate(allp)
    lo, hi = box.min(axis=0), box.max(axis=0)
    span = float(max(hi[0] - lo[0], hi[1] - lo[1], 0.5)) * 1.08
    mid = (lo + hi) / 2
    s = (size - 16) / span

    def px(q: np.ndarray) -> np.ndarray:
        # x right, y up on screen
        return np.stack([(q[:, 0] - mid[0]) * s + size / 2, size / 2 - (q[:, 1] - mid[1]) * s], axis=1)

    if len(cloud):
        c = np.rint(px(cloud)).astype(np.int64)
        m = (c[:, 0] >= 0) & (c[:, 0] < size) & (c[:, 1] >= 0) & (c[:, 1] < size)
        dens = np.zeros((size, size), np.float32)
        np.add.at(dens, (c[m, 1], c[m, 0]), 1.0)
        dens = cv2.GaussianBlur(dens, (0, 0), 0.7)
        shade = (
            np.clip(dens / max(np.percentile(dens[dens > 0], 90), 1e-6), 0, 1) if (dens > 0).any() else dens
        )
        img = (img.astype(np.float32) * (1 - 0.6 * shade[..., None])).astype(np.uint8)
    if synthetic:
        Lx, Ly = meta["room"]["size"][:2]
        room = px(np.array([[0, 0], [Lx, 0], [Lx, Ly], [0, Ly]], dtype=np.float64))
        cv2.polylines(img, [np.rint(room).astype(np.int32)], True, (60, 60, 60), 2, cv2.LINE_AA)
        for f in meta.get("footprints", []):
            cx, cy = f["center"]
            if f.get("disc"):
                r = f["half"][0]
                cv2.circle(
                    img,
                    tuple(np.rint(px(np.array([[cx, cy]]))[0]).astype(int)),
                    max(1, int(r * s)),
                    (150, 110, 70),
                    1,
                    cv2.LINE_AA,
                )
            else:
                hx, hy = f["half"]
                c_, s_ = math.cos(f["yaw"]), math.sin(f["yaw"])
                corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]]) @ np.array(
                    [[c_, s_], [-s_, c_]]
                )
                cv2.polylines(
                    img,
                    [np.rint(px(corners + [cx, cy])).astype(np.int32)],
                    True,
                    (150, 110, 70),
                    1,
                    cv2.LINE_AA,
                )
    # camera path, coloured by time (green -> red), with viewing directions
    P = px(cams)
    m = len(P)
    for k in range(m - 1):
        t = k / max(1, m - 2)
        col = (int(255 * t), int(180 * (1 - t)), 40)
        cv2.line(
            img, tuple(np.rint(P[k]).astype(int)), tuple(np.rint(P[k + 1]).astype(int)), col, 2, cv2.LINE_AA
        )
    arrow = 0.35 * s
    for k in range(0, m, max(1, m // 12)):
        f = fwd[k] / max(np.linalg.norm(fwd[k]), 1e-9)
        a = P[k]
        b = a + np.array([f[0], -f[1]]) * arrow
        cv2.arrowedLine(
            img,
            tuple(np.rint(a).astype(int)),
            tuple(np.rint(b).astype(int)),
            (30, 60, 200),
            1,
            cv2.LINE_AA,
            tipLength=0.3,
        )
    cv2.circle(img, tuple(np.rint(P[0]).astype(int)), 4, (0, 170, 0), -1, cv2.LINE_AA)
    # 1 m scale bar
    L = int(round(s))
    if 8 < L < size - 20:
        cv2.line(img, (8, size - 10), (8 + L, size - 10), (0, 0, 0), 2)
        _text(img, "1 m", (10, size - 14), 0.38)
    length = float(np.sum(np.linalg.norm(np.diff(poses[ok, :3, 3], axis=0), axis=1))) if m > 1 else 0.0
    _text(img, f"path {length:.1f} m", (6, 14), 0.38)
    return img


def _scale_K(K: np.ndarray, stride: int) -> np.ndarray:
    """K of an image subsampled by taking every ``stride``-th pixel (pixel (0,0) kept)."""
    Ks = np.asarray(K, dtype=np.float64).copy()
    Ks[:2] /= stride
    return Ks


# ----------------------------------------------------------------------------- sheet
def scene_meta(scene: Scene) -> dict | None:
    """The synthetic generator's ``scene.json`` of a scene (room box, role), None for other datasets."""
    path = scene.path / "scene.json"
    try:
        return json.loads(path.read_text()) if path.is_file() else None
    except (OSError, ValueError):
        return None


def _row(
    scene: Scene, seq: RGBDSequence, k: int, tw: int, th: int, dmax: float, depth_scale: float
) -> np.ndarray:
    label_w = 130
    idx = _pick(len(seq.frames), k)
    tiles = []
    for i in idx:
        try:
            c = read_image(seq.frames[i].color_path)
        except Exception:  # noqa: BLE001
            c = np.zeros((th, tw, 3), np.uint8)
        c = cv2.resize(c, (tw, th), interpolation=cv2.INTER_AREA)
        _text(c, f"#{i}", (4, 14), 0.4)
        try:
            d = read_depth(seq.frames[i].depth_path, scale=depth_scale)
        except Exception:  # noqa: BLE001
            d = np.zeros((th, tw), np.float32)
        valid = d[d > 0]
        dv = colorize_depth(cv2.resize(d, (tw, th), interpolation=cv2.INTER_NEAREST), dmax)
        rng = f"{valid.min():.2f}-{valid.max():.2f} m" if valid.size else "no depth"
        _text(dv, rng, (4, th - 6), 0.38)
        _text(dv, f"{100.0 * valid.size / max(d.size, 1):.0f}% valid", (4, 14), 0.38)
        tiles += [c, dv]
    while len(tiles) < 2 * k:
        tiles.append(np.zeros((th, tw, 3), np.uint8))
    meta = scene_meta(scene)
    plot = topdown(seq, seq.frames[0].K, th, meta, depth_scale, idx)
    label = np.full((th, label_w, 3), 255, np.uint8)
    _text(label, scene.name[:16], (6, 20), 0.45, (0, 0, 0))
    _text(label, seq.name, (6, 40), 0.45, (0, 0, 0))
    _text(label, f"{len(seq.frames)} frames", (6, 60), 0.4, (0, 0, 0))
    if meta is not None and "role" in meta:
        _text(label, f"role: {meta['role']}", (6, 80), 0.4, (0, 0, 0))
    sep = np.full((th, 3, 3), 255, np.uint8)
    parts = [label]
    for t in tiles:
        parts += [t, sep]
    parts.append(plot)
    return np.concatenate(parts, axis=1)


def contact_sheet(
    root: str | Path, frames: int = 4, thumb: int = 200, max_rows: int = 40, depth_scale: float = 1000.0
) -> np.ndarray:
    """The contact sheet (H,W,3) uint8 RGB of the dataset under ``root``."""
    scenes = read_7scenes(root)
    rows_spec = [(sc, sq) for sc in scenes for sq in sc.sequences][: max(1, max_rows)]
    # common depth range: 99th percentile of the shown frames' depth, rounded up to 0.5 m
    samples = []
    for _sc, sq in rows_spec[:8]:
        for i in _pick(len(sq.frames), frames)[:2]:
            try:
                d = read_depth(sq.frames[i].depth_path, scale=depth_scale)
            except Exception:  # noqa: BLE001
                continue
            if (d > 0).any():
                samples.append(d[d > 0][::7])
    dmax = float(np.percentile(np.concatenate(samples), 99)) if samples else 6.0
    dmax = max(1.0, math.ceil(dmax * 2) / 2)
    first = read_image(rows_spec[0][1].frames[0].color_path)
    tw = int(thumb)
    th = int(round(thumb * first.shape[0] / first.shape[1]))
    rows = [_row(sc, sq, frames, tw, th, dmax, depth_scale) for sc, sq in rows_spec]
    width = max(r.shape[1] for r in rows)
    header = np.full((44, width, 3), 255, np.uint8)
    _text(
        header,
        f"{Path(root).name}: {len(scenes)} scene(s), {len(rows_spec)} sequence row(s)",
        (8, 18),
        0.5,
        (0, 0, 0),
    )
    _text(header, "colour | depth (m):", (8, 38), 0.42, (0, 0, 0))
    leg = _legend(min(360, width - 170), 18, dmax)
    header[22:40, 160 : 160 + leg.shape[1]] = leg
    _text(
        header,
        "top-down plot: camera path green -> red, arrows = viewing direction, gray = depth points, "
        "brown = furniture (synthetic)",
        (170 + leg.shape[1], 38),
        0.4,
        (0, 0, 0),
    )
    gap = np.full((4, width, 3), 255, np.uint8)
    out = [header]
    for r in rows:
        if r.shape[1] < width:
            r = np.concatenate([r, np.full((r.shape[0], width - r.shape[1], 3), 255, np.uint8)], axis=1)
        out += [r, gap]
    return np.concatenate(out, axis=0)
