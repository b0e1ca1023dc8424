"""The NumPy Gaussian splatter (grip.splat) against the float64 per-pixel loop, edge cases, validation,
hard projection and the covariance parameterisation. Torch-free."""

from __future__ import annotations

import math

import numpy as np
import pytest

from grip import splat
from grip.errors import GripInputError
from grip.splat import gaussian_splat, gaussian_splat_reference_loop, hard_projection, random_splat_inputs

K_SMALL = np.array([[14.0, 0.0, 7.5], [0.0, 14.0, 5.5], [0.0, 0.0, 1.0]])


def rel_err(got: np.ndarray, ref: np.ndarray) -> float:
    """max |got − ref| / max |ref| (the relative error of the whole array)."""
    scale = float(np.abs(ref).max())
    return float(np.abs(got - ref).max()) / max(scale, 1e-30)


def check_against_loop(inp: dict, h: int, w: int, **kw) -> tuple[np.ndarray, np.ndarray]:
    feat, alpha = gaussian_splat(**inp, height=h, width=w, **kw)
    ref_f, ref_a = gaussian_splat_reference_loop(**inp, height=h, width=w, **kw)
    assert feat.dtype == np.float32 and alpha.dtype == np.float32
    assert feat.shape == ref_f.shape and alpha.shape == ref_a.shape
    if np.abs(ref_f).max() > 0:
        assert rel_err(feat, ref_f) <= 1e-5
    else:
        assert np.abs(feat).max() <= 1e-30
    assert np.abs(alpha - ref_a).max() <= 1e-5
    return feat, alpha


@pytest.mark.parametrize(
    "n, c, h, w, seed",
    [(1, 1, 6, 7, 0), (7, 3, 9, 11, 1), (40, 4, 12, 16, 2), (90, 2, 10, 9, 3), (33, 5, 5, 20, 4)],
)
def test_numpy_matches_float64_loop(n, c, h, w, seed):
    inp = random_splat_inputs(n, c, h, w, seed=seed, scale=(0.02, 0.4), spread=0.3)
    feat, alpha = check_against_loop(inp, h, w)
    assert alpha.max() > 0.05  # something is visible


def test_skewed_intrinsics_and_attributes_match_loop():
    K = K_SMALL.copy()
    K[0, 1] = 2.0
    inp = random_splat_inputs(30, 3, 11, 15, seed=5, K=K, scale=(0.05, 0.3))
    check_against_loop(inp, 11, 15, near=1.5, eps2d=0.1, alpha_max=0.9)


@pytest.mark.parametrize("tile", [1, 37, 500])
def test_tiling_does_not_change_the_result(monkeypatch, tile):
    inp = random_splat_inputs(50, 3, 8, 13, seed=6, scale=(0.05, 0.3))
    whole_f, whole_a = gaussian_splat(**inp, height=8, width=13)
    monkeypatch.setattr(splat, "_TILE_ELEMENTS", tile)
    f, a = gaussian_splat(**inp, height=8, width=13)
    assert rel_err(f, whole_f) <= 1e-6
    assert np.abs(a - whole_a).max() <= 1e-6


def test_blocked_scan_lengths_around_the_block_size():
    for n in (15, 16, 17, 31, 32, 33):
        inp = random_splat_inputs(n, 2, 5, 6, seed=n, scale=(0.1, 0.4))
        check_against_loop(inp, 5, 6)


def test_n_zero_gives_zeros_of_the_right_shape():
    inp = random_splat_inputs(0, 5, 4, 6, seed=0)
    feat, alpha = gaussian_splat(**inp, height=4, width=6)
    assert feat.shape == (5, 4, 6) and alpha.shape == (4, 6)
    assert not feat.any() and not alpha.any()


def test_all_behind_camera_gives_zeros():
    inp = random_splat_inputs(12, 3, 5, 6, seed=1)
    inp["T_camera_from_world"] = inp["T_camera_from_world"].copy()
    inp["T_camera_from_world"][2, 3] -= 100.0  # every centre far behind the camera
    feat, alpha = gaussian_splat(**inp, height=5, width=6)
    assert not feat.any() and not alpha.any()


