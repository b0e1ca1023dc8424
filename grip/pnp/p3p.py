"""A batched minimal P3P solver (Lambda Twist, Persson & Nordberg, ECCV 2018) in NumPy.

One call solves B minimal problems at once with array operations only: no Python loop over samples,
so the cost per sample is a few microseconds instead of the ~25 µs of one ``cv2.solveP3P`` call.
Each problem has up to four solutions; they come back in fixed-size arrays with a validity mask.

Notation (per problem): bearings y_i (unit vectors in the camera frame), cloud points x_i, depths
lambda_i with lambda_i y_i = R x_i + t. With a_ij = |x_i - x_j|^2 and b_ij = y_i . y_j the constraints
lambda_i^2 + lambda_j^2 - 2 b_ij lambda_i lambda_j = a_ij give two homogeneous quadratic forms D1, D2 in
lambda; a root gamma of the cubic det(D1 + gamma D2) = 0 makes D0 = D1 + gamma D2 rank 2, so
lambda^T D0 lambda = 0 factors into two planes u . lambda = 0; each plane plus one distance constraint is a
quadratic in tau (a ratio of two depths). All formulas below are written out per component so that
every step is one NumPy operation on (B,) or (B,4) arrays.
"""

from __future__ import annotations

import numpy as np

_ROOT_TOL = 1e-12
_ORTHO_TOL = 1e-6  # exact solutions are orthonormal to ~1e-10

Vec = tuple[np.ndarray, np.ndarray, np.ndarray]


def _dot(a: Vec, b: Vec) -> np.ndarray:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a: Vec, b: Vec) -> Vec:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product along the last axis of (...,3) arrays."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _sub(a: Vec, b: Vec) -> Vec:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _cubic_coefficients(a12, a13, a23, b12, b13, b23):
    """D1, D2 (as their six distinct entries) and the monic cubic det(D1 + g D2) / det(D2)."""
    # D1 = [[p1, q1, 0], [q1, s1, u1], [0, u1, w1]], D2 = [[p2, 0, r2], [0, s2, u2], [r2, u2, w2]]
    p1, q1, s1, u1, w1 = a23, -a23 * b12, a23 - a12, a12 * b23, -a12
    p2, r2, s2, u2, w2 = a23, -a23 * b13, -a13, a13 * b23, a23 - a13
    # cofactors of D2 (C) and of D1 (E); zero entries dropped
    C00 = s2 * w2 - u2 * u2
    C11 = p2 * w2 - r2 * r2
    C22 = p2 * s2
    C01 = r2 * u2
    C12 = -p2 * u2
    E00 = s1 * w1 - u1 * u1
    E11 = p1 * w1
    E22 = p1 * s1 - q1 * q1
    E02 = q1 * u1
    E12 = -p1 * u1
    c3 = p2 * C00 - s2 * r2 * r2
    c2 = p1 * C00 + s1 * C11 + w1 * C22 + 2.0 * (q1 * C01 + u1 * C12)
    c1 = p2 * E00 + s2 * E11 + w2 * E22 + 2.0 * (r2 * E02 + u2 * E12)
    c0 = p1 * E00 - q1 * q1 * w1
    inv = 1.0 / c3
    return (p1, q1, s1, u1, w1), (p2, r2, s2, u2, w2), c2 * inv, c1 * inv, c0 * inv


