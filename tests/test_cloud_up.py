"""The cloud frame's up direction (``cloud_up``): the trained models are tied to z-up clouds (docs/stage1.md,
"The cloud's up axis"), so the engine, the torch path, ``grip register`` / ``grip eval --cloud-up`` and the
service turn a cloud of another up axis to stand z-up and turn the results back."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from grip import geometry
from grip.data.benchmark import load_pairs, turned_pairs
from grip.errors import GripInputError


def test_parse_up_takes_axes_and_vectors_and_names_bad_ones():
    assert np.array_equal(geometry.parse_up("z"), [0, 0, 1]) and np.array_equal(
        geometry.parse_up("-y"), [0, -1, 0]
    )
    assert np.array_equal(geometry.parse_up("+X"), [1, 0, 0])
    np.testing.assert_allclose(geometry.parse_up("0,3,4"), [0, 0.6, 0.8])
    np.testing.assert_allclose(geometry.parse_up([0.0, 0.0, -2.0]), [0, 0, -1])
    for bad in ("up", "w", "1,2", "0,0,0", "nan,0,1", [1, 2], None, "1,a,3"):
        with pytest.raises(GripInputError, match="cloud_up"):
            geometry.parse_up(bad)
    with pytest.raises(GripInputError, match="got 'sideways'"):  # the value as given, not as parsed
        geometry.parse_up("sideways")


@pytest.mark.parametrize("up", ["z", "-z", "x", "-x", "y", "-y", "1,2,3", "-0.2,0.9,-0.1"])
def test_up_rotation_stands_the_up_direction_on_z(up):
    u = geometry.parse_up(up)
    R = geometry.up_rotation(u)
    assert geometry.is_rotation(R)
    np.testing.assert_allclose(R @ u, [0, 0, 1], atol=1e-12)
    if up == "z":
        np.testing.assert_array_equal(R, np.eye(3))


def test_turned_pairs_keep_the_task(bench):
    """A turned pair's cloud under its turned ground truth lands where the original does in the camera."""
    pairs = load_pairs(bench, "test")
    R = geometry.up_rotation(geometry.parse_up("0.3,-0.8,0.5"))
    for p, q in zip(pairs, turned_pairs(pairs, R)):
        assert q.scene == p.scene and q.image == p.image and q.cloud == p.cloud
        a = geometry.transform_points(p.T_camera_from_cloud, p.read_cloud().astype(np.float64))
        b = geometry.transform_points(q.T_camera_from_cloud, q.read_cloud().astype(np.float64))
        np.testing.assert_allclose(a, b, atol=1e-5)
        assert not np.allclose(p.read_cloud(), q.read_cloud())


def _fake_registration(cloud: np.ndarray, initial_pose):
    """A Registration whose matched points are the cloud's first 5 points and whose pose is a fixed one of the
    frame it was given (so turning in and back can be checked exactly)."""
    from grip.runtime.matching import Correspondences
    from grip.runtime.pipeline import Registration, StageResult

    T = geometry.make_pose(geometry.axis_angle_to_matrix([0.1, -0.2, 0.3]), np.array([0.5, -1.0, 2.0]))
    empty = np.zeros(0, np.int64)
    res = StageResult(pixels=np.zeros((5, 2)), points=np.asarray(cloud[:5], np.float32), scores=np.ones(5),
                      T_camera_from_cloud=T, num_inliers=5,
                      matches=Correspondences(empty, empty, np.zeros(0, np.float32), empty, empty,
                                              np.zeros(0, np.float32)))  # fmt: skip
    return Registration(res, res, initial_pose, initial_pose is not None, True, None, runs=[res])


