"""The NumPy half of a registration, shared by the ONNX engine and the torch path: network features ->
grip.runtime.matching -> grip.pnp -> a :class:`StageResult` per stage, the acceptance rule, and the
:class:`Registration` that ``grip register``, ``grip eval`` and the service report (grip.runtime.response).

Pixel thresholds are original-image pixels, or pixels at ``pose.reference_width`` scaled to the image
(:func:`reference_scale`). With ``pose.coarse_prior`` (ours) a coarse pose solved on the matched
(patch centre, node) pairs is the fine score-guided RANSAC's first hypothesis. With ``pose.keep_t0`` (ours,
the default) stage 2's result keeps T0 unless the refined pose has more inliers on stage 2's
correspondences (:func:`keep_initial_pose`). With ``hypotheses`` k > 1 stage 2 runs at up to k distinct
stage-1 poses (:func:`stage1_hypotheses`, grip.pnp.pose_hypotheses) and the result with the most inliers is
reported (:func:`refine_hypotheses`). With ``matching.guided`` (ours) stage 1 matches again near where its
pose projects the cloud, once per pass, and keeps the better-supported pose (:func:`guided_passes`); with
``matching.guided_starts`` k > 1 the passes also run from k - 1 sequential-RANSAC modes and the pose with the
most support on the unguided matches is reported (:func:`guided_search`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from grip import geometry, io
from grip.errors import GripInputError
from grip.metrics import MIN_CORRESPONDENCES
from grip.pnp import pose_hypotheses, pose_inliers, solve_pnp
from grip.runtime.matching import (
    Correspondences,
    PriorWindow,
    Radii,
    coarse_correspondences,
    coarse_similarity,
    match,
)
from grip.runtime.preprocess import Prepared, coarse_pixels, fine_pixels
from grip.runtime.spec import Acceptance, InferenceSpec, PoseSettings

RANSAC_METHODS = ("score_ransac", "ransac")


@dataclass
class StageResult:
    """Matches and pose of one stage."""

    pixels: np.ndarray  # (K, 2) original-image pixels (u, v)
    points: np.ndarray  # (K, 3) cloud frame
    scores: np.ndarray  # (K,) fine cosine similarity, best first
    T_camera_from_cloud: np.ndarray | None  # (4, 4) PnP's pose, None when PnP failed
    num_inliers: int
    matches: Correspondences
    inliers: np.ndarray | None = None  # (K,) bool PnP inliers (all False when the pose failed)
    reason: str | None = None  # why PnP failed (None when it found a pose)
    pose_ms: float = 0.0  # PnP time
    match_ms: float = 0.0  # matching time
    # stage 2 (keep_initial_pose): T0's inliers on these correspondences (None: not evaluated) and whether
    # T0 was kept as the pose (it had at least the refined pose's support)
    initial_pose_inliers: int | None = None
    kept_initial_pose: bool = False
    # guided passes (guided_passes): (inliers, correspondences) of this pose on the unguided matches, which
    # the acceptance rule judges (matches picked near a pose support any pose); None: no guided pass ran
    support: tuple[int, int] | None = None

    @property
    def num_correspondences(self) -> int:
        return int(len(self.scores))

    @property
    def inlier_ratio(self) -> float:
        return float(self.num_inliers) / self.num_correspondences if self.num_correspondences else 0.0


def reference_scale(reference_width: float | None, image_width: int) -> float:
    """Factor from thresholds stated at ``reference_width`` pixels wide to the original image (1 for None)."""
    return 1.0 if reference_width is None else image_width / float(reference_width)


def pose_threshold(pose: PoseSettings, image_width: int) -> float:
    """The PnP inlier threshold in original-image pixels of an image ``image_width`` pixels wide."""
    return pose.reprojection_error * reference_scale(pose.reference_width, image_width)


def solve_pose(
    points: np.ndarray,
    pixels: np.ndarray,
    K: np.ndarray,
    scores: np.ndarray,
    pose: PoseSettings,
    method: str | None,
    prior: np.ndarray | None = None,
    *,
    threshold: float | None = None,
    seed: int = 0,
) -> tuple[np.ndarray | None, np.ndarray, str | None]:
    """PnP on original-image pixels -> (T_camera_from_cloud or None, (K,) bool inlier mask, why it failed).
    ``prior`` (4, 4): a pose score_ransac scores as its first hypothesis (ignored by the other methods);
    ``threshold``: the reprojection threshold in original-image pixels (default: pose.reprojection_error)."""
    none = np.zeros(len(points), bool)
    if len(points) < MIN_CORRESPONDENCES:
        return None, none, f"too few correspondences ({len(points)} < {MIN_CORRESPONDENCES})"
    method = method or pose.method
    extra = {"initial_pose": prior} if prior is not None and method in RANSAC_METHODS else {}
    res = solve_pnp(
        points.astype(np.float64), pixels.astype(np.float64), K, scores.astype(np.float64), method=method,
        max_iterations=None if method == "opencv" else pose.max_iterations,  # opencv: the peers' 50,000
        reprojection_error=pose.reprojection_error if threshold is None else threshold, seed=seed, **extra,
    )  # fmt: skip
    if not res.success:
        return None, none, res.reason or "PnP found no pose"
    return np.asarray(res.T_camera_from_cloud, np.float64), np.asarray(res.inliers, bool), None


def coarse_prior(
    m: Correspondences, prep: Prepared, spec: InferenceSpec, threshold: float, *, seed: int = 0
) -> np.ndarray | None:
    """Ours (pose.coarse_prior): a coarse pose from the matched (patch centre, node) pairs, solved by
    score_ransac with a threshold of one patch (the coarse stride in original-image pixels), or None."""
    pix, pts, sc = coarse_correspondences(m, coarse_pixels(spec, prep.image_hw), prep.pyramid.points[-1])
    patch = spec.coarse_stride * prep.image_hw[1] / spec.input_width
    T, _, _ = solve_pose(pts, pix, prep.K, sc, spec.pose, "score_ransac", threshold=max(threshold, patch),
                         seed=seed)  # fmt: skip
    return T


def project_at(T_camera_from_cloud: np.ndarray, points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Original-image (u, v) (N, 2) of cloud points (N, 3) at a pose (4, 4) with K (3, 3); inf behind the
    camera (never within a window)."""
    cam = geometry.transform_points(np.asarray(T_camera_from_cloud, np.float64), points)
    return geometry.project(cam, K)[0]


