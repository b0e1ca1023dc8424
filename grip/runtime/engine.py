"""The torch-free inference engine: ``grip.Registrar(bundle_dir=None).register(image_rgb, cloud, K,
initial_pose=None, **options) -> Registration`` (onnxruntime + NumPy + SciPy).

Data flow (DESIGN §6): image resize with K scaled, cloud validation, voxel pyramid and patches
(grip.runtime.preprocess) -> stage-1 graph (onnxruntime) -> coarse + fine matching and PnP-RANSAC
(grip.runtime.pipeline) -> T0 -> stage-2 graph split at its ``grip::GaussianSplat`` node
(grip.runtime.onnx_split: onnxruntime, the NumPy splat kernel, onnxruntime) -> matching -> PnP (score-guided
RANSAC with T0 as its first hypothesis, or the weighted solver) -> the acceptance rule. ``initial_pose``
enters at T0 (stage 1's matching and PnP are skipped; its network still runs, stage 2 builds on its
features). A stage-1 bundle stops after stage 1.

Sessions are created once per Registrar; ``register`` keeps no state between calls and may be called from
several threads at once. Results are deterministic for a ``seed`` (the PnP's).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort

from grip import geometry
from grip.errors import GripInputError
from grip.runtime import preprocess
from grip.runtime.bundle import DEFAULT_BUNDLE, Bundle, load_bundle
from grip.runtime.onnx_split import SplitSession
from grip.runtime.pipeline import (
    Registration,
    StageResult,
    check_hypotheses,
    check_initial_pose,
    finish,
    match_and_solve,
    refine_hypotheses,
    refine_result,
    register_with_up,
    stage1_hypotheses,
)
from grip.runtime.preprocess import Prepared
from grip.runtime.spec import InferenceSpec

FEATURES = ("img_feats_c", "pcd_feats_c", "img_feats_f", "pcd_feats_f")
SOLVERS = {
    "ransac": "score_ransac",
    "weighted": "weighted",
    "opencv": "opencv",
    "score_ransac": "score_ransac",
}


def session_options(intra_op_threads: int | None, *, spin_wait: bool = False) -> ort.SessionOptions:
    """The engine's onnxruntime options: ``intra_op_threads`` (None: onnxruntime's default, all cores), one
    inter-op thread, and no spin-waiting: onnxruntime's pool threads otherwise spin after each run, on the
    cores the NumPy matching that follows needs (measured level on 2 cores, docs/engine.md; ``spin_wait``
    gives onnxruntime's default back)."""
    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    opts.inter_op_num_threads = 1
    opts.add_session_config_entry("session.intra_op.allow_spinning", "1" if spin_wait else "0")
    if intra_op_threads is not None:
        opts.intra_op_num_threads = int(intra_op_threads)
    return opts


def solver_method(solver: str | None) -> str | None:
    """``ransac`` / ``weighted`` / ``opencv`` (or None: the bundle's pose.method) -> grip.pnp method name."""
    if solver is None:
        return None
    if solver not in SOLVERS:
        raise GripInputError(
            "solver", f"must be one of ransac, weighted, opencv, got {solver!r}", field="solver"
        )
    return SOLVERS[solver]


class Registrar:
    """Registration with an ONNX bundle (module doc). ``bundle_dir`` None: the shipped bundle
    (grip.runtime.bundle.DEFAULT_BUNDLE); ``intra_op_threads``: onnxruntime threads per session (None: its
    default); ``verify``: check the files' sha256 against the manifest."""

    def __init__(
        self,
        bundle_dir: str | Path | None = None,
        *,
        intra_op_threads: int | None = None,
        verify: bool = True,
    ) -> None:
        self.bundle: Bundle = load_bundle(DEFAULT_BUNDLE if bundle_dir is None else bundle_dir, verify=verify)
        # the preprocessing's KD-tree queries use as many threads as onnxruntime (None: all cores)
        self.workers = -1 if intra_op_threads is None else int(intra_op_threads)
        opts = session_options(intra_op_threads)
        path = self.bundle.graphs["stage1"]
        try:
            self._stage1 = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # noqa: BLE001 - onnxruntime's load errors have no common type
            raise GripInputError(
                str(path), f"onnxruntime cannot load the graph: {exc}", field="onnx"
            ) from None
        self._stage1_inputs = [i.name for i in self._stage1.get_inputs()]
        self._stage1_outputs = [o.name for o in self._stage1.get_outputs()]
        self._check_io("stage1", self._stage1_inputs, self._stage1_outputs)
        self._stage2: SplitSession | None = None
        if self.bundle.stages == 2:
            self._stage2 = SplitSession(self.bundle.graphs["stage2"], intra_op_num_threads=intra_op_threads)
            self._check_io("stage2", self._stage2.input_names, self._stage2.output_names)

    def _check_io(self, stage: str, inputs: list[str], outputs: list[str]) -> None:
        io = self.bundle.io(stage)
        if list(io["outputs"]) != outputs or not set(inputs) <= set(io["inputs"]):
            raise GripInputError(str(self.bundle.graphs[stage]), f"the graph's inputs / outputs {inputs} / "
                                 f"{outputs} do not match the manifest's", field="io")  # fmt: skip
        if not set(FEATURES) <= set(self._stage1_outputs):
            raise GripInputError(str(self.bundle.graphs["stage1"]), f"stage 1 must output {list(FEATURES)}",
                                 field="io")  # fmt: skip

    @property
    def spec(self) -> InferenceSpec:
        """The bundle's input size, pyramid, matching, pose and acceptance settings."""
        return self.bundle.spec

    def replace_pose_settings(self, **changes: Any) -> None:
        """Change the bundle's pose settings (grip.runtime.spec.PoseSettings fields) for this Registrar, e.g.
        ``t0_hypothesis=False`` (grip eval --no-t0-hypothesis)."""
        spec = dataclasses.replace(self.spec, pose=dataclasses.replace(self.spec.pose, **changes))
        self.bundle = dataclasses.replace(self.bundle, spec=spec)

    def replace_matching_settings(self, **changes: Any) -> None:
        """Change the bundle's matching settings (grip.runtime.matching.MatchingConfig fields) for this
        Registrar, e.g. ``prior_radius_c=64.0, prior_radius_f=16.0`` (grip eval --prior-window)."""
        spec = dataclasses.replace(self.spec, matching=dataclasses.replace(self.spec.matching, **changes))
        self.bundle = dataclasses.replace(self.bundle, spec=spec)

    @property
    def stages(self) -> int:
        """1 (stage-1 bundle) or 2."""
        return self.bundle.stages

    @property
    def model(self) -> dict[str, Any]:
        """{"name", "version", "sha256", "stage"} from the manifest."""
        return self.bundle.model

    # ------------------------------------------------------------------ registration
    def register(
        self,
        image_rgb: np.ndarray,
        cloud: np.ndarray,
        K: np.ndarray,
        initial_pose: np.ndarray | None = None,
        *,
        solver: str | None = None,
        seed: int = 0,
        stage: int | None = None,
        source: str = "cloud",
        hypotheses: int = 1,
        cloud_up: Any = None,
    ) -> Registration:
        """Register image_rgb (H, W, 3) uint8 with cloud (N, 3) given K (3, 3) of the image as given.
        ``initial_pose`` (4, 4) T_camera_from_cloud: stage 2 refines it (stage 1's matching and PnP
        skipped; stage-2 bundles only). ``solver``: ransac / weighted / opencv (default: the bundle's);
        ``stage`` 1 on a stage-2 bundle stops after stage 1. ``hypotheses`` k (1..8): stage 2 runs at up to
        k distinct stage-1 poses and the result with the most inliers is reported (1: stage 1's pose only;
        an initial_pose is one hypothesis). ``cloud_up``: the up direction of the cloud's frame (an axis
        such as "-y", or three numbers; grip.geometry.parse_up) when it is not +z: the cloud is turned to
        stand z-up, as the models were trained, and the results are turned back, so poses and points stay
        in the cloud's frame (None: the cloud as given); "auto" tries the six axis directions and keeps the
        best supported (six times the cost; the result's ``cloud_up`` says which). Bad inputs raise
        GripInputError."""
        initial_pose = check_initial_pose(initial_pose)
        hypotheses = check_hypotheses(hypotheses)

        def run(points: np.ndarray, pose: np.ndarray | None) -> Registration:
            t0 = time.perf_counter()  # per run: cloud_up "auto" runs six times and sums the timings
            prep = preprocess.prepare(image_rgb, points, K, self.spec, source=source, workers=self.workers)
            timings = {"preprocess": 1000.0 * (time.perf_counter() - t0)}
            return self.register_prepared(prep, pose, solver=solver, seed=seed, stage=stage, timings=timings,
                                          t_start=t0, hypotheses=hypotheses)  # fmt: skip

        return register_with_up(run, cloud, initial_pose, cloud_up, source)

    def stage1_features(self, prep: Prepared) -> dict[str, np.ndarray]:
        """Stage-1 graph outputs by name for prepared inputs."""
        feeds = preprocess.network_feeds(prep.image, prep.pyramid)
        outs = self._stage1.run(self._stage1_outputs, {k: feeds[k] for k in self._stage1_inputs})
        return dict(zip(self._stage1_outputs, outs))

    def stage2_features(
        self, prep: Prepared, stage1: dict[str, np.ndarray], T_init: np.ndarray
    ) -> tuple[tuple[np.ndarray, ...], dict[str, float]]:
        """Stage 2 (split session) at T0 ``T_init`` -> (the 4 refined features, the split's timings ms)."""
        if self._stage2 is None:
            raise GripInputError(str(self.bundle.path), "this bundle has no stage 2", field="stage")
        env = dict(stage1)
        env["nodes"] = prep.pyramid.points[-1]
        env["points_0"] = prep.pyramid.points[0]  # per-point T0 features (stage2.point_t0_features)
        env["K_c"] = geometry.scale_intrinsics(prep.K_input, self.spec.coarse_stride).astype(np.float32)
        env["T_camera_from_cloud"] = np.asarray(T_init, np.float32)
        env.update({f"upsampling_{i}": u for i, u in enumerate(prep.pyramid.upsampling)})
        outs, timings = self._stage2.run_with_timings({k: env[k] for k in self._stage2.input_names})
        return tuple(outs[:4]), timings

    def register_prepared(
        self,
        prep: Prepared,
        initial_pose: np.ndarray | None = None,
        *,
        solver: str | None = None,
        seed: int = 0,
        stage: int | None = None,
        img_patch_mask: np.ndarray | None = None,
        img_pixel_mask: np.ndarray | None = None,
        timings: dict[str, float | None] | None = None,
        t_start: float | None = None,
        hypotheses: int = 1,
    ) -> Registration:
        """:meth:`register` from grip.runtime.preprocess.prepare's inputs; the masks are the benchmark
        protocol's (patches / fine pixels with sensor depth, grip.runtime.preprocess.depth_masks; None: no
        mask)."""
        t_start = time.perf_counter() if t_start is None else t_start
        timings = dict(timings or {})
        method = solver_method(solver)
        hypotheses = check_hypotheses(hypotheses)
        stage = self.stages if stage is None else int(stage)
        if stage not in (1, 2) or stage > self.stages:
            raise GripInputError(
                "stage", f"stage {stage} asked of a stage-{self.stages} bundle", field="stage"
            )
        initial_pose = check_initial_pose(initial_pose)
        if initial_pose is not None and stage != 2:
            raise GripInputError("initial_pose", "only stage 2 refines an initial pose: this needs a stage-2 "
                                 "bundle (and stage 2)", field="stage")  # fmt: skip
        masks = {"img_patch_mask": img_patch_mask, "img_pixel_mask": img_pixel_mask}
        t = time.perf_counter()
        feats1 = self.stage1_features(prep)
        timings["stage1"] = 1000.0 * (time.perf_counter() - t)
        reg1: StageResult | None = None
        if initial_pose is None:
            feats = tuple(feats1[k] for k in FEATURES)
            reg1 = match_and_solve(feats, prep, self.spec, method=method, seed=seed, **masks)
            timings.update(stage1_matching=reg1.match_ms, stage1_pose=reg1.pose_ms)
            if stage == 1 or reg1.T_camera_from_cloud is None:
                timings["total"] = 1000.0 * (time.perf_counter() - t_start)
                return finish(reg1, reg1, None, False, self.spec.acceptance, timings, self.model,
                              stage2_expected=stage == 2)  # fmt: skip
            T0s, hyp_ms = stage1_hypotheses(reg1, prep, self.spec, hypotheses, method, seed=seed)
            timings["stage1_pose"] = reg1.pose_ms + hyp_ms
        else:
            T0s = [initial_pose]

        def refine(T0: np.ndarray) -> tuple[StageResult, dict[str, float]]:
            """Stage 2 at one T0: graph (split at the splat), matching, PnP, keep_t0."""
            feats2, split = self.stage2_features(prep, feats1, T0)
            prior = T0 if self.spec.pose.t0_hypothesis else None
            reg2 = match_and_solve(feats2, prep, self.spec, method=method, prior=prior, T0=T0, seed=seed,
                                   **masks)  # fmt: skip
            return refine_result(reg2, T0, prep, self.spec), {
                "splat": split["splat"],
                "stage2": split["total"] - split["splat"],
            }

        best, runs, ms = refine_hypotheses(T0s, refine)
        timings.update(ms)
        timings["total"] = 1000.0 * (time.perf_counter() - t_start)
        return finish(runs[best], reg1, T0s[best], True, self.spec.acceptance, timings, self.model,
                      runs=runs, chosen=best)  # fmt: skip
