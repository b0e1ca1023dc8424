"""Multi-hypothesis T0: grip.pnp.pose_hypotheses (sequential RANSAC: distinct modes, the first is the
ordinary solve), the engine's ``hypotheses=k`` (stage 2 once per hypothesis, the one with the most inlier
support reported, k=1 unchanged), ``grip register --hypotheses`` and the service's ``options.hypotheses``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from grip.geometry import K_7SCENES, axis_angle_to_matrix, make_pose
from grip.pnp import pose_distance, pose_hypotheses, pose_inliers, solve_pnp
from grip.pnp.bench import synthetic_correspondences
from grip.runtime import pipeline

K = K_7SCENES


def _two_modes(seed: int = 0) -> dict[str, np.ndarray]:
    """150 correspondences of pose A, 90 of pose B (A turned by 30 deg and moved 0.5 m), 60 random ones;
    scores higher for A's."""
    rng = np.random.default_rng(seed)
    p = synthetic_correspondences(rng, 300, 0.0, noise_px=(0.5, 0.5))
    T_a = p["T_camera_from_cloud"]
    T_b = make_pose(axis_angle_to_matrix(np.radians(30.0) * np.array([0.0, 1.0, 0.0])), [0.5, 0.0, 0.0]) @ T_a
    X, uv = p["points3d"], p["pixels"].copy()
    b = np.arange(150, 240)
    pc = X[b] @ T_b[:3, :3].T + T_b[:3, 3]
    front = b[pc[:, 2] > 0.1]
    q = X[front] @ T_b[:3, :3].T + T_b[:3, 3]
    q = q @ K.T
    uv[front] = q[:, :2] / q[:, 2:] + rng.normal(0.0, 0.5, (len(front), 2))
    uv[240:] = rng.uniform([0, 0], [640, 480], (60, 2))
    scores = np.r_[np.full(150, 0.8), np.full(150, 0.5)] + rng.uniform(0, 0.05, 300)
    return {"X": X, "uv": uv, "scores": scores, "T_a": T_a, "T_b": T_b, "b": front}


# ----------------------------------------------------------------------------- grip.pnp
def test_hypotheses_are_distinct_modes_and_the_first_is_the_ordinary_solve():
    d = _two_modes()
    plain = solve_pnp(d["X"], d["uv"], K, d["scores"], seed=3)
    hyps = pose_hypotheses(d["X"], d["uv"], K, d["scores"], k=3, seed=3)
    assert 2 <= len(hyps) <= 3 and all(h.success for h in hyps)
    np.testing.assert_array_equal(hyps[0].T_camera_from_cloud, plain.T_camera_from_cloud)
    np.testing.assert_array_equal(hyps[0].inliers, plain.inliers)
    for i in range(len(hyps)):
        for j in range(i):
            angle, dist = pose_distance(hyps[i].T_camera_from_cloud, hyps[j].T_camera_from_cloud)
            assert angle > 5.0 or dist > 0.10
    # the two planted modes, the stronger first; every hypothesis's inliers counted on all correspondences
    assert pose_distance(hyps[0].T_camera_from_cloud, d["T_a"])[1] < 0.02
    assert pose_distance(hyps[1].T_camera_from_cloud, d["T_b"])[1] < 0.02
    for h in hyps:
        np.testing.assert_array_equal(h.inliers, pose_inliers(h.T_camera_from_cloud, d["X"], d["uv"], K, 8.0))
        assert h.num_inliers == int(h.inliers.sum())
    assert hyps[1].inliers[d["b"]].mean() > 0.9
    # k = 1: the ordinary solve alone; first= given: not solved again
    one = pose_hypotheses(d["X"], d["uv"], K, d["scores"], k=1, seed=3)
    assert len(one) == 1 and np.array_equal(one[0].T_camera_from_cloud, plain.T_camera_from_cloud)
    given = pose_hypotheses(d["X"], d["uv"], K, d["scores"], k=3, seed=3,
                            first=(plain.T_camera_from_cloud, plain.inliers))  # fmt: skip
    assert [np.array_equal(a.T_camera_from_cloud, b.T_camera_from_cloud) for a, b in zip(given, hyps)] == [
        True
    ] * len(hyps)


def test_one_mode_gives_one_hypothesis_and_bad_k_is_refused():
    p = synthetic_correspondences(np.random.default_rng(1), 300, 0.0, noise_px=(0.5, 1.0))
    hyps = pose_hypotheses(p["points3d"], p["pixels"], K, p["scores"], k=4)
    assert len(hyps) == 1  # every correspondence is the one pose's inlier: nothing left for another mode
    failed = pose_hypotheses(p["points3d"][:3], p["pixels"][:3], K, None, k=3)
    assert len(failed) == 1 and not failed[0].success
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="k must be"):
            pose_hypotheses(p["points3d"], p["pixels"], K, None, k=bad)


