"""Ground-truth pixel <-> point correspondences and fine-loss negatives (PROTOCOL §2).

A (pixel, point) pair is a ground-truth correspondence when, with the fragment moved into the camera frame by
the ground-truth pose and every valid depth pixel back-projected, the two 3D points are mutual nearest
neighbours, closer than 3.75 cm in 3D AND the point projects closer than 8 px to the pixel.
Fine-loss negatives: farther than 10 cm in 3D OR farther than 12 px in 2D.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from grip import geometry

GT_RADIUS_3D = 0.0375
GT_RADIUS_2D = 8.0
NEG_RADIUS_3D = 0.10
NEG_RADIUS_2D = 12.0


@dataclass(frozen=True, eq=False)
class Correspondences:
    """C ground-truth correspondences. ``pixel_index`` is the flat index v * W + u into the (H,W) image."""

    pixels: np.ndarray  # (C,2) int64 (u, v)
    pixel_index: np.ndarray  # (C,) int64
    point_index: np.ndarray  # (C,) int64 rows of the cloud
    distance_3d: np.ndarray  # (C,) metres
    distance_2d: np.ndarray  # (C,) pixels

    def __len__(self) -> int:
        return len(self.point_index)


def _empty() -> Correspondences:
    z = np.zeros(0, dtype=np.int64)
    return Correspondences(np.zeros((0, 2), dtype=np.int64), z, z.copy(), np.zeros(0), np.zeros(0))


def gt_correspondences(
    depth: np.ndarray,
    K: np.ndarray,
    points: np.ndarray,
    T_camera_from_cloud: np.ndarray,
    *,
    radius_3d: float = GT_RADIUS_3D,
    radius_2d: float = GT_RADIUS_2D,
    workers: int = 1,
) -> Correspondences:
    """Mutual 3D nearest neighbours between the back-projected depth (H,W) and the cloud (N,3), filtered by
    ``radius_3d`` (metres, strict) and the 2D reprojection distance ``radius_2d`` (pixels, strict).

    Pixels without valid depth (0) never take part. Returns :class:`Correspondences` sorted by pixel index.
    """
    depth = np.asarray(depth)
    H, W = depth.shape
    pix_cam, pix_uv = geometry.backproject_depth(depth, K)  # (M,3), (M,2) int
    pts_cam = geometry.transform_points(T_camera_from_cloud, np.asarray(points, dtype=np.float64))
    if len(pix_cam) == 0 or len(pts_cam) == 0:
        return _empty()
    d_pc, j_of_pix = cKDTree(pts_cam).query(pix_cam, k=1, distance_upper_bound=radius_3d, workers=workers)
    _, i_of_pt = cKDTree(pix_cam).query(pts_cam, k=1, distance_upper_bound=radius_3d, workers=workers)
    n_pts = len(pts_cam)
    cand = np.nonzero((j_of_pix < n_pts) & (d_pc < radius_3d))[0]
    j = j_of_pix[cand]
    mutual = i_of_pt[j] == cand
    i, j, d3 = cand[mutual], j[mutual], d_pc[cand[mutual]]
    uv_proj, z = geometry.project(pts_cam[j], K)
    d2 = np.linalg.norm(uv_proj - pix_uv[i], axis=1)
    keep = (z > 0) & np.isfinite(d2) & (d2 < radius_2d)
    i, j, d3, d2 = i[keep], j[keep], d3[keep], d2[keep]
    uv = pix_uv[i].astype(np.int64)
    return Correspondences(
        pixels=uv,
        pixel_index=uv[:, 1] * W + uv[:, 0],
        point_index=j.astype(np.int64),
        distance_3d=d3,
        distance_2d=d2,
    )


def fine_negative_mask(
    pixels: np.ndarray,
    points: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    T_camera_from_cloud: np.ndarray,
    *,
    radius_3d: float = NEG_RADIUS_3D,
    radius_2d: float = NEG_RADIUS_2D,
) -> np.ndarray:
    """(P,Q) bool: True where pixel p (P,2 (u, v)) and cloud point q (Q,3) form a fine-loss negative.

    Negative = farther than ``radius_3d`` in 3D (the pixel back-projected with the sensor depth at the rounded
    pixel, the point moved by the ground-truth pose) OR its projection farther than ``radius_2d`` px from the
    pixel. A pixel without valid depth is judged on the 2D distance alone; a point behind the camera is
    always a negative.
    """
    pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    rounded = np.rint(pixels)
    z = geometry.sample_depth_nearest(depth, rounded)
    pix_cam = geometry.backproject_pixels(rounded, z, K)  # (P,3)
    pts_cam = geometry.transform_points(
        T_camera_from_cloud, np.asarray(points, dtype=np.float64).reshape(-1, 3)
    )
    uv, zp = geometry.project(pts_cam, K)
    d2 = np.linalg.norm(pixels[:, None, :] - uv[None, :, :], axis=2)
    d2[:, zp <= 0] = np.inf
    d3 = np.linalg.norm(pix_cam[:, None, :] - pts_cam[None, :, :], axis=2)
    far3 = (d3 > radius_3d) & (z > 0)[:, None]
    return far3 | ~(d2 <= radius_2d)
