"""``grip bench pose``: the PnP solvers on synthetic correspondence sets that look like the task.

Each trial draws N (2048) correspondences for a 640x480 Kinect-like camera (fx = fy = 585, cx = 320,
cy = 240): points 0.5–5 m in front of the camera, seen by a random camera pose; inlier pixels carry
Gaussian noise of 1–2 px (sigma drawn per point); outliers keep their 3D point but get a pixel drawn
uniformly over the image. Scores overlap like a real matcher's: a latent N(mu, 1) for inliers and
N(0, 1) for outliers, squashed by a sigmoid, with mu = sqrt(2) Phi^-1(AUC) so that the ROC AUC of
score vs inlier is the requested one (0.8; the measured AUC is printed). Every method sees the same
trials, in turn, so machine load hits them alike; times are wall-clock per ``solve_pnp`` call.

Reported per method and outlier ratio: success rate (rotation error < 5 deg and translation error
< 10 cm), median rotation / translation error, median and p90 time per call and the median time
relative to OpenCV-50k in the same run.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from statistics import NormalDist
from typing import Any

import numpy as np

from grip.errors import GripInputError
from grip.geometry import K_7SCENES, invert_pose, make_pose, quaternion_to_matrix, rotation_angle_deg
from grip.pnp import solve_pnp
from grip.pnp.backends import poselib_available

DEFAULT_OUTLIERS = (0.3, 0.6, 0.8, 0.9, 0.95)
DEFAULT_METHODS = ("score_ransac", "weighted", "opencv", "poselib")
IMAGE_WH = (640, 480)
SUCCESS_ROT_DEG = 5.0
SUCCESS_TRANS_M = 0.10


# ----------------------------------------------------------------------------- synthetic data
def score_shift_for_auc(auc: float) -> float:
    """Mean shift mu between N(mu,1) inlier and N(0,1) outlier scores giving ROC AUC ``auc``."""
    if not 0.5 <= auc < 1.0:
        raise ValueError(f"auc must be in [0.5, 1), got {auc}")
    return math.sqrt(2.0) * NormalDist().inv_cdf(auc)


def roc_auc(scores: np.ndarray, positive: np.ndarray) -> float:
    """ROC AUC of ``scores`` (N,) for the boolean labels ``positive`` (N,) (Mann–Whitney, ties halved)."""
    scores = np.asarray(scores, dtype=np.float64)
    positive = np.asarray(positive, dtype=bool)
    n_pos = int(positive.sum())
    n_neg = len(positive) - n_pos
    if n_pos == 0 or n_neg == 0:
        return math.nan
    order = np.argsort(scores, kind="mergesort")
    ranks = np.empty(len(scores))
    s_sorted = scores[order]
    # average ranks over ties
    _, first, counts = np.unique(s_sorted, return_index=True, return_counts=True)
    avg = first + (counts + 1) / 2.0
    ranks[order] = np.repeat(avg, counts)
    return float((ranks[positive].sum() - n_pos * (n_pos + 1) / 2.0) / (n_pos * n_neg))


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly distributed 3x3 rotation (normalised Gaussian quaternion)."""
    return quaternion_to_matrix(rng.normal(size=4))


