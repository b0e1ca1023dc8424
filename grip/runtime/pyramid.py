"""Point-cloud pyramid for the KPConv backbone, in NumPy/SciPy (shared by training and the engine).

Level 0 is the input cloud voxel-subsampled at ``base_voxel``; level ``l`` is level ``l-1`` subsampled
at ``base_voxel * 2**l``. Per level ``l`` (radius ``r_l = radius_factor * base_voxel * 2**l``):

- ``neighbors[l]``   (N_l, H_l) int64: the points of level ``l`` within ``r_l`` of each level-``l``
  point, nearest first, padded with ``N_l`` (an index one past the end) and truncated to ``H_l``;
- ``subsampling[l]`` (N_{l+1}, H_l) int64: the level-``l`` points within ``r_l`` of each level-``l+1``
  point (the strided convolution / max-pool support), padded with ``N_l``;
- ``upsampling[l]``  (N_l,) int64: the nearest level-``l+1`` point of each level-``l`` point.

Everything is deterministic: voxel cells are visited in lexicographic order of their integer
coordinates, and each cell's point is the barycentre of the points inside it.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from grip.errors import GripInputError


@dataclass(frozen=True)
class PyramidConfig:
    """How to build the pyramid. ``neighbor_limits`` has one entry per level (calibrate them)."""

    num_stages: int = 3
    base_voxel: float = 0.025
    radius_factor: float = 2.5
    neighbor_limits: tuple[int, ...] = (40, 40, 40)
    max_points: int = 200_000  # clouds above this (after the base voxel grid) are voxel-capped

    def radius(self, level: int) -> float:
        return self.radius_factor * self.base_voxel * 2.0**level

    def voxel(self, level: int) -> float:
        return self.base_voxel * 2.0**level


@dataclass
class Pyramid:
    """The point levels and neighbour indices (see the module docstring for shapes)."""

    points: list[np.ndarray]  # (N_l, 3) float32
    neighbors: list[np.ndarray]  # (N_l, H_l) int64, pad = N_l
    subsampling: list[np.ndarray]  # (N_{l+1}, H_l) int64, pad = N_l
    upsampling: list[np.ndarray]  # (N_l,) int64 into level l+1

    @property
    def num_levels(self) -> int:
        return len(self.points)


def voxel_subsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """Barycentres of the occupied voxels, cells in lexicographic (x, y, z) order. (N,3) -> (M,3) float32."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise GripInputError("points", f"expected (N, 3), got {points.shape}", field="shape")
    if len(points) == 0:
        return np.zeros((0, 3), dtype=np.float32)
    if voxel <= 0:
        raise GripInputError("voxel", f"voxel size must be positive, got {voxel}", field="values")
    cells = np.floor(points / voxel).astype(np.int64)
    cells -= cells.min(axis=0)
    dims = cells.max(axis=0) + 1
    if float(dims[0]) * float(dims[1]) * float(dims[2]) < 2**62:
        keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
        _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    else:  # astronomically sparse extent: fall back to row-unique
        _, inverse, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    out = np.zeros((len(counts), 3), dtype=np.float64)
    for d in range(3):
        out[:, d] = np.bincount(inverse, weights=points[:, d], minlength=len(counts))
    out /= counts[:, None]
    return out.astype(np.float32)


def radius_neighbors(
    queries: np.ndarray, support: np.ndarray, radius: float, limit: int, *, tree: cKDTree | None = None,
    workers: int = 1,
) -> np.ndarray:  # fmt: skip
    """Indices of the ``support`` points within ``radius`` of each query, nearest first, at most
    ``limit`` of them, padded with ``len(support)``. (M,3), (N,3) -> (M, limit) int64. ``tree``: a cKDTree
    of ``support`` already built; ``workers``: cKDTree.query's threads (-1: all cores; the result does not
    depend on it)."""
    n = len(support)
    if len(queries) == 0:
        return np.zeros((0, limit), dtype=np.int64)
    if n == 0:
        return np.full((len(queries), limit), 0, dtype=np.int64)
    tree = cKDTree(support) if tree is None else tree
    k = min(limit, n)
    dist, idx = tree.query(queries, k=k, distance_upper_bound=radius, workers=workers)
    idx = np.asarray(idx, dtype=np.int64).reshape(len(queries), k)
    dist = np.asarray(dist).reshape(len(queries), k)
    idx[~np.isfinite(dist)] = n  # cKDTree already uses n for missing ones; be explicit
    if k < limit:
        idx = np.concatenate([idx, np.full((len(queries), limit - k), n, dtype=np.int64)], axis=1)
    return idx


