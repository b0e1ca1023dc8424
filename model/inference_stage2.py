"""Run stage 1 + stage 2 on a prepared sample: frozen stage 1 -> T0 (stage-1 matching + PnP, or a given
``initial_pose``: stage-1 matching and PnP skipped) -> stage 2 at T0 -> grip.matching on the refined
features -> the best ``matching.max_correspondences`` (2,048 in the paper config) -> score-guided
PnP-RANSAC (``pnp.method``, default) or the weighted solver -> final pose.

Stage-2 checkpoints (model.train_stage2) hold the whole :class:`model.stage2.GripNet` (``stage1.*`` and
``stage2.*``) in the grip-checkpoint-v1 format of model.train.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file

from grip import metrics
from grip.errors import GripInputError
from grip.matching import match
from model.config import ModelConfig, config_from_dict
from model.data import Sample
from model.inference import Registration, checkpoint_paths, fine_pixels_original, solve_pose, torch_inputs
from model.stage2 import GripNet, coarse_intrinsics


@dataclass
class Stage2Registration:
    final: Registration  # stage 2's matches and pose (stage 1's when no T0 could be found)
    stage1: Registration | None  # stage 1's matches and pose (None with a given initial pose)
    T_init: np.ndarray | None  # (4, 4) the T0 stage 2 rendered at (None: stage 2 did not run)
    refined: bool  # stage 2 ran


def match_and_solve(
    feats: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    sample: Sample,
    cfg: ModelConfig,
    *,
    method: str | None = None,
    use_depth_mask: bool = True,
) -> Registration:
    """(img_c (M, C), pcd_c (N_c, C), img_f (H_f*W_f, C_f), pcd_f (N_0, C_f)) normalised features ->
    grip.matching.match -> model.inference.solve_pose, as model.inference.register_sample."""
    img_c, pcd_c, img_f, pcd_f = feats
    pixel_mask = (sample.depth_f.reshape(-1) > 0) if use_depth_mask else None
    m = match(
        img_c, pcd_c, img_f, pcd_f, sample.img_patch_index, sample.pcd_patch_index, sample.pcd_patch_mask,
        sample.pcd_node_mask, cfg.matching, img_patch_mask=sample.img_patch_mask if use_depth_mask else None,
        img_pixel_mask=pixel_mask,
    )  # fmt: skip
    pixels = fine_pixels_original(sample, cfg)[m.pixel_index]
    points = sample.pyramid.points[0][m.point_index].astype(np.float64)
    T, n_in = solve_pose(points, pixels, sample.K, m.scores, cfg, method)
    return Registration(pixels, points, m.scores, T, n_in, m)


def _numpy(*tensors: torch.Tensor) -> tuple[np.ndarray, ...]:
    return tuple(t.detach().cpu().float().numpy() for t in tensors)


def register_sample_stage2(
    net: GripNet,
    sample: Sample,
    cfg: ModelConfig,
    *,
    initial_pose: np.ndarray | None = None,
    method: str | None = None,
    use_depth_mask: bool = True,
) -> Stage2Registration:
    """Stage 1 -> T0 -> stage 2 -> matching -> PnP on one sample. With ``initial_pose`` (4, 4)
    ``T_camera_from_cloud`` stage 1's matching and PnP are skipped and stage 2 refines that pose (stage 1's
    network still provides the features stage 2 builds on)."""
    device = next(net.parameters()).device
    inputs = torch_inputs(sample, device)
    with torch.no_grad():
        f = net.stage1.features(*inputs)
    reg1 = None
    if initial_pose is None:
        reg1 = match_and_solve(
            _numpy(f.img_feats_c, f.pcd_feats_c, f.img_feats_f, f.pcd_feats_f), sample, cfg, method=method,
            use_depth_mask=use_depth_mask,
        )  # fmt: skip
        if reg1.T_camera_from_cloud is None:
            return Stage2Registration(reg1, reg1, None, False)
        T_init = reg1.T_camera_from_cloud
    else:
        T_init = np.asarray(initial_pose, np.float64)
        if T_init.shape != (4, 4) or not np.isfinite(T_init).all():
            raise GripInputError("initial_pose", "must be a finite 4x4 T_camera_from_cloud", field="shape")
    K_c = coarse_intrinsics(sample.K_input, cfg.image.coarse_stride).to(device)
    T0 = torch.as_tensor(T_init, dtype=torch.float32, device=device)
    with torch.no_grad():
        out = net.stage2.refine_features(f, inputs[1], inputs[4], K_c, T0)
    feats = _numpy(out.img_feats_c, out.pcd_feats_c, out.img_feats_f, out.pcd_feats_f)
    reg2 = match_and_solve(feats, sample, cfg, method=method, use_depth_mask=use_depth_mask)  # type: ignore[arg-type]
    return Stage2Registration(reg2, reg1, T_init, True)


def evaluate_sample_stage2(
    net: GripNet, sample: Sample, cfg: ModelConfig, *, method: str | None = None
) -> tuple[metrics.PairResult, metrics.PairResult | None]:
    """(stage-2 result, stage-1 result) of one benchmark sample (PROTOCOL §3 metrics)."""
    reg = register_sample_stage2(net, sample, cfg, method=method)

    def result(r: Registration) -> metrics.PairResult:
        return metrics.evaluate_pair(
            sample.scene, sample.image_path, sample.cloud_path, r.pixels, r.points, sample.depth, sample.K,
            sample.T_camera_from_cloud, r.T_camera_from_cloud, sample.eval_points,
        )  # fmt: skip

    return result(reg.final), (result(reg.stage1) if reg.stage1 is not None else None)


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
    from model.data import prepare_sample

    has_depth = depth is not None
    depth = np.zeros(rgb.shape[:2], np.float32) if depth is None else np.asarray(depth, np.float32)
    sample = prepare_sample(
        rgb, depth, cloud, K, np.eye(4), cfg, train=False, rng=np.random.default_rng(0), with_targets=False
    )
    return register_sample_stage2(
        net, sample, cfg, initial_pose=initial_pose, method=method, use_depth_mask=has_depth
    )


def load_stage2_checkpoint(
    path: str | Path, device: str = "cpu"
) -> tuple[GripNet, ModelConfig, dict[str, Any]]:
    """Load a stage-2 checkpoint (a :class:`GripNet`: frozen stage 1 + stage 2) -> (net, config, card)."""
    weights, card_path = checkpoint_paths(path)
    if not weights.is_file() or not card_path.is_file():
        raise GripInputError(str(weights), "checkpoint weights or JSON card not found", code="not_found")
    card = json.loads(card_path.read_text())
    if int(card.get("stage", 1)) != 2:
        raise GripInputError(str(card_path), "not a stage-2 checkpoint", field="stage")
    cfg = config_from_dict(card["config"], str(card_path))
    net = GripNet(cfg)
    state = load_file(str(weights), device=device)
    state = {k[len("model.") :]: v.float() for k, v in state.items() if k.startswith("model.")}
    try:
        missing, unexpected = net.load_state_dict(state, strict=False)
    except RuntimeError as exc:
        raise GripInputError(str(weights), f"weights do not fit the config: {exc}", field="weights") from None
    if missing or unexpected:
        raise GripInputError(str(weights), f"weights do not fit the config (missing {missing[:5]}, "
                             f"unexpected {unexpected[:5]})", field="weights")  # fmt: skip
    net.to(device).eval()
    return net, cfg, card