def prior_window(
    T0: np.ndarray, prep: Prepared, spec: InferenceSpec, radii: Radii | None = None
) -> PriorWindow | None:
    """The window of matching near ``T0``'s projections: radii (C, F), default stage 2's
    matching.prior_radius_c / _f, in pixels at pose.reference_width; None when both radii are None."""
    mc = spec.matching
    radius_c, radius_f = (mc.prior_radius_c, mc.prior_radius_f) if radii is None else radii
    if radius_c is None and radius_f is None:
        return None
    scale = reference_scale(spec.pose.reference_width, prep.image_hw[1])
    return PriorWindow(
        coarse_pixels(spec, prep.image_hw),
        project_at(T0, prep.pyramid.points[-1], prep.K),
        fine_pixels(spec, prep.image_hw),
        project_at(T0, prep.pyramid.points[0], prep.K),
        None if radius_c is None else float(radius_c) * scale,
        None if radius_f is None else float(radius_f) * scale,
    )


def match_and_solve(
    feats: tuple[np.ndarray, ...],
    prep: Prepared,
    spec: InferenceSpec,
    *,
    method: str | None = None,
    img_patch_mask: np.ndarray | None = None,
    img_pixel_mask: np.ndarray | None = None,
    prior: np.ndarray | None = None,
    T0: np.ndarray | None = None,
    seed: int = 0,
) -> StageResult:
    """(img_c (M, C), pcd_c (N_c, C), img_f (H_f*W_f, C_f), pcd_f (N_0, C_f)) normalised features of a stage
    -> grip.runtime.matching.match -> :func:`solve_pose` (``prior``: its first hypothesis; without one and
    with ``pose.coarse_prior`` the coarse pose). The masks (patches / fine pixels with sensor depth) are the
    benchmark protocol's; the engine passes none. With matching.prior_radius_* the matches
    are searched only near ``T0``'s projections (stage 2's initial pose; :func:`prior_window`); without a T0
    (stage 1) the matching's guided passes follow (:func:`guided_passes`). The coarse similarity is
    computed once and passed on as a fifth element of ``feats``: :func:`_match_solve` and the guided passes
    take the four features with or without it."""
    masks = {"img_patch_mask": img_patch_mask, "img_pixel_mask": img_pixel_mask}
    window = None if T0 is None else prior_window(T0, prep, spec)
    t = time.perf_counter()
    feats = (*feats[:4], coarse_similarity(feats[0], feats[1]))  # once, for every matching below
    sim_ms = 1000.0 * (time.perf_counter() - t)
    result = _match_solve(feats, prep, spec, window, prior, method=method, seed=seed, **masks)
    result = dataclasses.replace(result, match_ms=result.match_ms + sim_ms)
    if T0 is None and spec.matching.guided:
        result = guided_search(result, feats, prep, spec, method=method, seed=seed, **masks)
    return result


