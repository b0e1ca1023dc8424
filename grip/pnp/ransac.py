"""Score-guided PnP-RANSAC (PROSAC-style sampling, batched P3P, MSAC scoring, LO, final LM).

The loop works in batches: draw B minimal samples (three correspondences each) at once, solve them
with the batched Lambda Twist P3P (up to four poses per sample), score the poses with one matrix
product and a truncated (MSAC) reprojection cost (all of them on a stratified subset of 256
correspondences, the best 8 on all N), keep the best, locally optimise it when it improves, and stop
when the PROSAC-style confidence bound says that a better pose is unlikely to be missed. Batches
grow from 48 samples (easy problems finish after one) to 256; a final LM runs on the inliers.

Inputs here are already validated (finite, float64, N >= 4); see grip.pnp for the public entry point.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field

import numpy as np

from grip.pnp.p3p import p3p
from grip.pnp.refine import lm_refine, reprojection_sq

SAMPLE_SIZE = 3
_BATCHES = (48, 64, 128, 256)
_MIN_DEPTH = 1e-6
_MIN_DEPTH_BITS = np.float32(_MIN_DEPTH).view(np.int32)


@dataclass(frozen=True)
class RansacOutput:
    """Raw result of :func:`score_ransac` (poses are 4x4 float64, masks (N,) bool in input order)."""

    found: bool
    T: np.ndarray
    inliers: np.ndarray
    iterations: int
    cost: float
    errors_sq: np.ndarray  # (N,) squared reprojection errors under T (inf behind the camera)
    timings_ms: dict[str, float] = field(default_factory=dict)


@functools.lru_cache(maxsize=32)
def prosac_schedule(n_points: int, max_iterations: int, growth: float, m: int = SAMPLE_SIZE) -> np.ndarray:
    """Size n(t) (max_iterations,) of the top-ranked pool that PROSAC samples from at iteration t.

    PROSAC (Chum & Matas 2005): T_n = growth * C(n, m) / C(N, m), T'_m = 1,
    T'_{n+1} = T'_n + ceil(T_{n+1} - T_n); at iteration t the pool is the smallest n with T'_n >= t.
    """
    N = int(n_points)
    n = np.arange(m, N + 1, dtype=np.float64)
    Tn = np.full_like(n, float(growth))
    for i in range(m):
        Tn *= (n - i) / (N - i)
    steps = np.maximum(np.ceil(np.diff(Tn)), 1.0)
    Tp = np.concatenate([[1.0], 1.0 + np.cumsum(steps)])  # T'_n for n = m..N
    t = np.arange(1, max_iterations + 1, dtype=np.float64)
    idx = np.searchsorted(Tp, t, side="left")
    out = np.minimum(idx + m, N).astype(np.int64)
    out.flags.writeable = False  # cached: shared between calls
    return out


def _bearings(pixels: np.ndarray, Kinv: np.ndarray) -> np.ndarray:
    """Unit bearing vectors (...,3) of pixels (...,2) through K^-1."""
    r = pixels @ Kinv[:, :2].T + Kinv[:, 2]
    return r / np.sqrt((r * r).sum(axis=-1, keepdims=True))


def draw_samples(rng: np.random.Generator, pool: np.ndarray, forced: np.ndarray) -> np.ndarray:
    """Three distinct indices per row (B,3) from [0, pool_b); where ``forced`` the last one is pool_b - 1.

    pool (B,) int >= 3, forced (B,) bool (PROSAC: a point that just entered the pool is always tried).
    """
    r = rng.random((len(pool), 3))
    pf = pool.astype(np.float64)
    # a, b distinct in [0, pool - 1): never the newest point, so the forced slot stays distinct
    a = np.floor(r[:, 0] * (pf - 1.0)).astype(np.int64)
    b = np.floor(r[:, 1] * (pf - 2.0)).astype(np.int64)
    b += b >= a
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    c = np.floor(r[:, 2] * (pf - 2.0)).astype(np.int64)
    c += c >= lo
    c += c >= hi
    c = np.where(forced, pool - 1, c)
    return np.stack([a, b, c], axis=1)


def msac_costs(XT: np.ndarray, P: np.ndarray, u: np.ndarray, v: np.ndarray, thr_sq: float) -> np.ndarray:
    """Truncated reprojection cost sum_i min(e_i^2, thr^2) (H,) of H projection matrices at once.

    XT (4,N) homogeneous points (rows x, y, z, 1); P (H,3,4) projection matrices K [R_h | t_h];
    u, v (N,) pixels; all float32. One product projects every point under every pose into a
    (3H, N) array whose rows are contiguous (einsum's own loop: no BLAS threads to wait for). A point
    at or behind the camera counts as an outlier (its depth is clamped to 1e-6, which throws it far off
    the image).
    """
    H = P.shape[0]
    M = np.einsum("rk,kn->rn", P.transpose(1, 0, 2).reshape(3 * H, 4), XT).reshape(3, H, -1)
    du = M[0]
    dv = M[1]
    z = M[2]
    # clamp the depth through the int32 view: for IEEE floats the order of non-negative values and
    # of their bit patterns agree, and every negative float maps to a negative int (it is cheaper than
    # float32 np.maximum here); NaN stays NaN and is truncated below
    zi = z.view(np.int32)
    np.maximum(zi, _MIN_DEPTH_BITS, out=zi)
    np.reciprocal(z, out=z)
    du *= z
    du -= u
    np.square(du, out=du)
    dv *= z
    dv -= v
    np.square(dv, out=dv)
    du += dv
    di = du.view(np.int32)  # e^2 >= 0 (or NaN): the bit-pattern minimum is the float minimum
    np.minimum(di, np.float32(thr_sq).view(np.int32), out=di)
    return du.sum(axis=1, dtype=np.float64)


def _pool_inlier_credit(inl_sorted: np.ndarray, pools: np.ndarray, min_inliers: int) -> np.ndarray:
    """Per-iteration probability eps_t^3 that a sample from the pool n(t) is all-inlier for the best
    model (inliers in ranked order), 0 where the pool's inlier count is not above chance."""
    csum = np.cumsum(inl_sorted)
    n = pools
    I_n = csum[n - 1].astype(np.float64)
    # non-randomness: the three sampled points are inliers of their own model; beyond them, require
    # more agreement than a wrong pose would get by chance (rate 1 %, 2.33 sigma)
    beta = 0.01
    k = np.maximum(n - SAMPLE_SIZE, 0).astype(np.float64)
    i_min = SAMPLE_SIZE + beta * k + 2.33 * np.sqrt(k * beta * (1 - beta)) + 1.0
    eps = np.where((I_n >= i_min) & (csum[-1] >= min_inliers), I_n / n, 0.0)
    return np.minimum(eps, 1.0 - 1e-9) ** SAMPLE_SIZE


def refine_on_inliers(
    T: np.ndarray,
    points: np.ndarray,
    pixels: np.ndarray,
    K: np.ndarray,
    thr: float,
    *,
    rounds: int,
    iterations: int,
    e2: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """LM on the inliers of T (error < thr), re-collecting the inliers after each round.

    Returns the refined pose and the squared errors (N,) of all points under it. Stops early when the
    inlier set no longer changes.
    """
    if e2 is None:
        e2 = reprojection_sq(T, points, pixels, K)
    inl = e2 < thr * thr
    for _ in range(rounds):
        if int(inl.sum()) < 4:
            break
        T_new, _ = lm_refine(T, points[inl], pixels[inl], K, iterations=iterations, cost_tol=1e-4)
        e2_new = reprojection_sq(T_new, points, pixels, K)
        if np.minimum(e2_new, thr * thr).sum() > np.minimum(e2, thr * thr).sum():
            break  # the inlier set moved to a worse place: keep the previous pose
        T, e2 = T_new, e2_new
        inl_new = e2 < thr * thr
        changed = int(np.count_nonzero(inl_new != inl))
        inl = inl_new
        if changed <= 0.005 * int(inl.sum()):
            break  # (almost) the same inliers: another round would not move the pose
    return T, e2


def score_ransac(
    points: np.ndarray,
    pixels: np.ndarray,
    K: np.ndarray,
    scores: np.ndarray | None,
    *,
    max_iterations: int = 500,
    reprojection_error: float = 8.0,
    seed: int = 0,
    confidence: float = 0.99,
    prosac_growth: float = 100_000.0,
    min_inliers: int = 6,
    lo_iterations: int = 1,
    refine_iterations: int = 10,
    prescreen_points: int = 256,
    prescreen_keep: int = 8,
    prior: np.ndarray | None = None,
) -> RansacOutput:
    """Score-guided RANSAC on validated inputs: points (N,3), pixels (N,2) float64, K (3,3), scores (N,).

    ``prior`` (4, 4) ``T_camera_from_cloud``, finite, is scored (and locally optimised) as the first
    hypothesis: a sampled pose replaces it only when it explains the correspondences better (MSAC), so a
    good prior survives an inlier ratio too low for sampling to ever draw three inliers.

    Returns the best pose after local optimisation and a final LM refinement on its inliers, the
    inliers (reprojection error < ``reprojection_error`` px and in front of the camera), the number
    of minimal samples drawn and the squared errors of all points.
    """
    t_start = time.perf_counter()
    N = len(points)
    thr = float(reprojection_error)
    thr_sq = thr * thr
    rng = np.random.default_rng(seed)
    progressive = scores is not None
    order = np.argsort(-scores, kind="stable") if progressive else np.arange(N)
    Xs = points[order]
    uvs = pixels[order]
    Kinv = np.linalg.inv(K)
    XT32 = np.ascontiguousarray(np.r_[Xs.T, np.ones((1, N))], dtype=np.float32)
    u32 = uvs[:, 0].astype(np.float32)
    v32 = uvs[:, 1].astype(np.float32)
    # pre-screening subset, stratified over the ranking: every pose is first scored on these points,
    # the best few on all
    sub = np.arange(0, N, max(1, N // max(1, prescreen_points)))
    XT32_s, u32_s, v32_s = np.ascontiguousarray(XT32[:, sub]), u32[sub], v32[sub]
    if progressive:
        pools = prosac_schedule(int(N), int(max_iterations), float(prosac_growth))
        forced = np.r_[True, pools[1:] != pools[:-1]]
    else:
        pools = np.full(max_iterations, N, dtype=np.int64)
        forced = np.zeros(max_iterations, dtype=bool)
    log_fail = math.log(max(1.0 - confidence, 1e-300))
    min_inl = min(int(min_inliers), N)

    best_T: np.ndarray | None = None
    best_cost = math.inf
    best_e2 = np.full(N, np.inf)
    credit = np.zeros(max_iterations)
    t = 0
    n_batch = 0
    t_solve = t_score = t_lo = 0.0
    if prior is not None:
        T_p, e2_p = refine_on_inliers(np.asarray(prior, np.float64), Xs, uvs, K, thr, rounds=1,
                                      iterations=lo_iterations)  # fmt: skip
        best_T, best_cost, best_e2 = T_p, float(np.minimum(e2_p, thr_sq).sum()), e2_p
        credit = _pool_inlier_credit(e2_p < thr_sq, pools, min_inl)
    while t < max_iterations:
        B = min(_BATCHES[min(n_batch, len(_BATCHES) - 1)], max_iterations - t)
        n_batch += 1
        tic = time.perf_counter()
        idx = draw_samples(rng, pools[t : t + B], forced[t : t + B])
        R, tr, ok = p3p(_bearings(uvs[idx], Kinv), Xs[idx])
        t += B
        ok_flat = ok.reshape(-1)
        toc = time.perf_counter()
        t_solve += toc - tic
        if not ok_flat.any():
            continue
        Rv = R.reshape(-1, 3, 3)[ok_flat]
        tv = tr.reshape(-1, 3)[ok_flat]
        P = np.concatenate([K @ Rv, (K @ tv[:, :, None])], axis=2).astype(np.float32)  # (H,3,4)
        H = P.shape[0]
        if H > prescreen_keep and len(sub) < N:
            pre = msac_costs(XT32_s, P, u32_s, v32_s, thr_sq)
            keep = np.argpartition(pre, prescreen_keep)[:prescreen_keep]
            P, Rv, tv = P[keep], Rv[keep], tv[keep]
        costs = msac_costs(XT32, P, u32, v32, thr_sq)
        tic = time.perf_counter()
        t_score += tic - toc
        j = int(np.argmin(costs))
        if costs[j] < best_cost:
            T = np.eye(4)
            T[:3, :3] = Rv[j]
            T[:3, 3] = tv[j]
            e2 = reprojection_sq(T, Xs, uvs, K)
            cost = float(np.minimum(e2, thr_sq).sum())
            if cost < best_cost:
                best_T, best_cost, best_e2 = T, cost, e2
                credit = _pool_inlier_credit(e2 < thr_sq, pools, min_inl)
                # local optimisation, unless the bound already says stop (the final refinement follows)
                if lo_iterations > 0 and np.log1p(-credit[:t]).sum() > log_fail:
                    T_lo, e2_lo = refine_on_inliers(T, Xs, uvs, K, thr, rounds=1, iterations=lo_iterations)
                    cost_lo = float(np.minimum(e2_lo, thr_sq).sum())
                    if cost_lo < best_cost:
                        best_T, best_cost, best_e2 = T_lo, cost_lo, e2_lo
                        credit = _pool_inlier_credit(e2_lo < thr_sq, pools, min_inl)
        t_lo += time.perf_counter() - tic
        # termination: probability that every sample so far missed an all-inlier set of the best model
        if best_T is not None and np.log1p(-credit[:t]).sum() <= log_fail:
            break

    timings = {"sample_solve": 1e3 * t_solve, "score": 1e3 * t_score, "local_opt": 1e3 * t_lo}
    if best_T is None:
        timings["total"] = 1e3 * (time.perf_counter() - t_start)
        return RansacOutput(
            False, np.eye(4), np.zeros(N, dtype=bool), t, math.inf, np.full(N, np.inf), timings
        )
    tic = time.perf_counter()
    T, e2 = refine_on_inliers(best_T, Xs, uvs, K, thr, rounds=2, iterations=refine_iterations, e2=best_e2)
    e2_in = np.empty(N)
    e2_in[order] = e2
    inl = e2_in < thr_sq
    timings["final_lm"] = 1e3 * (time.perf_counter() - tic)
    timings["total"] = 1e3 * (time.perf_counter() - t_start)
    found = bool(inl.sum() >= max(min_inl, 4))
    cost = float(np.minimum(e2, thr_sq).sum())
    return RansacOutput(found, T, inl, t, cost, e2_in, timings)
