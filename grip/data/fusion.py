"""Depth-frame fusion into point-cloud fragments, and the image-to-fragment overlap (PROTOCOL §1).

Fusion is a voxel average: every valid depth pixel of every frame is back-projected, moved into the reference
frame (the fragment's first camera), quantised to a voxel grid (``floor(p / voxel)``), and each occupied voxel
becomes the mean of the points that fell into it. Implemented with NumPy only (packed int64 voxel keys,
``np.unique`` with ``return_inverse``, ``np.bincount`` sums), reduced frame by frame and merged with counts,
so the result equals the global voxel mean and is deterministic (points come out sorted by voxel key).

Overlap (ours, PROTOCOL §1): the fraction of the image's valid-depth pixels whose back-projected 3D point
has a fragment point within 3.75 cm, the fragment moved into the camera frame with the ground-truth pose.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from scipy.spatial import cKDTree

from grip import geometry
from grip.errors import GripInputError

DEFAULT_VOXEL = 0.025
OVERLAP_RADIUS = 0.0375
_BITS = 21
_OFFSET = 1 << (_BITS - 1)
_MASK = (1 << _BITS) - 1


def _transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """p' = R p + t for points (N,3) -> float64 (N,3)."""
    return geometry.transform_points(T, np.asarray(points, dtype=np.float64))


# ----------------------------------------------------------------------------- voxel averaging
def voxel_keys(points: np.ndarray, voxel: float) -> np.ndarray:
    """Points (N,3) -> packed int64 voxel keys (N,) of ``floor(p / voxel)``; lexicographic in (ix, iy, iz)."""
    if not voxel > 0:
        raise GripInputError("voxel", f"voxel size must be positive, got {voxel}")
    idx = np.floor(np.asarray(points, dtype=np.float64) / voxel).astype(np.int64)
    if idx.size and (idx.min() < -_OFFSET or idx.max() >= _OFFSET):
        raise GripInputError(
            "points", f"coordinates exceed the voxel grid range (±{_OFFSET * voxel:.0f} m)", field="values"
        )
    idx += _OFFSET
    return (idx[:, 0] << (2 * _BITS)) | (idx[:, 1] << _BITS) | idx[:, 2]


def _reduce(
    keys: np.ndarray, sums: np.ndarray, counts: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge rows with equal keys: keys (N,), sums (N,3), counts (N,) -> unique sorted keys, summed rows."""
    uniq, inv = np.unique(keys, return_inverse=True)
    inv = inv.reshape(-1)
    out = np.stack([np.bincount(inv, weights=sums[:, k], minlength=len(uniq)) for k in range(3)], axis=1)
    return uniq, out, np.bincount(inv, weights=counts, minlength=len(uniq))


class VoxelAccumulator:
    """Accumulates point sums and counts per voxel; ``points()`` returns the per-voxel means.

    Each ``add`` reduces its batch immediately, so memory grows with the number of occupied voxels.
    """

    def __init__(self, voxel: float = DEFAULT_VOXEL):
        if not voxel > 0:
            raise GripInputError("voxel", f"voxel size must be positive, got {voxel}")
        self.voxel = float(voxel)
        self._keys: list[np.ndarray] = []
        self._sums: list[np.ndarray] = []
        self._counts: list[np.ndarray] = []

    def add(self, points: np.ndarray) -> None:
        """Add points (N,3) expressed in the accumulator's reference frame."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(points) == 0:
            return
        k, s, c = _reduce(voxel_keys(points, self.voxel), points, np.ones(len(points)))
        self._keys.append(k)
        self._sums.append(s)
        self._counts.append(c)

    def points(self) -> np.ndarray:
        """(M,3) float64 voxel means, sorted by voxel key (deterministic)."""
        if not self._keys:
            return np.zeros((0, 3))
        _, s, c = _reduce(
            np.concatenate(self._keys), np.concatenate(self._sums), np.concatenate(self._counts)
        )
        return s / c[:, None]


def voxel_average(points: np.ndarray, voxel: float = DEFAULT_VOXEL) -> np.ndarray:
    """Voxel-grid mean of points (N,3) -> (M,3) float64, one point per occupied voxel, sorted by voxel key."""
    acc = VoxelAccumulator(voxel)
    acc.add(points)
    return acc.points()


def fuse_depths(
    views: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray]], voxel: float = DEFAULT_VOXEL
) -> np.ndarray:
    """Fuse depth maps into one voxel-averaged cloud.

    ``views`` yields (depth (H,W) metres, K (3,3), T_reference_from_camera (4,4)); returns (M,3) float32
    points in the reference frame.
    """
    acc = VoxelAccumulator(voxel)
    for depth, K, T_ref_from_cam in views:
        pts_cam, _ = geometry.backproject_depth(depth, K)
        acc.add(_transform(T_ref_from_cam, pts_cam))
    return acc.points().astype(np.float32)