def nearest_neighbor(
    queries: np.ndarray, support: np.ndarray, *, tree: cKDTree | None = None, workers: int = 1
) -> np.ndarray:
    """Index of the nearest support point of each query. (M,3), (N,3) -> (M,) int64 (``tree``,
    ``workers``: as in :func:`radius_neighbors`)."""
    if len(queries) == 0:
        return np.zeros((0,), dtype=np.int64)
    tree = cKDTree(support) if tree is None else tree
    _, idx = tree.query(queries, k=1, workers=workers)
    return np.asarray(idx, dtype=np.int64).reshape(-1)


def cap_points(points: np.ndarray, config: PyramidConfig) -> np.ndarray:
    """The base-voxel cloud, capped to ``config.max_points`` by growing the voxel (x1.25 steps).
    (N,3) -> (M,3)."""
    voxel = config.base_voxel
    out = voxel_subsample(points, voxel)
    while len(out) > config.max_points:
        voxel *= 1.25
        out = voxel_subsample(out, voxel)
    return out


def level_points(points: np.ndarray, config: PyramidConfig) -> list[np.ndarray]:
    """The point levels only: [(N_0,3), ..., (N_{L-1},3)] float32."""
    levels = [cap_points(points, config)]
    for level in range(1, config.num_stages):
        levels.append(voxel_subsample(levels[-1], config.voxel(level)))
    return levels


def build_pyramid(points: np.ndarray, config: PyramidConfig, *, workers: int = 1) -> Pyramid:
    """Voxel levels and neighbour indices for one cloud. points (N,3) -> Pyramid. One cKDTree per level
    serves all three queries on it; ``workers``: the queries' threads (-1: all cores; same result)."""
    if len(config.neighbor_limits) != config.num_stages:
        raise GripInputError(
            "config",
            f"neighbor_limits has {len(config.neighbor_limits)} entries for {config.num_stages} stages",
            field="neighbor_limits",
        )
    levels = level_points(points, config)
    if len(levels[-1]) == 0:
        raise GripInputError("cloud", "no points left after voxel subsampling", field="values")
    trees = [cKDTree(pts) for pts in levels]
    neighbors, subsampling, upsampling = [], [], []
    for level, pts in enumerate(levels):
        limit = int(config.neighbor_limits[level])
        radius = config.radius(level)
        neighbors.append(radius_neighbors(pts, pts, radius, limit, tree=trees[level], workers=workers))
        if level + 1 < len(levels):
            coarser = levels[level + 1]
            subsampling.append(
                radius_neighbors(coarser, pts, radius, limit, tree=trees[level], workers=workers)
            )
            upsampling.append(nearest_neighbor(pts, coarser, tree=trees[level + 1], workers=workers))
    return Pyramid(levels, neighbors, subsampling, upsampling)


def neighbor_counts(points: np.ndarray, config: PyramidConfig) -> list[np.ndarray]:
    """Unlimited neighbour counts per level (for calibration): [(N_l,) int64]."""
    out = []
    for level, pts in enumerate(level_points(points, config)):
        tree = cKDTree(pts)
        out.append(np.asarray(tree.query_ball_point(pts, config.radius(level), return_length=True)))
    return out


def calibrate_neighbor_limits(
    clouds: Iterable[np.ndarray], config: PyramidConfig, percentile: float = 80.0
) -> tuple[int, ...]:
    """Neighbour limits = the ``percentile`` of the per-point neighbour counts of each level over
    ``clouds`` (2D3D-MATR / KPConv practice: 80th percentile)."""
    counts: list[list[np.ndarray]] = [[] for _ in range(config.num_stages)]
    for cloud in clouds:
        for level, c in enumerate(neighbor_counts(cloud, config)):
            counts[level].append(c)
    limits = []
    for level in range(config.num_stages):
        if not counts[level]:
            raise GripInputError("clouds", "no clouds to calibrate on", field="values")
        allc = np.concatenate(counts[level])
        limits.append(max(1, int(np.ceil(np.percentile(allc, percentile)))))
    return tuple(limits)


def brute_force_radius_neighbors(
    queries: np.ndarray, support: np.ndarray, radius: float, limit: int
) -> np.ndarray:
    """Reference implementation of :func:`radius_neighbors` (O(MN), for tests). (M,3),(N,3)->(M,limit)."""
    d = np.linalg.norm(queries[:, None, :].astype(np.float64) - support[None, :, :], axis=-1)
    order = np.argsort(d, axis=1, kind="stable")[:, :limit]
    ok = np.take_along_axis(d, order, axis=1) < radius
    out = np.where(ok, order, len(support)).astype(np.int64)
    if out.shape[1] < limit:
        out = np.concatenate([out, np.full((len(queries), limit - out.shape[1]), len(support))], axis=1)
    return out
