"""Cameras and rigid transforms (DESIGN §3 conventions).

Poses are 4x4 float64 arrays named by frames: ``T_b_from_a`` maps points of frame a into frame b
(p_b = R p_a + t). Pixels are (u, v) = (column, row); the centre of pixel (row i, col j) is (j, i).
"""

from __future__ import annotations

import numpy as np

from grip.errors import GripInputError

# 7-Scenes depth camera (PROTOCOL.md §1).
K_7SCENES = np.array([[585.0, 0.0, 320.0], [0.0, 585.0, 240.0], [0.0, 0.0, 1.0]])
# RGB-D Scenes V2.
K_RGBDV2 = np.array([[570.3, 0.0, 320.0], [0.0, 570.3, 240.0], [0.0, 0.0, 1.0]])


# ----------------------------------------------------------------------------- intrinsics
def intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """3x3 float64 K from its four numbers; raises GripInputError on non-finite or non-positive focals."""
    vals = np.array([fx, fy, cx, cy], dtype=np.float64)
    if not np.all(np.isfinite(vals)):
        raise GripInputError("intrinsics", f"non-finite value in fx,fy,cx,cy={vals.tolist()}")
    if fx <= 0 or fy <= 0:
        raise GripInputError("intrinsics", f"focal lengths must be positive, got fx={fx}, fy={fy}")
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def validate_intrinsics(K: np.ndarray, source: str = "K") -> np.ndarray:
    """Check a 3x3 pinhole K (finite, positive focals, [0 0 1] last row); returns it as float64."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise GripInputError(source, f"intrinsics must be 3x3, got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise GripInputError(source, "intrinsics contain NaN or inf")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise GripInputError(source, f"focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]):
        raise GripInputError(source, f"last row of K must be [0, 0, 1], got {K[2].tolist()}")
    return K


def scale_intrinsics(K: np.ndarray, stride: float) -> np.ndarray:
    """K of a grid downsampled by ``stride`` (DESIGN §3): f/s, (c + 0.5)/s - 0.5."""
    K = np.asarray(K, dtype=np.float64)
    Ks = K.copy()
    Ks[0, 0] = K[0, 0] / stride
    Ks[1, 1] = K[1, 1] / stride
    Ks[0, 1] = K[0, 1] / stride
    Ks[0, 2] = (K[0, 2] + 0.5) / stride - 0.5
    Ks[1, 2] = (K[1, 2] + 0.5) / stride - 0.5
    return Ks


def resize_intrinsics(K: np.ndarray, src_hw: tuple[int, int], dst_hw: tuple[int, int]) -> np.ndarray:
    """K after resizing an image from ``src_hw`` to ``dst_hw`` (pixel-centre aligned, like cv2.resize)."""
    K = np.asarray(K, dtype=np.float64)
    sy = dst_hw[0] / src_hw[0]
    sx = dst_hw[1] / src_hw[1]
    Kr = K.copy()
    Kr[0, 0] *= sx
    Kr[0, 1] *= sx
    Kr[1, 1] *= sy
    Kr[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    Kr[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return Kr


# ----------------------------------------------------------------------------- SE(3)
def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4x4 float64 pose from R (3,3) and t (3,)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def invert_pose(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform: T_a_from_b -> T_b_from_a."""
    T = np.asarray(T, dtype=np.float64)
    R = T[:3, :3]
    t = T[:3, 3]
    return make_pose(R.T, -R.T @ t)


def compose(*poses: np.ndarray) -> np.ndarray:
    """Product of 4x4 transforms, left to right: compose(T_c_from_b, T_b_from_a) = T_c_from_a."""
    out = np.eye(4)
    for T in poses:
        out = out @ np.asarray(T, dtype=np.float64)
    return out


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to points (N,3) -> (N,3), keeping a float input dtype (else float64)."""
    points = np.asarray(points)
    dtype = points.dtype if np.issubdtype(points.dtype, np.floating) else np.float64
    T = np.asarray(T, dtype=np.float64)
    # einsum, not (N,3) @ (3,3): NumPy's matmul path for that shape is ~5x slower here.
    out = np.einsum("ij,nj->ni", T[:3, :3], points.astype(np.float64, copy=False)) + T[:3, 3]
    return out.astype(dtype, copy=False)


def is_rotation(R: np.ndarray, atol: float = 1e-6) -> bool:
    """True when R is a proper rotation (orthonormal, det +1) within ``atol``."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        return False
    return bool(np.allclose(R.T @ R, np.eye(3), atol=atol) and abs(np.linalg.det(R) - 1.0) < atol * 10)


