"""The fast coarse / fine matching (grip.runtime.matching) selects what the plain forms select
(grip.runtime.matching_reference), on seeded random inputs with every mask, window and k."""

import numpy as np
import pytest

from grip.runtime.matching import (
    coarse_matching,
    coarse_similarity,
    fine_matching,
    image_patches,
    within,
    within_fast,
)
from grip.runtime.matching_reference import coarse_matching_reference, fine_matching_reference


def _unit(x: np.ndarray) -> np.ndarray:
    return (x / np.linalg.norm(x, axis=-1, keepdims=True)).astype(np.float32)


def _pairs(pix: np.ndarray, pts: np.ndarray, sc: np.ndarray) -> tuple[list, np.ndarray]:
    order = np.lexsort((pts, pix))
    return list(zip(pix[order].tolist(), pts[order].tolist())), sc[order]


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("k", [1, 3])
def test_coarse_matching_equals_reference(seed, k):
    rng = np.random.default_rng(seed)
    m, n, c = 60, 90, 16
    img, pcd = _unit(rng.normal(size=(m, c))), _unit(rng.normal(size=(n, c)))
    img_mask, pcd_mask = rng.random(m) < 0.8, rng.random(n) < 0.8
    allowed = rng.random((m, n)) < 0.3
    for kwargs in (
        {},
        {"allowed": allowed},
        {"max_distance": 1.2, "min_pairs": 5},
        {"max_distance": 0.1, "min_pairs": 200, "allowed": allowed},  # fills with one-sided pairs
    ):
        fast = coarse_matching(img, pcd, img_mask, pcd_mask, k=k, **kwargs)
        ref = coarse_matching_reference(img, pcd, img_mask, pcd_mask, k=k, **kwargs)
        sim = coarse_similarity(img, pcd)
        given = coarse_matching(img, pcd, img_mask, pcd_mask, k=k, similarity=sim, **kwargs)
        np.testing.assert_array_equal(sim, coarse_similarity(img, pcd))  # read, not written
        for a, b, c in zip(fast, ref, given):
            np.testing.assert_array_equal(a, b)
            np.testing.assert_array_equal(a, c)
    assert len(fast[0]) > 0


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("k", [1, 2])
@pytest.mark.parametrize("layout", ["random", "prefix"])
def test_fine_matching_equals_reference(seed, k, layout):
    rng = np.random.default_rng(100 + seed)
    h_f, w_f, ratio, c, n_c, s = 16, 24, 4, 16, 20, 12
    img_f = _unit(rng.normal(size=(h_f * w_f, c)))
    n_f = 150
    pcd_f = _unit(rng.normal(size=(n_f, c)))
    img_idx = image_patches(h_f, w_f, ratio)
    # a point is in a patch once (grip.runtime.matching.point_patches)
    pcd_idx = np.stack([rng.choice(n_f, s, replace=False) for _ in range(n_c)])
    pcd_mask = rng.random((n_c, s)) < 0.7
    if layout == "prefix":  # as point_patches: each node's members first, few of its slots used
        pcd_mask = np.arange(s) < rng.integers(0, s // 2, n_c)[:, None]
    pcd_idx[~pcd_mask] = n_f  # the padding value
    coarse_img = rng.integers(0, len(img_idx), 15)
    coarse_pcd = rng.integers(0, n_c, 15)
    pixel_uv = rng.random((h_f * w_f, 2)) * 100
    point_uv = rng.random((n_f, 2)) * 100
    point_uv[rng.random(n_f) < 0.1] = np.nan  # behind the camera
    cases = (
        {},
        {"img_pixel_mask": rng.random(h_f * w_f) < 0.8},
        {"window": (pixel_uv, point_uv, 30.0)},
        {"img_pixel_mask": rng.random(h_f * w_f) < 0.8, "window": (pixel_uv, point_uv, 45.5)},
    )
    for kwargs in cases:
        args = (img_f, pcd_f, img_idx, pcd_idx, pcd_mask, coarse_img, coarse_pcd)
        fast = fine_matching(*args, k=k, min_similarity=0.0, **kwargs)
        ref = fine_matching_reference(*args, k=k, min_similarity=0.0, **kwargs)
        fast_pairs, fast_sc = _pairs(*fast)
        ref_pairs, ref_sc = _pairs(*ref)
        assert fast_pairs == ref_pairs and len(fast_pairs) > 0
        np.testing.assert_allclose(fast_sc, ref_sc, atol=1e-6)


def test_fine_matching_without_points_or_pairs():
    img_idx = image_patches(4, 4, 2)
    no_points = (np.zeros((2, 3), np.int64), np.zeros((2, 3), bool), np.array([0]), np.array([1]))
    empty = fine_matching(np.ones((16, 4), np.float32), np.zeros((0, 4), np.float32), img_idx, *no_points)
    assert all(len(a) == 0 for a in empty)


@pytest.mark.parametrize("seed", range(4))
def test_within_fast_equals_within_on_the_boundary(seed):
    rng = np.random.default_rng(300 + seed)
    radius = float(rng.choice([16.0, 32.0, 45.5, 128.0]))
    a = rng.uniform(-50, 2000, (7, 40, 2))  # pixels, and points that project far off the image
    theta = rng.uniform(0, 2 * np.pi, (7, 60))
    rel = 1 + rng.choice([-1, 1], (7, 60)) * 10.0 ** rng.uniform(-12, -4, (7, 60))  # a hair in or out
    b = a[:, rng.integers(0, 40, 60)] + (radius * rel)[..., None] * np.stack(
        [np.cos(theta), np.sin(theta)], -1
    )
    b[:, :5] = rng.uniform(-1e6, 1e6, (7, 5, 2))
    b[:, 5:8] = np.nan  # behind the camera
    b[:, 8, 0] = np.inf
    want = within(a, b, radius)
    assert (
        within(a.astype(np.float32), b.astype(np.float32), radius).tolist() != want.tolist()
    )  # float32 alone fails
    np.testing.assert_array_equal(within_fast(a, b, radius), want)


def test_matching_speed_swaps_the_reference_in_and_back():
    from conftest import load_benchmark_script

    from grip.runtime import matching, matching_reference

    bench = load_benchmark_script("matching_speed")
    fast = matching.coarse_matching, matching.fine_matching
    rng = np.random.default_rng(7)
    img, pcd = _unit(rng.normal(size=(30, 8))), _unit(rng.normal(size=(40, 8)))
    with bench.reference_matching():
        assert matching.fine_matching is matching_reference.fine_matching_reference
        inside = matching.coarse_matching(img, pcd, k=1, min_pairs=5, similarity=coarse_similarity(img, pcd))
    assert (matching.coarse_matching, matching.fine_matching) == fast
    for a, b in zip(inside, coarse_matching(img, pcd, k=1, min_pairs=5)):
        np.testing.assert_array_equal(a, b)