def synthetic_correspondences(
    rng: np.random.Generator,
    n: int = 2048,
    outlier_ratio: float = 0.8,
    *,
    K: np.ndarray = K_7SCENES,
    image_wh: tuple[int, int] = IMAGE_WH,
    depth_range: tuple[float, float] = (0.5, 5.0),
    noise_px: tuple[float, float] = (1.0, 2.0),
    auc: float = 0.8,
    score_noise_corr: float = 0.0,
) -> dict[str, np.ndarray]:
    """One synthetic PnP problem: ``points3d`` (n,3) cloud frame, ``pixels`` (n,2), ``scores`` (n,),
    ``inlier`` (n,) bool (by construction) and ``T_camera_from_cloud`` (4,4).

    ``score_noise_corr`` (rho in [0, 1)) makes an inlier's score also tell how accurate its pixel is:
    its latent N(0, 1) part becomes -rho * (standardised pixel-noise sigma) + sqrt(1 - rho^2) * N(0, 1)
    (same variance, so the AUC stays put); 0 = scores independent of the pixel noise.
    """
    W, H = image_wh
    uv_true = np.c_[rng.uniform(0.0, W, n), rng.uniform(0.0, H, n)]
    z = rng.uniform(depth_range[0], depth_range[1], n)
    p_cam = np.c_[(uv_true[:, 0] - K[0, 2]) / K[0, 0] * z, (uv_true[:, 1] - K[1, 2]) / K[1, 1] * z, z]
    T_cloud_from_camera = make_pose(random_rotation(rng), rng.normal(0.0, 1.0, 3))
    points3d = p_cam @ T_cloud_from_camera[:3, :3].T + T_cloud_from_camera[:3, 3]
    sigma = rng.uniform(noise_px[0], noise_px[1], n)
    pixels = uv_true + rng.normal(size=(n, 2)) * sigma[:, None]
    n_out = int(round(outlier_ratio * n))
    inlier = np.ones(n, dtype=bool)
    inlier[rng.permutation(n)[:n_out]] = False
    pixels[~inlier] = np.c_[rng.uniform(0.0, W, n_out), rng.uniform(0.0, H, n_out)]
    latent = rng.normal(size=n)
    if score_noise_corr:
        lo, hi = noise_px
        z_sigma = (sigma - 0.5 * (lo + hi)) / max((hi - lo) / math.sqrt(12.0), 1e-12)  # mean 0, var 1
        rho = float(score_noise_corr)
        latent = np.where(inlier, -rho * z_sigma + math.sqrt(1.0 - rho * rho) * latent, latent)
    latent += np.where(inlier, score_shift_for_auc(auc), 0.0)
    scores = 1.0 / (1.0 + np.exp(-latent))
    return {
        "points3d": points3d,
        "pixels": pixels,
        "scores": scores,
        "inlier": inlier,
        "T_camera_from_cloud": invert_pose(T_cloud_from_camera),
    }


# ----------------------------------------------------------------------------- running
def pose_errors(T_gt: np.ndarray, T_est: np.ndarray) -> tuple[float, float]:
    """Rotation error (deg) and translation error (m) of T_est against T_gt (both camera_from_cloud)."""
    return rotation_angle_deg(T_est[:3, :3].T @ T_gt[:3, :3]), float(
        np.linalg.norm(T_est[:3, 3] - T_gt[:3, 3])
    )


def _method_call(spec: str) -> tuple[str, dict[str, Any], bool]:
    """'score_ransac' / 'poselib:noscores' -> (method, solve_pnp keywords, use scores)."""
    name, _, flag = spec.partition(":")
    if flag not in ("", "noscores"):
        raise GripInputError("--methods", f"unknown method flag {flag!r} in {spec!r} (only ':noscores')")
    return name, {}, flag != "noscores"


