"""Run a stage-1 network on a prepared sample: network -> grip.matching -> grip.pnp -> matches + pose."""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file

from grip import metrics
from grip.errors import GripInputError
from grip.matching import Correspondences, coarse_correspondences, grid_pixels, match
from model.config import ModelConfig, config_from_dict
from model.data import Sample, reference_scale
from model.stage1 import Stage1Net


@dataclass
class Registration:
    pixels: np.ndarray  # (K, 2) original-image pixels (u, v)
    points: np.ndarray  # (K, 3) cloud frame
    scores: np.ndarray  # (K,)
    T_camera_from_cloud: np.ndarray | None  # (4, 4) or None when the pose failed
    num_inliers: int
    matches: Correspondences
    inliers: np.ndarray | None = None  # (K,) bool PnP inliers (all False when the pose failed)
    reason: str | None = None  # why the pose failed (None on success)
    pose_ms: float = 0.0  # time of the PnP


def torch_inputs(sample: Sample, device: torch.device | str = "cpu") -> tuple[Any, ...]:
    """(image (1,3,H,W), points, neighbors, subsampling, upsampling) as tensors."""
    p = sample.pyramid
    image = torch.from_numpy(sample.image[None]).to(device)
    pts = [torch.from_numpy(x).to(device) for x in p.points]
    nb = [torch.from_numpy(x).to(device) for x in p.neighbors]
    sub = [torch.from_numpy(x).to(device) for x in p.subsampling]
    up = [torch.from_numpy(x).to(device) for x in p.upsampling]
    return image, pts, nb, sub, up


def fine_pixels_original(sample: Sample, cfg: ModelConfig) -> np.ndarray:
    """Original-image (u, v) of every fine-grid cell centre: (H_f*W_f, 2)."""
    ic = cfg.image
    h_f, w_f = ic.fine_hw
    return original_pixels(grid_pixels(h_f, w_f, ic.fine_stride), sample, cfg)


def coarse_prior(m: Correspondences, sample: Sample, cfg: ModelConfig, threshold: float) -> np.ndarray | None:
    """Ours (pnp.coarse_prior): a coarse pose from the matched (patch centre, node) pairs, solved by
    score_ransac with a threshold of one patch (the coarse stride in original-image pixels), or None. The
    fine RANSAC scores it as its first hypothesis, so registration follows the coarse level when the fine
    matches are too noisy to sample a pose from."""
    ic = cfg.image
    h_c, w_c = ic.coarse_hw
    patch_px = original_pixels(grid_pixels(h_c, w_c, ic.coarse_stride), sample, cfg)
    pix, pts, sc = coarse_correspondences(m, patch_px, sample.pyramid.points[-1])
    patch = ic.coarse_stride * sample.depth.shape[1] / ic.input_width
    T, _, _ = solve_pose(pts, pix, sample.K, sc, cfg, "score_ransac", threshold=max(threshold, patch))
    return T


def original_pixels(uv_input: np.ndarray, sample: Sample, cfg: ModelConfig) -> np.ndarray:
    """Model-input pixel coordinates (N, 2) -> original-image pixels (pixel-centre aligned)."""
    ic = cfg.image
    h_o, w_o = sample.depth.shape
    return np.stack(
        [
            (uv_input[:, 0] + 0.5) * w_o / ic.input_width - 0.5,
            (uv_input[:, 1] + 0.5) * h_o / ic.input_height - 0.5,
        ],
        1,
    )


def solve_pose(
    points: np.ndarray,
    pixels: np.ndarray,
    K: np.ndarray,
    scores: np.ndarray,
    cfg: ModelConfig,
    method: str | None,
    prior: np.ndarray | None = None,
    *,
    threshold: float | None = None,
) -> tuple[np.ndarray | None, np.ndarray, str | None]:
    """PnP on original-image pixels -> (T_camera_from_cloud or None, (K,) bool inlier mask, why it failed).
    ``prior`` (4, 4): a pose score_ransac scores as its first hypothesis (ignored by the other methods);
    ``threshold``: the reprojection threshold in original-image pixels (default: pnp.reprojection_error,
    scaled from pnp.reference_width by the caller)."""
    none = np.zeros(len(points), bool)
    if len(points) < metrics.MIN_CORRESPONDENCES:
        return None, none, f"too few correspondences ({len(points)} < {metrics.MIN_CORRESPONDENCES})"
    from grip.pnp import solve_pnp

    method = method or cfg.pnp.method
    extra = {"initial_pose": prior} if prior is not None and method in ("score_ransac", "ransac") else {}
    res = solve_pnp(
        points.astype(np.float64), pixels.astype(np.float64), K, scores.astype(np.float64), method=method,
        max_iterations=None if method == "opencv" else cfg.pnp.max_iterations,  # opencv: the peers' 50,000
        reprojection_error=cfg.pnp.reprojection_error if threshold is None else threshold, seed=0, **extra,
    )  # fmt: skip
    if not res.success:
        return None, none, res.reason or "PnP found no pose"
    return np.asarray(res.T_camera_from_cloud, np.float64), np.asarray(res.inliers, bool), None