def _match_solve(
    feats: tuple[np.ndarray, ...],
    prep: Prepared,
    spec: InferenceSpec,
    window: PriorWindow | None,
    prior: np.ndarray | None,
    *,
    method: str | None,
    seed: int,
    img_patch_mask: np.ndarray | None,
    img_pixel_mask: np.ndarray | None,
) -> StageResult:
    """One matching (inside ``window`` when given) and its PnP (see :func:`match_and_solve`)."""
    img_c, pcd_c, img_f, pcd_f = feats[:4]
    t = time.perf_counter()
    m = match(
        img_c, pcd_c, img_f, pcd_f, prep.img_patch_index, prep.pcd_patch_index, prep.pcd_patch_mask,
        prep.pcd_node_mask, spec.matching, img_patch_mask=img_patch_mask, img_pixel_mask=img_pixel_mask,
        prior=window, coarse_sim=feats[4] if len(feats) > 4 else None,
    )  # fmt: skip
    pixels = fine_pixels(spec, prep.image_hw)[m.pixel_index]
    points = prep.pyramid.points[0][m.point_index].astype(np.float64)
    t_pose = time.perf_counter()
    pose = spec.pose
    threshold = pose_threshold(pose, prep.image_hw[1])
    if prior is None and pose.coarse_prior and (method or pose.method) in RANSAC_METHODS:
        prior = coarse_prior(m, prep, spec, threshold, seed=seed)
    T, inliers, reason = solve_pose(
        points, pixels, prep.K, m.scores, pose, method, prior, threshold=threshold, seed=seed
    )
    done = time.perf_counter()
    return StageResult(pixels, points, m.scores, T, int(inliers.sum()), m, inliers, reason,
                       1000.0 * (done - t_pose), 1000.0 * (t_pose - t))  # fmt: skip


def guided_passes(
    result: StageResult,
    feats: tuple[np.ndarray, ...],
    prep: Prepared,
    spec: InferenceSpec,
    *,
    method: str | None = None,
    seed: int = 0,
    img_patch_mask: np.ndarray | None = None,
    img_pixel_mask: np.ndarray | None = None,
    passes: tuple[Radii, ...] | None = None,
    unguided: StageResult | None = None,
) -> StageResult:
    """Ours (matching.guided): stage 1's ``result`` refined by matching the same features again near where its
    pose T projects the nodes and points, once per (C, F) window of ``passes`` (default matching.guided;
    :func:`prior_window`), each PnP with T as its first hypothesis, and T kept unless the new pose has more
    inliers on the new matches (:func:`keep_initial_pose`; a pass whose PnP fails keeps T). The result carries
    ``support``: its pose's (inliers, correspondences) on the ``unguided`` matches (default ``result``'s), for
    the acceptance rule; the times add up over the passes. Running passes[:d] and then passes[d:] from that
    result (with the same ``unguided``) is running them all. A pass that left the pose as it found it would
    give the same again with the same radii (the PnP is seeded): the passes that repeat it are skipped."""
    passes = spec.matching.guided if passes is None else passes
    unguided = result if unguided is None else unguided
    if result.T_camera_from_cloud is None or not passes:
        return result
    threshold = pose_threshold(spec.pose, prep.image_hw[1])
    masks = {"img_patch_mask": img_patch_mask, "img_pixel_mask": img_pixel_mask}
    current, match_ms, pose_ms = result, result.match_ms, result.pose_ms
    fixed = None  # the radii of the last pass when it left the pose as it found it
    for radii in passes:
        if radii == fixed:  # the same window from the same pose: the same matches, PnP and pose again
            continue
        T = current.T_camera_from_cloud
        window = prior_window(T, prep, spec, radii)
        step = _match_solve(feats, prep, spec, window, T, method=method, seed=seed, **masks)
        match_ms, pose_ms = match_ms + step.match_ms, pose_ms + step.pose_ms
        current = keep_initial_pose(step, T, prep.K, threshold)
        fixed = radii if np.array_equal(current.T_camera_from_cloud, T) else None
    T = current.T_camera_from_cloud
    n = int(pose_inliers(T, unguided.points, unguided.pixels, prep.K, threshold).sum())
    support = (n, unguided.num_correspondences)
    return dataclasses.replace(current, match_ms=match_ms, pose_ms=pose_ms, initial_pose_inliers=None,
                               kept_initial_pose=False, support=support)  # fmt: skip


