"""Picture for docs/splat.md: Gaussian splatting vs hard projection of one RGB-D frame's points.

    .venv/bin/python benchmarks/splat_picture.py --source synth --out docs/images/splat_example.png
    .venv/bin/python benchmarks/splat_picture.py --source real --out docs/images/splat_example_real.png

The frame (a rendered scene from grip.data.synth, or a real SUN3D frame from
/work/shared/data/real/sun3d-studyroom) is back-projected to world points, voxel-averaged to about
``--gaussians`` primitives with isotropic covariances from the local spacing (σ = 0.4 x the mean
distance to the 4 nearest primitives) and features = [colour, random Fourier features of the
position] (C = 16). They are rendered with grip.splat.gaussian_splat and grip.splat.hard_projection
onto a 60x80 grid (stride 8) at a pose perturbed by --rot-deg / --trans-cm from the true one. Feature
maps show their first 3 PCA components (fitted on the primitives' features) as RGB, premultiplied
by alpha (black = nothing rendered).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from grip.geometry import (
    axis_angle_to_matrix,
    backproject_depth,
    compose,
    invert_pose,
    make_pose,
    scale_intrinsics,
)
from grip.io import read_depth, read_image, read_matrix
from grip.splat import gaussian_splat, hard_projection

REAL_FRAME = Path("/work/shared/data/real/sun3d-studyroom/seq-01/frame-000950")


def synth_frame(folder: Path, seed: int) -> Path:
    """Render one 640x480 synthetic frame (grip.data.synth) into ``folder``; returns its path stem."""
    from grip.data.synth.generate import generate

    generate(folder, scenes=1, sequences=1, frames=1, size=(640, 480), seed=seed, progress=False)
    return next(folder.glob("*/seq-01/frame-000000.color.png")).with_name("frame-000000")


def read_frame(stem: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """7-Scenes layout frame -> (rgb (H,W,3) uint8, depth (H,W) m, K (3,3), T_world_from_camera (4,4))."""
    rgb = read_image(f"{stem}.color.png")
    depth = read_depth(f"{stem}.depth.png", max_depth=8.0)
    K = read_matrix(stem.parent.parent / "camera-intrinsics.txt", (3, 3), "intrinsics")
    T_world_from_camera = read_matrix(f"{stem}.pose.txt", (4, 4), "pose")
    return rgb, depth, K, T_world_from_camera


def voxel_average(points: np.ndarray, colors: np.ndarray, target: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean point and colour per voxel, with the voxel size bisected so about ``target`` voxels remain."""
    lo, hi = 1e-3, float(np.ptp(points, axis=0).max())
    for _ in range(24):
        v = np.sqrt(lo * hi)
        count = len(np.unique(np.floor(points / v).astype(np.int64), axis=0))
        lo, hi = (v, hi) if count > target else (lo, v)
    _, inv = np.unique(np.floor(points / hi).astype(np.int64), axis=0, return_inverse=True)
    inv = inv.ravel()
    n = inv.max() + 1
    cnt = np.bincount(inv, minlength=n)[:, None]
    mean_p = np.stack([np.bincount(inv, points[:, k], n) for k in range(3)], axis=1) / cnt
    mean_c = np.stack([np.bincount(inv, colors[:, k], n) for k in range(3)], axis=1) / cnt
    return mean_p, mean_c


def make_gaussians(rgb, depth, K, T_world_from_camera, target: int, seed: int) -> dict[str, np.ndarray]:
    """Frame -> splat inputs in the world frame (isotropic Gaussians, C = 16 features)."""
    sparse = np.zeros_like(depth)
    sparse[::2, ::2] = depth[::2, ::2]  # every 4th pixel is plenty for ~1-2k voxels
    pts_cam, pix = backproject_depth(sparse, K)
    cols = rgb[pix[:, 1], pix[:, 0]].astype(np.float64) / 255.0
    pts_world = pts_cam @ T_world_from_camera[:3, :3].T + T_world_from_camera[:3, 3]
    means, colors = voxel_average(pts_world, cols, target)
    dist, _ = cKDTree(means).query(means, k=5)
    sigma = 0.4 * dist[:, 1:].mean(axis=1)
    rng = np.random.default_rng(seed)
    freqs = rng.normal(scale=2.0, size=(3, 13))
    phase = rng.uniform(0, 2 * np.pi, 13)
    fourier = np.cos(means @ freqs + phase)
    features = np.concatenate([3.0 * (colors - 0.5), 0.3 * fourier], axis=1)
    n = len(means)
    return {
        "means": means.astype(np.float32),
        "covariances": (sigma[:, None, None] ** 2 * np.eye(3)).astype(np.float32),
        "opacities": np.full(n, 0.9, np.float32),
        "features": features.astype(np.float32),
    }