def run_benchmark(
    *,
    trials: int,
    n: int,
    outliers: tuple[float, ...],
    methods: tuple[str, ...],
    seed: int,
    auc: float,
    score_noise_corr: float = 0.0,
    max_iterations: int | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run every method on the same seeded trials; returns {"config", "auc", "rows", "timing_note"}."""
    from tqdm import tqdm

    raw: dict[tuple[str, float], dict[str, list[float]]] = {}
    aucs: dict[float, float] = {}
    bar = tqdm(total=trials * len(outliers), desc="bench pose", unit="trial", disable=not progress)
    for ri, ratio in enumerate(outliers):
        all_scores, all_labels = [], []
        for trial in range(trials):
            rng = np.random.default_rng([seed, ri, trial])
            prob = synthetic_correspondences(rng, n, ratio, auc=auc, score_noise_corr=score_noise_corr)
            all_scores.append(prob["scores"])
            all_labels.append(prob["inlier"])
            # rotate the order of the methods per trial so that none always runs first
            order = [methods[(trial + k) % len(methods)] for k in range(len(methods))]
            for spec in order:
                name, kw, use_scores = _method_call(spec)
                if max_iterations is not None and name != "opencv":  # OpenCV keeps the protocol's 50,000
                    kw = {**kw, "max_iterations": max_iterations}
                tic = time.perf_counter()
                res = solve_pnp(
                    prob["points3d"],
                    prob["pixels"],
                    K_7SCENES,
                    prob["scores"] if use_scores else None,
                    method=name,
                    seed=trial,
                    **kw,
                )
                dt = 1e3 * (time.perf_counter() - tic)
                rot, trans = pose_errors(prob["T_camera_from_cloud"], res.T_camera_from_cloud)
                if not res.success:
                    rot, trans = math.inf, math.inf
                rec = raw.setdefault(
                    (spec, ratio), {k: [] for k in ("rot", "trans", "ms", "refine_ms", "iters", "stages")}
                )
                rec["rot"].append(rot)
                rec["trans"].append(trans)
                rec["ms"].append(dt)
                rec["refine_ms"].append(
                    res.timings_ms.get("refine", math.nan) if name == "weighted" else math.nan
                )
                rec["iters"].append(res.iterations)
                rec["stages"].append({k: v for k, v in res.timings_ms.items() if k != "total"})
            bar.update(1)
        aucs[ratio] = roc_auc(np.concatenate(all_scores), np.concatenate(all_labels))
    bar.close()

    rows = []
    for ratio in outliers:
        ref = raw.get(("opencv", ratio))
        ref_ms = float(np.median(ref["ms"])) if ref else math.nan
        for spec in methods:
            rec = raw[(spec, ratio)]
            rot = np.asarray(rec["rot"])
            trans = np.asarray(rec["trans"])
            ms = np.asarray(rec["ms"])
            ok = (rot < SUCCESS_ROT_DEG) & (trans < SUCCESS_TRANS_M)
            refine = np.asarray(rec["refine_ms"])
            rows.append(
                {
                    "method": spec,
                    "outlier_ratio": ratio,
                    "trials": len(ms),
                    "success_rate": float(ok.mean()),
                    "median_rot_deg": float(np.median(rot)),
                    "median_trans_m": float(np.median(trans)),
                    "median_ms": float(np.median(ms)),
                    "p90_ms": float(np.percentile(ms, 90)),
                    "time_vs_opencv": float(np.median(ms) / ref_ms) if ref else math.nan,
                    "median_refine_ms": float(np.nanmedian(refine))
                    if np.isfinite(refine).any()
                    else math.nan,
                    "median_iterations": float(np.median(rec["iters"])),
                    "median_stage_ms": {
                        k: float(np.median([st.get(k, 0.0) for st in rec["stages"]]))
                        for k in sorted({k for st in rec["stages"] for k in st})
                    },
                }
            )
    return {
        "config": {
            "trials": trials,
            "n": n,
            "outliers": list(outliers),
            "methods": list(methods),
            "seed": seed,
            "target_auc": auc,
            "score_noise_corr": score_noise_corr,
            "max_iterations": max_iterations,
            "K": K_7SCENES.tolist(),
            "image_wh": list(IMAGE_WH),
            "depth_range_m": [0.5, 5.0],
            "noise_px": [1.0, 2.0],
            "success": f"rotation < {SUCCESS_ROT_DEG} deg and translation < {SUCCESS_TRANS_M * 100:.0f} cm",
        },
        "auc": {str(k): v for k, v in aucs.items()},
        "rows": rows,
    }


# ----------------------------------------------------------------------------- output
def _fmt(x: float, spec: str) -> str:
    return "inf" if math.isinf(x) else ("–" if math.isnan(x) else format(x, spec))


def format_table(result: dict[str, Any], markdown: bool) -> str:
    """Human-readable (or markdown) table of the benchmark rows."""
    head = [
        "method",
        "outliers",
        "success %",
        "med rot (deg)",
        "med trans (cm)",
        "med ms",
        "p90 ms",
        "x OpenCV time",
        "refine ms",
    ]
    lines = []
    body = []
    for r in result["rows"]:
        body.append(
            [
                r["method"],
                f"{r['outlier_ratio']:.2f}",
                f"{100 * r['success_rate']:.1f}",
                _fmt(r["median_rot_deg"], ".3f"),
                _fmt(100 * r["median_trans_m"], ".2f"),
                _fmt(r["median_ms"], ".2f"),
                _fmt(r["p90_ms"], ".2f"),
                _fmt(r["time_vs_opencv"], ".4f"),
                _fmt(r["median_refine_ms"], ".2f"),
            ]
        )
    if markdown:
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "|".join("---" if i == 0 else "---:" for i in range(len(head))) + "|")
        lines += ["| " + " | ".join(row) + " |" for row in body]
    else:
        widths = [max(len(h), *(len(row[i]) for row in body)) for i, h in enumerate(head)]
        lines.append("  ".join(h.rjust(w) for h, w in zip(head, widths)))
        lines += ["  ".join(c.rjust(w) for c, w in zip(row, widths)) for row in body]
    return "\n".join(lines)


def format_stages(result: dict[str, Any], markdown: bool) -> str:
    """Median time per stage (ms) of the methods that report stages (score_ransac, weighted)."""
    rows = [r for r in result["rows"] if r.get("median_stage_ms")]
    if not rows:
        return ""
    lines = []
    for r in rows:
        parts = ", ".join(f"{k} {v:.2f}" for k, v in r["median_stage_ms"].items())
        text = (
            f"{r['method']} @ {r['outlier_ratio']:.2f}: {parts}; median samples {r['median_iterations']:.0f}"
        )
        lines.append(f"- {text}" if markdown else text)
    return "median time per stage (ms):\n" + "\n".join(lines)


def _json_safe(obj: Any) -> Any:
    """inf / NaN -> None (strict JSON)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    return obj


def _versions() -> dict[str, str]:
    import platform

    import cv2

    out = {"python": platform.python_version(), "numpy": np.__version__, "opencv": cv2.__version__}
    if poselib_available():
        import importlib

        out["poselib"] = str(getattr(importlib.import_module("poselib"), "__version__", "?"))
    return out


def _float_list(text: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from exc
    if not vals or any(not 0.0 <= v < 1.0 for v in vals):
        raise argparse.ArgumentTypeError(f"outlier ratios must be in [0, 1), got {text!r}")
    return vals


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--trials", type=int, default=300, help="seeded trials per outlier ratio (default 300)"
    )
    parser.add_argument("--n", type=int, default=2048, help="correspondences per trial (default 2048)")
    parser.add_argument(
        "--outliers",
        type=_float_list,
        default=DEFAULT_OUTLIERS,
        help="comma-separated outlier ratios (default 0.3,0.6,0.8,0.9,0.95)",
    )
    parser.add_argument(
        "--methods",
        default=None,
        help="comma-separated methods: score_ransac, weighted, opencv, poselib (default: all; poselib if "
        "installed); append ':noscores' to run one without scores (e.g. score_ransac:noscores)",
    )
    parser.add_argument("--seed", type=int, default=0, help="base seed of the trials (default 0)")
    parser.add_argument(
        "--auc", type=float, default=0.8, help="ROC AUC of the synthetic scores (default 0.8)"
    )
    parser.add_argument(
        "--score-noise-corr",
        type=float,
        default=0.0,
        help="correlation (0..1) between an inlier's score and the accuracy of its pixel (default 0: none)",
    )
    parser.add_argument(
        "--max-iterations",
        type=int,
        default=None,
        help="max_iterations for every method but opencv (default: solve_pnp's, 500; opencv keeps 50,000)",
    )
    parser.add_argument("--json", type=Path, default=None, metavar="OUT", help="write the results as JSON")
    parser.add_argument("--markdown", action="store_true", help="print the table as markdown")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    if args.trials < 1 or args.n < 4:
        raise GripInputError("arguments", f"--trials must be >= 1 and --n >= 4, got {args.trials}, {args.n}")
    if args.max_iterations is not None and args.max_iterations < 1:
        raise GripInputError("--max-iterations", f"must be >= 1, got {args.max_iterations}")
    if not 0.5 <= args.auc < 1.0:
        raise GripInputError("--auc", f"must be in [0.5, 1), got {args.auc}")
    if not 0.0 <= args.score_noise_corr < 1.0:
        raise GripInputError("--score-noise-corr", f"must be in [0, 1), got {args.score_noise_corr}")
    if args.methods is None:
        methods = tuple(m for m in DEFAULT_METHODS if m != "poselib" or poselib_available())
    else:
        methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
    for spec in methods:
        name, _, _ = _method_call(spec)
        if name not in DEFAULT_METHODS and name != "ransac":
            raise GripInputError("--methods", f"unknown method {name!r}; choose from {list(DEFAULT_METHODS)}")
        if name == "poselib" and not poselib_available():
            raise GripInputError("--methods", "poselib is not installed (pip install poselib)")
    result = run_benchmark(
        trials=args.trials,
        n=args.n,
        outliers=tuple(args.outliers),
        methods=methods,
        seed=args.seed,
        auc=args.auc,
        score_noise_corr=args.score_noise_corr,
        max_iterations=args.max_iterations,
        progress=not args.no_progress,
    )
    result["config"]["versions"] = _versions()
    aucs = ", ".join(f"{k}: {v:.3f}" for k, v in result["auc"].items())
    print(
        f"trials per setting: {args.trials}, N = {args.n}, seed {args.seed}, "
        f"score/noise correlation {args.score_noise_corr}"
    )
    print(f"measured score ROC AUC (inlier vs outlier) per outlier ratio: {aucs}")
    print(format_table(result, markdown=args.markdown))
    stages = format_stages(result, markdown=args.markdown)
    if stages:
        print(stages)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(_json_safe(result), indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0