def guided_search(
    result: StageResult,
    feats: tuple[np.ndarray, ...],
    prep: Prepared,
    spec: InferenceSpec,
    *,
    method: str | None = None,
    seed: int = 0,
    img_patch_mask: np.ndarray | None = None,
    img_pixel_mask: np.ndarray | None = None,
) -> StageResult:
    """Ours (matching.guided_starts k, guided_screen d): :func:`guided_passes` from stage 1's pose and from
    up to k - 1 more starting poses, the sequential-RANSAC modes of ``result``'s unguided matches
    (:func:`stage1_hypotheses`) -> the run whose pose has the most inliers on the unguided matches
    (``support``), the first start on ties, so k = 1 is :func:`guided_passes` alone. With 0 < d < the number
    of passes every start runs only the first d passes, and the picked one then runs the rest. The times add
    up over the runs. Support on the unguided matches is the comparable measure: each run's own guided
    matches are picked near its pose and support any pose."""
    masks = {"img_patch_mask": img_patch_mask, "img_pixel_mask": img_pixel_mask}
    k, passes = spec.matching.guided_starts, spec.matching.guided
    if k <= 1 or result.T_camera_from_cloud is None:
        return guided_passes(result, feats, prep, spec, method=method, seed=seed, **masks)
    d = spec.matching.guided_screen
    d = len(passes) if d <= 0 else min(d, len(passes))
    poses, hyp_ms = stage1_hypotheses(result, prep, spec, k, method, seed=seed)
    runs = []
    for T in poses:  # the passes read only the start's pose (and its unguided matches)
        start = dataclasses.replace(result, T_camera_from_cloud=T)
        runs.append(guided_passes(start, feats, prep, spec, method=method, seed=seed, passes=passes[:d],
                                  unguided=result, **masks))  # fmt: skip
    best = max(range(len(runs)), key=lambda i: ((runs[i].support or (-1, 0))[0], -i))
    match_ms = result.match_ms + sum(r.match_ms - result.match_ms for r in runs)
    pose_ms = result.pose_ms + hyp_ms + sum(r.pose_ms - result.pose_ms for r in runs)
    picked = dataclasses.replace(runs[best], match_ms=match_ms, pose_ms=pose_ms)
    if d == len(passes):
        return picked
    return guided_passes(picked, feats, prep, spec, method=method, seed=seed, passes=passes[d:],
                         unguided=result, **masks)  # fmt: skip


def keep_initial_pose(
    result: StageResult, T0: np.ndarray, K: np.ndarray, threshold: float, *, keep: bool = True
) -> StageResult:
    """Stage 2's result with T0 (4, 4) ``T_camera_from_cloud`` evaluated on its correspondences by the
    solver's inlier rule (grip.pnp.pose_inliers: reprojection error < ``threshold`` original-image pixels,
    in front of the camera; K (3, 3) of the original image). With ``keep`` T0 and its inlier mask replace
    the refined pose when T0's inlier count is >= the refined pose's (a failed PnP has 0), so stage 2 never
    trades a pose for one with less support. score_ransac ranks by the scores but counts inliers unweighted,
    so the count is its measure too. ``initial_pose_inliers`` is set either way."""
    t = time.perf_counter()
    T0 = np.asarray(T0, np.float64)
    inl0 = pose_inliers(T0, result.points, result.pixels, K, threshold)
    n0 = int(inl0.sum())
    refined = result.num_inliers if result.T_camera_from_cloud is not None else 0
    pose_ms = result.pose_ms + 1000.0 * (time.perf_counter() - t)
    if keep and n0 >= refined:
        return dataclasses.replace(result, T_camera_from_cloud=T0.copy(), num_inliers=n0, inliers=inl0,
                                   reason=None, pose_ms=pose_ms, initial_pose_inliers=n0,
                                   kept_initial_pose=True)  # fmt: skip
    return dataclasses.replace(result, pose_ms=pose_ms, initial_pose_inliers=n0, kept_initial_pose=False)


