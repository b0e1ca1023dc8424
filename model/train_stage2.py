"""Stage-2 trainer (``grip train --stage 2 --init RUN1``): stage 1 frozen (loaded from its checkpoint with
model.inference.load_checkpoint), T0 an input tensor, the stage-1 losses (model.losses) on the refined
features, Adam on the stage-2 parameters only.

T0 per training pair (``stage2.t0_source``; ground truth is used here, in the trainer, never in forward):

- ``perturbed``: the ground truth moved by a seeded random rigid motion (rotation about a random axis
  through the cloud centre, angle uniform in [0, ``t0_rotation_deg``], then a translation in a random
  direction with norm uniform in [0, ``t0_translation``]); seed (train.seed, epoch, pair index);
- ``cached``: the frozen stage 1's pose of the pair (matching + PnP on the un-augmented evaluation sample),
  computed once into ``stage2.t0_cache`` (default ``RUN/t0_cache.jsonl``, one JSON line per pair:
  ``image``, ``cloud``, ``T_camera_from_cloud_init`` (4x4 or null)); the training augmentation's frame
  change is applied to it; pairs where stage 1 failed fall back to ``perturbed``.

Run folder: as stage 1 (``config.json``, ``log.csv``, ``val.jsonl``, ``last`` / ``best`` checkpoints in the
grip-checkpoint-v1 format of model.train, holding the whole :class:`model.stage2.GripNet` and a card with
``"stage": 2`` and the stage-1 checkpoint it started from), written by the loop both stages run
(model.train.run_training). Single process (no DDP).
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from grip import geometry, metrics
from grip.errors import GripInputError
from model import losses
from model.config import ModelConfig, Stage2Config
from model.data import PairDataset, Sample
from model.inference import load_checkpoint, register_sample, torch_inputs
from model.inference_stage2 import evaluate_sample_stage2, perturbed_sample_pose
from model.stage1 import Stage1Net, count_parameters
from model.stage2 import GripNet, coarse_intrinsics
from model.train import (
    StageLoop,
    TrainState,
    ValReport,
    _log,
    load_val_set,
    restore_state,
    resume_config,
    run_training,
    spread_indices,
    target_tensors,
    write_run_config,
)

_T0_SEED_TAG = 2  # decorrelates the T0 perturbation from the data loader's augmentation stream


# ----------------------------------------------------------------------------- losses and the wrapper
class Stage2Training(nn.Module):
    """forward(inputs, K_c (3, 3), T_init (4, 4), targets) -> dict of losses; stage 1 runs without autograd,
    targets stay out of the network, T0 is an input."""

    def __init__(self, net: GripNet):
        super().__init__()
        self.net = net
        self.cfg = net.config

    def forward(
        self, inputs: tuple[Any, ...], K_c: Tensor, T_init: Tensor, t: dict[str, Tensor]
    ) -> dict[str, Tensor]:
        f = self.net.stage1_features(inputs)
        out = self.net.stage2.refine_features(f, inputs[1], inputs[4], K_c, T_init)
        total, coarse, fine = losses.circle_losses(
            out.img_feats_c, out.pcd_feats_c, out.img_feats_f, out.pcd_feats_f, t, self.cfg.loss
        )
        with torch.no_grad():
            alpha = out.alpha.mean()
            visible = out.visible.to(alpha.dtype).mean()
        return {"loss": total, "coarse": coarse, "fine": fine, "alpha": alpha, "visible": visible}


# ----------------------------------------------------------------------------- T0
def pose_errors(T_gt: np.ndarray, T_est: np.ndarray) -> tuple[float, float]:
    """(rotation error in degrees, translation error in metres) of T_est against T_gt."""
    return (
        metrics.rotation_error_deg(T_gt[:3, :3], T_est[:3, :3]),
        float(np.linalg.norm(T_gt[:3, 3] - T_est[:3, 3])),
    )


def pair_key(image: str, cloud: str) -> str:
    return f"{image}\t{cloud}"


def build_pose_cache(
    stage1: Stage1Net, cfg: ModelConfig, bench: str | Path, split: str, path: Path, *, quiet: bool = True
) -> dict[str, np.ndarray | None]:
    """The frozen stage 1's pose of every pair of ``split`` (evaluation samples: no augmentation), written to
    ``path`` as JSON Lines and returned as {pair_key: T (4, 4) or None}."""
    dataset = PairDataset(bench, split, cfg, train=False)
    lines, cache = [], {}
    from tqdm import tqdm

    with torch.no_grad():
        for i in tqdm(range(len(dataset)), desc="stage-1 T0 cache", disable=quiet or None, file=sys.stderr):
            sample = dataset[i]
            T = register_sample(stage1, sample, cfg).T_camera_from_cloud
            cache[pair_key(sample.image_path, sample.cloud_path)] = T
            init = None if T is None else T.tolist()
            line = {"image": sample.image_path, "cloud": sample.cloud_path, "T_camera_from_cloud_init": init}
            lines.append(json.dumps(line))
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(line + "\n" for line in lines))
    os.replace(tmp, path)
    return cache


def load_pose_cache(path: Path) -> dict[str, np.ndarray | None]:
    cache: dict[str, np.ndarray | None] = {}
    for n, line in enumerate(path.read_text().splitlines()):
        if not line.strip():
            continue
        try:
            d = json.loads(line)
            T = d["T_camera_from_cloud_init"]
            cache[pair_key(d["image"], d["cloud"])] = None if T is None else np.asarray(T, np.float64)
        except (ValueError, KeyError, TypeError) as exc:
            raise GripInputError(str(path), f"line {n + 1}: {exc}", field="values") from None
    return cache


def training_initial_pose(
    sample: Sample, T_pair: np.ndarray, sc: Stage2Config, rng: np.random.Generator,
    cache: dict[str, np.ndarray | None] | None,
) -> tuple[np.ndarray, str]:  # fmt: skip
    """T0 (4, 4) of a training sample and its source ("cached" / "perturbed"). ``T_pair`` is the pair's
    ground truth before the augmentation (the cached pose's frame)."""
    if sc.t0_source == "cached" and cache is not None:
        T_cached = cache.get(pair_key(sample.image_path, sample.cloud_path))
        if T_cached is not None:
            # same error in the camera frame: T0' T'^-1 = T0 T^-1 with T' the augmented ground truth
            return T_cached @ geometry.invert_pose(T_pair) @ sample.T_camera_from_cloud, "cached"
    T0 = perturbed_sample_pose(sample, rng, sc.t0_rotation_deg, sc.t0_translation)
    return T0, "perturbed"


# ----------------------------------------------------------------------------- helpers
def stage2_config(cfg: ModelConfig, stage1_cfg: ModelConfig) -> ModelConfig:
    """The stage-1 checkpoint's network sections (image, point with its calibrated neighbour limits,
    transformer) with ``cfg``'s matching / loss / train / pnp / stage2 sections."""
    for section in ("image", "transformer"):
        if getattr(cfg, section) != getattr(stage1_cfg, section):
            _log(f"note: using the stage-1 checkpoint's '{section}' section (it differs from the config's)")
    return stage1_cfg.replace(
        name=cfg.name, matching=cfg.matching, loss=cfg.loss, train=cfg.train, pnp=cfg.pnp, stage2=cfg.stage2
    )


def validate_stage2(
    net: GripNet, cfg: ModelConfig, dataset: PairDataset, limit: int | None
) -> dict[str, Any]:
    """Stage-2 metrics of ``limit`` val pairs spread over the split, with T0 as in training: from the frozen
    stage 1 (``t0_source: cached``; its own metrics are returned as "stage1") or the ground truth perturbed
    as in training, seeded per pair (``perturbed``; "stage1" is then None)."""
    net.eval()
    sc = cfg.stage2
    indices = spread_indices(len(dataset), limit)
    res2, res1, t0_rmse = [], [], []
    with torch.no_grad():
        for i in indices:
            sample = dataset[int(i)]
            T0 = None
            if sc.t0_source == "perturbed":
                rng = np.random.default_rng([cfg.train.seed, int(i)])
                T0 = perturbed_sample_pose(sample, rng, sc.t0_rotation_deg, sc.t0_translation)
            r2, r1 = evaluate_sample_stage2(net, sample, cfg, initial_pose=T0)
            res2.append(r2)
            if T0 is not None:
                t0_rmse.append(metrics.registration_rmse(sample.eval_points, sample.T_camera_from_cloud, T0))
            if r1 is not None:
                res1.append(r1)
    net.train()
    agg = lambda res: metrics.aggregate(res, config={"name": cfg.name})["mean"] if res else None  # noqa: E731
    out = {"stage2": agg(res2), "stage1": agg(res1), "t0": sc.t0_source}
    if t0_rmse:  # how many perturbed T0 were already "registered" (RMSE < 10 cm) before stage 2
        out["t0_RR"] = 100.0 * float(np.mean(np.asarray(t0_rmse) < metrics.RR_THRESHOLD))
    return out


def _better(new: dict[str, Any], old: dict[str, Any] | None) -> bool:
    if old is None:
        return True
    key = lambda m: (m.get("RR") or 0.0, m.get("IR") or 0.0)  # noqa: E731
    return key(new) > key(old)


# ----------------------------------------------------------------------------- the trainer
LOG_FIELDS = ["step", "epoch", "loss", "coarse", "fine", "alpha", "visible", "t0_source", "t0_rre", "t0_rte",
              "lr", "step_s", "data_s"]  # fmt: skip


def train_stage2(
    cfg: ModelConfig, bench: str | Path, out: str | Path, *, stage1: str | Path | None = None,
    resume: bool = False, max_steps: int | None = None, quiet: bool = False,
) -> dict[str, Any]:  # fmt: skip
    """Train stage 2 on ``bench`` into ``out`` with the frozen stage 1 of ``stage1`` (a checkpoint or run
    folder; default ``cfg.stage2.stage1``). Returns a summary (steps, best val metrics, timing)."""
    out = Path(out)
    last = out / "last.safetensors"
    if resume:
        cfg, card = resume_config(cfg, last)
        stage1_path = card.get("stage1")
        net = GripNet(cfg)  # weights come from the checkpoint
    else:
        stage1_path = stage1 if stage1 is not None else cfg.stage2.stage1
        if stage1_path is None:
            raise GripInputError(
                "--init", "stage 2 needs a stage-1 checkpoint (--init RUN1 or stage2.stage1)"
            )
        s1, s1_cfg, _ = load_checkpoint(stage1_path)
        cfg = stage2_config(cfg, s1_cfg)
        torch.manual_seed(cfg.train.seed)  # seeded initialisation of the stage-2 weights
        net = GripNet(cfg, s1)
    tc, sc = cfg.train, cfg.stage2
    train_set = PairDataset(bench, "train", cfg, train=True, seed=tc.seed)
    if len(train_set) == 0:
        raise GripInputError(str(bench), "the train split has no pairs", field="train")
    val_set = load_val_set(bench, cfg)
    optimizer = torch.optim.Adam(net.stage2.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    state = restore_state(last, net, optimizer) if resume else TrainState()
    net.train()
    wrapper = Stage2Training(net)
    write_run_config(out, cfg)
    cache = None
    if sc.t0_source == "cached":
        cache_path = Path(sc.t0_cache) if sc.t0_cache else out / "t0_cache.jsonl"
        if cache_path.is_file():
            cache = load_pose_cache(cache_path)
        else:
            t_c = time.time()
            cache = build_pose_cache(net.stage1, cfg, bench, "train", cache_path, quiet=quiet)
            ok = sum(T is not None for T in cache.values())
            took = time.time() - t_c
            _log(f"stage-1 T0 cache: {ok}/{len(cache)} pairs registered ({took:.0f} s) -> {cache_path}")
    _log(f"stage 2 '{cfg.name}': {count_parameters(net.stage2):,} trainable parameters, stage 1 "
         f"{stage1_path} frozen, {len(train_set)} train pairs, T0 {sc.t0_source}")  # fmt: skip
    stride = cfg.image.coarse_stride

    def step(sample: Sample, index: int, epoch: int) -> tuple[dict[str, Tensor], dict[str, Any]]:
        rng = np.random.default_rng([tc.seed, epoch, index, _T0_SEED_TAG])
        T_init, source = training_initial_pose(
            sample, train_set.pairs[index].T_camera_from_cloud, sc, rng, cache
        )
        rre, rte = pose_errors(sample.T_camera_from_cloud, T_init)
        K_c = coarse_intrinsics(sample.K_input, stride)
        out_losses = wrapper(
            torch_inputs(sample), K_c, torch.tensor(T_init, dtype=torch.float32), target_tensors(sample)
        )
        return out_losses, {"t0_source": source, "t0_rre": round(rre, 3), "t0_rte": round(rte, 4)}

    def validation() -> ValReport:
        both = validate_stage2(net, cfg, val_set, tc.val_pairs)
        val = both["stage2"]
        extra = {k: both[k] for k in ("stage1", "t0", "t0_RR") if k in both}
        s1 = both["stage1"]
        ref = (f"stage 1 IR {s1['IR']:.1f} RR {s1['RR']:.1f}" if s1 is not None
               else f"perturbed T0 RR {both.get('t0_RR', 0.0):.1f}")  # fmt: skip
        return ValReport(val, f"stage 2 IR {val['IR']:.1f} RR {val['RR']:.1f} | {ref}", extra)

    stage = StageLoop(
        card={"stage": 2, "stage1": None if stage1_path is None else str(stage1_path)}, net=net,
        optimizer=optimizer, step=step, log_fields=LOG_FIELDS, better=_better,
        validate=None if val_set is None else validation, parameters=count_parameters(net.stage2),
        desc="stage 2 epoch",
    )  # fmt: skip
    return run_training(stage, cfg, out, train_set, state, resume=resume, max_steps=max_steps, quiet=quiet)
