"""Non-linear pose refinement on SE(3): Levenberg–Marquardt with an analytic Jacobian, in NumPy.

The pose is updated by a left perturbation, T <- Exp(xi) T with xi = (omega, v) in se(3), so that a
camera-frame point p = R x + t moves by dp = omega x p + v. The cost is a sum over correspondences of
rho(w_i |r_i|) with r_i the reprojection residual in pixels, w_i an optional per-point confidence and
rho the half square, a Huber function (``huber_delta``) or a half square truncated at ``truncate_px``
(MSAC; points beyond it do not pull). Everything is vectorised over the points: one iteration is one
pass of (N,) array operations (residuals, robust weights and the 6x6 normal equations together) and a
6x6 solve; the cost at a trial pose comes from the same pass that linearises there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MIN_DEPTH = 1e-6


def so3_exp(omega: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) -> rotation matrix (3,3) (Rodrigues; second-order series near zero)."""
    wx, wy, wz = (float(c) for c in omega)
    th2 = wx * wx + wy * wy + wz * wz
    if th2 < 1e-16:
        a, b = 1.0, 0.5
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    return _rodrigues(wx, wy, wz, a, b)


def _rodrigues(wx: float, wy: float, wz: float, a: float, b: float) -> np.ndarray:
    """I + a W + b W^2 for W = [w]x, written out (scalar Python arithmetic is cheaper than 3x3 NumPy)."""
    xx, yy, zz, xy, xz, yz = wx * wx, wy * wy, wz * wz, wx * wy, wx * wz, wy * wz
    return np.array(
        [
            [1.0 - b * (yy + zz), -a * wz + b * xy, a * wy + b * xz],
            [a * wz + b * xy, 1.0 - b * (xx + zz), -a * wx + b * yz],
            [-a * wy + b * xz, a * wx + b * yz, 1.0 - b * (xx + yy)],
        ]
    )


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """Twist xi = (omega (3,), v (3,)) -> 4x4 rigid transform Exp(xi) = [R(omega), V(omega) v].

    R = I + a W + b W^2 and V = I + b W + c W^2 with W = [omega]x, theta = |omega|,
    a = sin(theta) / theta, b = (1 - cos(theta)) / theta^2, c = (theta - sin(theta)) / theta^3
    (series values near zero); written with Python floats, which is cheaper than 3x3 NumPy algebra.
    """
    wx, wy, wz, vx, vy, vz = (float(c) for c in xi)
    th2 = wx * wx + wy * wy + wz * wz
    if th2 < 1e-16:
        a, b, c = 1.0, 0.5, 1.0 / 6.0
    else:
        th = math.sqrt(th2)
        a, b, c = math.sin(th) / th, (1.0 - math.cos(th)) / th2, (th - math.sin(th)) / (th2 * th)
    xx, yy, zz, xy, xz, yz = wx * wx, wy * wy, wz * wz, wx * wy, wx * wz, wy * wz
    # W v and W^2 v
    wv = (wy * vz - wz * vy, wz * vx - wx * vz, wx * vy - wy * vx)
    wwv = (wy * wv[2] - wz * wv[1], wz * wv[0] - wx * wv[2], wx * wv[1] - wy * wv[0])
    return np.array(
        [
            [1.0 - b * (yy + zz), -a * wz + b * xy, a * wy + b * xz, vx + b * wv[0] + c * wwv[0]],
            [a * wz + b * xy, 1.0 - b * (xx + zz), -a * wx + b * yz, vy + b * wv[1] + c * wwv[1]],
            [-a * wy + b * xz, a * wx + b * yz, 1.0 - b * (xx + yy), vz + b * wv[2] + c * wwv[2]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def reprojection_sq(T: np.ndarray, points: np.ndarray, pixels: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Squared reprojection errors (N,) in px^2 of ``points`` (N,3) under T (4,4); pixels (N,2).

    Points with depth <= 1e-6 (behind or at the camera) get an infinite error.
    """
    p = points @ T[:3, :3].T + T[:3, 3]
    z = p[:, 2]
    valid = z > MIN_DEPTH
    iz = 1.0 / np.where(valid, z, 1.0)
    u = (K[0, 0] * p[:, 0] + K[0, 1] * p[:, 1]) * iz + (K[0, 2] - pixels[:, 0])
    v = K[1, 1] * p[:, 1] * iz + (K[1, 2] - pixels[:, 1])
    e2 = u * u + v * v
    e2[~valid] = np.inf
    return e2


@dataclass(frozen=True)
class RefineInfo:
    """What one LM run did: iterations (linearisations), final and initial cost, convergence."""

    iterations: int
    cost: float
    initial_cost: float
    converged: bool


class _Problem:
    """Points in (3,N) layout with the pixel offsets folded into per-point constants."""

    def __init__(self, points: np.ndarray, pixels: np.ndarray, K: np.ndarray, weights: np.ndarray | None):
        self.XT = np.ascontiguousarray(points.T, dtype=np.float64)
        self.fx, self.s, self.fy = float(K[0, 0]), float(K[0, 1]), float(K[1, 1])
        self.cu = K[0, 2] - pixels[:, 0]
        self.cv = K[1, 2] - pixels[:, 1]
        self.w2 = None if weights is None else np.asarray(weights, dtype=np.float64) ** 2

    def linearise(
        self, T: np.ndarray, huber_delta: float | None, truncate_sq: float | None, jacobian: bool = True
    ) -> tuple[float, np.ndarray | None, np.ndarray | None]:
        """Robust cost at T and, if ``jacobian``, the IRLS normal equations H (6,6), g (6,)."""
        p = T[:3, :3] @ self.XT + T[:3, 3:4]
        x, y, z = p[0], p[1], p[2]
        valid = z > MIN_DEPTH
        n_bad = len(z) - int(np.count_nonzero(valid))
        iz = 1.0 / (np.where(valid, z, 1.0) if n_bad else z)
        xn = x * iz
        yn = y * iz
        fx, s, fy = self.fx, self.s, self.fy
        ru = fx * xn + self.cu
        if s != 0.0:
            ru += s * yn
        rv = fy * yn + self.cv
        e2 = ru * ru + rv * rv
        w2 = self.w2
        # IRLS weight wt (None = all ones) and the cost
        wt: np.ndarray | None
        if truncate_sq is not None:
            inl = e2 < truncate_sq
            if n_bad:
                inl &= valid
            wt = inl.astype(np.float64) if w2 is None else np.where(inl, w2, 0.0)
            cost_i = np.where(inl, e2, truncate_sq)
            cost = 0.5 * float(cost_i.sum() if w2 is None else cost_i @ w2)
        elif huber_delta is None:
            we2 = e2 if w2 is None else e2 * w2
            if n_bad:
                wt = valid.astype(np.float64) if w2 is None else np.where(valid, w2, 0.0)
                cost = 0.5 * float(we2[valid].sum())
            else:
                wt = w2
                cost = 0.5 * float(we2.sum())
        else:
            we2 = e2 if w2 is None else e2 * w2
            d = float(huber_delta)
            en = np.sqrt(we2)
            quad = en <= d
            cost_i = np.where(quad, 0.5 * we2, d * en - 0.5 * d * d)
            h = np.where(quad, 1.0, d / np.maximum(en, 1e-300))
            wt = h if w2 is None else h * w2
            if n_bad:
                wt = np.where(valid, wt, 0.0)
                cost = float(cost_i[valid].sum())
            else:
                cost = float(cost_i.sum())
        if n_bad and truncate_sq is None:
            cost += (
                0.5e12 * n_bad
            )  # a point behind the camera: a constant, large enough to refuse steps there
        if not jacobian:
            return cost, None, None
        sw = None
        if wt is not None:
            active = wt > 0
            if int(np.count_nonzero(active)) < 0.75 * len(wt):  # only points that pull enter the Jacobian
                idx = np.flatnonzero(active)
                x, y, iz, xn, yn, ru, rv, wt = (a.take(idx) for a in (x, y, iz, xn, yn, ru, rv, wt))
            sw = np.sqrt(wt)
        # d(u)/dp = (A, S, C), d(v)/dp = (0, D, E); d(res)/d(omega) = p x d(res)/dp
        A = fx * iz
        D = fy * iz
        C = -A * xn if s == 0.0 else -(fx * xn + s * yn) * iz
        E = -D * yn
        J = np.empty((2, 6, len(x)))
        J[0, 0] = y * C
        J[0, 1] = fx - x * C
        J[0, 2] = -y * A
        J[0, 3] = A
        J[0, 4] = 0.0
        J[0, 5] = C
        if s != 0.0:
            S = s * iz
            J[0, 0] -= s
            J[0, 2] += x * S
            J[0, 4] = S
        J[1, 0] = y * E - fy
        J[1, 1] = -x * E
        J[1, 2] = x * D
        J[1, 3] = 0.0
        J[1, 4] = D
        J[1, 5] = E
        if sw is not None:
            J *= sw  # rows of sqrt(w) J: H = sum w J^T J, g = sum w J^T r
            ru = sw * ru
            rv = sw * rv
        H = J[0] @ J[0].T + J[1] @ J[1].T
        g = J[0] @ ru + J[1] @ rv
        return cost, H, g


def lm_refine(
    T: np.ndarray,
    points: np.ndarray,
    pixels: np.ndarray,
    K: np.ndarray,
    *,
    weights: np.ndarray | None = None,
    huber_delta: float | None = None,
    truncate_px: float | None = None,
    iterations: int = 10,
    lam: float = 1e-3,
    step_tol: float = 1e-9,
    cost_tol: float = 1e-7,
) -> tuple[np.ndarray, RefineInfo]:
    """Levenberg–Marquardt on SE(3) from T (4,4); points (N,3), pixels (N,2), K (3,3), weights (N,) >= 0.

    Cost: sum_i rho(w_i |r_i|), rho = Huber(``huber_delta``) or the half square, truncated at
    ``truncate_px`` when given; points at or behind the camera count as a constant. ``iterations``
    bounds the number of linearisations (trial poses); a rejected trial raises the damping and solves
    again from the last accepted linearisation. It stops when a step is below ``step_tol`` or lowers
    the cost by less than ``cost_tol`` (relative). Returns the refined pose and a RefineInfo.
    """
    prob = _Problem(points, pixels, K, weights)
    tsq = None if truncate_px is None else float(truncate_px) ** 2
    T = np.array(T, dtype=np.float64)
    cost, H, g = prob.linearise(T, huber_delta, tsq)
    initial = cost
    converged = False
    it = 0
    while it < iterations:
        assert H is not None and g is not None
        h_abs = float(np.abs(H).sum())
        if not math.isfinite(h_abs) or h_abs == 0.0:
            break
        Hd = H.copy()
        Hd.flat[::7] += lam * np.maximum(H.flat[::7], 1e-9)  # damping on the diagonal
        try:
            step = -np.linalg.solve(Hd, g)
        except np.linalg.LinAlgError:
            lam *= 10.0
            it += 1
            continue
        T_new = se3_exp(step) @ T
        it += 1
        c_new, H_new, g_new = prob.linearise(T_new, huber_delta, tsq)
        if c_new <= cost:
            small = float(np.abs(step).max()) < step_tol or (cost - c_new) <= cost_tol * cost
            T, cost, H, g = T_new, c_new, H_new, g_new
            lam = max(lam * 0.1, 1e-9)
            if small:
                converged = True
                break
        else:
            lam *= 10.0
            if lam > 1e8:
                converged = True
                break
    return T, RefineInfo(iterations=it, cost=cost, initial_cost=initial, converged=converged)