def tensors_numpy(*tensors: torch.Tensor) -> tuple[np.ndarray, ...]:
    """float32 NumPy copies of tensors (any device, no grad)."""
    return tuple(t.detach().cpu().float().numpy() for t in tensors)


def features_numpy(model: Stage1Net, sample: Sample) -> tuple[np.ndarray, ...]:
    with torch.no_grad():
        outs = model(*torch_inputs(sample, next(model.parameters()).device))
    return tensors_numpy(*outs)


def match_and_solve(
    feats: tuple[np.ndarray, ...],
    sample: Sample,
    cfg: ModelConfig,
    *,
    method: str | None = None,
    use_depth_mask: bool = True,
    prior: np.ndarray | None = None,
) -> Registration:
    """(img_c (M, C), pcd_c (N_c, C), img_f (H_f*W_f, C_f), pcd_f (N_0, C_f)) normalised features (stage 1's
    or stage 2's refined ones) -> grip.matching.match -> :func:`solve_pose` (``prior``: its prior pose).
    ``use_depth_mask`` masks image patches / pixels without valid sensor depth (the peers' evaluation
    protocol; the engine has no depth and does not)."""
    img_c, pcd_c, img_f, pcd_f = feats
    pixel_mask = (sample.depth_f.reshape(-1) > 0) if use_depth_mask else None
    m = match(
        img_c, pcd_c, img_f, pcd_f, sample.img_patch_index, sample.pcd_patch_index, sample.pcd_patch_mask,
        sample.pcd_node_mask, cfg.matching, img_patch_mask=sample.img_patch_mask if use_depth_mask else None,
        img_pixel_mask=pixel_mask,
    )  # fmt: skip
    pixels = fine_pixels_original(sample, cfg)[m.pixel_index]
    points = sample.pyramid.points[0][m.point_index].astype(np.float64)
    t = time.perf_counter()
    threshold = cfg.pnp.reprojection_error * reference_scale(cfg.pnp.reference_width, sample.depth.shape[1])
    if prior is None and cfg.pnp.coarse_prior and (method or cfg.pnp.method) in ("score_ransac", "ransac"):
        prior = coarse_prior(m, sample, cfg, threshold)
    T, inliers, reason = solve_pose(
        points, pixels, sample.K, m.scores, cfg, method, prior, threshold=threshold
    )
    pose_ms = 1000.0 * (time.perf_counter() - t)
    return Registration(pixels, points, m.scores, T, int(inliers.sum()), m, inliers, reason, pose_ms)


def register_sample(
    model: Stage1Net,
    sample: Sample,
    cfg: ModelConfig,
    *,
    method: str | None = None,
    use_depth_mask: bool = True,
) -> Registration:
    """Network + matching + PnP on one sample (:func:`match_and_solve` on the network's features)."""
    feats = features_numpy(model, sample)
    return match_and_solve(feats, sample, cfg, method=method, use_depth_mask=use_depth_mask)


def pair_result(sample: Sample, reg: Registration) -> metrics.PairResult:
    """grip.metrics evaluation of a registration against the sample's ground truth."""
    return metrics.evaluate_pair(
        sample.scene, sample.image_path, sample.cloud_path, reg.pixels, reg.points, sample.depth, sample.K,
        sample.T_camera_from_cloud, reg.T_camera_from_cloud, sample.eval_points,
    )  # fmt: skip


