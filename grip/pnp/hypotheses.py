"""Up to k distinct pose hypotheses from one set of 2D–3D correspondences (distinct RANSAC modes), for
rendering stage 2 at several T0 (grip.runtime.pipeline.stage1_hypotheses).

Method: sequential RANSAC. The first hypothesis is the ordinary solve (``solve_pnp`` on all correspondences
with the same options and seed, or the caller's own result of it, ``first=``). Then, repeatedly, the
correspondences that are inliers of any pose found so far are removed and ``solve_pnp`` runs on the rest
(same method, threshold and seed, no ``initial_pose``): a different mode must be supported by
correspondences the earlier modes do not explain. A new pose is kept only when it is distinct from every kept
one (:func:`pose_distance`: rotation > ``min_rotation_deg`` or camera centres > ``min_centre_distance``
apart); its inliers are re-counted on all correspondences. It stops at k hypotheses, when the rest is too
small or its solve fails, or after 2k solves.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from grip.pnp.solve import PnPResult, pose_inliers, solve_pnp

MIN_ROTATION_DEG = 5.0
MIN_CENTRE_DISTANCE = 0.10  # metres (cloud frame)


def pose_distance(Ta: np.ndarray, Tb: np.ndarray) -> tuple[float, float]:
    """(rotation angle in degrees, camera-centre distance in cloud units) between two (4, 4)
    T_camera_from_cloud."""
    Ra, Rb = np.asarray(Ta, np.float64)[:3, :3], np.asarray(Tb, np.float64)[:3, :3]
    cos = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    angle = math.degrees(math.acos(float(np.clip(cos, -1.0, 1.0))))
    ca = -Ra.T @ np.asarray(Ta, np.float64)[:3, 3]
    cb = -Rb.T @ np.asarray(Tb, np.float64)[:3, 3]
    return angle, float(np.linalg.norm(ca - cb))


def is_distinct(
    T: np.ndarray, kept: list[np.ndarray], min_rotation_deg: float, min_centre_distance: float
) -> bool:
    """T (4, 4) differs from every pose in ``kept`` by more than one of the two thresholds."""
    for Tk in kept:
        angle, dist = pose_distance(T, Tk)
        if angle <= min_rotation_deg and dist <= min_centre_distance:
            return False
    return True


def pose_hypotheses(
    points3d: np.ndarray,
    pixels: np.ndarray,
    K: np.ndarray,
    scores: np.ndarray | None = None,
    *,
    k: int = 3,
    first: tuple[np.ndarray, np.ndarray] | None = None,
    min_rotation_deg: float = MIN_ROTATION_DEG,
    min_centre_distance: float = MIN_CENTRE_DISTANCE,
    reprojection_error: float = 8.0,
    seed: int = 0,
    **options: Any,
) -> list[Any]:
    """Up to ``k`` distinct poses (module doc) of points3d (N, 3) / pixels (N, 2) / K (3, 3) / scores (N,)
    -> a list of grip.pnp.PnPResult, best first, each with ``inliers`` (N,) over all correspondences (the
    first is exactly ``solve_pnp(points3d, pixels, K, scores, reprojection_error=..., seed=..., **options)``;
    a failed first solve is returned alone). ``first``: (T (4, 4), inliers (N,) bool) of that solve when the
    caller has it (not solved again). ``options``: solve_pnp's (method, max_iterations, extra options);
    ``initial_pose`` applies to the first solve only."""
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise ValueError(f"k must be an integer >= 1, got {k!r}")
    X = np.asarray(points3d, np.float64)
    uv = np.asarray(pixels, np.float64)
    s = None if scores is None else np.asarray(scores, np.float64)
    common = {"reprojection_error": reprojection_error, "seed": seed}
    if first is None:
        head = solve_pnp(X, uv, K, s, **common, **options)
    else:
        T, inl = np.asarray(first[0], np.float64), np.asarray(first[1], bool)
        head = PnPResult(True, T, inl, 0, num_inliers=int(inl.sum()), method=str(options.get("method", "")))
    out = [head]
    if not head.success:
        return out
    rest_options = {key: v for key, v in options.items() if key != "initial_pose"}
    min_points = max(4, int(rest_options.get("min_inliers", 6)))
    used = np.asarray(head.inliers, bool).copy()
    for _ in range(2 * int(k)):
        if len(out) >= k:
            break
        rest = np.flatnonzero(~used)
        if len(rest) < min_points:
            break
        res = solve_pnp(X[rest], uv[rest], K, None if s is None else s[rest], **common, **rest_options)
        if not res.success:
            break
        used[rest[res.inliers]] = True
        if not is_distinct(res.T_camera_from_cloud, [h.T_camera_from_cloud for h in out], min_rotation_deg,
                           min_centre_distance):  # fmt: skip
            continue
        inl = pose_inliers(res.T_camera_from_cloud, X, uv, K, reprojection_error)
        out.append(dataclasses.replace(res, inliers=inl, num_inliers=int(inl.sum())))
    return out