def refine_result(result: StageResult, T0: np.ndarray, prep: Prepared, spec: InferenceSpec) -> StageResult:
    """:func:`keep_initial_pose` of stage 2's ``result`` from T0 under the spec's threshold and
    ``pose.keep_t0`` (the one call the engine and the torch path share)."""
    threshold = pose_threshold(spec.pose, prep.image_hw[1])
    return keep_initial_pose(result, T0, prep.K, threshold, keep=spec.pose.keep_t0)


MAX_HYPOTHESES = 8


def check_hypotheses(hypotheses: Any, source: str = "hypotheses") -> int:
    """An int in 1..:data:`MAX_HYPOTHESES`; GripInputError otherwise."""
    if isinstance(hypotheses, bool) or not isinstance(hypotheses, (int, np.integer)):
        raise GripInputError(source, f"must be an integer 1..{MAX_HYPOTHESES}, got {hypotheses!r}",
                             field="hypotheses")  # fmt: skip
    if not 1 <= int(hypotheses) <= MAX_HYPOTHESES:
        raise GripInputError(source, f"must be 1..{MAX_HYPOTHESES}, got {hypotheses}", field="hypotheses")
    return int(hypotheses)


def stage1_hypotheses(
    result: StageResult, prep: Prepared, spec: InferenceSpec, k: int, method: str | None, *, seed: int = 0
) -> tuple[list[np.ndarray], float]:
    """Up to ``k`` distinct T0 (4, 4) from stage 1's correspondences -> (poses, ms): stage 1's own pose first
    (``result``'s, unchanged), then grip.pnp.pose_hypotheses' sequential-RANSAC modes under the same method,
    threshold and seed. [] when stage 1 found no pose."""
    if result.T_camera_from_cloud is None:
        return [], 0.0
    if k <= 1:
        return [result.T_camera_from_cloud], 0.0
    t = time.perf_counter()
    pose = spec.pose
    method = method or pose.method
    hyps = pose_hypotheses(
        result.points.astype(np.float64), result.pixels.astype(np.float64), prep.K,
        result.scores.astype(np.float64), k=k, first=(result.T_camera_from_cloud, result.inliers),
        method=method, max_iterations=None if method == "opencv" else pose.max_iterations,
        reprojection_error=pose_threshold(pose, prep.image_hw[1]), seed=seed,
    )  # fmt: skip
    poses = [np.asarray(h.T_camera_from_cloud, np.float64) for h in hyps if h.success]
    return poses, 1000.0 * (time.perf_counter() - t)


def support(result: StageResult) -> int:
    """A stage result's inlier support: its PnP inliers, -1 without a pose."""
    return int(result.num_inliers) if result.T_camera_from_cloud is not None else -1


def refine_hypotheses(
    T0s: list[np.ndarray], refine: Callable[[np.ndarray], tuple[StageResult, dict[str, float | None]]]
) -> tuple[int, list[StageResult], dict[str, float | None]]:
    """Stage 2 at every T0 (4, 4) of ``T0s`` (at least one): ``refine(T0) -> (StageResult, {"splat",
    "stage2"} ms)`` -> (index of the result with the most inlier support, the earliest on ties, so T0s[0]
    wins a tie; every result; the summed ``splat`` (None when no run reports it: the torch path) /
    ``stage2`` / ``matching`` / ``pose`` ms)."""
    if not T0s:
        raise ValueError("refine_hypotheses needs at least one T0")
    runs: list[StageResult] = []
    splat: float | None = None
    stage2 = matching = pose = 0.0
    for T0 in T0s:
        result, ms = refine(T0)
        runs.append(result)
        if ms.get("splat") is not None:
            splat = (splat or 0.0) + float(ms["splat"])
        stage2 += float(ms["stage2"] or 0.0)
        matching += result.match_ms
        pose += result.pose_ms
    best = max(range(len(runs)), key=lambda i: (support(runs[i]), -i))
    return best, runs, {"splat": splat, "stage2": stage2, "matching": matching, "pose": pose}