def test_masked_primitive_is_the_same_as_a_missing_one():
    inp = random_splat_inputs(10, 3, 6, 8, seed=2, scale=(0.1, 0.3))
    T = inp["T_camera_from_world"]
    # move primitive 4 exactly onto the near plane (z == near is masked too)
    p_cam = T[:3, :3] @ inp["means"][4].astype(np.float64) + T[:3, 3]
    p_cam[2] = 0.5
    inp["means"][4] = (T[:3, :3].T @ (p_cam - T[:3, 3])).astype(np.float32)
    z = (T[:3, :3] @ inp["means"][4].astype(np.float64) + T[:3, 3])[2]
    f_masked, a_masked = gaussian_splat(**inp, height=6, width=8, near=float(z))
    rest = {
        k: (np.delete(v, 4, axis=0) if k not in ("K", "T_camera_from_world") else v) for k, v in inp.items()
    }
    f_rest, a_rest = gaussian_splat(**rest, height=6, width=8, near=float(z))
    assert rel_err(f_masked, f_rest) <= 1e-6
    assert np.abs(a_masked - a_rest).max() <= 1e-6
    f_all, _ = gaussian_splat(**inp, height=6, width=8)  # with the default near it counts
    assert rel_err(f_all, f_rest) > 1e-3


def test_far_outside_the_image_contributes_nothing():
    inp = random_splat_inputs(6, 2, 5, 6, seed=3, scale=(0.01, 0.02))
    z = np.linspace(1.0, 3.0, 6)
    side = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
    inp["means"] = np.stack([side * 40 * z, -side * 30 * z, z], axis=1).astype(np.float32)  # ~20k px off
    inp["T_camera_from_world"] = np.eye(4)
    feat, alpha = check_against_loop(inp, 5, 6)
    assert not alpha.any() and not feat.any()


@pytest.mark.filterwarnings("error")
def test_extreme_but_finite_values_are_masked_without_nan_or_warnings():
    inp = random_splat_inputs(8, 2, 5, 6, seed=9, scale=(0.1, 0.3))
    base_f, base_a = gaussian_splat(**inp, height=5, width=6)
    inp["T_camera_from_world"] = np.eye(4)
    inp = {k: np.array(v, copy=True) for k, v in inp.items()}
    inp["means"][:] = [[0.0, 0.0, 2.0]] * 8
    inp["means"][3] = [3e38, 1.0, 1.0]  # projects to ~1e40 px: masked
    inp["means"][5] = [0.0, 0.0, 0.010001]  # just beyond near: enormous but finite footprint offsets
    inp["covariances"][6] = np.eye(3) * 3e38
    f, a = gaussian_splat(**inp, height=5, width=6)
    assert np.isfinite(f).all() and np.isfinite(a).all()
    assert base_a.max() > 0


def _single(mean_cam, cov, opacity, feature, K=K_SMALL):
    return {
        "means": np.asarray([mean_cam], np.float32),
        "covariances": np.asarray([cov], np.float32),
        "opacities": np.asarray([opacity], np.float32),
        "features": np.asarray([feature], np.float32),
        "K": K,
        "T_camera_from_world": np.eye(4),
    }


def test_tiny_scales_give_the_eps2d_footprint():
    # Σ ≈ 0: the footprint is exactly the eps2d blur, g(u) = α exp(−|d|² / (2 eps2d))
    inp = _single([0.0, 0.0, 2.0], np.eye(3) * 1e-12, 0.5, [1.0, -2.0])
    feat, alpha = check_against_loop(inp, 11, 15)
    d2 = (np.arange(15)[None, :] - 7.5) ** 2 + (np.arange(11)[:, None] - 5.5) ** 2
    expected = 0.5 * np.exp(-d2 / (2 * 0.3))
    assert np.abs(alpha - expected).max() <= 1e-6
    assert np.abs(feat[1] + 2 * expected).max() <= 2e-6


def test_huge_scales_cover_the_grid_evenly():
    inp = random_splat_inputs(5, 2, 6, 7, seed=4)
    inp["covariances"] = (np.eye(3, dtype=np.float32) * 1e4)[None].repeat(5, axis=0)
    feat, alpha = check_against_loop(inp, 6, 7)
    assert alpha.min() > 0.5 and alpha.max() - alpha.min() < 1e-3


def test_opacity_zero_and_one():
    inp = _single([0.0, 0.0, 2.0], np.eye(3) * 1e-12, 0.0, [3.0])
    feat, alpha = gaussian_splat(**inp, height=11, width=15)
    assert not feat.any() and not alpha.any()
    inp = _single(
        [0.0, 0.0, 2.0], np.eye(3) * 1e-12, 1.0, [3.0], K=np.array([[14.0, 0, 7], [0, 14.0, 5], [0, 0, 1]])
    )
    feat, alpha = check_against_loop(inp, 11, 15)
    assert alpha[5, 7] == np.float32(0.99)  # the peak is clamped at alpha_max
    assert feat[0, 5, 7] == pytest.approx(3 * 0.99, rel=1e-6)


