"""Gaussian feature splatting in torch: the differentiable function, the ``grip::gaussian_splat``
custom op (fake + autograd registered), hard projection and the covariance parameterisation.

The definition is DESIGN §4 (see ``grip.splat`` for the formulas); this file computes the same thing
with the same numerical recipe: per-primitive geometry in float64, per-pixel work in the features'
dtype, the quadratic form split as ½ dx²/σxx + (PY[row] + QX[col])², front-to-back order by a
stable argsort of the camera depth (masked primitives last), masked (never filtered) primitives so
shapes stay static. The per-pixel layout is (H, W, N) with the transmittance a cumprod over the
contiguous N axis.

Importing this module registers ``torch.ops.grip.gaussian_splat``; the registration is the module's
only side effect. The backward re-runs ``splat_function`` under ``torch.enable_grad`` and asks
autograd, so the op itself keeps only its inputs alive between forward and backward.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torch.nn import functional as F

NEAR = 0.01
EPS2D = 0.3
ALPHA_MAX = 0.99
_COORD_CLIP = 1e15  # as grip.splat: keeps float32 away from inf - inf


# ----------------------------------------------------------------------------- plain function
def _camera_coordinates(means: Tensor, T: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """x, y, z (N,) float64 of R μ + t, term by term as grip.splat.camera_coordinates (same bits)."""
    R, t = T[:3, :3], T[:3, 3]
    x, y, z = (means[:, 0] * R[r, 0] + means[:, 1] * R[r, 1] + means[:, 2] * R[r, 2] + t[r] for r in range(3))
    return x, y, z


def _project(
    means: Tensor, covariances: Tensor, opacities: Tensor, K: Tensor, T: Tensor, height: int, width: int,
    near: float, eps2d: float,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:  # fmt: skip
    """float64 geometry -> (py (N,H), qx (N,W), amp (N,W), z (N,), valid (N,)) with
    g = min(amp[:, col] · exp(−(py[:, row] + qx[:, col])²), alpha_max); masked rows have amp = 0."""
    x, y, z = _camera_coordinates(means, T)
    valid = z > near
    zs = torch.where(valid, z, torch.ones_like(z))
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    zero = torch.zeros_like(zs)
    J = torch.stack(
        [
            torch.stack([fx / zs, s / zs, -(fx * x + s * y) / zs**2], dim=-1),
            torch.stack([zero, fy / zs, -fy * y / zs**2], dim=-1),
        ],
        dim=1,
    )  # (N,2,3)
    R = T[:3, :3]
    cov_cam = R @ covariances @ R.T
    cov2 = J @ cov_cam @ J.transpose(1, 2)
    sxx = cov2[:, 0, 0] + eps2d
    syy = cov2[:, 1, 1] + eps2d
    sxy = 0.5 * (cov2[:, 0, 1] + cov2[:, 1, 0])
    det = sxx * syy - sxy * sxy
    u = (fx * x + s * y) / zs + cx
    v = fy * y / zs + cy
    valid = valid & (sxx > 0) & (det > 0) & torch.isfinite(det) & torch.isfinite(u) & torch.isfinite(v)
    one = torch.ones_like(sxx)
    sxx = torch.where(valid, sxx, one)
    syy = torch.where(valid, syy, one)
    sxy = torch.where(valid, sxy, torch.zeros_like(sxy))
    det = sxx * syy - sxy * sxy
    u = torch.where(valid, u, zero)
    v = torch.where(valid, v, zero)
    k = torch.sqrt(sxx / (2.0 * det))
    beta = sxy / sxx
    rows = torch.arange(height, dtype=torch.float64, device=means.device)
    cols = torch.arange(width, dtype=torch.float64, device=means.device)
    dy = rows[None, :] - v[:, None]
    dx = cols[None, :] - u[:, None]
    py = (k[:, None] * dy).clamp(-_COORD_CLIP, _COORD_CLIP)
    qx = (-(k * beta)[:, None] * dx).clamp(-_COORD_CLIP, _COORD_CLIP)
    amp = opacities[:, None] * torch.exp(-0.5 * dx**2 / sxx[:, None])
    amp = torch.where(valid[:, None], amp, torch.zeros_like(amp))
    return py, qx, amp, z, valid


def splat_function(
    means: Tensor,
    covariances: Tensor,
    opacities: Tensor,
    features: Tensor,
    K: Tensor,
    T_camera_from_world: Tensor,
    height: int,
    width: int,
    near: float = NEAR,
    eps2d: float = EPS2D,
    alpha_max: float = ALPHA_MAX,
) -> tuple[Tensor, Tensor]:
    """The splat as a plain differentiable torch function (no custom op).

    means (N,3), covariances (N,3,3), opacities (N,), features (N,C), K (3,3), T (4,4) ->
    (features (C,H,W), alpha (H,W)) in features' dtype. Differentiable in every tensor input.
    """
    dtype = features.dtype
    n, c = features.shape
    f64 = torch.float64
    py, qx, amp, z, valid = _project(
        means.to(f64), covariances.to(f64), opacities.to(f64), K.to(f64), T_camera_from_world.to(f64),
        height, width, near, eps2d,
    )  # fmt: skip
    key = torch.where(valid, z, torch.full_like(z, float("inf")))
    order = torch.argsort(key, stable=True)
    py = py[order].to(dtype).T  # (H,N)
    qx = qx[order].to(dtype).T  # (W,N)
    amp = amp[order].to(dtype).T  # (W,N)
    feat = features[order]  # (N,C)
    e = py[:, None, :] + qx[None, :, :]  # (H,W,N)
    g = (amp[None] * torch.exp(-(e * e))).clamp(max=alpha_max)
    ones = g.new_ones(height, width, 1)
    trans = torch.cumprod(torch.cat([ones, 1.0 - g], dim=-1), dim=-1)  # (H,W,N+1): T_i, then Π all
    weights = (trans[..., :n] * g).reshape(height * width, n)
    out = (feat.T @ weights.T).reshape(c, height, width)
    alpha = 1.0 - trans[..., n]
    return out, alpha


# ----------------------------------------------------------------------------- custom op
@torch.library.custom_op("grip::gaussian_splat", mutates_args=())
def gaussian_splat(
    means: Tensor,
    covariances: Tensor,
    opacities: Tensor,
    features: Tensor,
    K: Tensor,
    T_camera_from_world: Tensor,
    height: int,
    width: int,
    near: float = 0.01,
    eps2d: float = 0.3,
    alpha_max: float = 0.99,
) -> tuple[Tensor, Tensor]:
    """``grip::gaussian_splat``: splat_function as one opaque op (exported as grip::GaussianSplat)."""
    with torch.no_grad():
        out, alpha = splat_function(
            means, covariances, opacities, features, K, T_camera_from_world, height, width,
            near, eps2d, alpha_max,
        )  # fmt: skip
    return out.contiguous(), alpha.contiguous()


@gaussian_splat.register_fake
def _gaussian_splat_fake(means, covariances, opacities, features, K, T_camera_from_world, height, width,
                         near=0.01, eps2d=0.3, alpha_max=0.99):  # fmt: skip
    c = features.shape[1]
    return features.new_empty((c, height, width)), features.new_empty((height, width))


def _setup_context(ctx, inputs, output) -> None:
    ctx.save_for_backward(*inputs[:6])
    ctx.attrs = tuple(inputs[6:])


def _backward(ctx, grad_features, grad_alpha):
    saved = ctx.saved_tensors
    feats = saved[3]
    c = feats.shape[1]
    height, width = ctx.attrs[0], ctx.attrs[1]
    if grad_features is None:
        grad_features = feats.new_zeros((c, height, width))
    if grad_alpha is None:
        grad_alpha = feats.new_zeros((height, width))
    need = ctx.needs_input_grad
    inputs = [t.detach().requires_grad_(bool(need[i])) for i, t in enumerate(saved)]
    wrt = [t for t in inputs if t.requires_grad]
    with torch.enable_grad():
        out, alpha = splat_function(*inputs, *ctx.attrs)
        pairs = [(o, g) for o, g in ((out, grad_features), (alpha, grad_alpha)) if o.requires_grad]
        outs, grad_outs = [p[0] for p in pairs], [p[1] for p in pairs]
        got = iter(torch.autograd.grad(outs, wrt, grad_outs, allow_unused=True))
    grads = [next(got) if t.requires_grad else None for t in inputs]
    grads = [torch.zeros_like(t) if (g is None and t.requires_grad) else g for g, t in zip(grads, inputs)]
    return (*grads, None, None, None, None, None)


gaussian_splat.register_autograd(_backward, setup_context=_setup_context)


# ----------------------------------------------------------------------------- hard projection
def hard_projection(
    means: Tensor,
    covariances: Tensor,
    opacities: Tensor,
    features: Tensor,
    K: Tensor,
    T_camera_from_world: Tensor,
    height: int,
    width: int,
    near: float = NEAR,
    eps2d: float = EPS2D,
    alpha_max: float = ALPHA_MAX,
) -> tuple[Tensor, Tensor]:
    """Ablation (as grip.splat.hard_projection): each primitive with z > near writes its feature to the
    pixel its centre rounds to (torch.round, half to even); nearest wins, ties by lower index;
    alpha = 1 where written. Covariances, opacities, eps2d, alpha_max are not used. Differentiable in
    features."""
    n, c = features.shape
    hw = height * width
    if n == 0:
        return features.new_zeros((c, height, width)), features.new_zeros((height, width))
    f64 = torch.float64
    Kd, Td = K.detach().to(f64), T_camera_from_world.detach().to(f64)
    x, y, z = _camera_coordinates(means.detach().to(f64), Td)
    valid = z > near
    zs = torch.where(valid, z, torch.ones_like(z))
    col = torch.round((Kd[0, 0] * x + Kd[0, 1] * y) / zs + Kd[0, 2])
    row = torch.round(Kd[1, 1] * y / zs + Kd[1, 2])
    inside = valid & (col >= 0) & (col < width) & (row >= 0) & (row < height)
    order = torch.argsort(torch.where(valid, z, torch.full_like(z, float("inf"))), stable=True)
    rank = torch.empty_like(order).scatter_(0, order, torch.arange(n, device=order.device))
    pix = torch.where(inside, row * width + col, torch.zeros_like(row)).long()
    src = torch.where(inside, rank, torch.full_like(rank, n))
    winner = torch.full((hw,), n, dtype=torch.long, device=features.device)
    winner = winner.scatter_reduce(0, pix, src, reduce="amin", include_self=True)
    written = winner < n
    prim = order[winner.clamp(max=n - 1)]
    out = features[prim].T * written.to(features.dtype)
    return out.reshape(c, height, width), written.to(features.dtype).reshape(height, width)


# ----------------------------------------------------------------------------- parameterisation
def rotation_from_6d(rot6d: Tensor) -> Tensor:
    """6D rotation (Zhou et al. 2019) (...,6) -> (...,3,3), Gram–Schmidt; b1, b2, b3 are the columns
    (as grip.splat.rotation_from_6d)."""
    a1, a2 = rot6d[..., :3], rot6d[..., 3:]
    b1 = F.normalize(a1, dim=-1, eps=1e-12)
    b2 = F.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1, eps=1e-12)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def covariance_from_6d(rot6d: Tensor, scale_logits: Tensor) -> Tensor:
    """Σ = Q Λ Λᵀ Qᵀ, Q = rotation_from_6d(rot6d (N,6)), Λ = diag(softplus(scale_logits (N,3))) -> (N,3,3)."""
    q = rotation_from_6d(rot6d)
    s2 = F.softplus(scale_logits) ** 2
    return (q * s2[..., None, :]) @ q.transpose(-1, -2)
