"""Run stage 1 + stage 2 on a prepared sample: frozen stage 1 -> T0 (stage-1 matching + PnP, or a given
``initial_pose``: stage-1 matching and PnP skipped) -> stage 2 at T0 -> grip.runtime.matching on the refined
features -> the best ``matching.max_correspondences`` (2,048 in the paper config) -> score-guided
PnP-RANSAC (``pnp.method``, default) or the weighted solver -> final pose. Matching + PnP are
model.inference.match_and_solve for both stages.

Stage-2 checkpoints (model.train_stage2) hold the whole :class:`model.stage2.GripNet` (``stage1.*`` and
``stage2.*``) in the grip-checkpoint-v1 format of model.train.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from grip import metrics
from grip.errors import GripInputError
from grip.runtime.pipeline import (
    check_hypotheses,
    check_initial_pose,
    perturbed_pose,
    refine_hypotheses,
    refine_result,
    stage1_hypotheses,
)
from model.config import ModelConfig, config_from_dict
from model.data import Sample, inference_spec
from model.inference import (
    Registration,
    checkpoint_stage,
    load_checkpoint,
    load_weights,
    match_and_solve,
    pair_result,
    read_card,
    sample_from_arrays,
    tensors_numpy,
    torch_inputs,
)
from model.stage1 import Stage1Net
from model.stage2 import GripNet, coarse_intrinsics


@dataclass
class Stage2Registration:
    final: Registration  # stage 2's matches and pose (stage 1's when no T0 could be found)
    stage1: Registration | None  # stage 1's matches and pose (None with a given initial pose)
    T_init: np.ndarray | None  # (4, 4) the T0 stage 2 rendered at (None: stage 2 did not run)
    refined: bool  # stage 2 ran
    # ms (grip.runtime.pipeline.TIMING_KEYS): "stage1" (network), "stage1_matching", "stage1_pose" (T0),
    # "stage2" (network, splat inside), "matching", "pose" (final); absent: the step did not run
    timings_ms: dict[str, float | None] = field(default_factory=dict)
    runs: list[Registration] = field(default_factory=list)  # stage 2's result per T0 hypothesis
    chosen_hypothesis: int = 0  # index of ``final`` in ``runs``


def register_sample_stage2(
    net: GripNet,
    sample: Sample,
    cfg: ModelConfig,
    *,
    initial_pose: np.ndarray | None = None,
    method: str | None = None,
    use_depth_mask: bool = True,
    hypotheses: int = 1,
) -> Stage2Registration:
    """Stage 1 -> T0 -> stage 2 -> matching -> PnP on one sample. With ``initial_pose`` (4, 4)
    ``T_camera_from_cloud`` stage 1's matching and PnP are skipped and stage 2 refines that pose (stage 1's
    network still provides the features stage 2 builds on). ``hypotheses`` k: stage 2 at up to k distinct
    stage-1 poses, the result with the most inliers kept (grip.runtime.pipeline, as the engine)."""
    initial_pose = check_initial_pose(initial_pose)
    hypotheses = check_hypotheses(hypotheses)
    spec = inference_spec(cfg)
    t = time.perf_counter()
    device = next(net.parameters()).device
    inputs = torch_inputs(sample, device)
    with torch.no_grad():
        f = net.stage1.features(*inputs)
    timings: dict[str, float | None] = {"stage1": 1000.0 * (time.perf_counter() - t)}
    reg1 = None
    if initial_pose is None:
        feats1 = tensors_numpy(f.img_feats_c, f.pcd_feats_c, f.img_feats_f, f.pcd_feats_f)
        reg1 = match_and_solve(feats1, sample, cfg, method=method, use_depth_mask=use_depth_mask)
        timings.update(stage1_matching=reg1.match_ms, stage1_pose=reg1.pose_ms)
        if reg1.T_camera_from_cloud is None:  # stage 1's PnP was the last one
            return Stage2Registration(reg1, reg1, None, False, timings)
        T0s, hyp_ms = stage1_hypotheses(reg1, sample, spec, hypotheses, method)
        timings["stage1_pose"] = reg1.pose_ms + hyp_ms
    else:
        T0s = [initial_pose]
    K_c = coarse_intrinsics(sample.K_input, cfg.image.coarse_stride).to(device)

    def refine(T_init: np.ndarray) -> tuple[Registration, dict[str, float | None]]:
        t = time.perf_counter()
        T0 = torch.as_tensor(T_init, dtype=torch.float32, device=device)
        with torch.no_grad():
            out = net.stage2.refine_features(f, inputs[1], inputs[4], K_c, T0)
        feats = tensors_numpy(out.img_feats_c, out.pcd_feats_c, out.img_feats_f, out.pcd_feats_f)
        stage2_ms = 1000.0 * (time.perf_counter() - t)  # the network, the splat inside
        prior = T_init if cfg.pnp.t0_hypothesis else None
        reg2 = match_and_solve(feats, sample, cfg, method=method, use_depth_mask=use_depth_mask, prior=prior,
                               T0=T_init)  # fmt: skip
        # keep T0 unless the refined pose has more support
        return refine_result(reg2, T_init, sample, spec), {"splat": None, "stage2": stage2_ms}

    best, runs, ms = refine_hypotheses(T0s, refine)
    timings.update(stage2=ms["stage2"], matching=ms["matching"], pose=ms["pose"])
    return Stage2Registration(runs[best], reg1, T0s[best], True, timings, runs, best)


def evaluate_sample_stage2(
    net: GripNet,
    sample: Sample,
    cfg: ModelConfig,
    *,
    method: str | None = None,
    initial_pose: np.ndarray | None = None,
    use_depth_mask: bool = True,
) -> tuple[metrics.PairResult, metrics.PairResult | None]:
    """(stage-2 result, stage-1 result or None with an ``initial_pose``) of one benchmark sample (PROTOCOL §3
    metrics, model.inference.pair_result)."""
    reg = register_sample_stage2(
        net, sample, cfg, method=method, initial_pose=initial_pose, use_depth_mask=use_depth_mask
    )
    stage1 = pair_result(sample, reg.stage1) if reg.stage1 is not None else None
    return pair_result(sample, reg.final), stage1


def register_arrays_stage2(
    net: GripNet,
    cfg: ModelConfig,
    rgb: np.ndarray,
    cloud: np.ndarray,
    K: np.ndarray,
    *,
    initial_pose: np.ndarray | None = None,
    method: str | None = None,
    depth: np.ndarray | None = None,
) -> Stage2Registration:
    """Register an image (H, W, 3) uint8 with a cloud (N, 3) given K (3, 3) and optionally a pose prior,
    no ground truth needed (as model.inference.register_arrays)."""
    sample = sample_from_arrays(rgb, cloud, K, cfg, depth)
    return register_sample_stage2(
        net, sample, cfg, initial_pose=initial_pose, method=method, use_depth_mask=depth is not None
    )


def load_stage2_checkpoint(
    path: str | Path, device: str = "cpu"
) -> tuple[GripNet, ModelConfig, dict[str, Any]]:
    """Load a stage-2 checkpoint (a :class:`GripNet`: frozen stage 1 + stage 2) -> (net, config, card)."""
    weights, card_path, card = read_card(path)
    if checkpoint_stage(card) != 2:
        raise GripInputError(str(card_path), "not a stage-2 checkpoint", field="stage")
    cfg = config_from_dict(card["config"], str(card_path))
    net = GripNet(cfg)
    load_weights(net, weights, device)
    return net, cfg, card


def load_any_checkpoint(
    path: str | Path, device: str = "cpu"
) -> tuple[Stage1Net | GripNet, ModelConfig, dict[str, Any]]:
    """A stage-1 (:class:`Stage1Net`) or stage-2 (:class:`GripNet`) checkpoint, by its card's ``stage``."""
    _, _, card = read_card(path)
    if checkpoint_stage(card) == 2:
        return load_stage2_checkpoint(path, device)
    return load_checkpoint(path, device)


# ----------------------------------------------------------------------------- initial poses
def perturbed_sample_pose(
    sample: Sample, rng: np.random.Generator, max_rotation_deg: float, max_translation: float, *,
    exact: bool = False,
) -> np.ndarray:  # fmt: skip
    """:func:`perturbed_pose` of a sample's ground truth about the centre of its fragment points."""
    pts = sample.eval_points
    centre = pts.mean(axis=0) if len(pts) else np.zeros(3)
    return perturbed_pose(
        sample.T_camera_from_cloud, centre, rng, max_rotation_deg, max_translation, exact=exact
    )
