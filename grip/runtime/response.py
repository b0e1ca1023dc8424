"""The response JSON of a registration (DESIGN §5), built here and only here: ``grip register`` (bundle or
checkpoint), ``grip eval``'s per-pair poses and the HTTP service all call :func:`registration_json`.

    {"success", "reason" (only when it failed), "pose": {"T_camera_from_cloud", "rotation", "translation",
     "quaternion_wxyz"} | null, "num_correspondences", "num_inliers", "inlier_ratio",
     "correspondences": {"pixels", "points", "scores", "inlier"}, "stage1": {"pose", "num_correspondences",
     "num_inliers"} | null, "stage2": {"initial_pose", "initial_pose_inliers", "kept_initial_pose",
     "hypotheses", "chosen_hypothesis"} | null, "cloud_up" (only with the option), "timings_ms":
     {grip.runtime.pipeline.TIMING_KEYS}, "model": {"name", "version", "sha256", "stage"}}

``pose`` is null unless the registration passed the acceptance rule (docs/engine.md); ``num_inliers`` and
``inlier_ratio`` are those of the final PnP either way. ``stage1`` is stage 1's PnP (T0), null when an
initial pose was given. ``stage2`` (an extra beside DESIGN §5's fields; null when stage 2 did not run) is
the T0 the reported result was refined from, its inliers on stage 2's correspondences, whether it was kept
as the pose (grip.runtime.pipeline.keep_initial_pose), and how many T0 hypotheses stage 2 refined / which one
won. ``cloud_up`` (an extra, present when the request gave the option) is the unit up direction of the cloud's
frame the registration ran with: the one given, or the one "auto" chose.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from grip import geometry
from grip.runtime.pipeline import TIMING_KEYS, Registration, StageResult


def pose_json(T: np.ndarray | None) -> dict[str, Any] | None:
    """The pose object of a 4x4 ``T_camera_from_cloud`` (None -> None)."""
    if T is None:
        return None
    T = np.asarray(T, np.float64)
    return {
        "T_camera_from_cloud": T.tolist(),
        "rotation": T[:3, :3].tolist(),
        "translation": T[:3, 3].tolist(),
        "quaternion_wxyz": geometry.matrix_to_quaternion(T[:3, :3]).tolist(),
    }


def stage_summary(result: StageResult | None) -> dict[str, Any] | None:
    if result is None:
        return None
    return {
        "pose": pose_json(result.T_camera_from_cloud),
        "num_correspondences": result.num_correspondences,
        "num_inliers": int(result.num_inliers),
    }


def stage2_summary(reg: Registration) -> dict[str, Any] | None:
    """The ``stage2`` object (module doc), None when stage 2 did not run."""
    if not reg.refined:
        return None
    n0 = reg.final.initial_pose_inliers
    return {
        "initial_pose": pose_json(reg.T_init),
        "initial_pose_inliers": None if n0 is None else int(n0),
        "kept_initial_pose": bool(reg.kept_initial_pose),
        "hypotheses": int(reg.hypotheses),
        "chosen_hypothesis": int(reg.chosen_hypothesis),
    }


def correspondences_json(result: StageResult, limit: int | None = None) -> dict[str, list]:
    """The final matches (best first), at most ``limit`` of them."""
    n = result.num_correspondences if limit is None else max(0, min(int(limit), result.num_correspondences))
    inliers = result.inliers if result.inliers is not None else np.zeros(result.num_correspondences, bool)
    return {
        "pixels": np.asarray(result.pixels[:n], np.float64).tolist(),
        "points": np.asarray(result.points[:n], np.float64).tolist(),
        "scores": np.asarray(result.scores[:n], np.float64).tolist(),
        "inlier": np.asarray(inliers[:n], bool).tolist(),
    }


def registration_json(
    reg: Registration,
    *,
    return_correspondences: bool = True,
    max_correspondences: int | None = None,
    extra_timings: dict[str, float | None] | None = None,
) -> dict[str, Any]:
    """The response dict of a :class:`grip.runtime.pipeline.Registration` (module doc). ``extra_timings``
    (e.g. the caller's ``decode`` and ``total``) override the registration's."""
    timings = {k: reg.timings_ms.get(k) for k in TIMING_KEYS}
    timings.update(extra_timings or {})
    out: dict[str, Any] = {"success": bool(reg.success)}
    if not reg.success:
        out["reason"] = reg.reason or "registration failed"
    out.update(
        pose=pose_json(reg.T_camera_from_cloud),
        num_correspondences=reg.final.num_correspondences,
        num_inliers=int(reg.num_inliers),
        inlier_ratio=round(float(reg.inlier_ratio), 6),
    )
    if return_correspondences:
        out["correspondences"] = correspondences_json(reg.final, max_correspondences)
    out["stage1"] = stage_summary(reg.stage1)
    out["stage2"] = stage2_summary(reg)
    if reg.cloud_up is not None:
        out["cloud_up"] = [round(float(x), 6) for x in reg.cloud_up]
    out["timings_ms"] = {k: None if v is None else round(float(v), 3) for k, v in timings.items()}
    out["model"] = dict(reg.model)
    return out