def orthonormalize(R: np.ndarray) -> np.ndarray:
    """Nearest proper rotation to R in the Frobenius norm (SVD projection)."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def validate_pose(T: np.ndarray, source: str = "pose", *, atol: float = 1e-3, fix: bool = True) -> np.ndarray:
    """Check a 4x4 rigid pose; slightly non-orthonormal rotations (within ``atol``) are re-orthonormalised.

    Raises GripInputError for a wrong shape, non-finite values, a bad last row or a non-rotation.
    """
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise GripInputError(source, f"pose must be 4x4, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise GripInputError(source, "pose contains NaN or inf")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise GripInputError(source, f"last row of a pose must be [0, 0, 0, 1], got {T[3].tolist()}")
    R = T[:3, :3]
    if not is_rotation(R, atol=atol):
        raise GripInputError(source, "rotation block is not orthonormal with det +1")
    if fix:
        T = T.copy()
        T[:3, :3] = orthonormalize(R)
    return T


def quaternion_to_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> 3x3 rotation (normalises the input)."""
    q = np.asarray(q_wxyz, dtype=np.float64).reshape(4)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-12:
        raise GripInputError("quaternion", f"cannot normalise quaternion {q.tolist()}")
    w, x, y, z = q / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """3x3 rotation -> unit quaternion (w, x, y, z) with w >= 0 (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def interpolate_pose(T_a: np.ndarray, T_b: np.ndarray, alpha: float) -> np.ndarray:
    """The pose a fraction ``alpha`` of the way from T_a (alpha 0) to T_b (alpha 1), both 4x4: the rotation by
    quaternion slerp, the translation linearly."""
    qa, qb = matrix_to_quaternion(T_a[:3, :3]), matrix_to_quaternion(T_b[:3, :3])
    if qa @ qb < 0:
        qb = -qb
    angle = np.arccos(np.clip(qa @ qb, -1.0, 1.0))
    if angle < 1e-9:
        q = qa
    else:
        q = (np.sin((1 - alpha) * angle) * qa + np.sin(alpha * angle) * qb) / np.sin(angle)
    t = (1 - alpha) * np.asarray(T_a[:3, 3], np.float64) + alpha * np.asarray(T_b[:3, 3], np.float64)
    return make_pose(quaternion_to_matrix(q), t)


def axis_angle_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vector (3,) (axis * angle in radians) -> 3x3 rotation."""
    r = np.asarray(rotvec, dtype=np.float64).reshape(3)
    theta = np.linalg.norm(r)
    if theta < 1e-12:
        return np.eye(3)
    k = r / theta
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * Kx + (1 - np.cos(theta)) * (Kx @ Kx)


AXES = {"x": 0, "y": 1, "z": 2}


def parse_up(spec: object, source: str = "cloud_up") -> np.ndarray:
    """The up direction of a cloud's frame -> unit (3,) float64. ``spec``: an axis name with an optional sign
    ("z", "+y", "-x") or three numbers (a sequence, or a string "a,b,c"); a zero or non-finite vector is an
    error."""
    given = spec
    if isinstance(spec, str):
        text = spec.strip().lower()
        sign, name = (-1.0, text[1:]) if text.startswith("-") else (1.0, text.lstrip("+"))
        if name in AXES:
            v = np.zeros(3)
            v[AXES[name]] = sign
            return v
        spec = text.split(",")
    try:
        v = np.asarray([float(x) for x in spec], dtype=np.float64)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        v = np.zeros(0)
    if v.shape != (3,) or not np.isfinite(v).all() or np.linalg.norm(v) < 1e-9:
        raise GripInputError(source, f"expected an axis (x, +y, -z, ...) or three finite numbers not all 0, "
                             f"got {given!r}", field="cloud_up")  # fmt: skip
    return v / np.linalg.norm(v)


