"""Third-party PnP backends behind ``grip.pnp.solve_pnp``: OpenCV (the peers' baseline) and PoseLib.

Both take validated float64 inputs (see grip.pnp) and return ``(ok, T_camera_from_cloud, iterations,
message)``; the caller derives inliers and success the same way for every method. PoseLib is optional:
it is imported only when ``method="poselib"`` is asked for.
"""

from __future__ import annotations

import importlib
from typing import Any

import cv2
import numpy as np

from grip.geometry import make_pose

# PoseLib silently ignores keys it does not know, so every option we pass is listed (and typed) here.
POSELIB_RANSAC_KEYS: dict[str, type] = {
    "max_iterations": int,
    "min_iterations": int,
    "dyn_num_trials_mult": float,
    "success_prob": float,
    "max_reproj_error": float,
    "seed": int,
    "progressive_sampling": bool,
    "max_prosac_iterations": int,
}
POSELIB_BUNDLE_KEYS: dict[str, type] = {
    "max_iterations": int,
    "loss_scale": float,
    "loss_type": str,
    "gradient_tol": float,
    "step_tol": float,
    "initial_lambda": float,
    "min_lambda": float,
    "max_lambda": float,
    "verbose": bool,
}
POSELIB_LOSSES = ("TRIVIAL", "TRUNCATED", "HUBER", "CAUCHY", "TRUNCATED_LE_ZACH")


def solve_opencv(
    points: np.ndarray,
    pixels: np.ndarray,
    K: np.ndarray,
    *,
    max_iterations: int,
    reprojection_error: float,
    confidence: float,
) -> tuple[bool, np.ndarray, int, str | None]:
    """PROTOCOL.md §4 baseline: cv2.solvePnPRansac with SOLVEPNP_P3P, no initial guess.

    OpenCV re-estimates the final pose on the RANSAC inliers itself (with EPnP when the flag is P3P),
    so this one call is the whole baseline. OpenCV's RANSAC has its own fixed random state and does not
    report its iteration count (returned as -1).
    """
    try:
        ok, rvec, tvec, _ = cv2.solvePnPRansac(
            np.ascontiguousarray(points, dtype=np.float64),
            np.ascontiguousarray(pixels, dtype=np.float64),
            np.ascontiguousarray(K, dtype=np.float64),
            None,
            useExtrinsicGuess=False,
            iterationsCount=int(max_iterations),
            reprojectionError=float(reprojection_error),
            confidence=float(confidence),
            flags=cv2.SOLVEPNP_P3P,
        )
    except cv2.error as exc:
        return False, np.eye(4), -1, f"OpenCV solvePnPRansac failed: {str(exc).strip().splitlines()[-1]}"
    if not ok or rvec is None or tvec is None:
        return False, np.eye(4), -1, "OpenCV solvePnPRansac found no pose"
    R, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))
    T = make_pose(R, np.asarray(tvec, dtype=np.float64).reshape(3))
    if not np.all(np.isfinite(T)):
        return False, np.eye(4), -1, "OpenCV solvePnPRansac returned a non-finite pose"
    return True, T, -1, None


def poselib_available() -> bool:
    """True when the optional ``poselib`` package can be imported."""
    try:
        importlib.import_module("poselib")
    except ImportError:
        return False
    return True


def _import_poselib() -> Any:
    try:
        return importlib.import_module("poselib")
    except ImportError as exc:
        raise ImportError(
            "method='poselib' needs the optional 'poselib' package (pip install poselib); "
            "it is not a dependency of grip"
        ) from exc


def _typed_options(given: dict[str, Any] | None, allowed: dict[str, type], what: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in (given or {}).items():
        if key not in allowed:
            raise ValueError(f"unknown PoseLib {what} option {key!r}; known: {sorted(allowed)}")
        kind = allowed[key]
        if kind is bool:
            if not isinstance(value, (bool, np.bool_)):
                raise ValueError(f"PoseLib {what} option {key!r} must be a bool, got {type(value).__name__}")
            out[key] = bool(value)
        elif kind is str:
            out[key] = str(value)
        else:
            out[key] = kind(value)
    if "loss_type" in out and out["loss_type"] not in POSELIB_LOSSES:
        raise ValueError(f"PoseLib loss_type must be one of {POSELIB_LOSSES}, got {out['loss_type']!r}")
    return out


def poselib_options(
    *,
    progressive: bool,
    max_iterations: int,
    reprojection_error: float,
    confidence: float,
    seed: int,
    min_iterations: int,
    prosac_growth: float,
    ransac_options: dict[str, Any] | None,
    bundle_options: dict[str, Any] | None,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The explicit (ransac_opt, bundle_opt) dicts sent to PoseLib; caller overrides are validated."""
    ransac = {
        "max_iterations": int(max_iterations),
        "min_iterations": int(min(min_iterations, max_iterations)),
        "max_reproj_error": float(reprojection_error),
        "success_prob": float(confidence),
        "seed": int(seed) & 0xFFFFFFFF,
        "progressive_sampling": bool(progressive),
        "max_prosac_iterations": int(prosac_growth),
    }
    ransac.update(_typed_options(ransac_options, POSELIB_RANSAC_KEYS, "ransac"))
    bundle: dict[str, Any] = {"loss_type": "TRUNCATED", "loss_scale": float(reprojection_error)}
    bundle.update(_typed_options(bundle_options, POSELIB_BUNDLE_KEYS, "bundle"))
    return ransac, bundle


def solve_poselib(
    points: np.ndarray,
    pixels: np.ndarray,
    K: np.ndarray,
    scores: np.ndarray | None,
    *,
    ransac_opt: dict[str, Any],
    bundle_opt: dict[str, Any],
) -> tuple[bool, np.ndarray, int, str | None]:
    """PoseLib's estimate_absolute_pose (LO-RANSAC, PROSAC when ``progressive_sampling``).

    PoseLib's PROSAC takes the correspondences in ranked order, so they are sorted by score first.
    The camera is PoseLib's PINHOLE model (fx, fy, cx, cy); a skew in K is not supported there.
    """
    poselib = _import_poselib()
    if abs(float(K[0, 1])) > 1e-12:
        return False, np.eye(4), 0, "PoseLib's pinhole camera has no skew term (K[0, 1] != 0)"
    order = np.argsort(-scores, kind="stable") if scores is not None else np.arange(len(points))
    camera = {
        "model": "PINHOLE",
        "width": int(max(1.0, 2.0 * K[0, 2] + 1.0)),
        "height": int(max(1.0, 2.0 * K[1, 2] + 1.0)),
        "params": [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])],
    }
    try:
        pose, info = poselib.estimate_absolute_pose(
            np.ascontiguousarray(pixels[order]),
            np.ascontiguousarray(points[order]),
            camera,
            ransac_opt,
            bundle_opt,
        )
    except (RuntimeError, ValueError) as exc:
        return False, np.eye(4), 0, f"PoseLib failed: {exc}"
    iterations = int(info.get("iterations", 0))
    T = make_pose(np.asarray(pose.R, dtype=np.float64), np.asarray(pose.t, dtype=np.float64))
    if int(info.get("num_inliers", 0)) == 0 or not np.all(np.isfinite(T)):
        return False, np.eye(4), iterations, "PoseLib found no pose"
    return True, T, iterations, None
