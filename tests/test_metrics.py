"""grip.metrics (PROTOCOL §3) and grip.data.gt (PROTOCOL §2) on hand-computed cases."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from grip import geometry, metrics
from grip.data import gt
from grip.errors import GripInputError

T_OTHER = geometry.make_pose(geometry.axis_angle_to_matrix([0.2, -0.4, 0.1]), [0.5, -1.0, 2.0])


def in_cloud_frame(points_cam: np.ndarray, T_camera_from_cloud: np.ndarray = T_OTHER) -> np.ndarray:
    return geometry.transform_points(geometry.invert_pose(T_camera_from_cloud), np.asarray(points_cam, float))


# ----------------------------------------------------------------------------- inlier ratio
# a 3x3 depth map at 2 m with one hole; K: fx = fy = 1, c = (0, 0): pixel (u, v) -> (2u, 2v, 2)
DEPTH = np.full((3, 3), 2.0, dtype=np.float32)
DEPTH[1, 2] = 0.0  # pixel (u=2, v=1) has no depth
K1 = geometry.intrinsics(1.0, 1.0, 0.0, 0.0)


def test_inlier_ratio_by_hand():
    pixels = np.array(
        [
            [1.2, 0.3],  # rounds to (1, 0) -> (2, 0, 2); point 4 cm away: inlier
            [0.0, 0.0],  # (0, 0, 2); point 6 cm away: outlier
            [2.0, 1.0],  # no depth: outlier even though the point is "right"
            [10.0, 10.0],  # outside the image: outlier
            [0.0, 2.0],
        ]
    )  # (0, 4, 2); point 1 cm away: inlier
    points_cam = np.array(
        [[2.0, 0.0, 2.04], [0.0, 0.0, 2.06], [4.0, 2.0, 2.0], [20, 20, 2], [0.0, 4.01, 2.0]]
    )
    for T in (np.eye(4), T_OTHER):
        pts = in_cloud_frame(points_cam, T)
        np.testing.assert_array_equal(metrics.inlier_mask(pixels, pts, DEPTH, K1, T), [1, 0, 0, 0, 1])
        assert metrics.inlier_ratio(pixels, pts, DEPTH, K1, T) == pytest.approx(0.4)
    assert metrics.inlier_ratio(
        pixels, in_cloud_frame(points_cam, np.eye(4)), DEPTH, K1, np.eye(4), radius=0.07
    ) == pytest.approx(0.6)


def test_inlier_ratio_empty_and_mismatched():
    assert metrics.inlier_ratio(np.zeros((0, 2)), np.zeros((0, 3)), DEPTH, K1, np.eye(4)) == 0.0
    with pytest.raises(GripInputError, match="pixels"):
        metrics.inlier_ratio(np.zeros((2, 2)), np.zeros((3, 3)), DEPTH, K1, np.eye(4))


# ----------------------------------------------------------------------------- pose errors
def test_registration_rmse_by_hand():
    pts = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    shift = geometry.make_pose(np.eye(3), [0.1, 0.0, 0.0])
    assert metrics.registration_rmse(pts, np.eye(4), shift) == pytest.approx(0.1)
    rot = geometry.make_pose(geometry.axis_angle_to_matrix([0, 0, np.pi / 2]), [0, 0, 0])
    assert metrics.registration_rmse(pts, np.eye(4), rot) == pytest.approx(math.sqrt(2))
    assert metrics.registration_rmse(pts, rot, rot) == 0.0
    with pytest.raises(GripInputError):
        metrics.registration_rmse(np.zeros((0, 3)), np.eye(4), np.eye(4))


def test_rotation_and_translation_error():
    R30 = geometry.axis_angle_to_matrix([0, 0, np.radians(30)])
    assert metrics.rotation_error_deg(np.eye(3), R30) == pytest.approx(30.0)
    assert metrics.rotation_error_deg(R30, np.eye(3)) == pytest.approx(30.0)
    assert metrics.rotation_error_deg(R30, R30 * (1 + 1e-12)) == 0.0  # trace slightly > 3 is clipped, no NaN
    assert metrics.rotation_error_deg(np.eye(3), np.diag([1.0, -1.0, -1.0])) == pytest.approx(180.0)
    assert metrics.translation_error([0, 0, 0], [3, 4, 0]) == pytest.approx(5.0)


# ----------------------------------------------------------------------------- per-pair evaluation
def test_evaluate_pair_success_and_failures():
    pixels = np.array([[1, 0], [0, 0], [0, 2], [1, 1]], dtype=float)
    pts = np.array(
        [[2.0, 0.0, 2.0], [0.0, 0.0, 2.0], [0.0, 4.0, 2.0], [2.0, 2.0, 2.0]]
    )  # all four are inliers
    eval_pts = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    T_est = geometry.make_pose(np.eye(3), [0.03, 0.04, 0.0])
    r = metrics.evaluate_pair("s", "img", "cld", pixels, pts, DEPTH, K1, np.eye(4), T_est, eval_pts)
    assert r.num_correspondences == 4 and r.num_inliers == 4 and r.inlier_ratio == 1.0
    assert r.rmse == pytest.approx(0.05) and r.registered() and not r.registered(0.05)
    assert r.rre_deg == pytest.approx(0.0) and r.rte_m == pytest.approx(0.05)
    failed = metrics.evaluate_pair("s", "img", "cld", pixels, pts, DEPTH, K1, np.eye(4), None, eval_pts)
    assert failed.rmse == math.inf and not failed.registered() and failed.inlier_ratio == 1.0
    few = metrics.evaluate_pair("s", "i", "c", pixels[:3], pts[:3], DEPTH, K1, np.eye(4), np.eye(4), eval_pts)
    assert few.rmse == math.inf and not few.registered()  # < 4 correspondences: estimation failed
    d = failed.to_json()
    assert d["rmse"] is None and d["registered"] is False and d["IR"] == 100.0
    json.dumps(d, allow_nan=False)


# ----------------------------------------------------------------------------- aggregation
def records() -> list[metrics.PairResult]:
    P = metrics.PairResult
    return [
        P("A", "a1", "c", 10, 0.50, 0.05, 2.0, 0.04, np.eye(4)),  # registered
        P("A", "a2", "c", 10, 0.05, 0.20, 10.0, 0.30, np.eye(4)),  # not registered, IR below 10 %
        P("B", "b1", "c", 10, 0.10, math.inf),  # IR exactly 10 %: counts for FMR; estimation failed
    ]


def test_aggregate_per_scene_then_over_scenes():
    out = metrics.aggregate(records(), config={"solver": "ransac"})
    A, B = out["scenes"]["A"], out["scenes"]["B"]
    assert A["pairs"] == 2 and B["pairs"] == 1
    assert (
        A["IR"] == pytest.approx(27.5) and A["FMR"] == pytest.approx(50.0) and A["RR"] == pytest.approx(50.0)
    )
    assert (
        A["RRE"] == pytest.approx(2.0)
        and A["RTE"] == pytest.approx(0.04)
        and A["RRE_median"] == pytest.approx(2.0)
    )
    assert B["IR"] == pytest.approx(10.0) and B["FMR"] == pytest.approx(100.0) and B["RR"] == 0.0
    assert B["RRE"] is None and B["RTE"] is None
    m = out["mean"]
    # unweighted mean over scenes (a mean over pairs would give IR 21.7, FMR 66.7, RR 33.3)
    assert (
        m["IR"] == pytest.approx(18.75) and m["FMR"] == pytest.approx(75.0) and m["RR"] == pytest.approx(25.0)
    )
    assert m["RRE"] == pytest.approx(2.0) and m["RTE"] == pytest.approx(
        0.04
    )  # scenes without registrations skipped
    assert list(out["rr_curve"]) == [str(t) for t in range(2, 11)]
    assert [out["rr_curve"][str(t)] for t in range(2, 11)] == pytest.approx([0, 0, 0, 0, 25, 25, 25, 25, 25])
    assert [p["image"] for p in out["pairs"]] == ["a1", "a2", "b1"]
    assert out["config"] == {"solver": "ransac"}
    text = json.dumps(out, allow_nan=False)  # valid JSON: no NaN / inf
    again = metrics.aggregate(json.loads(text)["pairs"])  # recomputable from the saved pairs
    assert again["mean"] == pytest.approx(out["mean"]) and again["rr_curve"] == pytest.approx(out["rr_curve"])


def test_rre_median_and_registered_only():
    P = metrics.PairResult
    rs = [P("S", str(i), "c", 5, 0.5, 0.01, rre, 0.01 * rre) for i, rre in enumerate([1.0, 2.0, 9.0])]
    rs.append(P("S", "x", "c", 5, 0.5, 0.5, 90.0, 1.0))  # not registered: excluded from RRE / RTE
    s = metrics.aggregate(rs)["scenes"]["S"]
    assert s["RRE"] == pytest.approx(4.0) and s["RRE_median"] == pytest.approx(2.0)
    assert s["RTE"] == pytest.approx(0.04) and s["RTE_median"] == pytest.approx(0.02)
    assert s["RR"] == pytest.approx(75.0) and s["registered"] == 3


def test_format_table_and_empty_input():
    out = metrics.aggregate(records())
    table = metrics.format_table(out)
    lines = table.splitlines()
    assert lines[0].split()[:5] == ["scene", "pairs", "IR", "FMR", "RR"]
    row_a = next(x for x in lines if x.startswith("A "))
    assert row_a.split()[1:5] == ["2", "27.5", "50.0", "50.0"]
    assert any(x.startswith("B ") and " - " in x for x in lines)  # undefined RRE shown as '-'
    assert "mean (over scenes)" in table and "18.8" in table
    with pytest.raises(GripInputError):
        metrics.aggregate([])


# ----------------------------------------------------------------------------- ground-truth correspondences
# one row of 4 pixels, K: fx = fy = 100, c = (0, 0): pixel (u, 0) at 2 m -> (0.02 u, 0, 2); pixel 2: no depth
ROW = np.array([[2.0, 2.0, 0.0, 2.0]], dtype=np.float32)
K100 = geometry.intrinsics(100.0, 100.0, 0.0, 0.0)


def test_gt_correspondences_by_hand():
    cloud_cam = np.array(
        [
            [0.001, 0.0, 2.0],  # c0 <-> pixel 0 (1 mm)
            [0.020, 0.0, 2.03],  # c1: nearest pixel is 1, but pixel 1's nearest point is c2 -> not mutual
            [0.025, 0.0, 2.0],  # c2 <-> pixel 1 (5 mm)
            [0.041, 0.0, 2.0],  # c3 <-> pixel 3 (19 mm, 0.95 px), it sits where pixel 2 has no depth
            [0.060, 0.0, 2.05],  # c4: 5 cm from pixel 3: too far
            [0.0, 0.0, -2.0],  # behind the camera
        ]
    )
    for T in (np.eye(4), T_OTHER):
        c = gt.gt_correspondences(ROW, K100, in_cloud_frame(cloud_cam, T), T)
        assert c.pixel_index.tolist() == [0, 1, 3]
        assert c.point_index.tolist() == [0, 2, 3]
        assert c.pixels.tolist() == [[0, 0], [1, 0], [3, 0]]
        np.testing.assert_allclose(c.distance_3d, [0.001, 0.005, 0.019], atol=1e-9)
        np.testing.assert_allclose(c.distance_2d, [0.05, 0.25, 0.95], atol=1e-9)


def test_gt_correspondences_2d_criterion_and_flat_index():
    depth = np.zeros((2, 3), dtype=np.float32)
    depth[1, 2] = 2.0  # the only valid pixel: (u=2, v=1), flat index 1 * 3 + 2 = 5
    K = geometry.intrinsics(1000.0, 1000.0, 2.0, 1.0)  # pixel (2, 1) -> (0, 0, 2); 1 px = 2 mm at 2 m
    near = gt.gt_correspondences(depth, K, np.array([[0.01, 0.0, 2.0]]), np.eye(4))  # 1 cm, 5 px
    assert near.pixel_index.tolist() == [5] and near.point_index.tolist() == [0]
    far2d = gt.gt_correspondences(depth, K, np.array([[0.03, 0.0, 2.0]]), np.eye(4))  # 3 cm < 3.75 but 15 px
    assert len(far2d) == 0
    assert len(gt.gt_correspondences(depth, K, np.array([[0.03, 0.0, 2.0]]), np.eye(4), radius_2d=16.0)) == 1


def test_gt_correspondences_without_any():
    assert len(gt.gt_correspondences(np.zeros((3, 3), np.float32), K1, np.ones((5, 3)), np.eye(4))) == 0
    assert len(gt.gt_correspondences(ROW, K100, np.zeros((0, 3)), np.eye(4))) == 0
    c = gt.gt_correspondences(ROW, K100, np.array([[5.0, 5.0, 5.0]]), np.eye(4))
    assert len(c) == 0 and c.pixels.shape == (0, 2)


def test_gt_correspondences_on_a_dense_plane_are_one_to_one():
    depth = np.full((20, 30), 1.5, dtype=np.float32)
    K = geometry.intrinsics(40.0, 40.0, 14.5, 9.5)
    pts_cam, _ = geometry.backproject_depth(depth, K)
    rng = np.random.default_rng(0)
    cloud = in_cloud_frame(pts_cam + rng.normal(scale=0.002, size=pts_cam.shape))
    c = gt.gt_correspondences(depth, K, cloud, T_OTHER)
    assert len(c) == depth.size  # noise far below the pixel spacing: every pixel matches its own point
    assert np.array_equal(c.pixel_index, c.point_index)  # back-projection order is row-major
    assert len(np.unique(c.point_index)) == len(c)


def test_fine_negative_mask_by_hand():
    pixels = np.array([[0.0, 0.0], [2.0, 0.0]])  # pixel 0 has depth (0, 0, 2); pixel 2 has none
    points_cam = np.array(
        [
            [0.0, 0.0, 2.05],  # 5 cm, 0 px from pixel 0; 2 px from pixel 2
            [0.0, 0.0, 2.2],  # 20 cm from pixel 0 -> negative; pixel 2 judged by 2D only: 2 px -> not
            [0.3, 0.0, 2.0],  # projects to u = 15: 15 px and 13 px away -> negative for both
            [0.0, 0.0, -1.0],  # behind the camera -> negative for both
        ]
    )
    for T in (np.eye(4), T_OTHER):
        neg = gt.fine_negative_mask(pixels, in_cloud_frame(points_cam, T), ROW, K100, T)
        assert neg.tolist() == [[False, True, True, True], [False, False, True, True]]
