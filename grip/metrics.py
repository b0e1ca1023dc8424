"""Registration metrics exactly as the peers compute them (PROTOCOL §3), and the per-scene aggregation.

- IR (inlier ratio), per pair: fraction of predicted (pixel, point) correspondences whose pixel,
  back-projected with the sensor depth at the rounded pixel, lies within 0.05 m of the point moved by the
  ground-truth pose. Pixels without valid depth are outliers; a pair with no correspondences has IR = 0.
- FMR: fraction of pairs with IR >= 0.10.
- RR: fraction of pairs with RMSE = sqrt(mean_i |T_gt p_i - T_est p_i|^2) < 0.10 m over all fragment points
  fed to the network. A pair whose estimation failed (no pose, or fewer than 4 correspondences) is not
  registered. GRIP's RR curve uses thresholds 2..10 cm.
- RRE (degrees) and RTE (metres) on registered pairs only; per-scene mean and median.
- Aggregation: mean over the pairs of each scene, then the unweighted mean over scenes. Scene RRE / RTE are
  undefined (None) without a registered pair; the over-scene RRE / RTE means skip such scenes.

In the eval JSON (DESIGN §5) IR, FMR, RR are percentages (per pair too), RRE degrees, RTE metres, curve
thresholds centimetres; non-finite values (failed RMSE, undefined means) are written as null.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from grip import geometry
from grip.errors import GripInputError

IR_RADIUS = 0.05
FMR_THRESHOLD = 0.10
RR_THRESHOLD = 0.10
RR_CURVE_CM: tuple[int, ...] = tuple(range(2, 11))
MIN_CORRESPONDENCES = 4


# ----------------------------------------------------------------------------- per-pair metrics
def inlier_mask(
    pixels: np.ndarray,
    points: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    T_camera_from_cloud: np.ndarray,
    radius: float = IR_RADIUS,
) -> np.ndarray:
    """(M,) bool: correspondence i is an inlier (see :func:`inlier_ratio`)."""
    return inlier_distances(pixels, points, depth, K, T_camera_from_cloud) < radius


def inlier_distances(
    pixels: np.ndarray, points: np.ndarray, depth: np.ndarray, K: np.ndarray, T_camera_from_cloud: np.ndarray
) -> np.ndarray:
    """(M,) metres between each pixel (M, 2), rounded and back-projected with the sensor ``depth`` (H, W), and
    its point (M, 3) moved by the ground-truth pose: the distance IR thresholds; inf where the pixel has no
    depth (always an outlier)."""
    pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pixels) != len(points):
        raise GripInputError(
            "correspondences", f"{len(pixels)} pixels but {len(points)} points", field="shape"
        )
    if len(pixels) == 0:
        return np.zeros(0, dtype=np.float64)
    rounded = np.rint(pixels)
    z = geometry.sample_depth_nearest(np.asarray(depth), rounded)
    pix_cam = geometry.backproject_pixels(rounded, z, K)
    pts_cam = geometry.transform_points(T_camera_from_cloud, points)
    dist = np.linalg.norm(pix_cam - pts_cam, axis=1)
    dist[z <= 0] = np.inf
    return dist


def inlier_ratio(
    pixels: np.ndarray,
    points: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    T_camera_from_cloud: np.ndarray,
    radius: float = IR_RADIUS,
) -> float:
    """IR of M predicted correspondences: pixels (M,2) (u, v), points (M,3) in the cloud frame, sensor depth
    (H,W) metres, K (3,3), ground-truth T_camera_from_cloud (4,4). Fraction in [0, 1]; M = 0 -> 0.0."""
    mask = inlier_mask(pixels, points, depth, K, T_camera_from_cloud, radius)
    return float(mask.mean()) if len(mask) else 0.0


def registration_rmse(points: np.ndarray, T_gt: np.ndarray, T_est: np.ndarray) -> float:
    """sqrt(mean_i |T_gt p_i - T_est p_i|^2) over points (N,3), metres."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0:
        raise GripInputError("points", "RMSE needs at least one point", field="shape")
    diff = geometry.transform_points(T_gt, points) - geometry.transform_points(T_est, points)
    return float(np.sqrt(np.mean(np.sum(diff * diff, axis=1))))


