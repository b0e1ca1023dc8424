"""Gaussian feature splatting: the NumPy kernel of ``grip::GaussianSplat`` (DESIGN §4).

One definition, three implementations (this module, ``model.splat`` in torch, the ONNX node run by
``grip.runtime.onnx_split``). For primitives i with centre μ_i (N,3), covariance Σ_i (N,3,3), opacity α_i (N,)
and feature f_i (N,C), seen by a pinhole camera K (3,3) at pose ``T_camera_from_world`` (4,4):

- μ_cam = R μ + t,  Σ_cam = R Σ Rᵀ,  J = [[fx/z, s/z, −(fx·x + s·y)/z²], [0, fy/z, −fy·y/z²]]
  (the exact Jacobian of the projection; with zero skew s = K[0,1] it is DESIGN's J),
  Σ2D = J Σ_cam Jᵀ + eps2d·I,  centre u_i = π(μ_cam; K).
- Primitives with z ≤ near (and degenerate ones: det Σ2D ≤ 0, possible only for a non-PSD Σ with
  eps2d = 0, or a centre projecting to ±inf) contribute nothing: they are masked, never filtered, so
  every shape is static.
- g_i(u) = min(α_i · exp(−½ (u − u_i)ᵀ Σ2D⁻¹ (u − u_i)), alpha_max) at the integer pixel centres
  u = (column, row); no other cutoff.
- Front to back by camera z (stable sort, ties by index): T_i = Π_{j<i} (1 − g_j),
  features(u) = Σ_i T_i g_i f_i,  alpha(u) = 1 − Π_i (1 − g_i).

How the kernel computes it (float64 per primitive, float32 per pixel):
- The quadratic form is split by completing the square in the row direction,
  ½ dᵀ Σ2D⁻¹ d = ½ dx² / σxx + e²,  e = k (dy − β dx),  k = sqrt(σxx / (2 det)),  β = σxy / σxx,
  a sum of two non-negative terms (no cancellation), and e = PY[n, row] + QX[n, col] is separable:
  per primitive only H + 2W numbers are precomputed; log g = min(DX[n, col] − e², log alpha_max)
  with DX = log α − ½ dx² / σxx (−inf for masked primitives and α = 0).
- Pixels are processed in tiles (pixel tiles are independent), so peak memory is bounded by about
  ``2 · N · tile_pixels`` float32 numbers whatever H × W is. Inside a tile the layout is
  (N, pixels): primitives outer, pixels contiguous. The exclusive transmittance is a blocked scan
  along N: a fixed 16-step in-block product, vectorised over all blocks and pixels, then
  ``np.multiply.accumulate`` over the block totals (1/16 of the data), then one multiply by the
  block offsets; weights = T · g and the output tile is one matmul (C, N) @ (N, pixels).
- ``cv2.exp`` / ``cv2.min`` (SIMD) are used for the two elementwise steps where NumPy's float32
  loops are slow on AVX2 machines; results agree with ``np.exp`` to float32 rounding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from grip.errors import GripInputError

NEAR = 0.01
EPS2D = 0.3
ALPHA_MAX = 0.99

_SCAN_BLOCK = 16  # in-block length of the blocked transmittance scan
_TILE_ELEMENTS = 1 << 20  # primitives x pixels per tile (4 MB per float32 buffer)
_COORD_CLIP = 1e15  # |PY|, |QX| are clipped here so float32 never sees inf - inf


# ----------------------------------------------------------------------------- validation
def _as_real(x: object, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """np.asarray(x) checked for a real numeric dtype, the given shape (None = any) and finiteness."""
    arr = np.asarray(x)
    if arr.dtype.kind not in "fiu":
        raise GripInputError(name, f"must be a real numeric array, got dtype {arr.dtype}", field="dtype")
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise GripInputError(name, f"must have shape {want}, got {arr.shape}", field="shape")
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise GripInputError(name, "contains NaN or inf", field="values")
    return arr


@dataclass(frozen=True)
class SplatInputs:
    """Validated inputs: float64 geometry, float32 features (N,C)."""

    means: np.ndarray  # (N,3) float64
    covariances: np.ndarray  # (N,3,3) float64
    opacities: np.ndarray  # (N,) float64
    features: np.ndarray  # (N,C) float32
    K: np.ndarray  # (3,3) float64
    T_camera_from_world: np.ndarray  # (4,4) float64


def validate_splat_inputs(
    means: np.ndarray,
    covariances: np.ndarray,
    opacities: np.ndarray,
    features: np.ndarray,
    K: np.ndarray,
    T_camera_from_world: np.ndarray,
    height: int,
    width: int,
    *,
    near: float = NEAR,
    eps2d: float = EPS2D,
    alpha_max: float = ALPHA_MAX,
) -> SplatInputs:
    """Check shapes, dtypes, finiteness and ranges of the splat inputs; raise GripInputError naming the
    array and the problem. Covariances must be symmetric (to 1e-5 of their largest entry); opacities in
    [0, 1]; K a pinhole matrix with positive focals; the pose's last row [0, 0, 0, 1]."""
    if not isinstance(height, (int, np.integer)) or not isinstance(width, (int, np.integer)):
        raise GripInputError("splat", f"height and width must be integers, got {height!r}, {width!r}")
    if height <= 0 or width <= 0:
        raise GripInputError("splat", f"height and width must be positive, got {height}x{width}")
    for name, val in (("near", near), ("eps2d", eps2d), ("alpha_max", alpha_max)):
        if not isinstance(val, (int, float, np.floating, np.integer)) or not math.isfinite(float(val)):
            raise GripInputError("splat", f"{name} must be a finite number, got {val!r}", field=name)
    if eps2d < 0:
        raise GripInputError("splat", f"eps2d must be >= 0, got {eps2d}", field="eps2d")
    if not 0.0 < alpha_max <= 1.0:
        raise GripInputError("splat", f"alpha_max must be in (0, 1], got {alpha_max}", field="alpha_max")
    m = _as_real(means, "means", (None, 3))
    n = m.shape[0]
    cov = _as_real(covariances, "covariances", (n, 3, 3))
    op = _as_real(opacities, "opacities", (n,))
    feat = _as_real(features, "features", (n, None))
    if feat.shape[1] < 1:
        raise GripInputError("features", "need at least one feature channel (C >= 1)", field="shape")
    Km = _as_real(K, "K", (3, 3)).astype(np.float64)
    if Km[0, 0] <= 0 or Km[1, 1] <= 0:
        raise GripInputError("K", f"focal lengths must be positive, got fx={Km[0, 0]}, fy={Km[1, 1]}")
    if np.abs(Km[2] - (0.0, 0.0, 1.0)).max() > 1e-6:
        raise GripInputError("K", f"last row of K must be [0, 0, 1], got {Km[2].tolist()}")
    T = _as_real(T_camera_from_world, "T_camera_from_world", (4, 4)).astype(np.float64)
    if np.abs(T[3] - (0.0, 0.0, 0.0, 1.0)).max() > 1e-6:
        raise GripInputError("T_camera_from_world", f"last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    cov64 = cov.astype(np.float64)
    if n:
        scale = np.abs(cov64).max(axis=(1, 2))
        asym = np.abs(cov64 - cov64.transpose(0, 2, 1)).max(axis=(1, 2))
        bad = asym > 1e-5 * scale + 1e-30
        if bad.any():
            raise GripInputError(
                "covariances", f"{int(bad.sum())} covariance(s) are not symmetric", field="values"
            )
    op64 = op.astype(np.float64)
    if n and (op64.min() < 0 or op64.max() > 1):
        raise GripInputError("opacities", "opacities must lie in [0, 1]", field="values")
    return SplatInputs(
        means=m.astype(np.float64),
        covariances=cov64,
        opacities=op64,
        features=np.ascontiguousarray(feat, dtype=np.float32),
        K=Km,
        T_camera_from_world=T,
    )


# ----------------------------------------------------------------------------- projection
@dataclass(frozen=True)
class ProjectedGaussians:
    """Per-primitive screen-space quantities (all (N,) float64), in input order."""

    valid: np.ndarray  # bool: z > near and Σ2D non-degenerate
    z: np.ndarray  # camera depth
    u: np.ndarray  # centre column
    v: np.ndarray  # centre row
    sxx: np.ndarray  # Σ2D (eps2d included); set to 1 where not valid
    sxy: np.ndarray
    syy: np.ndarray


def camera_coordinates(means: np.ndarray, T_camera_from_world: np.ndarray) -> np.ndarray:
    """μ_cam = R μ + t for (N,3) float64 means; (N,3). Written out term by term (left to right) so the
    torch version computes bit-identical depths (the front-to-back order must agree)."""
    R = T_camera_from_world[:3, :3]
    t = T_camera_from_world[:3, 3]
    rows = [means[:, 0] * R[r, 0] + means[:, 1] * R[r, 1] + means[:, 2] * R[r, 2] + t[r] for r in range(3)]
    return np.stack(rows, axis=1)


def project_gaussians(
    means: np.ndarray,
    covariances: np.ndarray,
    K: np.ndarray,
    T_camera_from_world: np.ndarray,
    *,
    near: float = NEAR,
    eps2d: float = EPS2D,
) -> ProjectedGaussians:
    """EWA projection of (N,3) means and (N,3,3) covariances (float64) -> ProjectedGaussians."""
    with np.errstate(over="ignore", invalid="ignore"):
        return _project(means, covariances, K, T_camera_from_world, near, eps2d)


def _project(means, covariances, K, T_camera_from_world, near, eps2d) -> ProjectedGaussians:
    R = T_camera_from_world[:3, :3]
    pc = camera_coordinates(means, T_camera_from_world)
    x, y, z = pc[:, 0], pc[:, 1], pc[:, 2]
    valid = z > near
    zs = np.where(valid, z, 1.0)
    fx, s, cx = K[0, 0], K[0, 1], K[0, 2]
    fy, cy = K[1, 1], K[1, 2]
    u = (fx * x + s * y) / zs + cx
    v = fy * y / zs + cy
    n = len(z)
    J = np.zeros((n, 2, 3))
    J[:, 0, 0] = fx / zs
    J[:, 0, 1] = s / zs
    J[:, 0, 2] = -(fx * x + s * y) / zs**2
    J[:, 1, 1] = fy / zs
    J[:, 1, 2] = -fy * y / zs**2
    cov_cam = np.einsum("ij,njk,lk->nil", R, covariances, R)
    cov2 = np.einsum("nij,njk,nlk->nil", J, cov_cam, J)
    sxx = cov2[:, 0, 0] + eps2d
    syy = cov2[:, 1, 1] + eps2d
    sxy = 0.5 * (cov2[:, 0, 1] + cov2[:, 1, 0])
    det = sxx * syy - sxy * sxy
    valid &= (sxx > 0) & (det > 0) & np.isfinite(det) & np.isfinite(u) & np.isfinite(v)
    one = np.ones_like(sxx)
    return ProjectedGaussians(
        valid=valid,
        z=z,
        u=np.where(valid, u, 0.0),
        v=np.where(valid, v, 0.0),
        sxx=np.where(valid, sxx, one),
        sxy=np.where(valid, sxy, 0.0),
        syy=np.where(valid, syy, one),
    )


def depth_order(z: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Front-to-back order (N,) int64: stable argsort of z with masked primitives last."""
    return np.argsort(np.where(valid, z, np.inf), kind="stable")


# ----------------------------------------------------------------------------- kernel
def _separable_terms(
    proj: ProjectedGaussians, opacities: np.ndarray, height: int, width: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PY (N,H), QX (N,W), DX (N,W) float32 with log g = DX[:, col] − (PY[:, row] + QX[:, col])²
    before the alpha_max clamp (see the module docstring). Masked rows: PY = QX = 0, DX = −inf."""
    with np.errstate(over="ignore", divide="ignore"):
        return _separable(proj, opacities, height, width)


def _separable(proj, opacities, height, width) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    det = proj.sxx * proj.syy - proj.sxy**2
    k = np.sqrt(proj.sxx / (2.0 * det))
    beta = proj.sxy / proj.sxx
    rows = np.arange(height, dtype=np.float64)
    cols = np.arange(width, dtype=np.float64)
    dy = rows[None, :] - proj.v[:, None]
    dx = cols[None, :] - proj.u[:, None]
    py = np.clip(k[:, None] * dy, -_COORD_CLIP, _COORD_CLIP)
    qx = np.clip(-(k * beta)[:, None] * dx, -_COORD_CLIP, _COORD_CLIP)
    log_a = np.where(opacities > 0, np.log(np.where(opacities > 0, opacities, 1.0)), -np.inf)
    dxx = log_a[:, None] - 0.5 * dx**2 / proj.sxx[:, None]
    m = ~proj.valid
    py[m] = 0.0
    qx[m] = 0.0
    dxx[m] = -np.inf
    return py.astype(np.float32), qx.astype(np.float32), dxx.astype(np.float32)


def _tiles(height: int, width: int, n: int, tile_elements: int) -> list[tuple[int, int, int, int]]:
    """Pixel tiles (row0, row1, col0, col1) with about ``tile_elements`` primitives x pixels each."""
    per = max(1, tile_elements // max(n, 1))
    if per >= width:
        h = min(height, per // width)
        return [(r, min(height, r + h), 0, width) for r in range(0, height, h)]
    w = per
    return [(r, r + 1, c, min(width, c + w)) for r in range(height) for c in range(0, width, w)]


def _splat_kernel(
    py: np.ndarray,
    qx: np.ndarray,
    dxx: np.ndarray,
    feat_t: np.ndarray,
    height: int,
    width: int,
    alpha_max: float,
    tile_elements: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Composite depth-sorted primitives. py (Np,H), qx/dxx (Np,W), feat_t (C,Np) float32 with Np a
    multiple of the scan block (padding rows masked) -> features (C,H,W), alpha (H,W) float32."""
    n = py.shape[0]
    c = feat_t.shape[0]
    nb = n // _SCAN_BLOCK
    out = np.empty((c, height, width), dtype=np.float32)
    alpha = np.empty((height, width), dtype=np.float32)
    log_amax = math.log(alpha_max)
    tiles = _tiles(height, width, n, _TILE_ELEMENTS if tile_elements is None else tile_elements)
    pmax = max((r1 - r0) * (c1 - c0) for r0, r1, c0, c1 in tiles)
    gbuf = np.empty(n * pmax, dtype=np.float32)
    tbuf = np.empty((n + 1) * pmax, dtype=np.float32)
    one = np.float32(1.0)
    for r0, r1, c0, c1 in tiles:
        h, w = r1 - r0, c1 - c0
        p = h * w
        g3 = gbuf[: n * p].reshape(n, h, w)
        np.add(py[:, r0:r1, None], qx[:, None, c0:c1], out=g3)  # e
        np.square(g3, out=g3)
        np.subtract(dxx[:, None, c0:c1], g3, out=g3)  # log(α) − power
        g = g3.reshape(n, p)
        cv2.min(g, log_amax, g)
        cv2.exp(g, g)  # g = min(α exp(−power), alpha_max)
        t = tbuf[: (n + 1) * p].reshape(n + 1, p)  # t[i] = Π_{j<i} (1 − g_j)
        t[0] = one
        np.subtract(one, g, out=t[1:])
        blocks = t[1:].reshape(nb, _SCAN_BLOCK, p)
        for k in range(1, _SCAN_BLOCK):  # in-block inclusive products, all blocks at once
            np.multiply(blocks[:, k], blocks[:, k - 1], out=blocks[:, k])
        if nb > 1:
            offsets = np.multiply.accumulate(blocks[:, -1], axis=0)
            np.multiply(blocks[1:], offsets[:-1, None, :], out=blocks[1:])
        np.multiply(t[:n], g, out=g)  # weights T_i g_i
        out[:, r0:r1, c0:c1] = (feat_t @ g).reshape(c, h, w)
        np.subtract(one, t[n].reshape(h, w), out=alpha[r0:r1, c0:c1])
    return out, alpha


def gaussian_splat(
    means: np.ndarray,
    covariances: np.ndarray,
    opacities: np.ndarray,
    features: np.ndarray,
    K: np.ndarray,
    T_camera_from_world: np.ndarray,
    height: int,
    width: int,
    *,
    near: float = NEAR,
    eps2d: float = EPS2D,
    alpha_max: float = ALPHA_MAX,
) -> tuple[np.ndarray, np.ndarray]:
    """Splat N Gaussians into an H x W grid (DESIGN §4).

    means (N,3), covariances (N,3,3), opacities (N,) in [0, 1], features (N,C), K (3,3),
    T_camera_from_world (4,4) -> (features (C,H,W) float32, alpha (H,W) float32).
    Raises GripInputError for wrong shapes or dtypes, NaN/inf, asymmetric covariances, opacities
    outside [0, 1], a bad K or pose, or bad attributes.
    """
    x = validate_splat_inputs(
        means, covariances, opacities, features, K, T_camera_from_world, height, width,
        near=near, eps2d=eps2d, alpha_max=alpha_max,
    )  # fmt: skip
    height, width = int(height), int(width)
    n, c = x.features.shape
    proj = project_gaussians(x.means, x.covariances, x.K, x.T_camera_from_world, near=near, eps2d=eps2d)
    if n == 0 or not proj.valid.any():
        return np.zeros((c, height, width), np.float32), np.zeros((height, width), np.float32)
    py, qx, dxx = _separable_terms(proj, x.opacities, height, width)
    order = depth_order(proj.z, proj.valid)
    n_pad = -(-n // _SCAN_BLOCK) * _SCAN_BLOCK
    py_s = np.zeros((n_pad, height), np.float32)
    qx_s = np.zeros((n_pad, width), np.float32)
    dxx_s = np.full((n_pad, width), -np.inf, np.float32)
    feat_t = np.zeros((c, n_pad), np.float32)
    py_s[:n] = py[order]
    qx_s[:n] = qx[order]
    dxx_s[:n] = dxx[order]
    feat_t[:, :n] = x.features[order].T
    return _splat_kernel(py_s, qx_s, dxx_s, feat_t, height, width, float(alpha_max))


# ----------------------------------------------------------------------------- oracle (tests only)
def gaussian_splat_reference_loop(
    means: np.ndarray,
    covariances: np.ndarray,
    opacities: np.ndarray,
    features: np.ndarray,
    K: np.ndarray,
    T_camera_from_world: np.ndarray,
    height: int,
    width: int,
    *,
    near: float = NEAR,
    eps2d: float = EPS2D,
    alpha_max: float = ALPHA_MAX,
) -> tuple[np.ndarray, np.ndarray]:
    """The definition, literally, in float64 with a Python loop over pixels and primitives.

    Slow on purpose (tests use it as the oracle on small inputs); returns float64 (C,H,W), (H,W).
    """
    means = np.asarray(means, np.float64)
    covariances = np.asarray(covariances, np.float64)
    opacities = np.asarray(opacities, np.float64)
    features = np.asarray(features, np.float64)
    K = np.asarray(K, np.float64)
    T = np.asarray(T_camera_from_world, np.float64)
    R, t = T[:3, :3], T[:3, 3]
    fx, s, fy = K[0, 0], K[0, 1], K[1, 1]
    prims = []
    for i in range(len(means)):
        x, y, z = R @ means[i] + t
        if not z > near:
            continue
        cov_cam = R @ covariances[i] @ R.T
        J = np.array([[fx / z, s / z, -(fx * x + s * y) / z**2], [0.0, fy / z, -fy * y / z**2]])
        cov2 = J @ cov_cam @ J.T + eps2d * np.eye(2)
        if cov2[0, 0] <= 0 or np.linalg.det(cov2) <= 0:
            continue  # degenerate (only for a non-PSD covariance with eps2d = 0)
        centre = (K @ np.array([x, y, z]))[:2] / z
        prims.append((z, i, centre, np.linalg.inv(cov2)))
    prims.sort(key=lambda p: (p[0], p[1]))  # front to back, ties by index
    out = np.zeros((features.shape[1], height, width))
    alpha = np.zeros((height, width))
    for row in range(height):
        for col in range(width):
            transmittance = 1.0
            for _, i, centre, inv in prims:
                d = np.array([col, row], dtype=np.float64) - centre
                g = min(opacities[i] * math.exp(-0.5 * d @ inv @ d), alpha_max)
                out[:, row, col] += transmittance * g * features[i]
                transmittance *= 1.0 - g
            alpha[row, col] = 1.0 - transmittance
    return out, alpha


# ----------------------------------------------------------------------------- hard projection
def hard_projection(
    means: np.ndarray,
    covariances: np.ndarray,
    opacities: np.ndarray,
    features: np.ndarray,
    K: np.ndarray,
    T_camera_from_world: np.ndarray,
    height: int,
    width: int,
    *,
    near: float = NEAR,
    eps2d: float = EPS2D,
    alpha_max: float = ALPHA_MAX,
) -> tuple[np.ndarray, np.ndarray]:
    """Ablation: each primitive with z > near writes its feature to the one pixel its centre rounds to
    (np.rint); the nearest primitive wins (ties: lower index). Same inputs and outputs as
    ``gaussian_splat``; covariances, opacities, eps2d and alpha_max are validated but not used.
    alpha = 1 where a primitive wrote, else 0."""
    x = validate_splat_inputs(
        means, covariances, opacities, features, K, T_camera_from_world, height, width,
        near=near, eps2d=eps2d, alpha_max=alpha_max,
    )  # fmt: skip
    height, width = int(height), int(width)
    n, c = x.features.shape
    out = np.zeros((c, height * width), np.float32)
    alpha = np.zeros(height * width, np.float32)
    if n:
        pc = camera_coordinates(x.means, x.T_camera_from_world)
        valid = pc[:, 2] > near
        zs = np.where(valid, pc[:, 2], 1.0)
        Km = x.K
        col = np.rint((Km[0, 0] * pc[:, 0] + Km[0, 1] * pc[:, 1]) / zs + Km[0, 2])
        row = np.rint(Km[1, 1] * pc[:, 1] / zs + Km[1, 2])
        inside = valid & (col >= 0) & (col < width) & (row >= 0) & (row < height)
        order = depth_order(pc[:, 2], valid)
        rank = np.empty(n, np.int64)
        rank[order] = np.arange(n)
        pix = (np.where(inside, row, 0) * width + np.where(inside, col, 0)).astype(np.int64)
        winner = np.full(height * width, n, np.int64)
        np.minimum.at(winner, pix[inside], rank[inside])
        written = winner < n
        out[:, written] = x.features[order[winner[written]]].T
        alpha[written] = 1.0
    return out.reshape(c, height, width), alpha.reshape(height, width)


# ----------------------------------------------------------------------------- seeded inputs
def random_splat_inputs(
    n: int,
    c: int,
    height: int,
    width: int,
    *,
    seed: int = 0,
    depth: tuple[float, float] = (1.0, 4.0),
    scale: tuple[float, float] = (0.02, 0.2),
    spread: float = 0.1,
    K: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Seeded splat inputs for tests and benchmarks (keyword names as ``gaussian_splat``).

    N centres at camera depths U(depth) whose projections fall up to ``spread`` x the image size
    beyond its borders, anisotropic covariances (random rotations, per-axis scales U(scale) m),
    opacities U(0.05, 0.99), N(0,1) features (N,C), a random pose; K defaults to 7-Scenes intrinsics
    resized from 480x640 to the grid. float32 arrays; K and T_camera_from_world float64."""
    from grip.geometry import K_7SCENES, axis_angle_to_matrix, invert_pose, make_pose, resize_intrinsics

    rng = np.random.default_rng(seed)
    K = resize_intrinsics(K_7SCENES, (480, 640), (height, width)) if K is None else np.asarray(K, np.float64)
    T_camera_from_world = make_pose(axis_angle_to_matrix(rng.normal(size=3) * 0.2), rng.normal(size=3) * 0.3)
    z = rng.uniform(depth[0], depth[1], n)
    uv = rng.uniform(-spread, 1.0 + spread, (n, 2)) * (width, height)
    y = (uv[:, 1] - K[1, 2]) / K[1, 1] * z
    x = (uv[:, 0] - K[0, 2] - K[0, 1] * y / z) / K[0, 0] * z
    T_world_from_camera = invert_pose(T_camera_from_world)
    pc = np.stack([x, y, z], axis=1)
    means = pc @ T_world_from_camera[:3, :3].T + T_world_from_camera[:3, 3]
    q = rotation_from_6d(rng.normal(size=(n, 6)))
    s2 = rng.uniform(scale[0], scale[1], (n, 3)) ** 2
    cov = np.einsum("nij,nj,nkj->nik", q, s2, q)
    cov = 0.5 * (cov + cov.transpose(0, 2, 1))
    return {
        "means": means.astype(np.float32),
        "covariances": cov.astype(np.float32),
        "opacities": rng.uniform(0.05, 0.99, n).astype(np.float32),
        "features": rng.normal(size=(n, c)).astype(np.float32),
        "K": K,
        "T_camera_from_world": T_camera_from_world,
    }


# ----------------------------------------------------------------------------- parameterisation
def softplus(x: np.ndarray) -> np.ndarray:
    """log(1 + exp(x)), overflow-free."""
    return np.logaddexp(0.0, x)


def rotation_from_6d(rot6d: np.ndarray) -> np.ndarray:
    """6D rotation (Zhou et al. 2019) (...,6) -> (...,3,3) by Gram–Schmidt: b1 = a1/|a1|,
    b2 = normalise(a2 − (b1·a2) b1), b3 = b1 × b2; the b's are the matrix's columns."""
    r = np.asarray(rot6d, dtype=np.float64)
    a1, a2 = r[..., :3], r[..., 3:]
    b1 = a1 / np.maximum(np.linalg.norm(a1, axis=-1, keepdims=True), 1e-12)
    b2 = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    b2 = b2 / np.maximum(np.linalg.norm(b2, axis=-1, keepdims=True), 1e-12)
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-1)


def covariance_from_6d(rot6d: np.ndarray, scale_logits: np.ndarray) -> np.ndarray:
    """Σ = Q Λ Λᵀ Qᵀ with Q = rotation_from_6d(rot6d (N,6)) and Λ = diag(softplus(scale_logits (N,3)));
    returns (N,3,3) float64."""
    q = rotation_from_6d(rot6d)
    s2 = softplus(np.asarray(scale_logits, dtype=np.float64)) ** 2
    return np.einsum("nij,nj,nkj->nik", q, s2, q)
