"""Stage 2's pose policy (torch-free): T0 is kept unless the refined pose has more inlier support
(grip.runtime.pipeline.keep_initial_pose, ``pose.keep_t0``), in the pipeline, the engine (the shipped bundle)
and the response JSON; old manifests without the key read it as True."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest

from grip.geometry import K_7SCENES, axis_angle_to_matrix, make_pose
from grip.pnp import pose_inliers, solve_pnp
from grip.pnp.bench import synthetic_correspondences
from grip.runtime import pipeline
from grip.runtime.pipeline import StageResult, keep_initial_pose
from grip.runtime.spec import PoseSettings, spec_from_json, spec_to_json

K = K_7SCENES
THRESHOLD = 8.0


def _project(T: np.ndarray, X: np.ndarray) -> np.ndarray:
    p = X @ T[:3, :3].T + T[:3, 3]
    uv = p @ K.T
    return uv[:, :2] / uv[:, 2:]


def _moved(T: np.ndarray, deg: float, metres: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    return make_pose(axis_angle_to_matrix(axis * np.radians(deg)), direction * metres) @ T


def _planted(seed: int = 0) -> dict[str, np.ndarray]:
    """200 correspondences that agree with T0 (0.5 px noise) and a planted cluster of 60 that agree with
    T_bad (T0 moved by 20 deg / 0.5 m), scored higher than the rest (what a bad fit would prefer)."""
    rng = np.random.default_rng(seed)
    p = synthetic_correspondences(rng, 260, 0.0, noise_px=(0.5, 0.5))
    T0 = p["T_camera_from_cloud"]
    T_bad = _moved(T0, 20.0, 0.5, seed)
    X = p["points3d"]
    z_bad = X @ T_bad[2, :3] + T_bad[2, 3]
    front = np.flatnonzero(z_bad > 0.1)[:60]
    pixels = p["pixels"].copy()
    pixels[front] = _project(T_bad, X[front])
    scores = np.full(len(X), 0.5)
    scores[front] = 0.9
    return {"points": X, "pixels": pixels, "scores": scores, "T0": T0, "T_bad": T_bad, "cluster": front}


def _result(points, pixels, scores, T, inliers) -> StageResult:
    n = int(inliers.sum()) if T is not None else 0
    return StageResult(pixels, points, scores, T, n, None, inliers, None if T is not None else "failed")


# ----------------------------------------------------------------------------- grip.pnp.pose_inliers
def test_pose_inliers_is_the_solvers_inlier_rule():
    p = synthetic_correspondences(np.random.default_rng(3), 300, 0.4, noise_px=(1.0, 2.0))
    res = solve_pnp(p["points3d"], p["pixels"], K, p["scores"], reprojection_error=THRESHOLD, seed=0)
    assert res.success
    mask = pose_inliers(res.T_camera_from_cloud, p["points3d"], p["pixels"], K, THRESHOLD)
    np.testing.assert_array_equal(mask, res.inliers)
    flip = make_pose(axis_angle_to_matrix(np.array([0.0, np.pi, 0.0])), np.zeros(3))
    behind = flip @ p["T_camera_from_cloud"]
    assert not pose_inliers(behind, p["points3d"], p["pixels"], K, 1e6).any()  # behind the camera
    assert pose_inliers(np.full((4, 4), np.nan), p["points3d"], p["pixels"], K, 8.0).sum() == 0


# ----------------------------------------------------------------------------- keep_initial_pose
def test_a_refined_pose_with_less_support_gives_way_to_t0():
    d = _planted()
    bad_inliers = pose_inliers(d["T_bad"], d["points"], d["pixels"], K, THRESHOLD)
    assert 50 <= bad_inliers.sum() < 100  # the planted cluster (and little else) supports T_bad
    refined = _result(d["points"], d["pixels"], d["scores"], d["T_bad"], bad_inliers)
    out = keep_initial_pose(refined, d["T0"], K, THRESHOLD)
    assert out.kept_initial_pose and out.reason is None
    np.testing.assert_array_equal(out.T_camera_from_cloud, d["T0"])
    expected = pose_inliers(d["T0"], d["points"], d["pixels"], K, THRESHOLD)
    np.testing.assert_array_equal(out.inliers, expected)
    assert out.num_inliers == out.initial_pose_inliers == int(expected.sum()) >= 190
    assert out.inliers[d["cluster"]].sum() <= 3  # the cluster does not support T0 (a few by chance)
    off = keep_initial_pose(refined, d["T0"], K, THRESHOLD, keep=False)  # pose.keep_t0 false: as before
    np.testing.assert_array_equal(off.T_camera_from_cloud, d["T_bad"])
    assert not off.kept_initial_pose and off.initial_pose_inliers == out.initial_pose_inliers
    assert off.num_inliers == int(bad_inliers.sum())


def test_a_refined_pose_with_more_support_is_kept():
    """T0 moved 3 deg / 10 cm from the pose the correspondences agree with; the real solver (T0 as its first
    hypothesis) finds the true pose, which has more inliers: it stays."""
    p = synthetic_correspondences(np.random.default_rng(5), 400, 0.3, noise_px=(0.5, 1.0))
    T_true = p["T_camera_from_cloud"]
    T0 = _moved(T_true, 3.0, 0.10, 1)
    T, inliers, reason = pipeline.solve_pose(p["points3d"], p["pixels"], K, p["scores"], PoseSettings(),
                                             None, T0, threshold=THRESHOLD)  # fmt: skip
    assert reason is None
    refined = _result(p["points3d"], p["pixels"], p["scores"], T, inliers)
    out = keep_initial_pose(refined, T0, K, THRESHOLD)
    assert not out.kept_initial_pose
    assert out.initial_pose_inliers < out.num_inliers == int(inliers.sum())
    np.testing.assert_array_equal(out.T_camera_from_cloud, T)
    assert np.abs(T[:3, 3] - T_true[:3, 3]).max() < 0.02


def test_ties_and_a_failed_pnp_keep_t0():
    d = _planted()
    inl0 = pose_inliers(d["T0"], d["points"], d["pixels"], K, THRESHOLD)
    same = _result(d["points"], d["pixels"], d["scores"], d["T0"] @ np.eye(4), inl0)  # equal support
    assert keep_initial_pose(same, d["T0"], K, THRESHOLD).kept_initial_pose
    failed = _result(d["points"], d["pixels"], d["scores"], None, np.zeros(len(inl0), bool))
    out = keep_initial_pose(failed, d["T0"], K, THRESHOLD)
    assert out.kept_initial_pose and out.reason is None and out.num_inliers == int(inl0.sum())
    empty = _result(np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0), None, np.zeros(0, bool))
    got = keep_initial_pose(empty, d["T0"], K, THRESHOLD)
    assert got.num_inliers == 0 and got.initial_pose_inliers == 0


# ----------------------------------------------------------------------------- the manifest key
def test_keep_t0_manifest_key_defaults_true_and_is_written_only_when_false(stage2_bundle):
    shipped = json.loads((stage2_bundle / "manifest.json").read_text())["inference"]
    assert "keep_t0" not in shipped["pose"]  # an old bundle: no key
    spec = spec_from_json(shipped)
    assert spec.pose.keep_t0 is True
    assert spec_to_json(spec) == shipped  # the default writes nothing: default manifests are unchanged
    off = dataclasses.replace(spec, pose=dataclasses.replace(spec.pose, keep_t0=False))
    data = spec_to_json(off)
    assert data["pose"]["keep_t0"] is False and spec_from_json(data).pose.keep_t0 is False


# ----------------------------------------------------------------------------- the engine
@pytest.fixture(scope="module")
def registrar(stage2_bundle):
    from grip.runtime.engine import Registrar

    return Registrar(stage2_bundle, intra_op_threads=1)


@pytest.fixture(scope="module")
def toy():
    from grip.data.toy import toy_pair

    rgb, _, cloud, K_toy, T = toy_pair(240, 320, seed=2)
    return rgb, cloud, K_toy, T


def _stage2_solver_returns(monkeypatch, make_pose_from_prior):
    """Patch grip.runtime.pipeline.solve_pose: its stage-2 call (the one with T0 as the prior) returns the
    pose ``make_pose_from_prior(prior)`` with the solver's inliers."""
    real = pipeline.solve_pose

    def fake(points, pixels, K_, scores, pose, method, prior=None, *, threshold=None, seed=0):
        if prior is None:
            return real(points, pixels, K_, scores, pose, method, prior, threshold=threshold, seed=seed)
        T = make_pose_from_prior(prior)
        return T, pose_inliers(T, points, pixels, K_, threshold), None

    monkeypatch.setattr(pipeline, "solve_pose", fake)