def accept(result: StageResult, rule: Acceptance) -> tuple[bool, str | None]:
    """The acceptance rule (docs/engine.md): PnP found a pose with >= ``min_inliers`` inliers and an inlier
    share >= ``min_inlier_ratio`` -> (True, None); else (False, the reason). After guided passes the inliers
    are counted on the unguided matches (``result.support``)."""
    if result.T_camera_from_cloud is None:
        return False, result.reason or "PnP found no pose"
    n, total = result.support or (result.num_inliers, result.num_correspondences)
    ratio = n / total if total else 0.0
    if n < rule.min_inliers or ratio < rule.min_inlier_ratio:
        return False, (
            f"too little inlier support: {n} inliers of {total} correspondences "
            f"({100.0 * ratio:.1f} %); a pose needs >= {rule.min_inliers} and >= "
            f"{100.0 * rule.min_inlier_ratio:.1f} %"
        )
    return True, None


# the timings of one registration, ms (None: the step did not run)
TIMING_KEYS = ("decode", "preprocess", "stage1", "stage1_matching", "stage1_pose", "splat", "stage2",
               "matching", "pose", "total")  # fmt: skip


@dataclass
class Registration:
    """One registration: the final stage's matches and pose, stage 1's (None when an initial pose was
    given), the T0 stage 2 refined (None: stage 2 did not run), whether the pose passed the acceptance rule,
    per-step timings (:data:`TIMING_KEYS`, ms) and the model that made it (name, version, sha256, stage)."""

    final: StageResult
    stage1: StageResult | None
    T_init: np.ndarray | None
    refined: bool
    success: bool
    reason: str | None
    timings_ms: dict[str, float | None] = field(default_factory=dict)
    model: dict[str, Any] = field(default_factory=dict)
    hypotheses: int = 1  # T0 hypotheses stage 2 refined (0: stage 2 did not run)
    chosen_hypothesis: int = 0  # the one whose result this is (0-based; 0 = stage 1's best pose)
    runs: list[StageResult] = field(default_factory=list)  # stage 2's result per hypothesis ([] if none ran)
    cloud_up: tuple[float, float, float] | None = None  # the cloud frame's up it ran with (None: as given)

    @property
    def T_camera_from_cloud(self) -> np.ndarray | None:
        """The accepted pose (4, 4), None when the registration failed."""
        return self.final.T_camera_from_cloud if self.success else None

    @property
    def num_inliers(self) -> int:
        return self.final.num_inliers

    @property
    def inlier_ratio(self) -> float:
        return self.final.inlier_ratio

    @property
    def kept_initial_pose(self) -> bool:
        """Stage 2 kept T0 as the pose (grip.runtime.pipeline.keep_initial_pose); False when stage 2 did not
        run."""
        return bool(self.refined and self.final.kept_initial_pose)


def finish(
    final: StageResult,
    stage1: StageResult | None,
    T_init: np.ndarray | None,
    refined: bool,
    rule: Acceptance,
    timings_ms: dict[str, float | None],
    model: dict[str, Any],
    *,
    stage2_expected: bool = False,
    runs: list[StageResult] | None = None,
    chosen: int = 0,
) -> Registration:
    """The :class:`Registration` of a run: the acceptance rule applied to ``final`` (when stage 2 was to run
    but stage 1 gave it no T0, the reason says so); ``runs``: stage 2's result per T0 hypothesis, ``chosen``
    the index of ``final`` among them."""
    success, reason = accept(final, rule)
    if not success and stage2_expected and not refined:
        reason = f"stage 1 found no initial pose: {reason}"
    timings = {k: timings_ms.get(k) for k in TIMING_KEYS}
    runs = list(runs) if runs is not None else ([final] if refined else [])
    return Registration(final, stage1, T_init, refined, success, reason, timings, dict(model),
                        len(runs), int(chosen), runs)  # fmt: skip


