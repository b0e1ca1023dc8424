"""Ground truth for the stage-1/2 losses, in NumPy (computed in the data loader, never inside forward).

Grids: the fine grid (H_f, W_f) and the coarse grid (H_c, W_c) are the model-input image downsampled by
their strides; ``K_f`` is the fine-grid intrinsics (DESIGN §3 convention), ``depth_f`` the sensor depth
sampled at the fine-grid cell centres (nearest), 0 = invalid. Pixel thresholds are in fine-grid pixels.

- fine ground truth: mutual nearest neighbours (grip.data.gt, PROTOCOL §2) between the back-projected fine
  pixels and the level-0 points moved by the ground-truth pose;
- coarse overlaps (M, N_c), **ours**: the larger of the image-side and point-side overlap fractions
  (see :func:`coarse_overlaps`; each level-0 point belongs to its nearest node);
- surface normals of the depth on the fine grid (:func:`depth_normals`), for the optional depth / normal
  head (``image.aux_head``: dense auxiliary supervision of the image branch, issue 12 item 7).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from grip import geometry
from grip.data.gt import gt_correspondences


@dataclass
class FineCandidates:
    """Per sampled ground-truth pair: candidate columns for the pixel anchor and for the point anchor."""

    pixel: np.ndarray  # (S,) fine pixel index of each anchor
    point: np.ndarray  # (S,) level-0 point index of each anchor
    pix_cand: np.ndarray  # (S, A) candidate points for the pixel anchor (pad = N_0)
    pix_pos: np.ndarray  # (S, A) bool
    pix_neg: np.ndarray  # (S, A) bool
    pt_cand: np.ndarray  # (S, B) candidate pixels for the point anchor (pad = H_f*W_f)
    pt_pos: np.ndarray  # (S, B) bool
    pt_neg: np.ndarray  # (S, B) bool
    glob_pos: np.ndarray  # (S, S) bool: sampled pixel i and sampled point j are a ground-truth pair
    glob_neg: np.ndarray  # (S, S) bool: ... farther apart than the negative radius / pixels


def fine_gt(
    depth_f: np.ndarray, K_f: np.ndarray, points_f: np.ndarray, T_camera_from_cloud: np.ndarray,
    radius: float, pixels: float,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Ground-truth (fine pixel index (C,), point index (C,)) pairs (PROTOCOL §2 on the fine grid)."""
    corr = gt_correspondences(depth_f, K_f, points_f, T_camera_from_cloud, radius_3d=radius, radius_2d=pixels)
    return corr.pixel_index.astype(np.int64), corr.point_index.astype(np.int64)


def nearest_owner(points_f: np.ndarray, nodes: np.ndarray) -> np.ndarray:
    """Index of the nearest node of each fine point (N_0,) int64."""
    return np.asarray(cKDTree(nodes).query(points_f, k=1)[1], dtype=np.int64)