def test_near_duplicate_modes_are_merged():
    """A second mode 3 deg / 5 cm from the first is found by the sequential solve (thresholds 0) but is the
    same mode under the default 5 deg / 10 cm: not returned."""
    d = _two_modes()
    T_near = make_pose(axis_angle_to_matrix(np.radians(3.0) * np.array([1.0, 0.0, 0.0])), [0.05, 0, 0])
    T_near = T_near @ d["T_a"]
    uv = d["uv"].copy()
    q = d["X"][d["b"]] @ T_near[:3, :3].T + T_near[:3, 3]
    q = q @ K.T
    uv[d["b"]] = q[:, :2] / q[:, 2:]
    every = pose_hypotheses(d["X"], uv, K, d["scores"], k=3, seed=0, min_rotation_deg=0,
                            min_centre_distance=0)  # fmt: skip
    assert len(every) == 2 and pose_distance(every[1].T_camera_from_cloud, T_near)[1] < 0.01
    merged = pose_hypotheses(d["X"], uv, K, d["scores"], k=3, seed=0)
    assert len(merged) == 1
    np.testing.assert_array_equal(merged[0].T_camera_from_cloud, every[0].T_camera_from_cloud)


# ----------------------------------------------------------------------------- the engine
@pytest.fixture(scope="module")
def registrar(stage2_bundle):
    from grip.runtime.engine import Registrar

    return Registrar(stage2_bundle, intra_op_threads=1)  # the committed stage-2 model


@pytest.fixture(scope="module")
def sun3d():
    from grip import io
    from grip.data.samples import sun3d_pair

    image, cloud, K_s, T = sun3d_pair()
    return io.read_image(image), cloud[::4], K_s, T


def _without_timings(body: dict) -> dict:
    return {k: v for k, v in body.items() if k != "timings_ms"}


def _spy_stage2(monkeypatch, registrar) -> list[np.ndarray]:
    calls: list[np.ndarray] = []
    real = registrar.stage2_features

    def spy(prep, stage1, T_init):
        calls.append(np.asarray(T_init).copy())
        return real(prep, stage1, T_init)

    monkeypatch.setattr(registrar, "stage2_features", spy)
    return calls


def test_one_hypothesis_is_the_default_and_the_single_t0_pipeline(registrar, sun3d, monkeypatch):
    """hypotheses=1 (the default): stage 2 once, at stage 1's pose, and exactly the result of stage 1 ->
    stage 2 at T0 -> matching -> PnP -> keep_t0 done by hand."""
    from grip.runtime import preprocess
    from grip.runtime.engine import FEATURES
    from grip.runtime.response import registration_json

    rgb, cloud, K_s, _ = sun3d
    calls = _spy_stage2(monkeypatch, registrar)
    default = registrar.register(rgb, cloud, K_s)
    one = registrar.register(rgb, cloud, K_s, hypotheses=1)
    assert len(calls) == 2 and default.hypotheses == one.hypotheses == 1 and default.chosen_hypothesis == 0
    assert _without_timings(registration_json(default)) == _without_timings(registration_json(one))
    spec = registrar.spec
    prep = preprocess.prepare(rgb, cloud, K_s, spec)
    f1 = registrar.stage1_features(prep)
    reg1 = pipeline.match_and_solve(tuple(f1[k] for k in FEATURES), prep, spec)
    np.testing.assert_array_equal(default.T_init, reg1.T_camera_from_cloud)
    feats2, _ = registrar.stage2_features(prep, f1, reg1.T_camera_from_cloud)
    T0 = reg1.T_camera_from_cloud
    by_hand = pipeline.refine_result(pipeline.match_and_solve(feats2, prep, spec, prior=T0), T0, prep, spec)
    np.testing.assert_array_equal(default.final.T_camera_from_cloud, by_hand.T_camera_from_cloud)
    np.testing.assert_array_equal(default.final.inliers, by_hand.inliers)
    np.testing.assert_array_equal(default.final.pixels, by_hand.pixels)