def _one_cubic_root(c2: np.ndarray, c1: np.ndarray, c0: np.ndarray) -> np.ndarray:
    """One real root of g^3 + c2 g^2 + c1 g + c0 = 0 (closed form, then one Newton step), (B,)."""
    a = c1 - c2 * c2 / 3.0
    b = (2.0 * c2 * c2 * c2 - 9.0 * c2 * c1) / 27.0 + c0
    disc = b * b / 4.0 + a * a * a / 27.0
    # one real root (Cardano) where disc > 0, three real roots (trigonometric form) otherwise
    sq = np.sqrt(np.maximum(disc, 0.0))
    g_cardano = np.cbrt(-0.5 * b + sq) + np.cbrt(-0.5 * b - sq)
    a_neg = np.minimum(a, -1e-300)
    arg = np.clip(1.5 * b / a_neg * np.sqrt(-3.0 / a_neg), -1.0, 1.0)
    g_trig = 2.0 * np.sqrt(-a_neg / 3.0) * np.cos(np.arccos(arg) / 3.0)
    g = np.where(disc > 0, g_cardano, g_trig) - c2 / 3.0
    f = ((g + c2) * g + c1) * g + c0
    df = (3.0 * g + 2.0 * c2) * g + c1
    return g - f / df


def _eig_known_zero(m00, m01, m02, m11, m12, m22):
    """Non-zero eigenpairs of symmetric 3x3 matrices that have one zero eigenvalue (entries (B,)).

    Returns sig1, sig2 (B,) with |sig1| >= |sig2| and unit eigenvectors e1, e2 as component tuples.
    """
    tr = m00 + m11 + m22
    minors = m00 * m11 - m01 * m01 + m00 * m22 - m02 * m02 + m11 * m22 - m12 * m12
    half = 0.5 * tr
    disc = np.sqrt(np.maximum(half * half - minors, 0.0))
    # |half + disc| >= |half - disc| exactly when half >= 0
    sgn = np.where(half >= 0, 1.0, -1.0)
    sig1 = half + sgn * disc
    sig2 = half - sgn * disc

    def vec(sig: np.ndarray) -> Vec:
        # (M - sig I) e = 0 with e = (a1, a2, 1): the first two rows as a 2x2 system
        c = (m00 - sig) * (m11 - sig) - m01 * m01
        a1 = (sig * m02 + m01 * m12 - m02 * m11) / c
        a2 = (sig * m12 + m01 * m02 - m00 * m12) / c
        n = 1.0 / np.sqrt(1.0 + a1 * a1 + a2 * a2)
        return (a1 * n, a2 * n, n)

    return sig1, sig2, vec(sig1), vec(sig2)


def _refine_lambdas(l1, l2, l3, a12, a13, a23, b12, b13, b23, iterations: int):
    """Newton steps on the three distance equations (arrays broadcast together)."""
    for _ in range(iterations):
        r1 = l1 * l1 - 2.0 * l1 * l2 * b12 + l2 * l2 - a12
        r2 = l1 * l1 - 2.0 * l1 * l3 * b13 + l3 * l3 - a13
        r3 = l2 * l2 - 2.0 * l2 * l3 * b23 + l3 * l3 - a23
        x11 = l1 - l2 * b12
        x12 = l2 - l1 * b12
        x21 = l1 - l3 * b13
        x23 = l3 - l1 * b13
        x32 = l2 - l3 * b23
        x33 = l3 - l2 * b23
        # J = 2 [[x11, x12, 0], [x21, 0, x23], [0, x32, x33]]; step -J^-1 r through the adjugate
        h = 0.5 / (x11 * x23 * x32 + x12 * x21 * x33)
        l1 = l1 + (-x23 * x32 * r1 - x12 * x33 * r2 + x12 * x23 * r3) * h
        l2 = l2 + (-x21 * x33 * r1 + x11 * x33 * r2 - x11 * x23 * r3) * h
        l3 = l3 + (x21 * x32 * r1 - x11 * x32 * r2 - x12 * x21 * r3) * h
    return l1, l2, l3


