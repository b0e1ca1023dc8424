"""Pictures of a registration (torch-free): the cloud projected with the estimated pose over the image and
the 2D-3D correspondences (PnP inliers green, the others red). ``grip register --viz`` draws this."""

from __future__ import annotations

import cv2
import numpy as np

from grip import geometry


def draw_registration(
    rgb: np.ndarray,
    pixels: np.ndarray,
    inliers: np.ndarray,
    cloud: np.ndarray | None = None,
    K: np.ndarray | None = None,
    T_camera_from_cloud: np.ndarray | None = None,
    *,
    max_points: int = 20000,
) -> np.ndarray:
    """A copy of ``rgb`` (H,W,3) uint8 with ``cloud`` (N,3) projected by ``T_camera_from_cloud`` and ``K``
    (small dots coloured by depth, when all three are given; at most ``max_points`` of them) and the
    correspondences ``pixels`` (M,2) as circles, green where ``inliers`` (M,) bool, else red."""
    out = np.ascontiguousarray(rgb, dtype=np.uint8).copy()
    h, w = out.shape[:2]
    if cloud is not None and K is not None and T_camera_from_cloud is not None and len(cloud):
        pts = np.asarray(cloud, np.float64)[:: max(1, len(cloud) // max_points)]
        uv, z = geometry.project(geometry.transform_points(T_camera_from_cloud, pts), K)
        keep = (z > 0) & np.all(np.isfinite(uv), axis=1)
        uv, z = np.rint(uv[keep]).astype(int), z[keep]
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        uv, z = uv[inside], z[inside]
        if len(z):
            span = max(float(np.ptp(z)), 1e-6)
            level = np.clip(255.0 * (z - z.min()) / span, 0, 255).astype(np.uint8)
            colours = cv2.applyColorMap(level[:, None], cv2.COLORMAP_TURBO)[:, 0, ::-1]  # RGB
            out[uv[:, 1], uv[:, 0]] = (0.4 * out[uv[:, 1], uv[:, 0]] + 0.6 * colours).astype(np.uint8)
    radius = max(1, round(min(h, w) / 160))
    for (u, v), ok in zip(np.asarray(pixels, np.float64), np.asarray(inliers, bool)):
        if np.isfinite(u) and np.isfinite(v):
            colour = (40, 220, 40) if ok else (230, 40, 40)
            cv2.circle(out, (round(u), round(v)), radius, colour, -1, lineType=cv2.LINE_AA)
    return out


def draw_response(
    rgb: np.ndarray, response: dict, cloud: np.ndarray | None = None, K: np.ndarray | None = None
) -> np.ndarray:
    """:func:`draw_registration` of a response JSON (grip.runtime.response: the bundle's, the checkpoint's or
    the HTTP service's alike): its correspondences (inliers green, outliers red) and, when a pose was
    accepted, ``cloud`` projected with it; a caption with the counts (and "no pose" when none was
    accepted)."""
    c = response.get("correspondences") or {"pixels": [], "inlier": []}
    pose = response.get("pose")
    T = None if pose is None else np.asarray(pose["T_camera_from_cloud"], np.float64)
    out = draw_registration(rgb, np.reshape(np.asarray(c["pixels"], np.float64), (-1, 2)),
                            np.asarray(c["inlier"], bool), cloud, K, T)  # fmt: skip
    n, k = response.get("num_correspondences", 0), response.get("num_inliers", 0)
    caption = f"{k}/{n} inliers" + ("" if T is not None else " - no pose")
    scale = max(0.35, out.shape[1] / 1200.0)
    for colour, width in (((0, 0, 0), 3), ((255, 255, 255), 1)):
        cv2.putText(out, caption, (6, 10 + round(22 * scale)), cv2.FONT_HERSHEY_SIMPLEX, scale, colour, width,
                    cv2.LINE_AA)  # fmt: skip
    return out
