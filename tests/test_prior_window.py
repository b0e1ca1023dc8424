"""Stage 2's T0 window (ours, issue 16): with ``matching.prior_radius_c / _f`` stage 2 matches only patch /
node and pixel / point pairs near T0's projections (grip.runtime.matching.PriorWindow,
grip.runtime.pipeline.prior_window). Torch-free: hand-made features, the pipeline on the toy pair with the
shipped bundle."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from grip.runtime import pipeline
from grip.runtime.matching import (
    MatchingConfig,
    PriorWindow,
    coarse_matching,
    grid_pixels,
    image_patches,
    match,
    within,
)
from grip.runtime.spec import spec_from_json, spec_to_json


def _unit(x):
    return (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)


def test_within_against_a_loop():
    rng = np.random.default_rng(0)
    a, b = rng.uniform(0, 10, (7, 2)), rng.uniform(0, 10, (5, 2))
    b[1] = np.inf  # behind the camera
    b[2] = np.nan
    got = within(a, b, 3.0)
    want = [[bool(np.hypot(*(x - y)) <= 3.0) for y in b] for x in a]
    np.testing.assert_array_equal(got, want)
    assert not got[:, 1:3].any()


def test_coarse_matching_never_leaves_the_allowed_pairs():
    rng = np.random.default_rng(1)
    img, pcd = _unit(rng.normal(size=(30, 8))), _unit(rng.normal(size=(12, 8)))
    allowed = rng.random((30, 12)) < 0.3
    i, j, _ = coarse_matching(img, pcd, k=2, max_distance=2.0, min_pairs=40, allowed=allowed)
    assert len(i) > 0 and allowed[i, j].all()
    i0, j0, _ = coarse_matching(img, pcd, k=2, max_distance=2.0, min_pairs=40)
    assert not allowed[i0, j0].all()  # without the window some pairs fall outside


def _decoy_case():
    """8 patches (2x4, each 2x2 fine pixels on a 4x8 fine grid), 8 nodes of 4 points: point k truly
    projects to fine pixel img_idx.flat[k] (its node to its patch), but its feature matches best a decoy
    pixel two patches to the right (the true pixel is a close second)."""
    rng = np.random.default_rng(2)
    img_idx = image_patches(4, 8, 2)  # (8, 4)
    pixel_uv = grid_pixels(4, 8, 1.0)  # (32, 2) fine pixel centres
    patch_uv = grid_pixels(2, 4, 2.0)  # (8, 2) patch centres in the same pixels
    truth = img_idx.reshape(-1)  # point k -> its true pixel
    rows, cols = np.divmod(truth, 8)
    decoy = rows * 8 + (cols + 4) % 8  # two patches (4 fine pixels) to the right, wrapped
    img_f = _unit(rng.normal(size=(32, 16)))
    pcd_f = _unit(img_f[decoy] + 0.6 * img_f[truth])  # closer to the decoy than to the truth
    node_truth = np.arange(8)
    node_decoy = (node_truth // 4) * 4 + (node_truth % 4 + 2) % 4
    img_c = _unit(rng.normal(size=(8, 16)))
    pcd_c = _unit(img_c[node_decoy] + 0.6 * img_c[node_truth])
    point_uv = pixel_uv[truth]
    node_uv = patch_uv[node_truth]
    cfg = MatchingConfig(coarse_k=1, coarse_max_distance=2.0, coarse_min_pairs=0, fine_k=1,
                         fine_min_similarity=-1.0, max_correspondences=64, patch_min_points=1)  # fmt: skip
    args = (img_c, pcd_c, img_f, pcd_f, img_idx, np.arange(32).reshape(8, 4), np.ones((8, 4), bool),
            np.ones(8, bool), cfg)  # fmt: skip
    return args, truth, PriorWindow(patch_uv, node_uv, pixel_uv, point_uv, 1.0, 0.5)


def test_the_window_finds_the_true_matches_that_global_matching_misses():
    args, truth, window = _decoy_case()
    glob = match(*args)
    assert len(glob.point_index) > 0 and not np.any(truth[glob.point_index] == glob.pixel_index)
    win = match(*args, prior=window)
    assert len(win.point_index) == 32
    np.testing.assert_array_equal(win.pixel_index, truth[win.point_index])
    # the coarse window alone picks the true patch pairs; within them most fine matches are then right
    coarse_only = match(*args, prior=dataclasses.replace(window, radius_f=None))
    np.testing.assert_array_equal(coarse_only.coarse_img, coarse_only.coarse_pcd)
    assert np.mean(coarse_only.pixel_index == truth[coarse_only.point_index]) > 0.8


def test_spec_writes_the_radii_only_when_set(stage2_bundle):
    shipped = json.loads((stage2_bundle / "manifest.json").read_text())["inference"]
    assert "prior_radius_c" not in shipped["matching"]
    spec = spec_from_json(shipped)
    assert spec.matching.prior_radius_c is None and spec.matching.prior_radius_f is None
    assert spec_to_json(spec) == shipped  # default manifests are unchanged
    on = dataclasses.replace(spec, matching=dataclasses.replace(spec.matching, prior_radius_c=64.0,
                                                                prior_radius_f=16.0))  # fmt: skip
    back = spec_from_json(spec_to_json(on))
    assert (back.matching.prior_radius_c, back.matching.prior_radius_f) == (64.0, 16.0)


@pytest.fixture(scope="module")
def toy_prepared(stage2_bundle):
    from grip.data.toy import toy_pair
    from grip.runtime import preprocess
    from grip.runtime.engine import Registrar

    rgb, _, cloud, K, T = toy_pair(240, 320, seed=2)
    registrar = Registrar(stage2_bundle, intra_op_threads=1)
    return registrar, preprocess.prepare(rgb, cloud, K, registrar.spec), T


def test_pipeline_window_is_scaled_to_the_image_and_bounds_every_match(toy_prepared):
    registrar, prep, T = toy_prepared
    spec = dataclasses.replace(registrar.spec, matching=dataclasses.replace(
        registrar.spec.matching, prior_radius_c=48.0, prior_radius_f=12.0))  # fmt: skip
    window = pipeline.prior_window(T, prep, spec)
    scale = pipeline.reference_scale(spec.pose.reference_width, prep.image_hw[1])
    assert window.radius_c == pytest.approx(48.0 * scale) and window.radius_f == pytest.approx(12.0 * scale)
    assert pipeline.prior_window(T, prep, registrar.spec) is None  # no radii: global matching
    feats1 = registrar.stage1_features(prep)
    feats2, _ = registrar.stage2_features(prep, feats1, T)
    res = pipeline.match_and_solve(feats2, prep, spec, T0=T)
    assert res.num_correspondences > 0
    uv = pipeline.project_at(T, res.points, prep.K)
    assert np.all(np.linalg.norm(uv - res.pixels, axis=1) <= window.radius_f + 1e-9)
    ci, cp = res.matches.coarse_img, res.matches.coarse_pcd
    assert np.all(np.linalg.norm(window.patch_uv[ci] - window.node_uv[cp], axis=1) <= window.radius_c + 1e-9)
    free = pipeline.match_and_solve(feats2, prep, registrar.spec, T0=T)
    far = np.linalg.norm(pipeline.project_at(T, free.points, prep.K) - free.pixels, axis=1) > window.radius_f
    assert far.any()  # the unwindowed matches do stray: the window made the difference