def test_engine_keeps_t0_over_a_worse_refined_pose(registrar, toy, monkeypatch):
    from grip.runtime.response import registration_json

    rgb, cloud, K_toy, T = toy
    T0 = _moved(T, 2.0, 0.05)
    far = make_pose(np.eye(3), np.array([0.0, 0.0, -100.0]))  # every point behind the camera: 0 inliers
    _stage2_solver_returns(monkeypatch, lambda prior: far @ prior)
    reg = registrar.register(rgb, cloud, K_toy, T0)
    assert reg.refined and reg.kept_initial_pose
    np.testing.assert_array_equal(reg.final.T_camera_from_cloud, T0)
    assert reg.final.initial_pose_inliers == reg.num_inliers
    body = registration_json(reg)
    assert body["stage2"]["kept_initial_pose"] is True
    assert body["stage2"]["initial_pose"]["T_camera_from_cloud"] == T0.tolist()
    registrar.replace_pose_settings(keep_t0=False)
    try:
        off = registrar.register(rgb, cloud, K_toy, T0)
    finally:
        registrar.replace_pose_settings(keep_t0=True)
    assert not off.kept_initial_pose
    np.testing.assert_allclose(off.final.T_camera_from_cloud, far @ T0)


def test_engine_keeps_a_refined_pose_with_more_support(registrar, toy):
    """T0 behind the camera (0 inliers): the real solver's pose has support, so it is reported."""
    rgb, cloud, K_toy, T = toy
    flip = make_pose(axis_angle_to_matrix(np.array([0.0, np.pi, 0.0])), np.zeros(3))
    reg = registrar.register(rgb, cloud, K_toy, flip @ T)
    assert reg.final.initial_pose_inliers == 0 and reg.num_inliers > 0
    assert not reg.kept_initial_pose
    assert not np.allclose(reg.final.T_camera_from_cloud, flip @ T)


