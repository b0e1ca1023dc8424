"""A hand-made, analytically rendered RGB-D room for tests (no dependency on grip.data.synth).

The room is a box (floor, ceiling, four walls) with procedural textures that depend on the 3D position,
so an image and a fragment rendered from two nearby cameras are consistent. ``write_toy_bench`` writes
a tiny benchmark in the grip.data.benchmark layout (metadata JSONL, PNG image / depth, .npy fragments).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from grip import geometry, io

ROOM_MIN = np.array([-2.0, -1.3, -0.5])
ROOM_MAX = np.array([2.0, 1.3, 4.5])


def look_pose(yaw_deg: float, pitch_deg: float, position: np.ndarray) -> np.ndarray:
    """T_world_from_camera for a camera at ``position`` rotated by yaw (about y) and pitch (about x)."""
    R = geometry.axis_angle_to_matrix(
        np.array([0.0, np.radians(yaw_deg), 0.0])
    ) @ geometry.axis_angle_to_matrix(np.array([np.radians(pitch_deg), 0.0, 0.0]))
    return geometry.make_pose(R, np.asarray(position, float))


def _texture(p: np.ndarray, normal_axis: np.ndarray) -> np.ndarray:
    """Procedural colour (N,3) uint8 of world points (N,3); normal_axis (N,) selects the pattern."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    a = np.sin(3.1 * x + 1.3 * np.sin(2.3 * z)) * np.cos(2.7 * y + 0.7 * np.sin(3.3 * x))
    b = np.sin(5.3 * z + 2.0 * np.cos(1.7 * y)) * np.sin(4.1 * x - 1.1 * y)
    c = ((np.floor(2.5 * x) + np.floor(2.5 * y) + np.floor(2.5 * z)) % 2) * 2 - 1
    base = np.stack([0.5 + 0.3 * a + 0.15 * c, 0.5 + 0.3 * b - 0.1 * c, 0.5 + 0.2 * a * b + 0.1 * c], 1)
    tint = np.array([[0.9, 0.6, 0.4], [0.4, 0.8, 0.5], [0.5, 0.5, 0.9]])[normal_axis]
    return (np.clip(base * tint + 0.1 * tint, 0, 1) * 255).astype(np.uint8)


def render(
    T_world_from_camera: np.ndarray, K: np.ndarray, height: int, width: int
) -> tuple[np.ndarray, np.ndarray]:
    """Ray-cast the room: (rgb (H,W,3) uint8, depth (H,W) float32 metres)."""
    v, u = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    pix = np.stack([u.reshape(-1), v.reshape(-1)], 1).astype(np.float64)
    rays_cam = geometry.backproject_pixels(pix, np.ones(len(pix)), K)  # z = 1
    R, t = T_world_from_camera[:3, :3], T_world_from_camera[:3, 3]
    rays = rays_cam @ R.T
    best = np.full(len(pix), np.inf)
    axis = np.zeros(len(pix), np.int64)
    for d in range(3):
        for bound in (ROOM_MIN[d], ROOM_MAX[d]):
            with np.errstate(divide="ignore", invalid="ignore"):
                s = (bound - t[d]) / rays[:, d]
            ok = (s > 1e-6) & (s < best)
            best[ok] = s[ok]
            axis[ok] = d
    pts = t + rays * best[:, None]
    rgb = _texture(pts, axis).reshape(height, width, 3)
    depth = best.reshape(height, width).astype(np.float32)  # z in camera = s because rays have z = 1
    depth[~np.isfinite(depth)] = 0
    return rgb, depth


def toy_pair(
    height: int = 120, width: int = 160, seed: int = 0, baseline: float = 0.15
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(rgb, depth, cloud (N,3) in the fragment frame, K, T_camera_from_cloud) of one consistent pair."""
    rng = np.random.default_rng(seed)
    f = 0.9 * width
    K = geometry.intrinsics(f, f, (width - 1) / 2, (height - 1) / 2)
    pos = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.2, 0.2), rng.uniform(0.0, 0.6)])
    yaw, pitch = rng.uniform(-25, 25), rng.uniform(-10, 10)
    T_w_cam = look_pose(yaw, pitch, pos)
    T_w_frag = look_pose(
        yaw + rng.uniform(-8, 8), pitch + rng.uniform(-4, 4), pos + rng.normal(scale=baseline, size=3)
    )
    rgb, depth = render(T_w_cam, K, height, width)
    _, depth_b = render(T_w_frag, K, height, width)
    cloud, _ = geometry.backproject_depth(depth_b, K)  # fragment frame = camera B
    T = geometry.invert_pose(T_w_cam) @ T_w_frag
    return rgb, depth, cloud.astype(np.float32), K, T


def write_toy_bench(out: str | Path, pairs: dict[str, int], height: int = 120, width: int = 160) -> Path:
    """Write a benchmark with ``pairs[split]`` toy pairs per split into ``out``; scenes alternate a/b."""
    out = Path(out)
    (out / "metadata").mkdir(parents=True, exist_ok=True)
    seed = 0
    for split, count in pairs.items():
        lines = []
        for i in range(count):
            rgb, depth, cloud, K, T = toy_pair(height, width, seed=seed)
            seed += 1
            scene = f"toy-{'ab'[i % 2]}"
            d = out / scene
            d.mkdir(exist_ok=True)
            io.write_image(d / f"{split}-{i:03d}.color.png", rgb)
            io.write_depth(d / f"{split}-{i:03d}.depth.png", depth)
            np.save(d / f"{split}-{i:03d}.cloud.npy", cloud)
            lines.append(json.dumps({
                "scene": scene, "image": f"{scene}/{split}-{i:03d}.color.png",
                "depth": f"{scene}/{split}-{i:03d}.depth.png", "cloud": f"{scene}/{split}-{i:03d}.cloud.npy",
                "K": K.tolist(), "T_camera_from_cloud": T.tolist(), "overlap": 1.0,
            }))  # fmt: skip
        (out / "metadata" / f"{split}.jsonl").write_text("\n".join(lines) + "\n")
    return out
