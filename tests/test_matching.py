"""grip.runtime.matching on hand-made cases."""

import numpy as np

from grip.runtime.matching import (
    MatchingConfig,
    coarse_matching,
    fine_matching,
    grid_pixels,
    image_patches,
    match,
    point_patches,
    top_correspondences,
)


def _unit(x):
    return (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)


def test_point_patches_nearest_node_cap_and_drop():
    rng = np.random.default_rng(0)
    nodes = np.array([[0, 0, 0], [10, 0, 0], [20, 0, 0]], float)
    pts = np.concatenate(
        [
            rng.normal(scale=0.5, size=(200, 3)),  # node 0: more than the cap
            rng.normal(scale=0.5, size=(20, 3)) + [10, 0, 0],
            rng.normal(scale=0.5, size=(4, 3)) + [20, 0, 0],  # node 2: too few -> dropped
        ]
    )
    index, mask, node_mask = point_patches(pts, nodes, max_points=128, min_points=5)
    assert index.shape == (3, 128)
    assert mask.sum(1).tolist() == [128, 20, 4]
    assert node_mask.tolist() == [True, True, False]
    assert (index[~mask] == len(pts)).all()
    owner = np.linalg.norm(pts[:, None] - nodes[None], axis=-1).argmin(1)
    for j in range(3):
        members = index[j][mask[j]]
        assert (owner[members] == j).all()
    # node 0 keeps its 128 nearest members
    d0 = np.linalg.norm(pts[:200], axis=1)
    assert set(index[0].tolist()) == set(np.argsort(d0)[:128].tolist())


def test_image_patches_and_grid_pixels():
    idx = image_patches(8, 12, 4)  # coarse 2x3
    assert idx.shape == (6, 16)
    # patch (row 1, col 2) covers fine rows 4..7, cols 8..11
    rows, cols = np.divmod(idx[5], 12)
    assert set(rows.tolist()) == {4, 5, 6, 7} and set(cols.tolist()) == {8, 9, 10, 11}
    uv = grid_pixels(2, 3, 8)
    np.testing.assert_allclose(uv[4], [(1 + 0.5) * 8 - 0.5, (1 + 0.5) * 8 - 0.5])


def test_coarse_mutual_topk_masks_and_min_pairs():
    rng = np.random.default_rng(1)
    base = _unit(rng.normal(size=(6, 16)))
    img = base.copy()
    pcd = _unit(base + 0.05 * rng.normal(size=base.shape))
    i, j, s = coarse_matching(img, pcd, k=1, max_distance=0.5, min_pairs=0)
    assert sorted(zip(i.tolist(), j.tolist())) == [(n, n) for n in range(6)]
    assert np.all(np.diff(s) <= 0)  # best first
    img_mask = np.ones(6, bool)
    img_mask[2] = False
    pcd_mask = np.ones(6, bool)
    pcd_mask[4] = False
    i, j, _ = coarse_matching(img, pcd, img_mask, pcd_mask, k=1, max_distance=0.5, min_pairs=0)
    assert 2 not in i.tolist() and 4 not in j.tolist()
    # nothing passes a tiny distance threshold, but min_pairs keeps the best mutual ones
    i, j, _ = coarse_matching(img, pcd, k=1, max_distance=1e-6, min_pairs=3)
    assert len(i) == 3 and all(a == b for a, b in zip(i, j))


def test_fine_matching_within_patch_pairs():
    rng = np.random.default_rng(2)
    feats = _unit(rng.normal(size=(40, 8)))
    img_f = feats[:16]  # 16 fine pixels: one 4x4 patch
    pcd_f = feats[[3, 7, 11, 20, 21]]  # points 0..2 correspond to pixels 3, 7, 11
    img_idx = image_patches(4, 4, 4)
    pcd_idx = np.array([[0, 1, 2, 3, 4, 5, 5]])  # pad value 5
    pcd_mask = pcd_idx < 5
    pix, pts, sc = fine_matching(img_f, pcd_f, img_idx, pcd_idx, pcd_mask, np.array([0]), np.array([0]),
                                 k=1, min_similarity=0.99)  # fmt: skip
    assert sorted(zip(pix.tolist(), pts.tolist())) == [(3, 0), (7, 1), (11, 2)]
    np.testing.assert_allclose(sc, 1.0, atol=1e-5)
    pix_mask = np.ones(16, bool)
    pix_mask[7] = False
    pix, pts, _ = fine_matching(img_f, pcd_f, img_idx, pcd_idx, pcd_mask, np.array([0]), np.array([0]),
                                img_pixel_mask=pix_mask, k=1, min_similarity=0.99)  # fmt: skip
    assert 7 not in pix.tolist()


def test_top_correspondences_limit_and_order():
    pix = np.array([0, 1, 2, 3, 1])
    pts = np.array([5, 6, 7, 8, 6])
    sc = np.array([0.1, 0.9, 0.5, 0.7, 0.8], np.float32)
    p, q, s = top_correspondences(pix, pts, sc, 3)
    assert p.tolist() == [1, 3, 2] and q.tolist() == [6, 8, 7]
    assert s.tolist() == sorted(s.tolist(), reverse=True)


def test_match_end_to_end_identity_features():
    rng = np.random.default_rng(3)
    # 2 coarse patches (each 2x2 fine pixels, fine grid 2x4) and 2 nodes with 4 points each
    fine = _unit(rng.normal(size=(8, 16)))
    img_f = fine
    img_idx = image_patches(2, 4, 2)
    pcd_f = fine[img_idx.reshape(-1)]  # point k = pixel img_idx.flat[k]
    pcd_idx = np.arange(8).reshape(2, 4)
    pcd_mask = np.ones((2, 4), bool)
    coarse = _unit(rng.normal(size=(2, 16)))
    cfg = MatchingConfig(coarse_k=1, coarse_max_distance=0.5, coarse_min_pairs=0, fine_k=1,
                         fine_min_similarity=0.9, max_correspondences=5, patch_min_points=1)  # fmt: skip
    m = match(coarse, coarse, img_f, pcd_f, img_idx, pcd_idx, pcd_mask, np.ones(2, bool), cfg)
    assert len(m.pixel_index) == 5
    np.testing.assert_array_equal(img_idx.reshape(-1)[m.point_index], m.pixel_index)


def test_coarse_min_pairs_fills_with_one_sided_pairs():
    rng = np.random.default_rng(4)
    img = _unit(rng.normal(size=(40, 8)))
    pcd = _unit(rng.normal(size=(10, 8)))
    sim = img @ pcd.T
    i, j, s = coarse_matching(img, pcd, k=1, max_distance=0.0, min_pairs=15)
    mutual = [(a, b) for a, b in zip(*np.nonzero((sim == sim.max(1, keepdims=True)) & (sim == sim.max(0))))]
    assert len(mutual) < 15 and len(i) == 15
    pairs = list(zip(i.tolist(), j.tolist()))
    assert set(mutual) <= set(pairs[: len(mutual)]) and len(set(pairs)) == 15
    either = (sim == sim.max(1, keepdims=True)) | (sim == sim.max(0))
    assert all(either[a, b] for a, b in pairs)
    np.testing.assert_allclose(s, sim[i, j], atol=1e-6)