def pca_rgb(feat: np.ndarray, alpha: np.ndarray, prim_features: np.ndarray) -> np.ndarray:
    """(C,H,W) alpha-premultiplied feature map -> (H,W,3) float in [0,1] from the first 3 PCA axes."""
    mu = prim_features.mean(axis=0)
    _, _, vt = np.linalg.svd(prim_features - mu, full_matrices=False)
    axes = vt[:3]  # (3,C)
    proj_prims = (prim_features - mu) @ axes.T
    lo, hi = np.percentile(proj_prims, 2, axis=0), np.percentile(proj_prims, 98, axis=0)
    c, h, w = feat.shape
    proj = axes @ feat.reshape(c, -1) - np.outer(axes @ mu, alpha.ravel())  # Σ w_i (P f_i − P μ)
    a = alpha.ravel()
    rgb = (proj - np.outer(lo, a)) / (hi - lo)[:, None]  # premultiplied normalisation
    return np.clip(rgb.T.reshape(h, w, 3), 0.0, 1.0)


def perturbation(rot_deg: float, trans_cm: float, seed: int) -> np.ndarray:
    """A rigid motion by exactly ``rot_deg`` degrees about a random axis and ``trans_cm`` cm."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    step = rng.normal(size=3)
    R = axis_angle_to_matrix(axis / np.linalg.norm(axis) * np.radians(rot_deg))
    return make_pose(R, step / np.linalg.norm(step) * trans_cm / 100.0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--source", choices=["synth", "real"], default="synth")
    ap.add_argument("--frame", type=Path, default=REAL_FRAME, help="real frame path stem (for --source real)")
    ap.add_argument("--out", type=Path, default=Path("docs/images/splat_example.png"))
    ap.add_argument("--gaussians", type=int, default=1500)
    ap.add_argument("--grid", default="60x80", help="HxW of the rendering grid")
    ap.add_argument("--rot-deg", type=float, default=3.0)
    ap.add_argument("--trans-cm", type=float, default=5.0)
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with tempfile.TemporaryDirectory() as tmp:
        stem = synth_frame(Path(tmp), args.seed) if args.source == "synth" else args.frame
        rgb, depth, K, T_world_from_camera = read_frame(stem)
    h, w = (int(x) for x in args.grid.lower().split("x"))
    stride = rgb.shape[0] / h
    K_grid = scale_intrinsics(K, stride)
    prims = make_gaussians(rgb, depth, K, T_world_from_camera, args.gaussians, args.seed)
    T_true = invert_pose(T_world_from_camera)
    T_wrong = compose(perturbation(args.rot_deg, args.trans_cm, args.seed), T_true)
    rows = []
    for name, T in (("true pose", T_true), (f"perturbed {args.rot_deg:g}° / {args.trans_cm:g} cm", T_wrong)):
        soft_f, soft_a = gaussian_splat(**prims, K=K_grid, T_camera_from_world=T, height=h, width=w)
        hard_f, hard_a = hard_projection(**prims, K=K_grid, T_camera_from_world=T, height=h, width=w)
        rows.append((name, pca_rgb(soft_f, soft_a, prims["features"]), soft_a,
                     pca_rgb(hard_f, hard_a, prims["features"])))  # fmt: skip

    import cv2

    edges = cv2.Canny(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), 60, 150)
    ev, eu = np.nonzero(edges)
    edge_u, edge_v = (eu + 0.5) / stride - 0.5, (ev + 0.5) / stride - 0.5  # image edges in grid pixels
    fig, axes = plt.subplots(2, 4, figsize=(16, 6.6))
    grid_img = rgb[int(stride / 2) :: int(round(stride)), int(stride / 2) :: int(round(stride))][:h, :w]
    for r, (name, soft, alpha, hard) in enumerate(rows):
        panels = [
            (rgb if r == 0 else grid_img, "image" if r == 0 else f"image at the grid ({h}x{w})"),
            (soft, f"Gaussian splat features, {name}"),
            (alpha, f"splat alpha, {name}"),
            (hard, f"hard projection, {name}"),
        ]
        for c, (img, title) in enumerate(panels):
            ax = axes[r, c]
            extent = (-0.5, w - 0.5, h - 0.5, -0.5)
            ax.imshow(img, cmap="gray" if img.ndim == 2 else None, vmin=0, vmax=1, interpolation="nearest",
                      extent=extent)  # fmt: skip
            ax.set_xlim(extent[:2])
            ax.set_ylim(extent[2:])
            ax.set_title(title, fontsize=9)
            ax.set_xticks([])
            ax.set_yticks([])
            if c > 0:
                ax.scatter(edge_u, edge_v, s=0.6, c="cyan", marker=".", linewidths=0, alpha=0.8)
    n = len(prims["means"])
    fig.suptitle(f"{args.source} frame, {n} Gaussians (C = 16, PCA → RGB), {h}x{w} grid; "
                 "cyan: edges of the image (true pose)", fontsize=10)  # fmt: skip
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=90)
    print(f"wrote {args.out} ({n} Gaussians)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