# ----------------------------------------------------------------------------- checkpoints
def checkpoint_paths(path: str | Path) -> tuple[Path, Path]:
    """CKPT may be the .safetensors file, the .json card, or a run folder (its best, else last)."""
    p = Path(path)
    if p.is_dir():
        for name in ("best", "last"):
            if (p / f"{name}.safetensors").is_file():
                return p / f"{name}.safetensors", p / f"{name}.json"
        raise GripInputError(
            str(p), "no best.safetensors or last.safetensors in this folder", code="not_found"
        )
    if p.suffix == ".json":
        return p.with_suffix(".safetensors"), p
    return p, p.with_suffix(".json")


def load_checkpoint(path: str | Path, device: str = "cpu") -> tuple[Stage1Net, ModelConfig, dict[str, Any]]:
    """Load a stage-1 checkpoint (safetensors weights + JSON card with the resolved config)."""
    weights, card_path, card = read_card(path)
    if checkpoint_stage(card) != 1:
        raise GripInputError(str(card_path), "not a stage-1 checkpoint (load it with "
                             "model.inference_stage2.load_stage2_checkpoint)", field="stage")  # fmt: skip
    cfg = config_from_dict(card["config"], str(card_path))
    model = Stage1Net(cfg)
    load_weights(model, weights, device)
    return model, cfg, card


def read_card(path: str | Path) -> tuple[Path, Path, dict[str, Any]]:
    """(weights path, card path, card) of a checkpoint (:func:`checkpoint_paths`); both files must exist."""
    weights, card_path = checkpoint_paths(path)
    if not weights.is_file():
        raise GripInputError(str(weights), "checkpoint weights not found", code="not_found")
    if not card_path.is_file():
        raise GripInputError(str(card_path), "checkpoint JSON card not found", code="not_found")
    try:
        card = json.loads(card_path.read_text())
    except ValueError as exc:
        raise GripInputError(str(card_path), f"not a JSON card ({exc})", field="json") from None
    if not isinstance(card, dict) or not isinstance(card.get("config"), dict):
        raise GripInputError(str(card_path), "the card has no 'config' section", field="config")
    return weights, card_path, card


def checkpoint_stage(card: dict[str, Any]) -> int:
    """1 or 2: the stage a checkpoint card says it holds (cards without ``stage`` are stage 1)."""
    return int(card.get("stage", 1))


def load_weights(net: torch.nn.Module, weights: Path, device: str = "cpu") -> None:
    """Load the ``model.*`` tensors of a grip-checkpoint-v1 file into ``net`` (float16 cast to float32),
    every key matching; then ``net`` goes to ``device`` in eval mode."""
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


def replace_matching(cfg: ModelConfig, **changes: Any) -> ModelConfig:
    return cfg.replace(matching=dataclasses.replace(cfg.matching, **changes))


def register_arrays(
    model: Stage1Net,
    cfg: ModelConfig,
    rgb: np.ndarray,
    cloud: np.ndarray,
    K: np.ndarray,
    *,
    method: str | None = None,
    depth: np.ndarray | None = None,
) -> Registration:
    """Register an image (H,W,3) uint8 with a cloud (N,3) given K (3,3), no ground truth needed.
    Without ``depth`` no patch is masked (the engine's behaviour); with it, the benchmark protocol's masks."""
    sample = sample_from_arrays(rgb, cloud, K, cfg, depth)
    return register_sample(model, sample, cfg, method=method, use_depth_mask=depth is not None)


def sample_from_arrays(
    rgb: np.ndarray,
    cloud: np.ndarray,
    K: np.ndarray,
    cfg: ModelConfig,
    depth: np.ndarray | None = None,
    *,
    source: str = "cloud",
) -> Sample:
    """An evaluation :class:`Sample` without ground truth (identity pose, no targets) from an image (H,W,3)
    uint8, a cloud (N,3) and K (3,3); without ``depth`` the sensor depth is all invalid (zeros). A cloud
    that voxel subsampling leaves with fewer than 2 coarse nodes is a GripInputError naming ``source``."""
    from model.data import prepare_sample

    depth = np.zeros(rgb.shape[:2], np.float32) if depth is None else np.asarray(depth, np.float32)
    sample = prepare_sample(
        rgb, depth, cloud, K, np.eye(4), cfg, train=False, rng=np.random.default_rng(0), with_targets=False
    )
    nodes = len(sample.pyramid.points[-1])
    if nodes < 2:
        raise GripInputError(source, f"too few points: {len(cloud)} points give {nodes} coarse node(s) after "
                             f"voxel subsampling (need >= 2)", field="count")  # fmt: skip
    return sample
