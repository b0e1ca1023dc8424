"""Confidence-weighted PnP refinement in the style of EPro-PnP's solver (Chen et al., CVPR 2022).

EPro-PnP's Levenberg–Marquardt minimises sum_i rho(|w_i * r_i|) with r_i the 2D reprojection residual,
w_i a per-correspondence confidence and rho an adaptive Huber function whose threshold is
``relative_delta`` (0.1 here) times the confidence-weighted spread of the 2D points. It runs a few
iterations (3 at test time) from an initial pose.

Difference to EPro-PnP, on purpose: EPro-PnP's weights are learned end-to-end and are close to zero on
outliers; generic matching scores are not, and outliers at hundreds of pixels still pull a Huber cost
linearly. So by default only correspondences within ``gate_px`` of the starting pose take part
(``gate_px=None`` restores EPro-PnP's all-points cost).
"""

from __future__ import annotations

import numpy as np

from grip.pnp.refine import RefineInfo, lm_refine, reprojection_sq


def confidence_weights(scores: np.ndarray | None, n: int) -> np.ndarray:
    """Scores (N,) -> non-negative weights with mean 1 over the points (uniform when None or all <= 0)."""
    if scores is None:
        return np.ones(n)
    w = np.clip(np.asarray(scores, dtype=np.float64), 0.0, None)
    m = float(w.mean()) if n else 0.0
    return w / m if m > 0 else np.ones(n)


def adaptive_huber_delta(pixels: np.ndarray, weights: np.ndarray, relative_delta: float) -> float:
    """relative_delta x the weighted standard deviation of the 2D points (mean over u and v), in px."""
    wsum = float(weights.sum())
    if wsum <= 0:
        weights = np.ones(len(pixels))
        wsum = float(len(pixels))
    mean = weights @ pixels / wsum
    var = weights @ (pixels - mean) ** 2 / wsum
    return float(relative_delta * np.sqrt(var).mean())


def weighted_refine(
    T_init: np.ndarray,
    points: np.ndarray,
    pixels: np.ndarray,
    K: np.ndarray,
    scores: np.ndarray | None,
    *,
    iterations: int = 3,
    relative_delta: float = 0.1,
    gate_px: float | None = 8.0,
) -> tuple[np.ndarray, RefineInfo, np.ndarray]:
    """Refine T_init (4,4) on points (N,3) / pixels (N,2) with score weights; returns (T, info, used (N,)).

    ``used`` marks the correspondences that entered the cost (all, or those within ``gate_px`` of
    T_init and in front of the camera).
    """
    w = confidence_weights(scores, len(points))
    if gate_px is not None:
        used = reprojection_sq(T_init, points, pixels, K) < float(gate_px) ** 2
        points, pixels, w = points[used], pixels[used], w[used]
    else:
        used = np.ones(len(points), dtype=bool)
    delta = adaptive_huber_delta(pixels, w, relative_delta)
    T, info = lm_refine(
        T_init,
        points,
        pixels,
        K,
        weights=w,
        huber_delta=max(delta, 1e-9),
        iterations=iterations,
        cost_tol=0.0,
    )
    return T, info, used
