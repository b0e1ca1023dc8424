"""grip.runtime.pyramid against brute-force references."""

import numpy as np
import pytest

from grip.errors import GripInputError
from grip.runtime.pyramid import (
    PyramidConfig,
    brute_force_radius_neighbors,
    build_pyramid,
    calibrate_neighbor_limits,
    neighbor_counts,
    radius_neighbors,
    voxel_subsample,
)


def _assert_same_neighbors(got, ref, queries, support):
    """Same padding and the same neighbour distances in the same (nearest-first) order; ties between
    equidistant points (e.g. a barycentre of two points) may pick either index."""
    assert got.shape == ref.shape
    np.testing.assert_array_equal(got == len(support), ref == len(support))
    sup = np.concatenate([support, np.full((1, 3), np.inf)]).astype(np.float64)
    dg = np.linalg.norm(sup[got] - queries[:, None].astype(np.float64), axis=-1)
    dr = np.linalg.norm(sup[ref] - queries[:, None].astype(np.float64), axis=-1)
    np.testing.assert_allclose(dg, dr, atol=1e-6)


def _cloud(n=3000, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, size=(n, 3)).astype(np.float32)


def test_voxel_subsample_barycentres_and_order():
    pts = _cloud(2000)
    voxel = 0.3
    out = voxel_subsample(pts, voxel)
    cells = np.floor(pts.astype(np.float64) / voxel).astype(int)
    groups = {}
    for c, p in zip(map(tuple, cells), pts.astype(np.float64)):
        groups.setdefault(c, []).append(p)
    keys = sorted(groups)  # lexicographic order of the integer cells
    ref = np.array([np.mean(groups[k], axis=0) for k in keys])
    assert out.shape == ref.shape
    np.testing.assert_allclose(out, ref, atol=1e-6)


def test_voxel_subsample_is_order_independent():
    pts = _cloud(2000)
    perm = np.random.default_rng(1).permutation(len(pts))
    np.testing.assert_allclose(voxel_subsample(pts, 0.25), voxel_subsample(pts[perm], 0.25), atol=1e-6)


def test_voxel_subsample_rejects_bad_input():
    with pytest.raises(GripInputError):
        voxel_subsample(np.zeros((5, 2)), 0.1)
    with pytest.raises(GripInputError):
        voxel_subsample(np.zeros((5, 3)), 0.0)


@pytest.mark.parametrize("limit", [1, 7, 40])
def test_radius_neighbors_matches_brute_force(limit):
    support = _cloud(800, 2)
    queries = _cloud(300, 3)
    got = radius_neighbors(queries, support, 0.2, limit)
    ref = brute_force_radius_neighbors(queries, support, 0.2, limit)
    assert got.shape == (300, limit)
    np.testing.assert_array_equal(got, ref)
    assert (got == len(support)).any()  # padded with N
    counts = (got < len(support)).sum(1)
    full = (np.linalg.norm(queries[:, None] - support[None], axis=-1) < 0.2).sum(1)
    np.testing.assert_array_equal(counts, np.minimum(full, limit))  # truncated to the limit


@pytest.mark.parametrize("workers", [1, 2, -1])
def test_pyramid_levels_and_indices(workers):
    """Every index against the brute force, whatever the KD-tree threads (``workers``)."""
    pts = _cloud(4000, 4)
    cfg = PyramidConfig(num_stages=3, base_voxel=0.08, radius_factor=2.5, neighbor_limits=(20, 25, 30))
    pyr = build_pyramid(pts, cfg, workers=workers)
    assert pyr.num_levels == 3
    sizes = [len(p) for p in pyr.points]
    assert sizes[0] > sizes[1] > sizes[2]
    np.testing.assert_allclose(pyr.points[0], voxel_subsample(pts, 0.08), atol=1e-6)
    for level in range(3):
        n = sizes[level]
        ref = brute_force_radius_neighbors(
            pyr.points[level], pyr.points[level], cfg.radius(level), cfg.neighbor_limits[level]
        )
        _assert_same_neighbors(pyr.neighbors[level], ref, pyr.points[level], pyr.points[level])
        assert pyr.neighbors[level].max() <= n
    for level in range(2):
        ref = brute_force_radius_neighbors(
            pyr.points[level + 1], pyr.points[level], cfg.radius(level), cfg.neighbor_limits[level]
        )
        _assert_same_neighbors(pyr.subsampling[level], ref, pyr.points[level + 1], pyr.points[level])
        d = np.linalg.norm(pyr.points[level][:, None] - pyr.points[level + 1][None], axis=-1)
        np.testing.assert_allclose(d[np.arange(len(d)), pyr.upsampling[level]], d.min(1), atol=1e-6)


def test_voxel_cap_limits_points():
    pts = _cloud(5000, 5)
    cfg = PyramidConfig(num_stages=2, base_voxel=0.01, neighbor_limits=(10, 10), max_points=500)
    pyr = build_pyramid(pts, cfg)
    assert len(pyr.points[0]) <= 500
    assert len(pyr.points[0]) > 100


def test_calibration_is_the_80th_percentile():
    clouds = [_cloud(1500, 6), _cloud(1200, 7)]
    cfg = PyramidConfig(num_stages=2, base_voxel=0.1, neighbor_limits=(1, 1))
    limits = calibrate_neighbor_limits(clouds, cfg)
    for level in range(2):
        counts = []
        for c in clouds:
            pts = [voxel_subsample(c, 0.1)]
            pts.append(voxel_subsample(pts[0], 0.2))
            p = pts[level]
            d = np.linalg.norm(p[:, None] - p[None], axis=-1)
            counts.append((d <= cfg.radius(level)).sum(1))
        assert limits[level] == int(np.ceil(np.percentile(np.concatenate(counts), 80)))
    assert len(neighbor_counts(clouds[0], cfg)) == 2