def test_k_hypotheses_run_stage2_k_times_and_report_the_best_supported(registrar, sun3d, monkeypatch):
    rgb, cloud, K_s, T = sun3d
    from grip.runtime import engine

    T0s = [T, make_pose(axis_angle_to_matrix(np.radians(20.0) * np.array([0, 1.0, 0])), [0.3, 0, 0]) @ T,
           make_pose(np.eye(3), [0.0, 0.0, 0.5]) @ T]  # fmt: skip
    asked = []

    def three(result, prep, spec, k, method, *, seed=0):
        asked.append(k)
        return [t.copy() for t in T0s[:k]], 1.0

    monkeypatch.setattr(engine, "stage1_hypotheses", three)
    calls = _spy_stage2(monkeypatch, registrar)
    reg = registrar.register(rgb, cloud, K_s, hypotheses=3)
    assert asked == [3] and len(calls) == 3 and reg.hypotheses == 3 and len(reg.runs) == 3
    for got, want in zip(calls, T0s):
        np.testing.assert_array_equal(got, want)
    support = [pipeline.support(r) for r in reg.runs]
    assert pipeline.support(reg.final) == max(support)
    assert reg.chosen_hypothesis == support.index(max(support))  # the earliest of the best
    assert reg.final is reg.runs[reg.chosen_hypothesis]
    np.testing.assert_array_equal(reg.T_init, T0s[reg.chosen_hypothesis])
    t = reg.timings_ms
    assert t["pose"] == pytest.approx(sum(r.pose_ms for r in reg.runs))
    assert t["matching"] == pytest.approx(sum(r.match_ms for r in reg.runs))
    assert t["stage1_pose"] >= 1.0  # the hypotheses' PnP counts as stage 1's pose time
    from grip.runtime.response import registration_json

    body = registration_json(reg)["stage2"]
    assert body["hypotheses"] == 3 and body["chosen_hypothesis"] == reg.chosen_hypothesis


def test_choice_is_by_inlier_support_with_ties_to_the_first():
    def run(n, pose=True):
        return StageResultStub(n, pose)

    best, runs, ms = pipeline.refine_hypotheses(
        [np.eye(4)] * 4, iter_refine([run(5), run(9), run(9), run(50, pose=False)])
    )
    assert best == 1 and len(runs) == 4 and ms["stage2"] == 4.0 and ms["splat"] is None


def test_real_hypotheses_with_the_shipped_model(registrar, sun3d, monkeypatch):
    """No patching: up to 3 distinct modes of stage 1's correspondences, stage 2 once per mode."""
    from grip.pnp import pose_distance
    from grip.runtime import preprocess

    rgb, cloud, K_s, _ = sun3d
    calls = _spy_stage2(monkeypatch, registrar)
    reg = registrar.register(rgb, cloud, K_s, hypotheses=3)
    assert 1 <= reg.hypotheses <= 3 and len(calls) == reg.hypotheses == len(reg.runs)
    prep = preprocess.prepare(rgb, cloud, K_s, registrar.spec)
    modes, _ = pipeline.stage1_hypotheses(reg.stage1, prep, registrar.spec, 3, None)
    assert len(modes) == reg.hypotheses  # (3 with the shipped model on this pair)
    np.testing.assert_array_equal(calls[0], reg.stage1.T_camera_from_cloud)  # stage 1's pose first
    for i in range(len(calls)):
        for j in range(i):
            angle, dist = pose_distance(calls[i], calls[j])
            assert angle > 5.0 or dist > 0.10
    assert pipeline.support(reg.final) == max(pipeline.support(r) for r in reg.runs)


@pytest.mark.parametrize("bad", [0, 9, -1, 1.5, "2", True, None])
def test_bad_hypotheses_are_refused_naming_the_field(registrar, sun3d, bad):
    from grip.errors import GripInputError

    rgb, cloud, K_s, _ = sun3d
    with pytest.raises(GripInputError) as err:
        registrar.register(rgb, cloud, K_s, hypotheses=bad)
    assert err.value.field == "hypotheses"


def test_register_cli_hypotheses(sun3d, tmp_path, capsys):
    from grip.cli import main
    from grip.data.samples import sun3d_pair

    image, _, K_s, _ = sun3d_pair()
    cloud = tmp_path / "cloud.npy"
    np.save(cloud, sun3d[1])
    intr = f"{K_s[0, 0]},{K_s[1, 1]},{K_s[0, 2]},{K_s[1, 2]}"
    capsys.readouterr()
    base = ["register", "--image", str(image), "--cloud", str(cloud), "--intrinsics", intr, "--threads", "1"]
    assert main([*base, "--hypotheses", "2"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["stage2"] is None or 1 <= out["stage2"]["hypotheses"] <= 2
    assert main([*base, "--hypotheses", "9"]) == 2
    assert "--hypotheses" in capsys.readouterr().err


class StageResultStub:
    def __init__(self, n: int, pose: bool):
        self.num_inliers = n
        self.T_camera_from_cloud = np.eye(4) if pose else None
        self.match_ms = 1.0
        self.pose_ms = 1.0


def iter_refine(results):
    it = iter(results)

    def refine(T0):
        return next(it), {"splat": None, "stage2": 1.0}

    return refine


def test_eval_hypotheses_option(bench, tmp_path, stage2_bundle):
    from grip.cli import main

    out = tmp_path / "eval.json"
    args = ["eval", "--bundle", str(stage2_bundle), "--bench", str(bench), "--threads", "1"]
    assert main([*args, "--hypotheses", "2", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["config"]["hypotheses"] == 2
    for p in data["pairs"]:
        assert 0 <= p["hypotheses"] <= 2 and 0 <= p["chosen_hypothesis"] < max(p["hypotheses"], 1)
    assert main([*args, "--hypotheses", "0"]) == 2