UP_AUTO = "auto"
# the six axis directions "auto" tries, in this order (a tie keeps the earlier): the models' own z-up first,
# then the y-up of OpenGL / ARKit / SUN3D-style frames
AUTO_UPS = ("+z", "-y", "+y", "-z", "+x", "-x")


def is_auto_up(spec: object) -> bool:
    """``cloud_up`` asks for the up axis to be found ("auto", any case)."""
    return isinstance(spec, str) and spec.strip().lower() == UP_AUTO


def up_candidates(spec: object, source: str = "cloud_up") -> list[np.ndarray]:
    """The up directions a registration with ``cloud_up`` = ``spec`` tries: the six axes (:data:`AUTO_UPS`)
    for "auto", else the one :func:`parse_up` gives; each a unit (3,) float64."""
    if is_auto_up(spec):
        return [parse_up(axis) for axis in AUTO_UPS]
    return [parse_up(spec, source)]


def up_rotation(up: np.ndarray) -> np.ndarray:
    """(3, 3) the smallest rotation taking the unit direction ``up`` to +z (180 degrees about x for -z), so
    that a cloud turned by it (p -> R p) stands z-up as the training clouds do."""
    u = np.asarray(up, dtype=np.float64).reshape(3)
    u = u / np.linalg.norm(u)
    z = np.array([0.0, 0.0, 1.0])
    c = float(u @ z)
    if c < -1.0 + 1e-12:
        return np.diag([1.0, -1.0, -1.0])
    v = np.cross(u, z)
    Vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + Vx + (Vx @ Vx) / (1.0 + c)


def turned_pose(T_camera_from_cloud: np.ndarray | None, R: np.ndarray) -> np.ndarray | None:
    """A pose of a cloud's frame as the pose of the same cloud turned by R (p -> R p): T R^T (None stays)."""
    if T_camera_from_cloud is None:
        return None
    return compose(T_camera_from_cloud, make_pose(np.asarray(R, np.float64).T, np.zeros(3)))


def rotation_angle_deg(R: np.ndarray) -> float:
    """Rotation angle of R in degrees (clipped arccos of (trace - 1) / 2)."""
    c = (np.trace(np.asarray(R, dtype=np.float64)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


# ----------------------------------------------------------------------------- projection
def project(points_cam: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project camera-frame points (N,3) -> pixels (N,2) (u, v) and depth z (N,). z <= 0 gives inf pixels."""
    p = np.asarray(points_cam, dtype=np.float64)
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (p @ np.asarray(K, dtype=np.float64).T)[:, :2] / z[:, None]
    uv[z <= 0] = np.inf
    return uv, z


def backproject_depth(depth: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Back-project a depth map (H,W) metres (0 = invalid) -> camera points (M,3) float64 and their
    pixels (M,2) as (u, v) integer coordinates, for the M valid pixels in row-major order."""
    depth = np.asarray(depth)
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    return backproject_pixels(np.stack([u, v], axis=1).astype(np.float64), z, K), np.stack([u, v], axis=1)


def backproject_pixels(pixels: np.ndarray, z: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixels (N,2) (u, v) with depths z (N,) -> camera-frame points (N,3) float64."""
    K = np.asarray(K, dtype=np.float64)
    pixels = np.asarray(pixels, dtype=np.float64)
    z = np.asarray(z, dtype=np.float64)
    x = (pixels[:, 0] - K[0, 2] - K[0, 1] * (pixels[:, 1] - K[1, 2]) / K[1, 1]) / K[0, 0] * z
    y = (pixels[:, 1] - K[1, 2]) / K[1, 1] * z
    return np.stack([x, y, z], axis=1)


def sample_depth_nearest(depth: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """Depth at the nearest pixel centre for each (u, v) (N,2); 0 outside the image or where invalid."""
    H, W = depth.shape
    pixels = np.asarray(pixels, dtype=np.float64)
    u = np.rint(pixels[:, 0])
    v = np.rint(pixels[:, 1])
    ok = np.isfinite(u) & np.isfinite(v) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    out = np.zeros(len(pixels), dtype=np.float64)
    out[ok] = depth[v[ok].astype(np.int64), u[ok].astype(np.int64)]
    return out