def test_register_with_up_turns_in_and_back():
    from grip.runtime.pipeline import register_with_up

    rng = np.random.default_rng(0)
    cloud = rng.normal(size=(50, 3)).astype(np.float32)
    T_in = geometry.make_pose(geometry.axis_angle_to_matrix([0.0, 0.4, 0.0]), np.array([0.1, 0.2, 0.3]))
    seen = {}

    def register(points, pose):
        seen["points"], seen["pose"] = points, pose
        return _fake_registration(points, pose)

    R = geometry.up_rotation(geometry.parse_up("-y"))
    reg = register_with_up(register, cloud, T_in, "-y")
    np.testing.assert_allclose(seen["points"], cloud @ R.T, atol=1e-6)  # the engine saw a z-up cloud
    # the pose given in the cloud's frame maps the same points: T_in p == pose_seen (R p)
    np.testing.assert_allclose(geometry.transform_points(T_in, cloud.astype(np.float64)),
                               geometry.transform_points(seen["pose"], seen["points"].astype(np.float64)),
                               atol=1e-5)  # fmt: skip
    np.testing.assert_allclose(reg.final.points, cloud[:5], atol=1e-6)  # points back in the cloud's frame
    T_turned = _fake_registration(seen["points"], None).final.T_camera_from_cloud
    np.testing.assert_allclose(reg.final.T_camera_from_cloud, T_turned @ geometry.make_pose(R, np.zeros(3)))
    np.testing.assert_allclose(reg.T_init, T_in, atol=1e-12)
    assert reg.runs[0].T_camera_from_cloud is not None and reg.stage1 is not None
    same = register_with_up(register, cloud, None, None)
    np.testing.assert_array_equal(seen["points"], cloud)
    np.testing.assert_array_equal(same.final.points, cloud[:5])


def test_up_candidates_are_the_six_axes_for_auto():
    ups = geometry.up_candidates(" Auto ")
    assert len({tuple(u) for u in ups}) == 6 and all(sorted(np.abs(u)) == [0, 0, 1] for u in ups)
    assert np.array_equal(ups[0], [0, 0, 1])  # ties keep the models' own frame
    assert [u.tolist() for u in geometry.up_candidates("-y")] == [[0.0, -1.0, 0.0]]
    with pytest.raises(GripInputError, match="--cloud-up"):
        geometry.up_candidates("autox", "--cloud-up")


def test_auto_up_keeps_the_best_supported_axis_and_sums_the_timings():
    """cloud_up "auto": the engine runs at each of the six axes; the run with the most inliers among the
    accepted ones is returned, exactly as cloud_up with that axis gives it, with the summed timings."""
    from grip.runtime.pipeline import Registration, register_with_up

    rng = np.random.default_rng(1)
    cloud = rng.uniform(-1.0, 0.5, size=(200, 3)).astype(np.float32)
    cloud[:, 1] += 2.5  # a y-up frame: only turned by up "+y" do the points stand high on z
    tried = []

    def register(points, pose, accept_from=1.0):
        tried.append(points)
        reg = _fake_registration(points, pose)
        high = int((points[:, 2] > accept_from).sum())
        final = dataclasses.replace(reg.final, num_inliers=high)
        return Registration(final, final, pose, False, high > 0, None if high else "no support",
                            {"stage1": 10.0, "total": 25.0, "splat": None})  # fmt: skip

    reg = register_with_up(register, cloud, None, "auto")
    assert len(tried) == 6 and reg.cloud_up == (0.0, 1.0, 0.0) and reg.success
    direct = register_with_up(register, cloud, None, "+y")
    assert direct.cloud_up == (0.0, 1.0, 0.0)
    np.testing.assert_array_equal(reg.final.points, direct.final.points)
    np.testing.assert_allclose(reg.final.T_camera_from_cloud, direct.final.T_camera_from_cloud)
    assert (reg.timings_ms["stage1"], reg.timings_ms["total"], reg.timings_ms["splat"]) == (60.0, 150.0, None)
    assert direct.timings_ms["total"] == 25.0
    # none accepted: the run with the most inliers, reported as failed
    none = register_with_up(lambda p, t: register(p, t, accept_from=9.0), cloud, None, "auto")
    assert not none.success and none.cloud_up == (0.0, 0.0, 1.0)  # all tie at 0: the first axis