def test_no_cutoff_far_in_the_tail():
    # 3DGS-style renderers drop g < 1/255 or beyond 3 sigma; the definition keeps everything.
    inp = _single(
        [0.0, 0.0, 2.0], np.eye(3) * 1e-12, 0.8, [1.0], K=np.array([[14.0, 0, 0], [0, 14.0, 0], [0, 0, 1]])
    )
    feat, alpha = gaussian_splat(**inp, height=1, width=9)
    expected = 0.8 * np.exp(-(np.arange(9.0) ** 2) / (2 * 0.3))  # g(8 px) ≈ 1e-46 -> 0 in float32
    assert alpha[0, 6] == pytest.approx(expected[6], rel=1e-4)  # ≈ 6e-27, far below any cutoff
    assert rel_err(feat[0, 0], expected) <= 1e-6


def test_front_to_back_order_is_by_depth_not_index():
    near_f, far_f = [1.0, 0.0], [0.0, 1.0]
    cov = np.eye(3) * 1e-12
    a = _single([0.0, 0.0, 1.0], cov, 0.9, near_f)
    b = _single([0.0, 0.0, 3.0], cov, 0.9, far_f)
    both = {k: np.concatenate([a[k], b[k]]) for k in ("means", "covariances", "opacities", "features")}
    both.update(K=K_SMALL, T_camera_from_world=np.eye(4))
    swapped = {k: (v[::-1].copy() if k in ("means", "covariances", "opacities", "features") else v)
               for k, v in both.items()}  # fmt: skip
    f1, a1 = gaussian_splat(**both, height=11, width=15)
    f2, a2 = gaussian_splat(**swapped, height=11, width=15)
    np.testing.assert_array_equal(f1, f2)
    np.testing.assert_array_equal(a1, a2)
    g = np.float32(0.9) * math.exp(-(0.5**2 + 0.5**2) / (2 * 0.3))  # both centre on (7.5, 5.5)
    assert f1[0, 5, 7] == pytest.approx(g, rel=1e-5)
    assert f1[1, 5, 7] == pytest.approx((1 - g) * g, rel=1e-5)
    assert a1[5, 7] == pytest.approx(1 - (1 - g) ** 2, rel=1e-5)


def test_float64_inputs_give_float32_outputs():
    inp = random_splat_inputs(8, 2, 4, 5, seed=7)
    inp64 = {k: np.asarray(v, np.float64) for k, v in inp.items()}
    f32, a32 = gaussian_splat(**inp, height=4, width=5)
    f64, a64 = gaussian_splat(**inp64, height=4, width=5)
    assert f64.dtype == np.float32 and a64.dtype == np.float32
    np.testing.assert_allclose(f64, f32, rtol=0, atol=1e-6 * np.abs(f32).max())


@pytest.mark.parametrize(
    "change, field",
    [
        (lambda d: d.update(means=d["means"][:, :2]), "means"),
        (lambda d: d.update(covariances=d["covariances"][:-1]), "covariances"),
        (lambda d: d.update(opacities=d["opacities"][:, None]), "opacities"),
        (lambda d: d.update(features=d["features"][:, :0]), "features"),
        (lambda d: d.update(features=d["features"].astype(complex)), "features"),
        (lambda d: d.update(means=d["means"].astype(object)), "means"),
        (lambda d: d["means"].__setitem__((0, 0), np.nan), "means"),
        (lambda d: d["features"].__setitem__((1, 0), np.inf), "features"),
        (lambda d: d["covariances"].__setitem__((0, 0, 1), 5.0), "covariances"),
        (lambda d: d["opacities"].__setitem__(0, 1.5), "opacities"),
        (lambda d: d["opacities"].__setitem__(0, -0.1), "opacities"),
        (lambda d: d.update(K=np.diag([-1.0, 1.0, 1.0])), "K"),
        (lambda d: d.update(K=np.eye(4)), "K"),
        (lambda d: d.update(T_camera_from_world=np.ones((4, 4))), "T_camera_from_world"),
        (lambda d: d.update(T_camera_from_world=np.eye(3)), "T_camera_from_world"),
    ],
)
def test_bad_inputs_raise_clear_errors(change, field):
    inp = random_splat_inputs(4, 2, 3, 3, seed=0)
    inp = {k: v.copy() for k, v in inp.items()}
    change(inp)
    with pytest.raises(GripInputError) as err:
        gaussian_splat(**inp, height=3, width=3)
    assert field in str(err.value)


