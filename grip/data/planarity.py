"""Which points of a cloud are not on a plane: a point is *non-planar* when a neighbour within ``radius``
(12.5 cm) has a normal more than ``max_angle`` (30 deg) from its own, both normals from the covariance of
>= MIN_NEIGHBORS points. Edges, corners, shelves and objects count; a wall, a floor or a table top does not.
Used by benchmarks/planarity.py (the share of a benchmark's geometry) and tools.match_check (where the
inliers are).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

RADIUS = 0.125
MAX_ANGLE = 30.0
MIN_NEIGHBORS = 6


def normals(points: np.ndarray, nbs: list[list[int]]) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (N,3) of points (N,3) from their neighbour lists ``nbs`` (N lists of indices), and (N,)
    bool: whether a point had >= MIN_NEIGHBORS neighbours (itself included); the others get a zero normal."""
    out = np.zeros((len(points), 3))
    ok = np.array([len(nb) >= MIN_NEIGHBORS for nb in nbs], dtype=bool)
    for i in np.flatnonzero(ok):
        out[i] = np.linalg.eigh(np.cov(points[nbs[i]].T, bias=True))[1][:, 0]
    return out, ok


def nonplanar_mask(points: np.ndarray, radius: float = RADIUS, max_angle: float = MAX_ANGLE) -> np.ndarray:
    """(N,) bool: the points (N,3) with a neighbour within ``radius`` whose normal is more than ``max_angle``
    degrees from their own (both normals from >= MIN_NEIGHBORS points; sparser points count as planar)."""
    points = np.asarray(points, dtype=np.float64)
    nbs = cKDTree(points).query_ball_point(points, radius)
    n, ok = normals(points, nbs)
    cos_max = np.cos(np.radians(max_angle))
    out = np.zeros(len(points), dtype=bool)
    for i in np.flatnonzero(ok):
        nb = np.asarray(nbs[i])[ok[nbs[i]]]
        out[i] = bool(np.abs(n[nb] @ n[i]).min() < cos_max)
    return out