def test_auto_up_is_not_an_eval_option(bench):
    from grip.data.benchmark import up_pairs

    with pytest.raises(GripInputError, match="auto chooses the up axis per registration"):
        up_pairs(load_pairs(bench, "test"), "auto")


@pytest.mark.torch
def test_engine_on_a_y_up_cloud_with_cloud_up_equals_the_z_up_cloud(bundle, bench):
    """The toy cloud expressed in a y-up frame, registered with cloud_up "+y", gives the z-up run's matches
    and the same camera pose in the y-up frame (the turn by 90 degrees is exact in float32)."""
    from grip.runtime.engine import Registrar

    pair = load_pairs(bench, "test")[0]
    rgb, cloud = pair.read_image(), pair.read_cloud()
    R = geometry.up_rotation(geometry.parse_up("+y"))  # y-up frame -> z-up frame
    cloud_y = (cloud @ R).astype(np.float32)  # the same points in the y-up frame: p_y = R^T p
    registrar = Registrar(bundle, intra_op_threads=1)
    ref = registrar.register(rgb, cloud, pair.K, stage=1)
    got = registrar.register(rgb, cloud_y, pair.K, stage=1, cloud_up="+y")
    np.testing.assert_array_equal(got.final.matches.pixel_index, ref.final.matches.pixel_index)
    np.testing.assert_allclose(got.final.points, ref.final.points @ R, atol=1e-6)
    if ref.final.T_camera_from_cloud is not None:
        np.testing.assert_allclose(got.final.T_camera_from_cloud,
                                   ref.final.T_camera_from_cloud @ geometry.make_pose(R, np.zeros(3)),
                                   atol=1e-9)  # fmt: skip
    plain = registrar.register(rgb, cloud_y, pair.K, stage=1)  # without the hint: another cloud to the net
    assert not np.array_equal(plain.final.points, got.final.points) or len(got.final.points) == 0
    with pytest.raises(GripInputError, match="cloud_up"):
        registrar.register(rgb, cloud_y, pair.K, cloud_up="sideways")


@pytest.mark.torch
@pytest.mark.parametrize("kind", ["bundle", "checkpoint"])
def test_eval_cloud_up_scores_a_turned_bench_as_the_original(kind, bundle, checkpoints, bench, tmp_path):
    """A copy of the toy bench stored y-up, evaluated with --cloud-up +y, scores pair for pair what the z-up
    original does, through the engine and through torch; the JSON records the option."""
    import shutil

    from grip.cli import main

    src = bundle if kind == "bundle" else checkpoints["stage2"]
    R = geometry.up_rotation(geometry.parse_up("+y"))
    copy = tmp_path / "bench-y"
    shutil.copytree(bench, copy)
    meta = copy / "metadata" / "test.jsonl"
    rows = [json.loads(line) for line in meta.read_text().splitlines() if line.strip()]
    for row in rows:
        path = copy / row["cloud"]
        np.save(path, (np.load(path) @ R).astype(np.float32))
        T = np.asarray(row["T_camera_from_cloud"])
        T[:3, :3] = T[:3, :3] @ R
        row["T_camera_from_cloud"] = T.tolist()
    meta.write_text("".join(json.dumps(r) + "\n" for r in rows))
    out = {}
    for name, b, extra in (("z", bench, []), ("y", copy, ["--cloud-up", "+y"])):
        out[name] = tmp_path / f"{name}.json"
        args = ["eval", f"--{kind}", str(src), "--bench", str(b), "--stage", "1", "--json", str(out[name])]
        assert main([*args, *extra]) == 0
    a, b = (json.loads(out[k].read_text()) for k in ("z", "y"))
    assert [p["num_correspondences"] for p in a["pairs"]] == [p["num_correspondences"] for p in b["pairs"]]
    assert [p["IR"] for p in a["pairs"]] == pytest.approx([p["IR"] for p in b["pairs"]], abs=1e-6)
    assert b["config"]["cloud_up"] == "+y" and a["config"]["cloud_up"] is None