def test_an_old_manifest_without_the_key_loads_with_keep_t0(tmp_path, stage2_bundle):
    from grip.runtime.bundle import load_bundle

    dst = tmp_path / "b"
    shutil.copytree(stage2_bundle, dst)
    m = json.loads((dst / "manifest.json").read_text())
    m["inference"]["pose"]["keep_t0"] = False
    (dst / "manifest.json").write_text(json.dumps(m))
    assert load_bundle(dst).spec.pose.keep_t0 is False
    assert load_bundle(stage2_bundle).spec.pose.keep_t0 is True


# ----------------------------------------------------------------------------- grip eval: RR(T0)
def test_eval_reports_t0_beside_stage2_and_merges_it(bench, tmp_path, capsys, stage2_bundle):
    from grip import metrics
    from grip.cli import main
    from grip.data.benchmark import load_pairs
    from grip.runtime.pipeline import perturbed_pose
    from grip.runtime.preprocess import prepare
    from model.commands_eval import merge

    out = tmp_path / "eval.json"
    args = ["eval", "--bundle", str(stage2_bundle), "--bench", str(bench), "--threads", "1",
            "--initial-pose-noise", "2,5"]  # fmt: skip
    capsys.readouterr()
    assert main([*args, "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    data = json.loads(out.read_text())
    assert set(data) == {"mean", "scenes", "rr_curve", "pairs", "config", "T0"}  # DESIGN §5's keys + T0
    assert set(data["mean"]) >= {"IR", "FMR", "RR", "RRE", "RTE"}
    t0 = data["T0"]
    assert t0["mean"]["RR"] == 100.0 and t0["mean"]["pairs"] == len(data["pairs"]) == 2
    assert set(t0["rr_curve"]) == set(data["rr_curve"]) and t0["rr_curve"]["10"] == 100.0
    assert set(t0["scenes"]) == set(data["scenes"])
    assert "T0 (stage 2's initial pose): RR 100.0 %" in printed and "T0 RR curve" in printed
    spec = load_pairs(bench, "test")
    for i, (pair, entry) in enumerate(zip(spec, data["pairs"])):
        from grip.runtime.bundle import load_bundle

        prep = prepare(pair.read_image(), pair.read_cloud(), pair.K, load_bundle(stage2_bundle).spec)
        pts = prep.eval_points
        T0 = perturbed_pose(pair.T_camera_from_cloud, pts.mean(axis=0), np.random.default_rng([0, i]), 2.0,
                            0.05, exact=True)  # fmt: skip
        assert entry["T0"]["rmse"] == pytest.approx(
            metrics.registration_rmse(pts, pair.T_camera_from_cloud, T0)
        )
        assert entry["T0"]["registered"] and isinstance(entry["T0"]["num_inliers"], int)
        if entry["kept_initial_pose"]:  # the reported pose is T0 itself
            assert entry["rmse"] == pytest.approx(entry["T0"]["rmse"])
            np.testing.assert_allclose(entry["T_camera_from_cloud_est"], T0)
    assert t0["mean"]["kept"] == sum(p["kept_initial_pose"] for p in data["pairs"])
    shards = []
    for k in range(2):
        shards.append(tmp_path / f"s{k}.json")
        assert main([*args, "--shard", f"{k}/2", "--json", str(shards[-1])]) == 0
    merged = merge(tmp_path / "merged.json", shards)
    assert merged["T0"]["mean"] == t0["mean"] and merged["T0"]["rr_curve"] == t0["rr_curve"]
    stage1 = tmp_path / "stage1.json"
    assert main(["eval", "--bundle", str(stage2_bundle), "--bench", str(bench), "--threads", "1", "--stage",
                 "1", "--json", str(stage1)]) == 0  # fmt: skip
    assert "T0" not in json.loads(stage1.read_text())  # stage 1 has no T0 to report