def fuse_frames(frames: Sequence, voxel: float = DEFAULT_VOXEL) -> tuple[np.ndarray, np.ndarray]:
    """Fuse :class:`grip.data.datasets.FrameRef` records into a fragment in the first frame's camera frame.

    Returns (points (M,3) float32, T_world_from_fragment (4,4) = the first frame's camera-to-world pose).
    Depth maps are read one at a time.
    """
    if len(frames) == 0:
        raise GripInputError("fragment", "cannot fuse an empty list of frames")
    T_world_from_first = np.asarray(frames[0].T_world_from_camera, dtype=np.float64)
    T_first_from_world = geometry.invert_pose(T_world_from_first)
    views = ((f.read_depth(), f.K, T_first_from_world @ f.T_world_from_camera) for f in frames)
    return fuse_depths(views, voxel), T_world_from_first


# ----------------------------------------------------------------------------- overlap
def strided_backprojection(depth: np.ndarray, K: np.ndarray, stride: int = 1) -> np.ndarray:
    """Camera-frame points (M,3) of the valid pixels on every ``stride``-th row and column (stride 1: all)."""
    depth = np.asarray(depth)
    if stride == 1:
        return geometry.backproject_depth(depth, K)[0]
    sub = depth[::stride, ::stride]
    v, u = np.nonzero(sub > 0)
    pix = np.stack([u * stride, v * stride], axis=1).astype(np.float64)
    return geometry.backproject_pixels(pix, sub[v, u], K)


def overlap_from_points(
    pts_cam: np.ndarray,
    tree: cKDTree,
    T_cloud_from_camera: np.ndarray,
    radius: float = OVERLAP_RADIUS,
    workers: int = 1,
) -> float:
    """Fraction of camera points (M,3) with a cloud point (KD-tree, cloud coordinates) within ``radius``.

    0.0 when M = 0. The pixel points are moved into the cloud frame (distances are rigid-invariant).
    """
    if len(pts_cam) == 0 or tree.n == 0:
        return 0.0
    q = _transform(T_cloud_from_camera, pts_cam)
    d, _ = tree.query(q, k=1, distance_upper_bound=radius, workers=workers)
    return float(np.count_nonzero(d <= radius) / len(q))


def projection_depth_error(
    cloud: np.ndarray,
    T_camera_from_cloud: np.ndarray,
    K: np.ndarray,
    depth: np.ndarray,
    occlusion_tolerance: float = 0.10,
) -> tuple[float, float, int]:
    """How well a cloud (N,3) projected with T_camera_from_cloud and K lands on an image's depth (H,W).

    Each point that projects inside the image onto a valid depth pixel (nearest pixel centre) and is not
    hidden behind that pixel's surface (z <= depth + ``occlusion_tolerance``) gives e = z - depth.
    Returns (median |e|, median e, number of points used) in metres; (inf, inf, 0) when no point qualifies.
    """
    cam = _transform(T_camera_from_cloud, cloud)
    uv, z = geometry.project(cam, K)
    d = geometry.sample_depth_nearest(np.asarray(depth), uv)
    m = (z > 0) & (d > 0) & (z <= d + occlusion_tolerance)
    if not np.any(m):
        return float("inf"), float("inf"), 0
    e = z[m] - d[m]
    return float(np.median(np.abs(e))), float(np.median(e)), int(m.sum())


def overlap_ratio(
    depth: np.ndarray,
    K: np.ndarray,
    T_camera_from_cloud: np.ndarray,
    cloud: np.ndarray | cKDTree,
    radius: float = OVERLAP_RADIUS,
    *,
    stride: int = 1,
    workers: int = 1,
) -> float:
    """Overlap of an image (its depth (H,W), K) with a cloud (N,3) (or a cKDTree built on it), PROTOCOL §1.

    ``stride`` > 1 estimates it on a pixel sub-grid (every stride-th row and column).
    """
    tree = cloud if isinstance(cloud, cKDTree) else cKDTree(np.asarray(cloud, dtype=np.float64))
    pts = strided_backprojection(depth, K, stride)
    return overlap_from_points(pts, tree, geometry.invert_pose(T_camera_from_cloud), radius, workers)