def unturn_registration(reg: Registration, R: np.ndarray) -> Registration:
    """A registration of the cloud turned by R (p -> R p, the engine's ``cloud_up``) in the cloud's own frame:
    every pose T -> T R, every matched point p -> R^T p; matches, scores and timings unchanged."""

    def stage(res: StageResult | None) -> StageResult | None:
        if res is None:
            return None
        points = (res.points.astype(np.float64) @ R).astype(res.points.dtype)
        T = geometry.turned_pose(res.T_camera_from_cloud, R.T)
        return dataclasses.replace(res, points=points, T_camera_from_cloud=T)

    runs = [stage(r) for r in reg.runs]
    return dataclasses.replace(reg, final=stage(reg.final), stage1=stage(reg.stage1),
                               T_init=geometry.turned_pose(reg.T_init, R.T), runs=runs)  # fmt: skip


def register_with_up(
    register: Callable[[np.ndarray, np.ndarray | None], Registration], cloud: np.ndarray,
    initial_pose: np.ndarray | None, cloud_up: Any, source: str = "cloud",
) -> Registration:  # fmt: skip
    """``register(cloud, initial_pose)`` with the cloud turned to stand z-up when ``cloud_up`` (the up
    direction of its frame, grip.geometry.parse_up) is given, and the result turned back into the cloud's
    frame (:func:`unturn_registration`); None: ``register`` as it is. ``cloud_up`` "auto" registers at each of
    the six axis directions (grip.geometry.AUTO_UPS) and keeps the accepted result with the most inliers (else
    the one with the most inliers), its timings the sums over all six. The result records the up it used."""
    if cloud_up is None:
        return register(cloud, initial_pose)
    ups = geometry.up_candidates(cloud_up)
    cloud = io.validate_points(cloud, source)
    regs = []
    for up in ups:
        R = geometry.up_rotation(up)
        turned = geometry.transform_points(geometry.make_pose(R, np.zeros(3)), cloud)
        reg = unturn_registration(register(turned, geometry.turned_pose(initial_pose, R)), R)
        regs.append(dataclasses.replace(reg, cloud_up=tuple(float(x) for x in up)))
    if len(regs) == 1:
        return regs[0]
    best = max(range(len(regs)), key=lambda i: (regs[i].success, regs[i].num_inliers))  # the first of ties
    timings = {k: None if all(r.timings_ms.get(k) is None for r in regs)
               else sum(r.timings_ms.get(k) or 0.0 for r in regs) for k in TIMING_KEYS}  # fmt: skip
    return dataclasses.replace(regs[best], timings_ms=timings)


def check_initial_pose(initial_pose: np.ndarray | None, source: str = "initial_pose") -> np.ndarray | None:
    """A finite 4x4 T_camera_from_cloud as float64, or None; GripInputError otherwise."""
    if initial_pose is None:
        return None
    T = np.asarray(initial_pose, np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise GripInputError(source, "must be a finite 4x4 T_camera_from_cloud", field="shape")
    return T


# ----------------------------------------------------------------------------- initial poses
def perturbed_pose(
    T_camera_from_cloud: np.ndarray, centre: np.ndarray, rng: np.random.Generator, max_rotation_deg: float,
    max_translation: float, *, exact: bool = False,
) -> np.ndarray:  # fmt: skip
    """T0 (4, 4) = ΔT · T: ΔT rotates about ``centre`` (3,) (cloud frame, mapped to the camera frame) by an
    angle uniform in [0, max_rotation_deg] about a random axis, then translates by a random direction times
    a norm uniform in [0, max_translation] (metres). ``exact``: the angle is ``max_rotation_deg`` and the norm
    ``max_translation`` (T0's rotation error is exactly that angle and ``centre`` moves by exactly that
    distance in the camera frame: the robustness curve's T0)."""
    T = np.asarray(T_camera_from_cloud, np.float64)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis) + 1e-12
    angle = max_rotation_deg if exact else rng.uniform(0.0, max_rotation_deg)
    R = geometry.axis_angle_to_matrix(axis * np.radians(angle))
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction) + 1e-12
    norm = max_translation if exact else rng.uniform(0.0, max_translation)
    c = T[:3, :3] @ np.asarray(centre, np.float64) + T[:3, 3]
    delta = geometry.make_pose(R, c - R @ c + direction * norm)
    return delta @ T