def coarse_overlaps(
    depth_f: np.ndarray,
    K_f: np.ndarray,
    points_f: np.ndarray,
    owner: np.ndarray,
    num_nodes: int,
    T_camera_from_cloud: np.ndarray,
    ratio: int,
    radius: float,
    reduce: str = "max",
) -> np.ndarray:
    """(M, N_c) float32 patch/node overlaps, M = (H_f/ratio) * (W_f/ratio); the larger (``reduce="max"``,
    the loss targets, ours) or the smaller (``"min"``, the peers' PIR: a coarse match is an inlier when
    min > 0.3) of
    - image side: the fraction of patch i's fine pixels whose back-projected point has its nearest
      level-0 point (within ``radius``) in node j;
    - point side: the fraction of node j's points that project into patch i onto a pixel whose
      back-projected point lies within ``radius``."""
    if reduce not in ("max", "min"):
        raise ValueError(f"reduce must be 'max' or 'min', got {reduce!r}")
    h_f, w_f = depth_f.shape
    h_c, w_c = h_f // ratio, w_f // ratio
    m = h_c * w_c
    out = np.zeros((m, num_nodes), dtype=np.float32)
    pix_cam, pix_uv = geometry.backproject_depth(depth_f, K_f)
    if len(pix_cam) == 0 or len(points_f) == 0:
        return out
    pts_cam = geometry.transform_points(T_camera_from_cloud, points_f)
    dist, nn = cKDTree(pts_cam).query(pix_cam, k=1, distance_upper_bound=radius)
    ok = np.isfinite(dist) & (pix_uv[:, 0] < w_c * ratio) & (pix_uv[:, 1] < h_c * ratio)
    patch = (pix_uv[ok, 1] // ratio) * w_c + pix_uv[ok, 0] // ratio
    img_side = np.bincount(patch * num_nodes + owner[nn[ok]], minlength=out.size).astype(np.float32)
    img_side = img_side.reshape(out.shape) / float(ratio * ratio)
    # point side
    uv, z = geometry.project(pts_cam, K_f)
    with np.errstate(invalid="ignore"):
        u, v = np.rint(uv[:, 0]), np.rint(uv[:, 1])
    inside = (
        np.isfinite(u)
        & np.isfinite(v)
        & (z > 0)
        & (u >= 0)
        & (u < w_c * ratio)
        & (v >= 0)
        & (v < h_c * ratio)
    )
    idx = np.nonzero(inside)[0]
    ui, vi = u[idx].astype(np.int64), v[idx].astype(np.int64)
    zd = depth_f[vi, ui].astype(np.float64)
    back = geometry.backproject_pixels(np.stack([ui, vi], 1).astype(np.float64), zd, K_f)
    close = (zd > 0) & (np.linalg.norm(back - pts_cam[idx], axis=1) < radius)
    idx, ui, vi = idx[close], ui[close], vi[close]
    patch_p = (vi // ratio) * w_c + ui // ratio
    pcd_side = np.bincount(patch_p * num_nodes + owner[idx], minlength=out.size).astype(np.float32)
    owned = np.maximum(np.bincount(owner, minlength=num_nodes), 1).astype(np.float32)
    pcd_side = pcd_side.reshape(out.shape) / owned[None, :]
    return (np.maximum if reduce == "max" else np.minimum)(img_side, pcd_side)


def _window_pixels(pixel: np.ndarray, w_f: int, h_f: int, ratio: int) -> tuple[np.ndarray, np.ndarray]:
    """Fine pixels of the 3x3 coarse patches around each pixel's patch: (S, 9 r^2) indices, pad = H_f*W_f."""
    pr, pc = (pixel // w_f) // ratio, (pixel % w_f) // ratio
    offs = np.arange(-ratio, 2 * ratio)
    rows = pr[:, None, None] * ratio + offs[None, :, None]  # (S, 3r, 1)
    cols = pc[:, None, None] * ratio + offs[None, None, :]  # (S, 1, 3r)
    valid = (rows >= 0) & (rows < h_f) & (cols >= 0) & (cols < w_f)
    idx = np.where(valid, rows * w_f + cols, h_f * w_f).reshape(len(pixel), -1)
    return idx.astype(np.int64), valid.reshape(len(pixel), -1)


def fine_candidates(
    gt_pixel: np.ndarray,
    gt_point: np.ndarray,
    depth_f: np.ndarray,
    K_f: np.ndarray,
    points_f: np.ndarray,
    T_camera_from_cloud: np.ndarray,
    owner: np.ndarray,
    pcd_patch_index: np.ndarray,
    ratio: int,
    num_samples: int,
    neg_radius: float,
    neg_pixels: float,
    rng: np.random.Generator,
) -> FineCandidates:
    """Sample <= ``num_samples`` ground-truth pairs; candidates of a pixel anchor = its partner + the points
    of the partner's node patch; of a point anchor = the fine pixels in the 3x3 coarse patches around its
    partner. Negatives: farther than ``neg_radius`` in 3D (pixels with depth) or ``neg_pixels`` in 2D. The
    global masks pair every sampled pixel with every sampled point (2D3D-MATR's fine loss)."""
    h_f, w_f = depth_f.shape
    n_pts = len(points_f)
    sel = rng.permutation(len(gt_pixel))[:num_samples]
    pixel, point = gt_pixel[sel], gt_point[sel]
    pts_cam = geometry.transform_points(T_camera_from_cloud, points_f)
    uv_pts, z_pts = geometry.project(pts_cam, K_f)
    v, u = np.divmod(np.arange(h_f * w_f), w_f)
    uv_pix = np.stack([u, v], 1).astype(np.float64)
    z_pix = depth_f.reshape(-1).astype(np.float64)
    pix_cam = geometry.backproject_pixels(uv_pix, z_pix, K_f)

    def negatives(pix: np.ndarray, pts: np.ndarray, valid: np.ndarray) -> np.ndarray:
        pix_s = np.minimum(pix, h_f * w_f - 1)
        pts_s = np.minimum(pts, n_pts - 1)
        d3 = np.linalg.norm(pix_cam[pix_s] - pts_cam[pts_s], axis=-1)
        d2 = np.linalg.norm(uv_pix[pix_s] - uv_pts[pts_s], axis=-1)
        d2 = np.where(np.isfinite(d2) & (z_pts[pts_s] > 0), d2, np.inf)
        far3 = (d3 > neg_radius) & (z_pix[pix_s] > 0)
        return valid & (far3 | ~(d2 <= neg_pixels))

    patch_pts = pcd_patch_index[owner[point]]  # (S, P)
    pix_cand = np.concatenate([point[:, None], patch_pts], axis=1)
    pix_valid = pix_cand < n_pts
    pix_pos = np.zeros_like(pix_valid)
    pix_pos[:, 0] = True
    dup = pix_cand == point[:, None]
    dup[:, 0] = False
    pix_valid &= ~dup
    pix_neg = negatives(np.broadcast_to(pixel[:, None], pix_cand.shape), pix_cand, pix_valid)

    pt_cand, pt_valid = _window_pixels(pixel, w_f, h_f, ratio)
    pt_pos = pt_cand == pixel[:, None]
    pt_neg = negatives(pt_cand, np.broadcast_to(point[:, None], pt_cand.shape), pt_valid) & ~pt_pos
    # global (the reference's fine loss): every sampled pixel against every sampled point
    s = len(pixel)
    grid_pix, grid_pt = np.broadcast_to(pixel[:, None], (s, s)), np.broadcast_to(point[None, :], (s, s))
    glob_pos = np.eye(s, dtype=bool) | (point[:, None] == point[None, :])
    glob_neg = negatives(grid_pix, grid_pt, np.ones((s, s), bool)) & ~glob_pos
    return FineCandidates(
        pixel, point, pix_cand, pix_pos, pix_neg, pt_cand, pt_pos, pt_neg, glob_pos, glob_neg
    )


def depth_normals(
    depth_f: np.ndarray, K_f: np.ndarray, max_jump: float = 0.1
) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame unit normals of a depth map (H, W) metres (0 = invalid) with intrinsics K_f ->
    (normals (H, W, 3) float32 facing the camera, valid (H, W) bool).

    The normal at a pixel is the cross product of the central differences of the back-projected points
    (right - left, down - up); valid where the pixel and its four neighbours have depth, no neighbour's depth
    differs from the pixel's by more than ``max_jump`` times it (no occlusion edge) and the image border is
    not touched. Reference: :func:`depth_normals_reference`."""
    depth = np.asarray(depth_f, dtype=np.float64)
    h, w = depth.shape
    normals = np.zeros((h, w, 3), np.float32)
    valid = np.zeros((h, w), bool)
    if h < 3 or w < 3:
        return normals, valid
    v, u = np.mgrid[0:h, 0:w]
    uv = np.stack([u.reshape(-1), v.reshape(-1)], 1).astype(np.float64)
    pts = geometry.backproject_pixels(uv, depth.reshape(-1), K_f).reshape(h, w, 3)
    n = np.cross(pts[2:, 1:-1] - pts[:-2, 1:-1], pts[1:-1, 2:] - pts[1:-1, :-2])  # (H-2, W-2, 3)
    z = depth[1:-1, 1:-1]
    ok = z > 0
    for nb in (depth[1:-1, 2:], depth[1:-1, :-2], depth[2:, 1:-1], depth[:-2, 1:-1]):
        ok &= (nb > 0) & (np.abs(nb - z) <= max_jump * z)
    norm = np.linalg.norm(n, axis=-1)
    ok &= norm > 0
    n = n / np.where(ok, norm, 1.0)[..., None]
    n = np.where((np.sum(n * pts[1:-1, 1:-1], axis=-1) > 0)[..., None], -n, n)  # face the camera
    normals[1:-1, 1:-1] = np.where(ok[..., None], n, 0.0)
    valid[1:-1, 1:-1] = ok
    return normals, valid


def depth_normals_reference(
    depth_f: np.ndarray, K_f: np.ndarray, max_jump: float = 0.1
) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-by-pixel float64 loop of :func:`depth_normals` (the oracle of its test)."""
    depth = np.asarray(depth_f, dtype=np.float64)
    K = np.asarray(K_f, dtype=np.float64)
    h, w = depth.shape
    normals = np.zeros((h, w, 3), np.float32)
    valid = np.zeros((h, w), bool)

    def point(r: int, c: int) -> np.ndarray:
        z = depth[r, c]
        y = (r - K[1, 2]) / K[1, 1]
        x = (c - K[0, 2] - K[0, 1] * y) / K[0, 0]
        return np.array([x * z, y * z, z])

    for r in range(1, h - 1):
        for c in range(1, w - 1):
            z = depth[r, c]
            nbs = [depth[r, c + 1], depth[r, c - 1], depth[r + 1, c], depth[r - 1, c]]
            if z <= 0 or any(d <= 0 or abs(d - z) > max_jump * z for d in nbs):
                continue
            n = np.cross(point(r + 1, c) - point(r - 1, c), point(r, c + 1) - point(r, c - 1))
            if np.linalg.norm(n) == 0:
                continue
            n /= np.linalg.norm(n)
            if n @ point(r, c) > 0:
                n = -n
            normals[r, c], valid[r, c] = n, True
    return normals, valid
