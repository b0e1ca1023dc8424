import numpy as np
import pytest

from grip import geometry as g
from grip.errors import GripInputError


def _random_pose(rng):
    R = g.axis_angle_to_matrix(rng.normal(size=3))
    return g.make_pose(R, rng.normal(size=3))


def test_invert_and_compose_are_consistent():
    rng = np.random.default_rng(0)
    T_b_from_a, T_c_from_b = _random_pose(rng), _random_pose(rng)
    np.testing.assert_allclose(g.compose(T_b_from_a, g.invert_pose(T_b_from_a)), np.eye(4), atol=1e-12)
    p = rng.normal(size=(5, 3))
    direct = g.transform_points(g.compose(T_c_from_b, T_b_from_a), p)
    stepwise = g.transform_points(T_c_from_b, g.transform_points(T_b_from_a, p))
    np.testing.assert_allclose(direct, stepwise, atol=1e-12)


def test_quaternion_roundtrip_and_known_value():
    rng = np.random.default_rng(1)
    for _ in range(20):
        R = g.axis_angle_to_matrix(rng.normal(size=3) * 2)
        q = g.matrix_to_quaternion(R)
        assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
        np.testing.assert_allclose(g.quaternion_to_matrix(q), R, atol=1e-12)
    # 90 degrees about z: (w, x, y, z) = (cos45, 0, 0, sin45)
    Rz = g.quaternion_to_matrix([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    np.testing.assert_allclose(Rz @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_rotation_validation_and_orthonormalisation():
    R = g.axis_angle_to_matrix([0.1, 0.2, 0.3])
    assert g.is_rotation(R)
    assert not g.is_rotation(-R)  # det -1
    noisy = R + 1e-4
    assert not g.is_rotation(noisy)
    T = g.validate_pose(g.make_pose(noisy, [0, 0, 1]))
    assert g.is_rotation(T[:3, :3], atol=1e-10)
    with pytest.raises(GripInputError, match="orthonormal"):
        g.validate_pose(g.make_pose(R * 1.5, [0, 0, 0]))
    with pytest.raises(GripInputError, match="NaN"):
        g.validate_pose(np.full((4, 4), np.nan))
    with pytest.raises(GripInputError, match="4x4"):
        g.validate_pose(np.eye(3))


def test_project_backproject_roundtrip_with_opencv_pixel_convention():
    K = g.intrinsics(585, 585, 320, 240)
    depth = np.zeros((480, 640), np.float32)
    depth[240, 320] = 2.0  # principal point pixel (row 240, col 320) -> optical axis
    depth[10, 600] = 3.0
    pts, pix = g.backproject_depth(depth, K)
    assert pix.tolist() == [[600, 10], [320, 240]]
    np.testing.assert_allclose(pts[1], [0, 0, 2.0])
    uv, z = g.project(pts, K)
    np.testing.assert_allclose(uv, pix, atol=1e-9)
    np.testing.assert_allclose(z, [3.0, 2.0])
    # behind the camera -> inf pixels
    uv, _ = g.project(np.array([[0.0, 0.0, -1.0]]), K)
    assert np.all(np.isinf(uv))


def test_scaled_intrinsics_follow_pixel_centre_convention():
    K = g.intrinsics(585, 585, 320, 240)
    Ks = g.scale_intrinsics(K, 8)
    # a 3D point projecting to the centre of full-res pixel block [8j, 8j+7] lands on coarse pixel j
    p = np.array([[0.3, -0.2, 2.0]])
    uv_full, _ = g.project(p, K)
    uv_coarse, _ = g.project(p, Ks)
    np.testing.assert_allclose(uv_coarse, (uv_full + 0.5) / 8 - 0.5, atol=1e-12)
    Kr = g.resize_intrinsics(K, (480, 640), (240, 320))
    np.testing.assert_allclose(Kr, g.scale_intrinsics(K, 2), atol=1e-12)


def test_intrinsics_validation():
    with pytest.raises(GripInputError, match="positive"):
        g.intrinsics(-1, 585, 320, 240)
    with pytest.raises(GripInputError, match="non-finite"):
        g.intrinsics(np.nan, 585, 320, 240)
    with pytest.raises(GripInputError, match="3x3"):
        g.validate_intrinsics(np.eye(4))


def test_interpolate_pose_ends_and_halfway():
    from grip.geometry import axis_angle_to_matrix, interpolate_pose, make_pose, rotation_angle_deg

    A = make_pose(axis_angle_to_matrix(np.array([0.0, 0.0, 0.2])), np.array([1.0, 0.0, 0.0]))
    B = make_pose(axis_angle_to_matrix(np.array([0.0, 0.0, 1.0])), np.array([3.0, 2.0, 0.0]))
    np.testing.assert_allclose(interpolate_pose(A, B, 0.0), A, atol=1e-12)
    np.testing.assert_allclose(interpolate_pose(A, B, 1.0), B, atol=1e-12)
    M = interpolate_pose(A, B, 0.5)
    assert rotation_angle_deg(A[:3, :3].T @ M[:3, :3]) == pytest.approx(np.degrees(0.4), abs=1e-9)
    np.testing.assert_allclose(M[:3, 3], [2.0, 1.0, 0.0])
    np.testing.assert_allclose(interpolate_pose(A, A, 0.3), A, atol=1e-12)