def rotation_error_deg(R_gt: np.ndarray, R_est: np.ndarray) -> float:
    """RRE = arccos((trace(R_est^T R_gt) - 1) / 2) in degrees (argument clipped to [-1, 1])."""
    R_gt = np.asarray(R_gt, dtype=np.float64)[:3, :3]
    R_est = np.asarray(R_est, dtype=np.float64)[:3, :3]
    c = (np.trace(R_est.T @ R_gt) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def translation_error(t_gt: np.ndarray, t_est: np.ndarray) -> float:
    """RTE = |t_gt - t_est| in metres."""
    return float(
        np.linalg.norm(
            np.asarray(t_gt, dtype=np.float64).reshape(3) - np.asarray(t_est, dtype=np.float64).reshape(3)
        )
    )


# ----------------------------------------------------------------------------- pair records
def _finite_or_none(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


@dataclass(frozen=True, eq=False)
class PairResult:
    """The evaluation of one pair. ``inlier_ratio`` is a fraction; ``rmse`` is inf when estimation failed."""

    scene: str
    image: str
    cloud: str
    num_correspondences: int
    inlier_ratio: float
    rmse: float
    rre_deg: float | None = None
    rte_m: float | None = None
    T_camera_from_cloud_est: np.ndarray | None = None
    num_inliers: int | None = None

    def registered(self, threshold: float = RR_THRESHOLD) -> bool:
        return bool(math.isfinite(self.rmse) and self.rmse < threshold)

    def to_json(self) -> dict[str, Any]:
        """The pair entry of the eval JSON (IR in percent)."""
        T = self.T_camera_from_cloud_est
        return {
            "scene": self.scene,
            "image": self.image,
            "cloud": self.cloud,
            "num_correspondences": int(self.num_correspondences),
            "num_inliers": None if self.num_inliers is None else int(self.num_inliers),
            "IR": 100.0 * float(self.inlier_ratio),
            "rmse": _finite_or_none(self.rmse),
            "registered": self.registered(),
            "RRE": _finite_or_none(self.rre_deg),
            "RTE": _finite_or_none(self.rte_m),
            "T_camera_from_cloud_est": None if T is None else np.asarray(T, dtype=np.float64).tolist(),
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> PairResult:
        """Inverse of :meth:`to_json` (IR percent -> fraction, null RMSE -> inf)."""
        try:
            T = d.get("T_camera_from_cloud_est")
            rmse = d.get("rmse")
            return cls(
                scene=str(d["scene"]),
                image=str(d.get("image", "")),
                cloud=str(d.get("cloud", "")),
                num_correspondences=int(d.get("num_correspondences", 0)),
                inlier_ratio=float(d["IR"]) / 100.0,
                rmse=math.inf if rmse is None else float(rmse),
                rre_deg=None if d.get("RRE") is None else float(d["RRE"]),
                rte_m=None if d.get("RTE") is None else float(d["RTE"]),
                T_camera_from_cloud_est=None if T is None else np.asarray(T, dtype=np.float64),
                num_inliers=None if d.get("num_inliers") is None else int(d["num_inliers"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise GripInputError("pair record", f"bad pair record ({exc!r})", field="values") from None


def evaluate_pair(
    scene: str,
    image: str,
    cloud: str,
    pixels: np.ndarray,
    points: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    T_gt: np.ndarray,
    T_est: np.ndarray | None,
    eval_points: np.ndarray,
    *,
    radius: float = IR_RADIUS,
) -> PairResult:
    """All metrics of one pair.

    ``pixels`` (M,2) / ``points`` (M,3): the predicted correspondences; ``T_est`` the estimated
    T_camera_from_cloud or None when estimation failed; ``eval_points`` (N,3): the fragment points fed to the
    network (the RMSE points). Fewer than 4 correspondences count as a failed estimation.
    """
    mask = inlier_mask(pixels, points, depth, K, T_gt, radius)
    m = len(mask)
    ir = float(mask.mean()) if m else 0.0
    if (
        T_est is None
        or m < MIN_CORRESPONDENCES
        or not np.all(np.isfinite(np.asarray(T_est, dtype=np.float64)))
    ):
        return PairResult(scene, image, cloud, m, ir, math.inf, None, None, None, int(mask.sum()))
    T_est = np.asarray(T_est, dtype=np.float64)
    T_gt = np.asarray(T_gt, dtype=np.float64)
    return PairResult(
        scene=scene,
        image=image,
        cloud=cloud,
        num_correspondences=m,
        inlier_ratio=ir,
        rmse=registration_rmse(eval_points, T_gt, T_est),
        rre_deg=rotation_error_deg(T_gt[:3, :3], T_est[:3, :3]),
        rte_m=translation_error(T_gt[:3, 3], T_est[:3, 3]),
        T_camera_from_cloud_est=T_est,
        num_inliers=int(mask.sum()),
    )


# ----------------------------------------------------------------------------- aggregation
def _as_results(results: Iterable[PairResult | Mapping[str, Any]]) -> list[PairResult]:
    return [r if isinstance(r, PairResult) else PairResult.from_json(r) for r in results]


def _by_scene(results: Sequence[PairResult]) -> dict[str, list[PairResult]]:
    out: dict[str, list[PairResult]] = {}
    for r in results:
        out.setdefault(r.scene, []).append(r)
    return out


def _mean(values: Iterable[float | None]) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.mean(vals)) if vals else None


def rr_curve(
    results: Iterable[PairResult | Mapping[str, Any]], thresholds_cm: Sequence[int] = RR_CURVE_CM
) -> dict[str, float | None]:
    """RR (percent) per RMSE threshold in cm (keys "2" .. "10"): per-scene mean, then mean over scenes."""
    scenes = _by_scene(_as_results(results))
    out: dict[str, float | None] = {}
    for t in thresholds_cm:
        per_scene = [100.0 * float(np.mean([r.registered(t / 100.0) for r in rs])) for rs in scenes.values()]
        out[str(t)] = _mean(per_scene)
    return out


def scene_metrics(
    results: Sequence[PairResult], *, rr_threshold: float = RR_THRESHOLD, fmr_threshold: float = FMR_THRESHOLD
) -> dict[str, Any]:
    """Means over one scene's pairs: IR, FMR, RR (percent), RRE / RTE mean and median (registered only)."""
    if not results:
        raise GripInputError("results", "no pairs to aggregate", field="shape")
    ir = np.array([r.inlier_ratio for r in results])
    reg = [r for r in results if r.registered(rr_threshold) and r.rre_deg is not None and r.rte_m is not None]
    rre = [float(r.rre_deg) for r in reg]  # type: ignore[arg-type]
    rte = [float(r.rte_m) for r in reg]  # type: ignore[arg-type]
    return {
        "IR": 100.0 * float(ir.mean()),
        "FMR": 100.0 * float(np.mean(ir >= fmr_threshold - 1e-12)),
        "RR": 100.0 * float(np.mean([r.registered(rr_threshold) for r in results])),
        "RRE": float(np.mean(rre)) if rre else None,
        "RTE": float(np.mean(rte)) if rte else None,
        "RRE_median": float(np.median(rre)) if rre else None,
        "RTE_median": float(np.median(rte)) if rte else None,
        "pairs": len(results),
        "registered": len(reg),
    }


_MEAN_KEYS = ("IR", "FMR", "RR", "RRE", "RTE", "RRE_median", "RTE_median")


def aggregate(
    results: Iterable[PairResult | Mapping[str, Any]],
    *,
    config: Mapping[str, Any] | None = None,
    rr_threshold: float = RR_THRESHOLD,
    fmr_threshold: float = FMR_THRESHOLD,
    thresholds_cm: Sequence[int] = RR_CURVE_CM,
) -> dict[str, Any]:
    """The eval JSON of DESIGN §5 from per-pair results (PairResult objects or their JSON dicts):
    ``{"mean": {...}, "scenes": {name: {..., "pairs": n}}, "rr_curve": {"2": ..}, "pairs": [...],
    "config": {}}``.
    Scenes keep their order of first appearance."""
    res = _as_results(results)
    if not res:
        raise GripInputError("results", "no pairs to aggregate", field="shape")
    scenes = {
        name: scene_metrics(rs, rr_threshold=rr_threshold, fmr_threshold=fmr_threshold)
        for name, rs in _by_scene(res).items()
    }
    mean: dict[str, Any] = {k: _mean(s[k] for s in scenes.values()) for k in _MEAN_KEYS}
    mean["pairs"] = len(res)
    mean["scenes"] = len(scenes)
    return {
        "mean": mean,
        "scenes": scenes,
        "rr_curve": rr_curve(res, thresholds_cm),
        "pairs": [r.to_json() for r in res],
        "config": dict(config or {}),
    }


def _fmt(x: float | None, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def format_table(summary: Mapping[str, Any]) -> str:
    """Per-scene text table (IR / FMR / RR %, RRE mean / median °, RTE mean / median m) of ``aggregate``."""
    cols = ("IR", "FMR", "RR")
    head = f"{'scene':<20} {'pairs':>6} " + " ".join(f"{c:>6}" for c in cols)
    head += " " + " ".join(f"{c:>7}" for c in ("RRE", "RRE~", "RTE", "RTE~"))
    lines = [head, "-" * len(head)]

    def row(name: str, m: Mapping[str, Any], pairs: int) -> str:
        return (
            f"{name[:20]:<20} {pairs:>6d} {_fmt(m['IR'], '6.1f')} {_fmt(m['FMR'], '6.1f')} "
            f"{_fmt(m['RR'], '6.1f')} {_fmt(m['RRE'], '7.2f')} {_fmt(m['RRE_median'], '7.2f')} "
            f"{_fmt(m['RTE'], '7.3f')} {_fmt(m['RTE_median'], '7.3f')}"
        )

    for name, m in summary["scenes"].items():
        lines.append(row(name, m, int(m["pairs"])))
    lines.append("-" * len(head))
    mean = summary["mean"]
    lines.append(row("mean (over scenes)", mean, int(mean.get("pairs", 0))))
    curve = summary.get("rr_curve") or {}
    if curve:
        lines.append(
            "RR curve (RMSE < t cm): " + "  ".join(f"{k}:{_fmt(v, '.1f')}" for k, v in curve.items())
        )
    lines.append("IR/FMR/RR in %, RRE in degrees, RTE in metres (mean and median ~ over registered pairs)")
    return "\n".join(lines)