def p3p(
    bearings: np.ndarray, points: np.ndarray, refine_steps: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Solve B minimal absolute-pose problems at once.

    bearings (B,3,3): row i of problem b is the unit bearing of point i (camera frame);
    points (B,3,3): row i is the matching cloud point.
    Returns R (B,4,3,3), t (B,4,3) and valid (B,4) bool: up to four solutions per problem, each with
    positive depths of its three points (p_cam = R x + t) and R a rotation (to 1e-6). Degenerate samples
    (collinear points, coincident bearings) give no valid solution. Invalid slots hold arbitrary (possibly
    NaN) values.
    ``refine_steps`` Newton steps polish the depths (Lambda Twist's refinement); without them the
    poses are already exact to ~1e-10 in all but a few near-degenerate samples, which is plenty for
    RANSAC hypotheses that are refined later anyway.
    """
    yb = np.asarray(bearings, dtype=np.float64)
    Xb = np.asarray(points, dtype=np.float64)
    B = yb.shape[0]
    with np.errstate(all="ignore"):
        y1: Vec = (yb[:, 0, 0], yb[:, 0, 1], yb[:, 0, 2])
        y2: Vec = (yb[:, 1, 0], yb[:, 1, 1], yb[:, 1, 2])
        y3: Vec = (yb[:, 2, 0], yb[:, 2, 1], yb[:, 2, 2])
        x1: Vec = (Xb[:, 0, 0], Xb[:, 0, 1], Xb[:, 0, 2])
        x2: Vec = (Xb[:, 1, 0], Xb[:, 1, 1], Xb[:, 1, 2])
        x3: Vec = (Xb[:, 2, 0], Xb[:, 2, 1], Xb[:, 2, 2])
        d12 = _sub(x1, x2)
        d13 = _sub(x1, x3)
        d23 = _sub(x2, x3)
        a12, a13, a23 = _dot(d12, d12), _dot(d13, d13), _dot(d23, d23)
        b12, b13, b23 = _dot(y1, y2), _dot(y1, y3), _dot(y2, y3)

        (p1, q1, s1, u1, w1), (p2, r2, s2, u2, w2), c2, c1, c0 = _cubic_coefficients(
            a12, a13, a23, b12, b13, b23
        )
        g = _one_cubic_root(c2, c1, c0)
        sig1, sig2, e1, e2 = _eig_known_zero(p1 + g * p2, q1, g * r2, s1 + g * s2, u1 + g * u2, w1 + g * w2)
        s0 = np.sqrt(-sig2 / sig1)
        s = np.stack([s0, -s0], axis=1)  # (B,2): the two planes

        col = lambda v: v[:, None]  # (B,) -> (B,1)
        uu1 = col(e1[0]) - s * col(e2[0])
        uu2 = col(e1[1]) - s * col(e2[1])
        uu3 = col(e1[2]) - s * col(e2[2])
        # default branch: lambda1 = w0 lambda2 + w1 lambda3 and tau = lambda3 / lambda2, eliminating
        # lambda2 between the (1,2) and (1,3) constraints; where |u1| < |u2| the roles of points 1 and 2
        # swap (lambda2 = w0 lambda1 + w1 lambda3, tau = lambda3 / lambda1, constraints (2,1) and (2,3)),
        # which is the same algebra with (a13, b13) and (a23, b23) exchanged
        sw = np.abs(uu1) < np.abs(uu2)
        piv = np.where(sw, uu2, uu1)
        w0 = -np.where(sw, uu1, uu2) / piv
        w1_ = -uu3 / piv
        A12, B12 = col(a12), col(b12)
        Ap = np.where(sw, col(a23), col(a13))  # |x_p - x_3|^2 of the solved-for point p
        Bp = np.where(sw, col(b23), col(b13))
        a_base = np.where(sw, col(a13), col(a23))[..., None]  # pair (other point, point 3)
        b_base = np.where(sw, col(b13), col(b23))[..., None]
        Ad = Ap - A12
        qa = Ad * w1_ * w1_ + 2.0 * A12 * Bp * w1_ - A12
        qb = -2.0 * Ap * B12 * w1_ + 2.0 * A12 * Bp * w0 + 2.0 * w0 * w1_ * Ad
        qc = Ad * w0 * w0 - 2.0 * Ap * B12 * w0 + Ap
        disc = qb * qb - 4.0 * qa * qc
        sq = np.sqrt(np.maximum(disc, 0.0))
        tau1 = 2.0 * qc / (-qb - np.where(qb > 0, sq, -sq))
        tau = np.stack([tau1, qc / (qa * tau1)], axis=2)  # (B,2,2)
        base = np.sqrt(a_base / (tau * (tau - 2.0 * b_base) + 1.0))
        l3 = tau * base
        other = w0[..., None] * base + w1_[..., None] * l3
        sw3 = np.broadcast_to(sw[..., None], tau.shape)
        l1 = np.where(sw3, base, other).reshape(B, 4)
        l2 = np.where(sw3, other, base).reshape(B, 4)
        l3 = l3.reshape(B, 4)
        ok = (disc[..., None] >= -_ROOT_TOL) & (tau > 0) & (other > 0)
        ok[:, :, 1] &= disc >= _ROOT_TOL  # a double root gives one solution
        ok = ok.reshape(B, 4)

        if refine_steps > 0:
            l1, l2, l3 = _refine_lambdas(
                l1, l2, l3, col(a12), col(a13), col(a23), col(b12), col(b13), col(b23), refine_steps
            )

        # R [d12, d13, n] = [v1, v2, v1 x v2] with n = d12 x d13; the inverse of [d12, d13, n] has rows
        # (d13 x n, n x d12, n) / |n|^2 (no LinAlgError for the collinear samples: they get inf / NaN)
        d12a = Xb[:, 0] - Xb[:, 1]  # (B,3)
        d13a = Xb[:, 0] - Xb[:, 2]
        n = _cross3(d12a, d13a)
        nn = (n * n).sum(axis=1)
        inv_nn = 1.0 / nn[:, None]
        rows = (_cross3(d13a, n) * inv_nn, _cross3(n, d12a) * inv_nn, n * inv_nn)  # (B,3) each
        Y1 = yb[:, None, 0]  # (B,1,3)
        V1 = l1[..., None] * Y1 - l2[..., None] * yb[:, None, 1]  # (B,4,3)
        V2 = l1[..., None] * Y1 - l3[..., None] * yb[:, None, 2]
        V3 = _cross3(V1, V2)
        R = V1[..., None] * rows[0][:, None, None, :]
        R += V2[..., None] * rows[1][:, None, None, :]
        R += V3[..., None] * rows[2][:, None, None, :]  # (B,4,3,3)
        # t = lambda1 y1 - R x1 with R x1 = sum_k V_k (row_k . x1)
        x1a = Xb[:, 0]
        c = [(r * x1a).sum(axis=1)[:, None, None] for r in rows]  # (B,1,1)
        t = l1[..., None] * Y1 - V1 * c[0] - V2 * c[1] - V3 * c[2]
        ok &= (l1 > 0) & (l2 > 0) & (l3 > 0)
        ok &= np.isfinite(l1 + l2 + l3) & col(np.isfinite(nn) & (nn > 1e-12 * a12 * a13))
        # near-coincident bearings with huge depths pass every test above yet give an R far from a
        # rotation (a camera thousands of km away that sees every point at one pixel): keep rotations only
        ok &= _orthonormality_error(R) < _ORTHO_TOL
    return R, t, ok


def _orthonormality_error(R: np.ndarray) -> np.ndarray:
    """max |R^T R - I| over the entries, per matrix: R (..., 3, 3) -> (...,); NaN where R is not finite.
    Column by column (half the time of a batched R^T R on the (B, 4) solutions of a batch)."""
    a, b, c = R[..., 0], R[..., 1], R[..., 2]
    e = np.abs((a * a).sum(-1) - 1.0)
    for x, y, one in ((b, b, 1.0), (c, c, 1.0), (a, b, 0.0), (a, c, 0.0), (b, c, 0.0)):
        e = np.maximum(e, np.abs((x * y).sum(-1) - one))
    return e
