"""``solve_pnp`` and ``pose_inliers`` with the result type (the package doc, grip.pnp, describes the methods
and the inlier rule); grip.pnp re-exports them beside grip.pnp.hypotheses."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from grip.errors import GripInputError
from grip.geometry import is_rotation
from grip.pnp.backends import poselib_available, poselib_options, solve_opencv, solve_poselib
from grip.pnp.ransac import score_ransac
from grip.pnp.refine import reprojection_sq
from grip.pnp.weighted import weighted_refine

METHODS = ("score_ransac", "weighted", "opencv", "poselib")
_ALIASES = {"ransac": "score_ransac"}
MIN_CORRESPONDENCES = 4
DEFAULT_MAX_ITERATIONS = {"score_ransac": 500, "weighted": 500, "opencv": 50_000, "poselib": 500}

# options accepted through **extra, per method (anything else is a ValueError)
_RANSAC_EXTRA = (
    "confidence",
    "prosac_growth",
    "min_inliers",
    "lo_iterations",
    "refine_iterations",
    "prescreen_points",
    "prescreen_keep",
)
_EXTRA: dict[str, tuple[str, ...]] = {
    "score_ransac": _RANSAC_EXTRA + ("initial_pose",),
    "weighted": _RANSAC_EXTRA + ("initial_pose", "lm_iterations", "relative_delta", "gate_px"),
    "opencv": ("confidence", "min_inliers"),
    "poselib": (
        "confidence",
        "min_inliers",
        "min_iterations",
        "prosac_growth",
        "ransac_options",
        "bundle_options",
    ),
}


@dataclass(frozen=True)
class PnPResult:
    """Outcome of :func:`solve_pnp`.

    ``T_camera_from_cloud`` (4,4) float64 maps cloud points into the camera frame; when ``success`` is
    False it is the best pose found, if any, else the identity, and should not be used. ``inliers``
    (N,) bool in input order (all False when ``success`` is False). ``iterations``: minimal samples
    drawn (-1 when the backend does not say, i.e. OpenCV; 0 when no RANSAC ran). ``reason`` says why
    it failed (None on success). ``num_inliers`` = inliers.sum(); ``reprojection_rmse_px`` over the
    inliers. ``timings_ms`` splits ``time_ms`` into stages (``ransac`` and ``refine`` for the weighted
    method; sampling/solving, scoring, local optimisation and refinement for score_ransac).
    """

    success: bool
    T_camera_from_cloud: np.ndarray
    inliers: np.ndarray
    iterations: int
    reason: str | None = None
    num_inliers: int = 0
    method: str = ""
    time_ms: float = 0.0
    reprojection_rmse_px: float = math.nan
    timings_ms: dict[str, float] = field(default_factory=dict)


# ----------------------------------------------------------------------------- validation
def _numeric(a: Any, name: str) -> np.ndarray:
    try:
        arr = np.asarray(a)
    except (ValueError, TypeError) as exc:
        raise GripInputError(name, f"cannot be read as an array: {exc}", field="dtype") from exc
    if arr.dtype.kind not in "fiu":
        raise GripInputError(name, f"must hold real numbers, got dtype {arr.dtype}", field="dtype")
    return arr


def _check_shapes(
    points3d: Any, pixels: Any, K: Any, scores: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    X = _numeric(points3d, "points3d")
    uv = _numeric(pixels, "pixels")
    Km = _numeric(K, "K")
    if X.ndim != 2 or X.shape[1] != 3:
        raise GripInputError("points3d", f"shape must be (N, 3), got {X.shape}", field="shape")
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise GripInputError("pixels", f"shape must be (N, 2), got {uv.shape}", field="shape")
    if len(uv) != len(X):
        raise GripInputError("pixels", f"{len(uv)} pixels for {len(X)} points3d", field="shape")
    if Km.shape != (3, 3):
        raise GripInputError("K", f"shape must be (3, 3), got {Km.shape}", field="shape")
    s = None
    if scores is not None:
        s = _numeric(scores, "scores")
        if s.ndim != 1 or len(s) != len(X):
            raise GripInputError("scores", f"shape must be ({len(X)},), got {s.shape}", field="shape")
        s = s.astype(np.float64)
    return X.astype(np.float64), uv.astype(np.float64), Km.astype(np.float64), s


def _value_problem(X: np.ndarray, uv: np.ndarray, K: np.ndarray, s: np.ndarray | None) -> str | None:
    """Why these (well-shaped) inputs cannot give a pose, or None."""
    n = len(X)
    if n < MIN_CORRESPONDENCES:
        return f"fewer than {MIN_CORRESPONDENCES} correspondences (got {n})"
    for name, a in (("points3d", X), ("pixels", uv), ("K", K), ("scores", s)):
        if a is not None and not np.all(np.isfinite(a)):
            return f"non-finite values (NaN or inf) in {name}"
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        return f"invalid intrinsics: focal lengths must be positive (fx={K[0, 0]}, fy={K[1, 1]})"
    if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or abs(K[2, 2] - 1.0) > 1e-9:
        return "invalid intrinsics: K must be upper triangular with last row [0, 0, 1]"
    # degenerate geometry: spread of the points and of the pixels along their principal axes
    Xc = X - X.mean(axis=0)
    ev3 = np.linalg.eigvalsh(Xc.T @ Xc)
    if ev3[-1] <= 1e-24 * n * max(1.0, float(np.abs(X).max()) ** 2):
        return "degenerate: all 3D points coincide"
    if ev3[-2] <= 1e-12 * ev3[-1]:
        return "degenerate: the 3D points are (nearly) collinear"
    uvc = uv - uv.mean(axis=0)
    ev2 = np.linalg.eigvalsh(uvc.T @ uvc)
    if ev2[-1] <= 1e-18 * n:
        return "degenerate: all pixels coincide (points at infinity or a single ray)"
    if ev2[0] <= 1e-12 * ev2[-1]:
        return "degenerate: the pixels are (nearly) collinear (the points lie on a plane through the camera)"
    return None


def _options(method: str, extra: dict[str, Any]) -> dict[str, Any]:
    unknown = sorted(set(extra) - set(_EXTRA[method]))
    if unknown:
        raise ValueError(
            f"unknown option(s) {unknown} for method {method!r}; known: {sorted(_EXTRA[method])}"
        )
    return dict(extra)


def _check_number(name: str, value: Any, lo: float, *, integer: bool = False, open_lo: bool = False) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {type(value).__name__}")
    if integer and float(value) != int(value):
        raise ValueError(f"{name} must be an integer, got {value}")
    if not math.isfinite(float(value)) or (value <= lo if open_lo else value < lo):
        raise ValueError(f"{name} must be {'>' if open_lo else '>='} {lo}, got {value}")


# ----------------------------------------------------------------------------- result helpers
def _finish(
    method: str,
    ok: bool,
    T: np.ndarray,
    X: np.ndarray,
    uv: np.ndarray,
    K: np.ndarray,
    thr: float,
    min_inliers: int,
    iterations: int,
    reason: str | None,
    t0: float,
    timings: dict[str, float],
    e2: np.ndarray | None = None,
) -> PnPResult:
    """Inliers, success and RMSE under the final pose, the same way for every method (``e2``: the
    squared reprojection errors under T when the caller has them already)."""
    n = len(X)
    if ok and not is_rotation(np.asarray(T)[:3, :3], atol=1e-6):
        ok, reason = False, "the solver's pose is not a rigid transform (degenerate correspondences)"
        T = np.eye(4)  # as _failed: a failed result still carries a rigid pose
    if ok:
        if e2 is None:
            e2 = reprojection_sq(T, X, uv, K)
        inl = e2 < thr * thr
        k = int(inl.sum())
        need = max(MIN_CORRESPONDENCES, min(int(min_inliers), n))
        rmse = float(np.sqrt(e2[inl].mean())) if k else math.nan
        if k < need:
            ok = False
            reason = f"too few inliers in front of the camera: {k} < {need}"
    if not ok:
        inl = np.zeros(n, dtype=bool)
        k, rmse = 0, math.nan
    total = 1e3 * (time.perf_counter() - t0)
    timings = {**timings, "total": total}
    return PnPResult(
        success=bool(ok),
        T_camera_from_cloud=np.asarray(T, dtype=np.float64),
        inliers=inl,
        iterations=int(iterations),
        reason=None if ok else (reason or "failed"),
        num_inliers=k,
        method=method,
        time_ms=total,
        reprojection_rmse_px=rmse,
        timings_ms=timings,
    )


def _failed(method: str, n: int, reason: str, t0: float) -> PnPResult:
    total = 1e3 * (time.perf_counter() - t0)
    return PnPResult(
        success=False,
        T_camera_from_cloud=np.eye(4),
        inliers=np.zeros(n, dtype=bool),
        iterations=0,
        reason=reason,
        method=method,
        time_ms=total,
        timings_ms={"total": total},
    )


# ----------------------------------------------------------------------------- entry point
def solve_pnp(
    points3d: np.ndarray,
    pixels: np.ndarray,
    K: np.ndarray,
    scores: np.ndarray | None = None,
    *,
    method: str = "score_ransac",
    max_iterations: int | None = None,
    reprojection_error: float = 8.0,
    seed: int = 0,
    **extra: Any,
) -> PnPResult:
    """Estimate ``T_camera_from_cloud`` from points3d (N,3) in the cloud frame and their pixels (N,2).

    K (3,3) pinhole intrinsics; scores (N,) confidences (higher = better), used for ranking
    (score_ransac, poselib) and as weights (weighted); None = all equal. ``max_iterations`` caps the
    number of minimal samples: 500 by default, 50,000 for ``method="opencv"``. ``reprojection_error``
    is the inlier threshold in pixels. Extra keyword options per method:

    - score_ransac: ``confidence`` (0.99), ``min_inliers`` (6), ``prosac_growth`` (100000, PROSAC's
      T_N), ``lo_iterations`` (1), ``refine_iterations`` (10), ``prescreen_points`` (256),
      ``prescreen_keep`` (8), ``initial_pose`` (4x4 prior pose, scored as the first hypothesis: kept
      unless a sampled pose explains the correspondences better);
    - weighted: the score_ransac options (for its start) plus ``initial_pose`` (4x4; skips RANSAC),
      ``lm_iterations`` (3), ``relative_delta`` (0.1), ``gate_px`` (only correspondences within it of the
      start pose count; default reprojection_error from a RANSAC start, None = all points from
      ``initial_pose``);
    - opencv: ``confidence`` (0.99), ``min_inliers``;
    - poselib: ``confidence`` (0.99), ``min_inliers``, ``min_iterations`` (0), ``prosac_growth``
      (100000), ``ransac_options`` / ``bundle_options`` (dicts of PoseLib options, checked by name and
      type).
    """
    t0 = time.perf_counter()
    if not isinstance(method, str):
        raise ValueError(f"method must be a string, got {type(method).__name__}")
    method = _ALIASES.get(method, method)
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {list(METHODS)} (or 'ransac')")
    opts = _options(method, extra)
    if max_iterations is None:
        max_iterations = DEFAULT_MAX_ITERATIONS[method]
    _check_number("max_iterations", max_iterations, 1, integer=True)
    _check_number("reprojection_error", reprojection_error, 0.0, open_lo=True)
    _check_number("seed", seed, 0, integer=True)
    confidence = float(opts.pop("confidence", 0.99))
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    min_inliers = int(opts.pop("min_inliers", 6))
    initial_pose = opts.pop("initial_pose", None)
    if initial_pose is not None:
        initial_pose = _numeric(initial_pose, "initial_pose").astype(np.float64)
        if initial_pose.shape != (4, 4):
            raise GripInputError(
                "initial_pose", f"shape must be (4, 4), got {initial_pose.shape}", field="shape"
            )
    if method == "poselib" and not poselib_available():
        raise ImportError("method='poselib' needs the optional 'poselib' package (pip install poselib)")

    X, uv, Km, s = _check_shapes(points3d, pixels, K, scores)
    thr = float(reprojection_error)
    max_iterations = int(max_iterations)
    problem = _value_problem(X, uv, Km, s)
    if problem is not None:
        return _failed(method, len(X), problem, t0)

    if method == "opencv":
        ok, T, it, reason = solve_opencv(
            X, uv, Km, max_iterations=max_iterations, reprojection_error=thr, confidence=confidence
        )
        return _finish(method, ok, T, X, uv, Km, thr, min_inliers, it, reason, t0, {})

    if method == "poselib":
        ransac_opt, bundle_opt = poselib_options(
            progressive=s is not None,
            max_iterations=max_iterations,
            reprojection_error=thr,
            confidence=confidence,
            seed=int(seed),
            min_iterations=int(opts.pop("min_iterations", 0)),
            prosac_growth=float(opts.pop("prosac_growth", 100_000)),
            ransac_options=opts.pop("ransac_options", None),
            bundle_options=opts.pop("bundle_options", None),
        )
        ok, T, it, reason = solve_poselib(X, uv, Km, s, ransac_opt=ransac_opt, bundle_opt=bundle_opt)
        return _finish(method, ok, T, X, uv, Km, thr, min_inliers, it, reason, t0, {})

    lm_iterations = int(opts.pop("lm_iterations", 3))
    relative_delta = float(opts.pop("relative_delta", 0.1))
    # weighted: from a RANSAC start only its neighbourhood counts; from a caller's pose, all points
    gate_px = opts.pop("gate_px", None if initial_pose is not None else thr)
    timings: dict[str, float] = {}
    iterations = 0
    e2 = None
    if initial_pose is not None and not np.all(np.isfinite(initial_pose)):
        return _failed(method, len(X), "non-finite values (NaN or inf) in initial_pose", t0)
    if method == "weighted" and initial_pose is not None:
        if not np.any(X @ initial_pose[2, :3] + initial_pose[2, 3] > 0):
            return _failed(method, len(X), "all points are behind the camera under initial_pose", t0)
        T = initial_pose
        ok, reason = True, None
    else:
        out = score_ransac(
            X,
            uv,
            Km,
            s,
            max_iterations=max_iterations,
            reprojection_error=thr,
            seed=int(seed),
            confidence=confidence,
            min_inliers=min_inliers,
            prior=initial_pose,  # weighted + initial_pose never gets here
            **opts,
        )
        T, ok, iterations, e2 = out.T, out.found, out.iterations, out.errors_sq
        reason = None if ok else _ransac_reason(out.inliers, min_inliers, len(X), out.cost)
        timings["ransac"] = out.timings_ms.get("total", 0.0)
        if method == "score_ransac":
            timings.update({k: v for k, v in out.timings_ms.items() if k != "total"})
    if method == "weighted" and ok:
        tic = time.perf_counter()
        T, _, used = weighted_refine(
            T, X, uv, Km, s, iterations=lm_iterations, relative_delta=relative_delta, gate_px=gate_px
        )
        timings["refine"] = 1e3 * (time.perf_counter() - tic)
        e2 = None
        if int(used.sum()) < MIN_CORRESPONDENCES:
            ok, reason = False, f"too few correspondences near the initial pose ({int(used.sum())})"
    return _finish(method, ok, T, X, uv, Km, thr, min_inliers, iterations, reason, t0, timings, e2)


def pose_inliers(
    T_camera_from_cloud: np.ndarray, points3d: np.ndarray, pixels: np.ndarray, K: np.ndarray,
    reprojection_error: float,
) -> np.ndarray:  # fmt: skip
    """The inlier rule of every method (module doc) for a given pose: (N,) bool, reprojection error of
    points3d (N,3) under T_camera_from_cloud (4,4) against pixels (N,2) below ``reprojection_error`` px and
    in front of the camera. Non-finite inputs are outliers."""
    T = np.asarray(T_camera_from_cloud, np.float64)
    X = np.asarray(points3d, np.float64).reshape(-1, 3)
    uv = np.asarray(pixels, np.float64).reshape(-1, 2)
    if len(X) == 0 or not np.all(np.isfinite(T)):
        return np.zeros(len(X), dtype=bool)
    with np.errstate(invalid="ignore", over="ignore"):
        e2 = reprojection_sq(T, X, uv, np.asarray(K, np.float64))
        return np.nan_to_num(e2, nan=np.inf) < float(reprojection_error) ** 2


def _ransac_reason(inliers: np.ndarray, min_inliers: int, n: int, cost: float) -> str:
    if not math.isfinite(cost):
        return "RANSAC found no pose with points in front of the camera"
    need = max(MIN_CORRESPONDENCES, min(int(min_inliers), n))
    return f"RANSAC found no pose with enough inliers in front of the camera ({int(inliers.sum())} < {need})"
