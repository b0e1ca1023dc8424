"""Run a stage-1 network on a prepared sample: the torch network -> grip.runtime.pipeline
(grip.runtime.matching -> grip.pnp, the very code the ONNX engine runs) -> matches + pose; checkpoint
loading."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file

from grip import metrics
from grip.errors import GripInputError
from grip.runtime import pipeline, preprocess
from grip.runtime.matching import Correspondences
from grip.runtime.pipeline import StageResult, solve_pose
from model.config import ModelConfig, config_from_dict
from model.data import Sample, inference_spec
from model.stage1 import Stage1Net

__all__ = ["Registration", "StageResult", "solve_pose"]


Registration = StageResult  # one stage's matches and pose (grip.runtime.pipeline)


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
    return preprocess.fine_pixels(inference_spec(cfg), sample.image_hw)


def original_pixels(uv_input: np.ndarray, sample: Sample, cfg: ModelConfig) -> np.ndarray:
    """Model-input pixel coordinates (N, 2) -> original-image pixels (pixel-centre aligned)."""
    return preprocess.input_to_original(uv_input, sample.image_hw, inference_spec(cfg).input_hw)


def coarse_prior(m: Correspondences, sample: Sample, cfg: ModelConfig, threshold: float) -> np.ndarray | None:
    """grip.runtime.pipeline.coarse_prior of a sample under a model config."""
    return pipeline.coarse_prior(m, sample, inference_spec(cfg), threshold)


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
    T0: np.ndarray | None = None,
) -> StageResult:
    """grip.runtime.pipeline.match_and_solve (the engine's matching and PnP) on a sample's features
    (img_c (M, C), pcd_c (N_c, C), img_f (H_f*W_f, C_f), pcd_f (N_0, C_f)). ``use_depth_mask`` masks image
    patches / pixels without valid sensor depth (the peers' evaluation protocol; the engine has no depth
    and does not)."""
    masks = {}
    if use_depth_mask:
        masks = {"img_patch_mask": sample.img_patch_mask, "img_pixel_mask": sample.depth_f.reshape(-1) > 0}
    return pipeline.match_and_solve(feats, sample, inference_spec(cfg), method=method, prior=prior, T0=T0,
                                    **masks)  # fmt: skip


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
    uint8, a cloud (N,3) and K (3,3) (grip.runtime.preprocess.prepare: the engine's inputs, validated; a cloud
    that voxel subsampling leaves with fewer than 2 coarse nodes is a GripInputError naming ``source``);
    without ``depth`` the sensor depth is all invalid (zeros)."""
    prep = preprocess.prepare(rgb, cloud, K, inference_spec(cfg), source=source)
    depth = np.zeros(rgb.shape[:2], np.float32) if depth is None else np.asarray(depth, np.float32)
    depth_f, img_mask, _ = preprocess.depth_masks(depth, inference_spec(cfg))
    fields = {f.name: getattr(prep, f.name) for f in dataclasses.fields(prep)}
    return Sample(
        **fields, depth=depth, depth_f=depth_f, T_camera_from_cloud=np.eye(4), img_patch_mask=img_mask
    )