@pytest.mark.parametrize(
    "kw", [{"height": 0}, {"width": 2.5}, {"alpha_max": 1.5}, {"eps2d": -1.0}, {"near": np.nan}]
)
def test_bad_attributes_raise(kw):
    inp = random_splat_inputs(4, 2, 3, 3, seed=0)
    args = {"height": 3, "width": 3} | kw
    with pytest.raises(GripInputError):
        gaussian_splat(**inp, **args)


# ----------------------------------------------------------------------------- hard projection
def _hard_loop(inp, h, w, near=0.01):
    """Obvious version: visit primitives far to near (ties: higher index first), overwrite."""
    T, K = inp["T_camera_from_world"], inp["K"]
    feat = np.zeros((inp["features"].shape[1], h, w), np.float32)
    alpha = np.zeros((h, w), np.float32)
    items = []
    for i, m in enumerate(inp["means"].astype(np.float64)):
        p = T[:3, :3] @ m + T[:3, 3]
        if p[2] > near:
            u, v = (K @ p)[:2] / p[2]
            items.append((p[2], i, int(np.rint(u)), int(np.rint(v))))
    for _z, i, u, v in sorted(items, reverse=True):
        if 0 <= u < w and 0 <= v < h:
            feat[:, v, u] = inp["features"][i]
            alpha[v, u] = 1.0
    return feat, alpha


def test_hard_projection_matches_loop_and_nearest_wins():
    inp = random_splat_inputs(200, 3, 6, 8, seed=8, spread=0.3)
    feat, alpha = hard_projection(**inp, height=6, width=8)
    ref_f, ref_a = _hard_loop(inp, 6, 8)
    np.testing.assert_array_equal(feat, ref_f)
    np.testing.assert_array_equal(alpha, ref_a)
    assert 0 < alpha.sum() < 48  # some pixels written, with collisions resolved


def test_hard_projection_nearest_and_tie_rules():
    cov = np.eye(3) * 0.01
    prims = [
        _single([0.0, 0.0, z], cov, 0.5, [f]) for z, f in ((3.0, 1.0), (1.0, 2.0), (1.0, 3.0), (-1.0, 4.0))
    ]
    inp = {
        k: np.concatenate([p[k] for p in prims]) for k in ("means", "covariances", "opacities", "features")
    }
    inp.update(K=np.array([[10.0, 0, 2], [0, 10.0, 2], [0, 0, 1]]), T_camera_from_world=np.eye(4))
    feat, alpha = hard_projection(**inp, height=5, width=5)
    assert feat[0, 2, 2] == 2.0 and alpha.sum() == 1.0  # nearest, lower index among equals; z<0 ignored


# ----------------------------------------------------------------------------- covariance parameterisation
def test_rotation_from_6d_is_a_rotation_and_keeps_the_first_column_direction():
    r6 = np.random.default_rng(0).normal(size=(50, 6))
    Q = splat.rotation_from_6d(r6)
    np.testing.assert_allclose(Q.transpose(0, 2, 1) @ Q, np.broadcast_to(np.eye(3), (50, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(Q), 1.0, atol=1e-12)
    np.testing.assert_allclose(Q[:, :, 0], r6[:, :3] / np.linalg.norm(r6[:, :3], axis=1, keepdims=True))
    ident = splat.rotation_from_6d(np.array([[1.0, 0, 0, 0, 1, 0]]))
    np.testing.assert_allclose(ident[0], np.eye(3))


def test_covariance_from_6d_has_softplus_scales():
    rng = np.random.default_rng(1)
    r6, s = rng.normal(size=(20, 6)), rng.normal(size=(20, 3)) * 3
    cov = splat.covariance_from_6d(r6, s)
    np.testing.assert_allclose(cov, cov.transpose(0, 2, 1), atol=1e-12)
    eig = np.sort(np.linalg.eigvalsh(cov), axis=1)
    np.testing.assert_allclose(eig, np.sort(np.log1p(np.exp(s)) ** 2, axis=1), rtol=1e-9, atol=1e-12)
