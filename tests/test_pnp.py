"""grip.pnp.solve_pnp: every method on exact, noisy and outlier data; bad input; determinism;
cheirality; the batched P3P, the SE(3) LM and the benchmark command."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from grip.geometry import K_7SCENES, invert_pose, make_pose
from grip.pnp import PnPResult, solve_pnp
from grip.pnp.backends import poselib_available, poselib_options
from grip.pnp.bench import (
    pose_errors,
    random_rotation,
    roc_auc,
    run_benchmark,
    score_shift_for_auc,
    synthetic_correspondences,
)
from grip.pnp.p3p import _orthonormality_error, p3p
from grip.pnp.ransac import draw_samples, msac_costs, prosac_schedule
from grip.pnp.refine import _Problem, lm_refine, se3_exp

K = K_7SCENES
FAST_METHODS = ["score_ransac", "weighted", "opencv"]
ALL_METHODS = FAST_METHODS + [
    pytest.param("poselib", marks=pytest.mark.skipif(not poselib_available(), reason="poselib not installed"))
]


def problem(seed: int, n: int = 300, outliers: float = 0.0, noise: tuple[float, float] = (0.0, 0.0), auc=0.8):
    return synthetic_correspondences(np.random.default_rng(seed), n, outliers, noise_px=noise, auc=auc)


def solve(p: dict, method: str, scores: bool = True, **kw) -> PnPResult:
    return solve_pnp(p["points3d"], p["pixels"], K, p["scores"] if scores else None, method=method, **kw)


# ----------------------------------------------------------------------------- the methods
@pytest.mark.parametrize("method", ALL_METHODS)
def test_exact_data_recovers_pose(method):
    for seed in range(3):
        p = problem(seed)
        res = solve(p, method)
        assert res.success and res.reason is None
        assert np.abs(res.T_camera_from_cloud - p["T_camera_from_cloud"]).max() < 1e-6
        assert res.inliers.all() and res.num_inliers == len(p["pixels"])
        assert res.T_camera_from_cloud.dtype == np.float64 and res.T_camera_from_cloud.shape == (4, 4)
        assert res.inliers.dtype == bool and res.inliers.shape == (300,)
        assert isinstance(res.iterations, int) and res.method == method
        assert res.reprojection_rmse_px < 1e-4


@pytest.mark.parametrize("method", ALL_METHODS)
def test_four_exact_correspondences_are_enough(method):
    # OpenCV's final EPnP on four points is only good to a few 1e-6 (its own numerics), so the
    # baseline is held to 1e-5 here; on 300 points (above) it meets 1e-6 like the others
    tol = 1e-5 if method == "opencv" else 1e-6
    for seed in range(3):
        p = problem(30 + seed, n=4)
        res = solve(p, method)
        assert res.success and res.num_inliers == 4
        assert np.abs(res.T_camera_from_cloud - p["T_camera_from_cloud"]).max() < tol


@pytest.mark.parametrize("method", ALL_METHODS)
def test_noisy_data(method):
    # 1 px noise on 300 points 0.5-5 m away: errors are a few hundredths of a degree / a few mm
    rot, trans = [], []
    for seed in range(5):
        p = problem(seed, noise=(1.0, 1.0))
        res = solve(p, method)
        assert res.success
        r, t = pose_errors(p["T_camera_from_cloud"], res.T_camera_from_cloud)
        rot.append(r)
        trans.append(t)
        assert 0.7 < res.reprojection_rmse_px < 1.7
    assert max(rot) < 0.2 and max(trans) < 0.01


@pytest.mark.parametrize("method", ALL_METHODS)
def test_outliers(method):
    p = problem(7, n=1000, outliers=0.6, noise=(1.0, 2.0))
    res = solve(p, method)
    assert res.success
    r, t = pose_errors(p["T_camera_from_cloud"], res.T_camera_from_cloud)
    assert r < 0.3 and t < 0.02
    truth = p["inlier"]
    # inliers under the estimate: nearly all true inliers and almost no outliers (an outlier pixel can
    # land within 8 px of its true projection by chance)
    assert (res.inliers & truth).sum() >= 0.97 * truth.sum()
    assert (res.inliers & ~truth).sum() <= 0.01 * (~truth).sum()


def test_opencv_is_the_protocol_baseline_call():
    import cv2

    p = problem(19, n=500, outliers=0.5, noise=(1.0, 2.0))
    res = solve(p, "opencv")
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        p["points3d"],
        p["pixels"],
        K,
        None,
        iterationsCount=50000,
        reprojectionError=8.0,
        confidence=0.99,
        flags=cv2.SOLVEPNP_P3P,
    )
    assert ok and res.success and res.iterations == -1
    assert np.allclose(res.T_camera_from_cloud[:3, :3], cv2.Rodrigues(rvec)[0], atol=1e-12)
    assert np.allclose(res.T_camera_from_cloud[:3, 3], tvec.ravel(), atol=1e-12)
    # OpenCV's own final step: EPnP on its inliers gives the same pose
    inl = inl.ravel()
    _, r2, t2 = cv2.solvePnP(p["points3d"][inl], p["pixels"][inl], K, None, flags=cv2.SOLVEPNP_EPNP)
    assert np.abs(r2 - rvec).max() < 1e-6 and np.abs(t2 - tvec).max() < 1e-6


@pytest.mark.skipif(not poselib_available(), reason="poselib not installed")
def test_poselib_and_score_ransac_reach_the_same_optimum():
    # both end with least squares on the 8 px inliers (PoseLib: TRUNCATED loss at 8 px)
    p = problem(20, n=500, outliers=0.3, noise=(1.0, 1.0))
    a = solve(p, "score_ransac")
    b = solve(p, "poselib")
    assert np.array_equal(a.inliers, b.inliers)
    assert np.abs(a.T_camera_from_cloud - b.T_camera_from_cloud).max() < 1e-6


def test_score_ransac_high_outlier_ratio_uses_scores():
    p = problem(3, n=2048, outliers=0.9, noise=(1.0, 2.0))
    res = solve(p, "score_ransac")
    assert res.success
    r, t = pose_errors(p["T_camera_from_cloud"], res.T_camera_from_cloud)
    assert r < 0.5 and t < 0.02
    # PROSAC over ranked scores needs far fewer samples than the 500 cap at 90 % outliers
    assert res.iterations < 500


def test_score_ransac_uniform_sampling_without_scores():
    p = problem(4, n=500, outliers=0.5, noise=(1.0, 1.0))
    res = solve(p, "score_ransac", scores=False)
    assert res.success
    r, t = pose_errors(p["T_camera_from_cloud"], res.T_camera_from_cloud)
    assert r < 0.3 and t < 0.02


def test_score_ransac_prior_survives_where_sampling_cannot():
    # 2 % inliers, scores carrying no information: 500 samples almost never draw three inliers
    p = problem(11, n=2048, outliers=0.98, noise=(1.0, 1.0), auc=0.5)
    T_gt = p["T_camera_from_cloud"]
    T0 = se3_exp(np.array([0.004, -0.003, 0.002, 0.005, -0.004, 0.006])) @ T_gt  # ~0.3 deg, 1 cm off
    r0, t0 = pose_errors(T_gt, T0)
    plain = solve(p, "score_ransac")
    r_plain, _ = pose_errors(T_gt, plain.T_camera_from_cloud)
    assert r_plain > 5.0  # sampling alone lands elsewhere
    res = solve(p, "score_ransac", initial_pose=T0)
    r1, t1 = pose_errors(T_gt, res.T_camera_from_cloud)
    assert res.success and r1 < r0 and t1 < t0  # the prior was kept and refined on its inliers


def test_score_ransac_wrong_prior_is_replaced():
    p = problem(12, n=1000, outliers=0.5, noise=(1.0, 1.0))
    T_gt = p["T_camera_from_cloud"]
    T_wrong = se3_exp(np.array([0.3, -0.2, 0.25, 0.5, -0.4, 0.3])) @ T_gt  # ~25 deg off
    res = solve(p, "score_ransac", initial_pose=T_wrong)
    r, t = pose_errors(T_gt, res.T_camera_from_cloud)
    assert res.success and r < 0.3 and t < 0.02
    bad = solve(p, "score_ransac", initial_pose=np.full((4, 4), np.nan))
    assert not bad.success and "initial_pose" in bad.reason


def test_weighted_from_initial_pose_converges():
    p = problem(5, n=500, noise=(1.0, 1.0))
    T_gt = p["T_camera_from_cloud"]
    T0 = se3_exp(np.array([0.02, -0.01, 0.015, 0.03, -0.02, 0.04])) @ T_gt  # ~1.5 deg, 5 cm off
    r0, t0 = pose_errors(T_gt, T0)
    res = solve(p, "weighted", initial_pose=T0)
    r1, t1 = pose_errors(T_gt, res.T_camera_from_cloud)
    assert res.success and res.iterations == 0  # no RANSAC ran
    assert r1 < 0.05 * r0 and t1 < 0.05 * t0
    # zero LM iterations return the start pose untouched
    res0 = solve(p, "weighted", initial_pose=T0, lm_iterations=0)
    assert np.array_equal(res0.T_camera_from_cloud, T0)


def test_weighted_reports_refinement_time_and_matches_ransac():
    p = problem(6, n=2048, outliers=0.8, noise=(1.0, 2.0))
    ransac = solve(p, "score_ransac")
    weighted = solve(p, "weighted")
    assert weighted.success and "refine" in weighted.timings_ms and "ransac" in weighted.timings_ms
    r_r, t_r = pose_errors(p["T_camera_from_cloud"], ransac.T_camera_from_cloud)
    r_w, t_w = pose_errors(p["T_camera_from_cloud"], weighted.T_camera_from_cloud)
    assert r_w < 0.1 and t_w < 0.005  # same accuracy class as the RANSAC pose (~0.02 deg, ~1 mm)
    assert r_r < 0.1 and t_r < 0.005


def test_weighted_without_gate_is_pulled_by_outliers():
    # why the RANSAC-started weighted solver gates by default: generic scores are not ~0 on outliers
    p = problem(21, n=2048, outliers=0.8, noise=(1.0, 2.0))
    gated = solve(p, "weighted")
    ungated = solve(p, "weighted", gate_px=None)
    r_g, _ = pose_errors(p["T_camera_from_cloud"], gated.T_camera_from_cloud)
    r_u, _ = pose_errors(p["T_camera_from_cloud"], ungated.T_camera_from_cloud)
    assert r_u > 3.0 * r_g


def test_weighted_gate_none_uses_all_points():
    p = problem(8, n=400, outliers=0.0, noise=(1.0, 1.0))
    res = solve(p, "weighted", gate_px=None)
    assert res.success
    r, t = pose_errors(p["T_camera_from_cloud"], res.T_camera_from_cloud)
    assert r < 0.2 and t < 0.01


def test_determinism_for_a_seed():
    p = problem(9, n=1000, outliers=0.7, noise=(1.0, 2.0))
    for method in ("score_ransac", "weighted"):
        a = solve(p, method, seed=3)
        b = solve(p, method, seed=3)
        assert np.array_equal(a.T_camera_from_cloud, b.T_camera_from_cloud)
        assert np.array_equal(a.inliers, b.inliers) and a.iterations == b.iterations
    a = solve(p, "score_ransac", scores=False, seed=1)
    b = solve(p, "score_ransac", scores=False, seed=1)
    assert np.array_equal(a.T_camera_from_cloud, b.T_camera_from_cloud) and a.iterations == b.iterations


def _behind_and_front(seed: int, n_front: int, n_behind: int):
    """Points in front of the camera plus points behind it whose pixels are their (negative-depth)
    projections: projectively consistent with the true pose but not physically visible."""
    rng = np.random.default_rng(seed)
    T = make_pose(random_rotation(rng), rng.normal(size=3))
    z = np.r_[rng.uniform(0.5, 5.0, n_front), -rng.uniform(0.5, 5.0, n_behind)]
    p_cam = np.c_[rng.uniform(-0.5, 0.5, (len(z), 2)) * np.abs(z)[:, None], z]
    uv = (p_cam @ K.T)[:, :2] / p_cam[:, 2:]
    T_cloud_from_cam = invert_pose(T)
    pts = p_cam @ T_cloud_from_cam[:3, :3].T + T_cloud_from_cam[:3, 3]
    return pts, uv, T


@pytest.mark.parametrize("method", ALL_METHODS)
def test_cheirality_points_behind_never_inliers(method):
    pts, uv, T = _behind_and_front(11, 150, 150)
    res = solve_pnp(pts, uv, K, method=method)
    assert res.success
    assert np.abs(res.T_camera_from_cloud - T).max() < 1e-6
    assert res.inliers[:150].all() and not res.inliers[150:].any()
    depth = pts @ res.T_camera_from_cloud[:3, :3].T + res.T_camera_from_cloud[:3, 3]
    assert (depth[res.inliers, 2] > 0).all()


# ----------------------------------------------------------------------------- bad input
def _base(n: int = 30):
    p = problem(12, n=n, noise=(0.5, 0.5))
    return p["points3d"].copy(), p["pixels"].copy(), p["scores"].copy()


def _bad_cases():
    X, uv, s = _base()
    nan_pts = X.copy()
    nan_pts[3, 1] = np.nan
    inf_px = uv.copy()
    inf_px[0, 0] = np.inf
    nan_sc = s.copy()
    nan_sc[5] = np.nan
    t = np.linspace(0.0, 1.0, 30)
    line = np.c_[t, 2 * t + 1, 3 * t + 4]
    line_px = (line @ K.T)[:, :2] / line[:, 2:]
    same = np.tile([0.1, 0.2, 3.0], (30, 1))
    same_px = np.tile([300.0, 200.0], (30, 1))
    plane_through_camera_px = np.c_[np.linspace(10, 600, 30), np.full(30, 240.0)]
    # a sparse set: a dense one can let a spurious pose in front explain a few % of the points (see
    # docs/pose.md), which min_inliers does not reject
    behind, behind_px, _ = _behind_and_front(13, 0, 12)
    K_bad = K.copy()
    K_bad[0, 0] = 0.0
    K_nan = K.copy()
    K_nan[1, 2] = np.nan
    return {
        "three points": (X[:3], uv[:3], s[:3], K, "fewer than 4"),
        "zero points": (np.zeros((0, 3)), np.zeros((0, 2)), None, K, "fewer than 4"),
        "nan in points": (nan_pts, uv, s, K, "non-finite"),
        "inf in pixels": (X, inf_px, s, K, "non-finite"),
        "nan in scores": (X, uv, nan_sc, K, "non-finite"),
        "nan in K": (X, uv, s, K_nan, "non-finite"),
        "zero focal": (X, uv, s, K_bad, "intrinsics"),
        "collinear points": (line, line_px, None, K, "collinear"),
        "identical points": (same, same_px, None, K, "coincide"),
        "collinear pixels": (X, plane_through_camera_px, None, K, "collinear"),
        "all behind camera": (behind, behind_px, None, K, "inliers"),
    }


@pytest.mark.parametrize("method", ALL_METHODS)
@pytest.mark.parametrize("case", sorted(_bad_cases()))
def test_bad_values_fail_with_reason(method, case):
    X, uv, s, Km, needle = _bad_cases()[case]
    res = solve_pnp(X, uv, Km, s, method=method)
    assert not res.success
    assert res.reason and needle in res.reason, res.reason
    assert res.inliers.shape == (len(X),) and not res.inliers.any()
    assert res.T_camera_from_cloud.shape == (4, 4) and np.all(np.isfinite(res.T_camera_from_cloud))


def test_weighted_initial_pose_with_all_points_behind_fails():
    p = problem(18, n=100, noise=(1.0, 1.0))
    T = p["T_camera_from_cloud"].copy()
    T_flip = make_pose(np.diag([1.0, -1.0, -1.0]) @ T[:3, :3], np.diag([1.0, -1.0, -1.0]) @ T[:3, 3])
    res = solve(p, "weighted", initial_pose=T_flip)
    assert not res.success and "behind the camera" in res.reason


def test_wrong_shapes_and_dtypes_raise_value_error():
    X, uv, s = _base()
    cases = [
        (X[:, :2], uv, s, K),
        (X, uv[:, :1], s, K),
        (X, uv[:-1], s, K),
        (X, uv, s, K[:2]),
        (X, uv, s[:-1], K),
        (X, uv, s[:, None], K),
        (X.reshape(-1), uv, s, K),
        (X.astype(complex), uv, s, K),
        (X.astype(object), uv, s, K),
        (X > 0, uv, s, K),
        (X, uv.astype(str), s, K),
        (X, uv, s.astype(bool), K),
    ]
    for args in cases:
        with pytest.raises(ValueError):
            solve_pnp(*args)


def test_bad_options_raise_value_error():
    X, uv, s = _base()
    with pytest.raises(ValueError, match="unknown method"):
        solve_pnp(X, uv, K, s, method="nope")
    with pytest.raises(ValueError, match="unknown option"):
        solve_pnp(X, uv, K, s, method="opencv", initial_pose=np.eye(4))
    with pytest.raises(ValueError, match="max_iterations"):
        solve_pnp(X, uv, K, s, max_iterations=0)
    with pytest.raises(ValueError, match="reprojection_error"):
        solve_pnp(X, uv, K, s, reprojection_error=-1.0)
    with pytest.raises(ValueError, match="confidence"):
        solve_pnp(X, uv, K, s, confidence=1.0)
    for method in ("weighted", "score_ransac"):
        with pytest.raises(ValueError, match="initial_pose"):
            solve_pnp(X, uv, K, s, method=method, initial_pose=np.eye(3))


def test_ransac_alias_and_default_iterations():
    p = problem(14, n=200, outliers=0.3, noise=(1.0, 1.0))
    a = solve(p, "ransac")
    b = solve(p, "score_ransac")
    assert a.method == "score_ransac" and np.array_equal(a.T_camera_from_cloud, b.T_camera_from_cloud)


def test_poselib_missing_gives_clear_error(monkeypatch):
    import grip.pnp.solve as pnp

    monkeypatch.setattr(pnp, "poselib_available", lambda: False)
    X, uv, s = _base()
    with pytest.raises(ImportError, match="poselib"):
        solve_pnp(X, uv, K, s, method="poselib")


def test_poselib_options_are_explicit_and_typed():
    ransac, bundle = poselib_options(
        progressive=True,
        max_iterations=500,
        reprojection_error=8.0,
        confidence=0.99,
        seed=3,
        min_iterations=0,
        prosac_growth=1e5,
        ransac_options={"dyn_num_trials_mult": 2},
        bundle_options={"max_iterations": 5},
    )
    assert ransac["progressive_sampling"] is True and ransac["max_reproj_error"] == 8.0
    assert ransac["max_iterations"] == 500 and ransac["dyn_num_trials_mult"] == 2.0
    assert bundle["max_iterations"] == 5
    with pytest.raises(ValueError, match="unknown PoseLib"):
        poselib_options(**{**_popts(), "ransac_options": {"max_reproj_err": 4.0}})
    with pytest.raises(ValueError, match="bool"):
        poselib_options(**{**_popts(), "ransac_options": {"progressive_sampling": 1}})


def _popts():
    return dict(
        progressive=False,
        max_iterations=10,
        reprojection_error=8.0,
        confidence=0.99,
        seed=0,
        min_iterations=0,
        prosac_growth=1e5,
        ransac_options=None,
        bundle_options=None,
    )


# ----------------------------------------------------------------------------- internals
def _p3p_problems(B: int, seed: int):
    rng = np.random.default_rng(seed)
    R = np.stack([random_rotation(rng) for _ in range(B)])
    t = rng.normal(size=(B, 3))
    p_cam = np.c_[rng.uniform(-1, 1, (3 * B, 2)), rng.uniform(0.5, 5, 3 * B)].reshape(B, 3, 3)
    X = np.einsum("bji,bkj->bki", R, p_cam - t[:, None, :])  # R^T (p - t)
    y = p_cam / np.linalg.norm(p_cam, axis=2, keepdims=True)
    return y, X, R, t


def test_batched_p3p_contains_the_true_pose():
    y, X, R_gt, t_gt = _p3p_problems(2000, 0)
    for steps, need in ((0, 0.999), (1, 1.0)):
        R, t, ok = p3p(y, X, refine_steps=steps)
        assert R.shape == (2000, 4, 3, 3) and t.shape == (2000, 4, 3) and ok.shape == (2000, 4)
        err = np.abs(R - R_gt[:, None]).max(axis=(2, 3)) + np.abs(t - t_gt[:, None]).max(axis=2)
        err[~ok] = np.inf
        assert (err.min(axis=1) < 1e-6).mean() >= need
        # every valid solution puts the three points in front of the camera and reprojects them
        pc = np.einsum("bkij,bnj->bkni", R, X) + t[:, :, None, :]
        assert (pc[..., 2][ok] > 0).all()
        ray = pc / np.linalg.norm(pc, axis=3, keepdims=True)
        assert np.abs(ray - y[:, None])[ok].max() < 1e-6


def test_batched_p3p_degenerate_samples_have_no_solution():
    y, X, _, _ = _p3p_problems(10, 1)
    X[:, 2] = 0.5 * (X[:, 0] + X[:, 1])  # collinear cloud points
    _, _, ok = p3p(y, X)
    assert not ok.any()


def test_batched_p3p_valid_solutions_are_rotations():
    """Cloud points metres apart seen at a few coincident pixels (matches piled on one image patch, as an
    under-trained matcher gives): the algebra passes its depth tests with an R far from a rotation; such
    solutions are invalid."""
    rng = np.random.default_rng(1)
    X = rng.uniform([-3.5, 0, 1.5], [0.5, 1.6, 2.8], (200, 3))
    uv = np.round(np.c_[rng.uniform(60, 90, 200), rng.uniform(460, 478, 200)] / 4) * 4 + 0.5
    y = np.c_[uv, np.ones(200)] @ np.linalg.inv(K).T
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    idx = np.stack([rng.choice(200, 3, replace=False) for _ in range(5000)])
    R, _, ok = p3p(y[idx], X[idx])
    assert ok.sum() > 1000
    E = np.abs(np.einsum("...ki,...kj->...ij", R, R) - np.eye(3)).max(axis=(-2, -1))
    assert (E[ok] < 1e-6).all()
    finite = np.isfinite(R).all(axis=(-2, -1))
    assert np.allclose(_orthonormality_error(R)[finite], E[finite], rtol=1e-12, atol=1e-15)


def test_a_non_rigid_solver_pose_fails_with_reason(monkeypatch):
    """Whatever a method returns, solve_pnp never reports success for (or hands out) a non-rigid pose."""
    from grip.pnp import solve as solve_module
    from grip.pnp.ransac import RansacOutput

    p = problem(0)
    n = len(p["points3d"])
    sheared = np.eye(4)
    sheared[0, 1] = 0.3

    def fake(*args, **kwargs):
        return RansacOutput(True, sheared, np.ones(n, bool), 1, 0.0, np.zeros(n), {"total": 0.0})

    monkeypatch.setattr(solve_module, "score_ransac", fake)
    res = solve(p, "score_ransac")
    assert not res.success and "not a rigid transform" in res.reason
    assert np.array_equal(res.T_camera_from_cloud, np.eye(4)) and res.num_inliers == 0


def test_prosac_schedule_and_samples():
    pools = prosac_schedule(2048, 500, 1e5)
    assert pools[0] == 3 and (np.diff(pools) >= 0).all() and pools[-1] <= 2048
    assert pools[100] == 103  # one new point per iteration while T_n grows slower than 1
    rng = np.random.default_rng(0)
    forced = np.r_[True, pools[1:] != pools[:-1]]
    idx = draw_samples(rng, pools, forced)
    assert (idx < pools[:, None]).all() and (idx >= 0).all()
    assert (np.sort(idx, axis=1)[:, 1:] != np.sort(idx, axis=1)[:, :-1]).all()  # distinct
    assert (idx[forced, 2] == pools[forced] - 1).all()  # a point entering the pool is tried


def test_msac_costs_match_direct_reprojection():
    p = problem(15, n=500, outliers=0.5, noise=(1.0, 1.0))
    T = p["T_camera_from_cloud"]
    Ts = [se3_exp(np.r_[0.01 * k, 0, 0, 0, 0.01 * k, 0]) @ T for k in range(5)]
    Ts.append(make_pose(np.diag([1.0, -1.0, -1.0]) @ T[:3, :3], -T[:3, 3]))  # points behind
    P = np.stack([K @ Tk[:3] for Tk in Ts]).astype(np.float32)
    XT = np.r_[p["points3d"].T, np.ones((1, 500))].astype(np.float32)
    got = msac_costs(XT, P, p["pixels"][:, 0].astype(np.float32), p["pixels"][:, 1].astype(np.float32), 64.0)
    for k, Tk in enumerate(Ts):
        pc = p["points3d"] @ Tk[:3, :3].T + Tk[:3, 3]
        uv = (pc @ K.T)[:, :2] / pc[:, 2:]
        e2 = ((uv - p["pixels"]) ** 2).sum(1)
        e2[pc[:, 2] <= 0] = np.inf
        assert math.isclose(got[k], np.minimum(e2, 64.0).sum(), rel_tol=1e-4)
    assert math.isclose(got[-1], 64.0 * 500)


def test_se3_exp_matches_matrix_exponential():
    from scipy.linalg import expm

    for xi in (np.r_[0.3, -0.2, 0.5, 1.0, 2.0, -0.5], np.r_[1e-9, 0.0, 0.0, 1.0, 2.0, 3.0], np.zeros(6)):
        A = np.zeros((4, 4))
        A[:3, :3] = [[0.0, -xi[2], xi[1]], [xi[2], 0.0, -xi[0]], [-xi[1], xi[0], 0.0]]
        A[:3, 3] = xi[3:]
        assert np.abs(se3_exp(xi) - expm(A)).max() < 1e-12


def test_lm_gradient_matches_finite_differences():
    p = problem(16, n=40, noise=(1.0, 1.0))
    Ks = K.copy()
    Ks[0, 1] = 2.0  # with skew
    T0 = se3_exp(np.r_[0.01, -0.02, 0.01, 0.02, 0.01, -0.03]) @ p["T_camera_from_cloud"]
    for kw in ({}, {"huber_delta": 3.0}):
        prob = _Problem(p["points3d"], p["pixels"], Ks, p["scores"])
        _, _, g = prob.linearise(T0, kw.get("huber_delta"), None)
        num = np.zeros(6)
        for i in range(6):
            d = np.zeros(6)
            d[i] = 1e-7
            cp = prob.linearise(se3_exp(d) @ T0, kw.get("huber_delta"), None, jacobian=False)[0]
            cm = prob.linearise(se3_exp(-d) @ T0, kw.get("huber_delta"), None, jacobian=False)[0]
            num[i] = (cp - cm) / 2e-7
        assert np.abs(g - num).max() < 1e-5 * np.abs(g).max()
    T, info = lm_refine(T0, p["points3d"], p["pixels"], Ks, iterations=20)
    assert info.cost < info.initial_cost and info.converged


# ----------------------------------------------------------------------------- benchmark
def test_synthetic_scores_have_the_requested_auc():
    assert math.isclose(score_shift_for_auc(0.5), 0.0, abs_tol=1e-12)
    p = problem(17, n=20000, outliers=0.5, auc=0.8)
    assert abs(roc_auc(p["scores"], p["inlier"]) - 0.8) < 0.01
    assert math.isclose(roc_auc(np.array([1.0, 2.0, 3.0]), np.array([False, True, True])), 1.0)


def test_run_benchmark_small():
    out = run_benchmark(
        trials=2, n=300, outliers=(0.5,), methods=("score_ransac", "opencv"), seed=0, auc=0.8, progress=False
    )
    rows = {r["method"]: r for r in out["rows"]}
    assert set(rows) == {"score_ransac", "opencv"} and rows["opencv"]["time_vs_opencv"] == 1.0
    assert rows["score_ransac"]["success_rate"] == 1.0 and rows["score_ransac"]["trials"] == 2
    assert 0.6 < out["auc"]["0.5"] < 1.0


def test_bench_pose_cli(tmp_path, capsys):
    from grip.cli import main

    out = tmp_path / "pose.json"
    rc = main(
        [
            "bench",
            "pose",
            "--trials",
            "1",
            "--n",
            "200",
            "--outliers",
            "0.5",
            "--methods",
            "score_ransac,score_ransac:noscores,opencv",
            "--json",
            str(out),
            "--markdown",
            "--no-progress",
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "| method |" in text and "score_ransac:noscores" in text and "AUC" in text
    data = json.loads(out.read_text())
    assert {r["method"] for r in data["rows"]} == {"score_ransac", "score_ransac:noscores", "opencv"}
